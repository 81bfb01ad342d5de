"""`boomd demo` end to end on a few holes: the bridge, the daemon and the operator panel over
python-can's virtual bus; its table, JSON (the keys of `boomd eval`), PNG and MCAP log."""

import json

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("matplotlib")

from boomd.cli import main  # noqa: E402
from boomd.mcaplog import read_log  # noqa: E402
from boomd.model import default_model  # noqa: E402


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    code = main(["demo", "--holes", "3", "--log-dir", str(out), "--json", str(out / "demo.json"),
                 "--controller", "resolved-rate", "--quiet"])
    return code, out, json.loads((out / "demo.json").read_text())


def test_demo_finishes_and_aligns(demo, capsys):
    code, out, result = demo
    assert code == 0 and result["finished"]
    assert [h["id"] for h in result["holes"]] == ["C01", "C02", "C03"]
    assert all(h["daemon_aligned"] and h["daemon_steps"] > 0 and h["seconds"] > 0 for h in result["holes"])
    s = result["summary"]
    assert s["aligned_fraction"] == 1.0 and s["eps_current_mm"] < 10.0 and s["eps_preview_mm"] < 10.0
    assert (out / "demo.png").stat().st_size > 10_000


def test_demo_json_has_the_eval_keys_and_events(demo, tmp_path):
    _, _, result = demo
    assert main(["eval", "--plan", _three_hole_plan(tmp_path), "--json", str(tmp_path / "eval.json"), "--quiet"]) == 0
    kinematic = json.loads((tmp_path / "eval.json").read_text())
    for key in ("plan", "controller", "start", "backend", "max_steps", "tol_mm", "summary", "holes"):
        assert key in result
    assert set(kinematic["summary"]) == set(result["summary"])
    assert set(kinematic["holes"][0]) <= set(result["holes"][0])
    assert result["backend"] == "hil" and result["log"].endswith(".mcap")
    events = result["events"]
    assert {"t", "state", "fault_code", "reason"} <= set(events[0])
    states = [e["state"] for e in events if e["source"] == "daemon"]
    assert states[:2] == ["IDLE", "SEEKING"] and states.count("ALIGNED") == 3
    assert all(a["t"] <= b["t"] for a, b in zip(events, events[1:]))


def _three_hole_plan(tmp_path):
    from boomd.plans import Plan, load_plan

    plan = load_plan()
    path = tmp_path / "three.yaml"
    path.write_text(Plan(plan.name, plan.holes[:3]).to_yaml())
    return str(path)


def test_log_has_one_cycle_per_100_ms_without_gaps_and_limited_outputs_within_a_max(demo):
    _, _, result = demo
    log = read_log(result["log"])
    cycles = log.topic("/boomd/cycle")
    n = [c["cycle"] for c in cycles]
    t = np.array([c["t"] for c in cycles])
    assert n == list(range(1, len(n) + 1))  # every cycle, none missing
    np.testing.assert_allclose(np.diff(t), 0.1, atol=1e-9)  # one per 100 ms of simulated time
    assert len(cycles) == pytest.approx(result["simulated_s"] / 0.1, abs=2)
    a_max = default_model().a_max
    out = np.array([c["limited_output"] for c in cycles])
    assert np.all(np.abs(out) <= a_max * (1 + 1e-12))
    assert np.abs(out).max(axis=0).min() > 0.1 * a_max.min()  # and the joints really were driven
    seeking = [c for c in cycles if c["state"] == "SEEKING"]
    assert seeking and all(c["enable"] for c in seeking)
    assert all(not c["enable"] and not any(c["limited_output"]) for c in cycles if c["state"] in ("IDLE", "WAITING"))


def test_demo_refuses_bad_input(tmp_path, capsys):
    bad = tmp_path / "f.yaml"
    bad.write_text("faults:\n  - {at_s: 1, kind: melt, joint: 2}\n")
    assert main(["demo", "--faults", str(bad), "--log-dir", str(tmp_path)]) == 2
    assert "faults[0].kind" in capsys.readouterr().err
    assert main(["demo", "--time-scale", "fast", "--log-dir", str(tmp_path)]) == 2
    assert main(["demo", "--bus", "nosuch:x", "--log-dir", str(tmp_path)]) == 2


def test_demo_with_a_fault_lists_it_and_recovers(tmp_path):
    faults = tmp_path / "faults.yaml"
    faults.write_text("faults:\n  - {at_s: 3.0, kind: node_silent, joint: 4, duration_s: 0.4}\n")
    out = tmp_path / "d.json"
    assert main(["demo", "--holes", "1", "--faults", str(faults), "--log-dir", str(tmp_path), "--json", str(out),
                 "--controller", "resolved-rate", "--quiet"]) == 0
    result = json.loads(out.read_text())
    fault = [e for e in result["events"] if e["fault_code"] != "NONE"]
    assert fault[0]["fault_code"] == "FEEDBACK_SILENT" and "joint 4" in fault[0]["reason"]
    assert fault[0]["state"] == "FAULT" and 3.0 <= fault[0]["t"] <= 3.2
    assert any(e["source"] == "bridge" and "node_silent" in e["reason"] for e in result["events"])
    assert result["holes"][0]["daemon_aligned"] and result["holes"][0]["resets"] >= 1


def test_demo_from_home_drives_home_between_holes(tmp_path):
    out = tmp_path / "h.json"
    assert main(["demo", "--holes", "2", "--start", "home", "--log-dir", str(tmp_path), "--json", str(out),
                 "--controller", "resolved-rate", "--quiet"]) == 0
    result = json.loads(out.read_text())
    model = default_model()
    for hole in result["holes"]:
        assert np.all(np.abs(np.array(hole["start_q"])) <= 0.003 * (model.q_max - model.q_min))
    assert not [e for e in result["events"] if e["fault_code"] != "NONE"]


def test_scaled_real_time_in_one_process(tmp_path):
    """Bridge and daemon on their own clocks (2× real time, one thread serving both schedules):
    the daemon's schedule, not lock step. The hole is reached; cycles match the simulated time
    the bridge saw."""
    from boomd.config import load_config
    from sim_bridge.config import load_bridge_config
    from sim_bridge.session import Session

    plan = tmp_path / "near.yaml"
    plan.write_text("name: near-home\nholes:\n  - {id: N1, collar_mm: [6800.0, 0.0, 300.0], toe_mm: [9800.0, 0.0, 300.0]}\n")
    cfg = load_config()
    cfg.plan = str(plan)
    cfg.controller = "resolved-rate"
    cfg.logging["enabled"] = False
    cfg.systemd["notify"] = False
    cfg.feedback["max_age_ms"] = 200  # a busy test machine: spare the daemon its hiccups
    session = Session(cfg, load_bridge_config(), time_scale=2.0, max_wall_s=60)
    result = session.run()
    assert result.finished and session.panel.visits[0].aligned, [e.to_dict() for e in result.events]
    assert result.bridge["time_scale_mismatch"] is None and result.bridge["mode"] == "scaled real time, one process"
    expected = (result.simulated_s + result.bridge["slipped_s"]) / 0.1
    assert result.daemon["cycles"] + result.daemon["overruns"] == pytest.approx(expected, rel=0.2)


def test_the_bridge_goes_first_when_it_is_due_or_overdue():
    from sim_bridge.session import bridge_first

    assert bridge_first(now=5.0, tick_due=7.0, cycle_due=8.0)  # the tick is due sooner
    assert bridge_first(now=5.0, tick_due=8.0, cycle_due=8.0)  # a tie: the daemon reads fresh feedback
    assert not bridge_first(now=5.0, tick_due=9.0, cycle_due=8.0)  # the cycle is due sooner
    assert bridge_first(now=10.0, tick_due=9.0, cycle_due=8.0)  # both overdue (a pause): the boom first


def test_a_pause_of_the_whole_process_is_an_overrun_not_a_feedback_fault(tmp_path):
    """The process stops for 60 ms of wall time (120 ms simulated at 2×) while seeking, as when the
    machine pauses it, just before a daemon cycle that is due ahead of the next tick. Both bridge
    and daemon were stopped: the daemon counts the overrun, with its time span, and does not take
    the gap for silent nodes (the bridge catches up first). The stale-position and motion windows
    are widened: this machine's own pauses must not fail the test (a loaded machine's pause cost the
    bridge a few ms of simulated time against the daemon, and a joint at full rate fell 0.02 mm short
    of the one-second motion check's allowance)."""
    import time

    from boomd.config import load_config
    from sim_bridge.config import load_bridge_config
    from sim_bridge.session import Session

    cfg = load_config()
    cfg.controller = "resolved-rate"
    cfg.logging["enabled"] = False
    cfg.systemd["notify"] = False
    cfg.feedback["stale_position_ms"] = 2000
    cfg.feedback["motion_window_ms"] = 3000
    session = Session(cfg, load_bridge_config(), time_scale=2.0, max_holes=1, max_wall_s=60)
    paused = []

    def pause(t):
        if (not paused and session.daemon.state.name == "SEEKING" and session.daemon.step_count >= 5
                and session.cycle_schedule.due_monotonic() < session.bridge.due_monotonic()):
            paused.append(time.monotonic())
            time.sleep(0.06)

    session.bridge.after_tick.append(pause)
    result = session.run()
    faults = [e.to_dict() for e in result.events if e.fault_code != "NONE"]
    assert paused and result.finished and session.panel.visits[0].aligned and not faults, faults
    spans = result.daemon["overrun_spans_monotonic_s"]
    assert result.daemon["overruns"] == sum(n for _, _, n in spans) >= 1
    assert any(a <= paused[0] + 0.06 and b >= paused[0] + 0.06 for a, b, _ in spans), (paused, spans)
