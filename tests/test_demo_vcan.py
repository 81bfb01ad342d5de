"""The whole HIL demo over real SocketCAN (vcan0; User-Mode Linux in CI, one CPU): the bridge and
the panel in `boomd demo`, the daemon as `boomd run` in its own process, both on the bus clock.
Lock step over the bus, so the run is the one-process lock step's: the same per-hole errors."""

import json
import subprocess
import sys
import time

import pytest

pytestmark = pytest.mark.vcan

pytest.importorskip("mujoco")

HOLES = 3
WALL_BUDGET_S = 300.0  # the budget for the vcan demo, inside UML on one CPU


def _demo(tmp_path, name: str, *extra: str) -> tuple[dict, float]:
    out = tmp_path / f"{name}.json"
    t0 = time.monotonic()
    proc = subprocess.run([sys.executable, "-m", "boomd", "demo", "--holes", str(HOLES), "--quiet", "--log-dir",
                           str(tmp_path / name), "--json", str(out), *extra],
                          capture_output=True, text=True, timeout=2 * WALL_BUDGET_S)
    wall = time.monotonic() - t0
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return json.loads(out.read_text()), wall


def test_demo_over_vcan_on_the_bus_clock_repeats_lock_step_in_one_process(vcan_channel, tmp_path):
    over_vcan, wall_s = _demo(tmp_path, "vcan", "--bus", f"socketcan:{vcan_channel}", "--clock", "bus")
    assert over_vcan["bridge"]["mode"] == "lock step on the bus clock, daemon in its own process"
    assert over_vcan["finished"] and len(over_vcan["holes"]) == HOLES
    assert [e for e in over_vcan["events"] if e["fault_code"] != "NONE"] == []
    assert over_vcan["daemon"]["exit_status"] == 0 and over_vcan["bridge"]["cycles_awaited"] > 0
    assert wall_s < WALL_BUDGET_S, f"{wall_s:.0f} s of wall time for {over_vcan['simulated_s']} s simulated"

    in_process, _ = _demo(tmp_path, "lockstep")
    assert in_process["bridge"]["mode"] == "lock step"
    for a, b in zip(over_vcan["holes"], in_process["holes"], strict=True):
        assert a["id"] == b["id"] and a["cycles"] == b["cycles"] and a["steps_to_align"] == b["steps_to_align"]
        assert a["current_mm"] == pytest.approx(b["current_mm"], abs=1e-6)
        assert a["preview_mm"] == pytest.approx(b["preview_mm"], abs=1e-6)
    print(f"vcan demo on the bus clock: {HOLES} holes, {over_vcan['simulated_s']} s simulated in {wall_s:.1f} s wall")
