"""The bus clock (issue 11, item 7): the sim bridge publishes simulated time in BusClock frames
of the DBC, a daemon on `timing.clock: bus` follows it, and the bridge advances only when the
daemon's frames of each cycle have arrived, so lock step across the bus repeats lock step in one
process exactly. The same over real SocketCAN, processes apart: tests/test_demo_vcan.py."""

from __future__ import annotations

import dataclasses
import threading
import time
import uuid

import can
import numpy as np
import pytest

from boomd.can import ClockFrame, Codec, E2EError
from boomd.clock import CLOCKS, BusClock
from boomd.config import load_config, parse_config
from boomd.errors import ValidationError


@pytest.fixture
def codec():
    return Codec()


def virtual(channel: str) -> dict:
    return {"interface": "virtual", "channel": channel}


def test_clock_frame_carries_whole_steps_that_read_back_as_the_simulators_float(codec):
    for ticks in (0, 1, 50, 150, 15_700, 10**9, codec.clock_ticks_max):
        frame = codec.decode(codec.encode_clock(ticks, 500, counter=ticks))
        assert frame == ClockFrame(ticks, 500, ticks & 0xF)
        assert frame.t == ticks * (1.0 / 500.0)  # bit for bit sim_bridge.plant.Plant.t (n * dt)


def test_clock_frame_is_e2e_protected_like_every_frame(codec):
    msg = codec.encode_clock(150, 500, counter=3)
    data = bytearray(msg.data)
    data[4] ^= 0x01
    with pytest.raises(E2EError, match="0x300: bad CRC"):
        codec.decode(can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False))


def test_clock_id_ranks_below_every_safety_frame(codec):
    """On a shared bus the clock never delays an e-stop, a rate command, feedback or the status."""
    others = codec.ids - {codec.CLOCK_ID}
    assert codec.CLOCK_ID > max(others) and codec.CLOCK_ID < 0x800
    assert codec.kind(codec.CLOCK_ID) == ("clock", None)
    data_ids = [codec._data_id[fid] for fid in codec.ids]
    assert len(set(data_ids)) == len(data_ids)


@pytest.mark.parametrize("ticks, rate, match", [(-1, 500, "ticks do not fit"), (2**36, 500, "ticks do not fit"),
                                                (5, 0, "tick rate 0"), (5, 500.5, "tick rate 500.5"),
                                                (5, 70_000, "tick rate 70000")])
def test_clock_frame_refuses_what_it_cannot_carry(codec, ticks, rate, match):
    with pytest.raises(Exception, match=match):
        codec.encode_clock(ticks, rate, 0)


def test_bus_clock_reads_its_time_from_frames_only(codec):
    channel = f"bus-clock-{uuid.uuid4().hex[:8]}"
    publisher = can.Bus(**virtual(channel))
    clock = BusClock(virtual(channel), codec)
    try:
        publisher.send(codec.encode_feedback(0, 0.1, 0.0, 0, 0))  # other traffic: not time
        publisher.send(codec.encode_clock(25, 500, 0))
        bad = bytearray(codec.encode_clock(100, 500, 1).data)
        bad[0] ^= 0xFF
        publisher.send(can.Message(arbitration_id=codec.CLOCK_ID, data=bad, is_extended_id=False))
        publisher.send(codec.encode_clock(50, 500, 2))
        publisher.send(codec.encode_clock(40, 500, 3))  # back in time: refused
        publisher.send(codec.encode_clock(50, 500, 4))  # the same time again (a resend): fine
        assert clock.now() == 25 * (1.0 / 500)  # the first frame begins the bus's time
        clock.sleep_until(0.1)  # reached by the frame for 50 ticks, the bad one skipped
        assert clock.now() == 50 * (1.0 / 500) and clock.bad_frames == 1
        assert clock.from_wall(time.time()) is None  # socketcan stamps are wall clock: not used
        clock.stop.set()
        assert clock.wait_for(1.0) is False and clock.now() == 0.1
    finally:
        clock.close()
        publisher.shutdown()


def test_bus_clock_waits_until_the_published_time_arrives(codec):
    channel = f"bus-clock-{uuid.uuid4().hex[:8]}"
    publisher = can.Bus(**virtual(channel))
    clock = BusClock(virtual(channel), codec)
    reached = threading.Event()

    def follower():
        clock.sleep_until(0.2)
        reached.set()

    thread = threading.Thread(target=follower, daemon=True)
    try:
        publisher.send(codec.encode_clock(50, 500, 0))
        thread.start()
        publisher.send(codec.encode_clock(99, 500, 1))
        assert not reached.wait(0.3)  # 0.198 s is not 0.2 s
        publisher.send(codec.encode_clock(100, 500, 2))
        assert reached.wait(30)
    finally:
        clock.stop.set()
        thread.join(5)
        clock.close()
        publisher.shutdown()


def test_timing_clock_is_monotonic_on_the_machine_and_bus_only_as_asked():
    raw = load_config().raw
    assert raw["timing"]["clock"] == "monotonic" and set(CLOCKS) == {"monotonic", "bus"}
    raw["timing"]["clock"] = "bus"
    assert parse_config(raw, "c.yaml").timing["clock"] == "bus"
    for key, value, message in (("clock", "sundial", r"c\.yaml: timing\.clock: 'sundial' is not one of monotonic, bus"),
                                ("time_scale", 5.0, r"timing\.time_scale: must be 1\.0 with clock: bus"),
                                ("status_every_cycles", 2, r"timing\.status_every_cycles: must be 1 with clock: bus")):
        bad = load_config().raw
        bad["timing"].update({"clock": "bus", key: value})
        with pytest.raises(ValidationError, match=message):
            parse_config(bad, "c.yaml")


def test_daemon_on_timing_clock_bus_follows_the_bus():
    from boomd.daemon import Daemon

    config = load_config()
    config.bus = virtual(f"bus-clock-{uuid.uuid4().hex[:8]}")
    config.timing["clock"] = "bus"
    config.controller = "resolved-rate"
    daemon = Daemon(config, enable_log=False)
    try:
        assert isinstance(daemon.clock, BusClock) and daemon.clock.stop is daemon._stop
    finally:
        daemon.clock.close()
    config.timing["clock"] = "monotonic"
    assert not isinstance(Daemon(config, enable_log=False).clock, BusClock)


def _answer_cycle(codec, bus, counter: int, frames=("commands", "status", "errors")):
    """The frames a daemon sends in one cycle (zero rates, WAITING)."""
    if "commands" in frames:
        for j in range(8):
            bus.send(codec.encode_command(j, 0.0, False, counter))
    if "status" in frames:
        bus.send(codec.encode_status(1, 0, 0, None, 0, counter))
    if "errors" in frames:
        bus.send(codec.encode_errors(0.0, 0.0, counter))


def _next_clock(codec, bus, timeout_s=60.0) -> ClockFrame:
    t_end = time.monotonic() + timeout_s
    while time.monotonic() < t_end:
        msg = bus.recv(0.1)
        if msg is not None and msg.arbitration_id == codec.CLOCK_ID:
            return codec.decode(msg)
    raise AssertionError("no BusClock frame")


def test_bridge_advances_one_period_per_whole_daemon_cycle(codec):
    pytest.importorskip("mujoco")
    from sim_bridge.bridge import Bridge
    from sim_bridge.config import load_bridge_config

    channel = f"bus-clock-{uuid.uuid4().hex[:8]}"
    daemon_side = can.Bus(**virtual(channel))
    bridge = Bridge(load_bridge_config().with_overrides(bus=virtual(channel)))
    thread = threading.Thread(target=bridge.run_on_bus_clock, daemon=True)
    thread.start()
    try:
        times = []
        for cycle in range(3):
            times.append(_next_clock(codec, daemon_side).ticks)
            _answer_cycle(codec, daemon_side, cycle)
        times.append(_next_clock(codec, daemon_side).ticks)
        assert times == [50, 100, 150, 200]  # one daemon period (50 physics steps at 500 Hz) per cycle
        _answer_cycle(codec, daemon_side, 3, frames=("commands", "status"))  # the errors frame is missing ...
        again = _next_clock(codec, daemon_side)
        assert again.ticks == 200  # ... so the bridge waits, and says the time again
        assert bridge.plant.n == 200
        _answer_cycle(codec, daemon_side, 3, frames=("errors",))
        assert _next_clock(codec, daemon_side).ticks == 250
    finally:
        bridge.close()
        thread.join(10)
        daemon_side.shutdown()
    assert bridge.cycles_awaited == 4 and bridge.nodes.stats["commands"] == 8 * 4


def _plain(holes) -> list[dict]:
    return [{k: np.asarray(v).tolist() for k, v in dataclasses.asdict(h).items()} for h in holes]


def test_lock_step_over_the_bus_equals_lock_step_in_one_process(tmp_path):
    """The daemon as its own `run` on its BusClock (a thread here; a process over vcan in
    test_demo_vcan) against the one-thread lock step: every cycle the same, bit for bit."""
    pytest.importorskip("mujoco")
    from sim_bridge import hil
    from sim_bridge.config import load_bridge_config
    from sim_bridge.session import Session

    runs = {}
    for clock in ("monotonic", "bus"):
        config = load_config()
        config.controller = "resolved-rate"
        config.systemd["notify"] = False
        session = Session(config, load_bridge_config(), time_scale=None, log_dir=tmp_path / clock, max_holes=1,
                          clock=clock, max_simulated_s=60.0)
        records = []
        session.daemon.on_cycle = lambda r, keep=session._on_cycle: (records.append(r), keep(r))
        result = session.run()
        results, _ = hil.hole_results(session.bridge.model, session.plan, session.panel.visits, session.bridge.cycles,
                                      session.tol_mm, precision_mm=session.precision_mm)
        runs[clock] = (session, result, records, results)
    (one, one_result, one_records, one_holes), (bus, bus_result, bus_records, bus_holes) = runs["monotonic"], runs["bus"]
    assert bus.mode == "lock step on the bus clock, daemon in a thread"
    assert one_result.finished and bus_result.finished
    assert _plain(bus_holes) == _plain(one_holes) and one_holes[0].steps_to_align is not None
    assert [e.to_dict() for e in bus_result.events] == [e.to_dict() for e in one_result.events]
    keys = ("t", "state", "q", "limited_output", "enable", "faults", "drops")
    assert [{k: r[k] for k in keys} for r in bus_records] == [{k: r[k] for k in keys} for r in one_records]
    for a, b in zip(one.bridge.cycles, bus.bridge.cycles, strict=True):
        assert a.t == b.t and np.array_equal(a.q, b.q) and np.array_equal(a.rates, b.rates)
    assert bus_result.bridge["cycles_awaited"] >= len(bus_records) - 1


def _multicast_group() -> tuple[str, int]:
    """A multicast group and port of this test's own (skip where the host has no multicast)."""
    n = uuid.uuid4().int
    group, port = f"239.74.{n % 250 + 1}.{(n >> 8) % 250 + 1}", 43200 + (n >> 16) % 700
    try:
        can.Bus(interface="udp_multicast", channel=group, port=port).shutdown()
    except Exception as exc:  # noqa: BLE001 - no multicast on this host
        pytest.skip(f"udp_multicast unavailable: {exc}")
    return group, port


def test_demo_with_the_daemon_as_its_own_process_on_the_bus_clock_equals_lock_step(tmp_path):
    """`boomd demo` over udp_multicast (processes apart, no vcan needed): `boomd run` on
    timing.clock: bus, waited for through READY=1, gives the one-process lock step's holes."""
    pytest.importorskip("mujoco")
    import json
    import subprocess
    import sys

    group, port = _multicast_group()
    runs = {}
    for name, extra in (("process", ["--bus", f"udp_multicast:{group},port={port}"]), ("lockstep", [])):
        out = tmp_path / f"{name}.json"
        proc = subprocess.run([sys.executable, "-m", "boomd", "demo", "--controller", "resolved-rate", "--holes", "1",
                               "--quiet", "--log-dir", str(tmp_path / name), "--json", str(out), *extra],
                              capture_output=True, text=True, timeout=300)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        runs[name] = json.loads(out.read_text())
    process, lockstep = runs["process"], runs["lockstep"]
    assert process["bridge"]["mode"] == "lock step on the bus clock, daemon in its own process"
    assert process["daemon"]["exit_status"] == 0 and process["daemon"]["cycles"] > 0
    assert [e for e in process["events"] if e["fault_code"] != "NONE"] == []
    keys = ("id", "current_mm", "preview_mm", "steps_to_align", "cycles", "final_q")
    assert [{k: h[k] for k in keys} for h in process["holes"]] == [{k: h[k] for k in keys} for h in lockstep["holes"]]



def test_boomd_run_and_boomd_sim_started_by_hand_on_the_bus_clock(tmp_path):
    """The manual set-up of docs/sim-bridge.md: `boomd run` on timing.clock: bus first, then
    `boomd sim --clock bus --panel`, two processes over udp_multicast."""
    pytest.importorskip("mujoco")
    import subprocess
    import sys

    import yaml

    group, port = _multicast_group()
    raw = load_config().raw
    raw["bus"] = {"interface": "udp_multicast", "channel": group, "options": {"port": port}}
    raw["controller"] = "resolved-rate"
    raw["timing"]["clock"] = "bus"
    raw["logging"]["enabled"] = False
    raw["systemd"]["notify"] = False
    config = tmp_path / "boomd.yaml"
    config.write_text(yaml.safe_dump(raw))
    daemon = subprocess.Popen([sys.executable, "-m", "boomd", "run", "--config", str(config)], stdout=subprocess.DEVNULL,
                              stderr=subprocess.PIPE, text=True)
    sim = None
    try:
        for line in daemon.stderr:  # its bus and its bus clock are open once it says WAITING
            if "WAITING on udp_multicast" in line:
                break
        sim = subprocess.run([sys.executable, "-m", "boomd", "sim", "--bus", f"udp_multicast:{group},port={port}",
                              "--clock", "bus", "--panel", "--holes", "1", "--duration", "70"],
                             capture_output=True, text=True, timeout=300)
    finally:
        daemon.terminate()
        daemon.wait(timeout=30)
    assert sim is not None and sim.returncode == 0, sim and sim.stdout + sim.stderr
    assert "lock step on the bus clock" in sim.stdout and "hole C01: aligned" in sim.stdout, sim.stdout
    assert daemon.returncode == 0
