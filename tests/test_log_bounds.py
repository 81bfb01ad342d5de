"""Bounded logging (issue 11, item 4): repeated events become counts, and a SIGKILL loses at most
`logging.flush_interval_s` of cycles, measured in the daemon's cycles on the bus."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest
import yaml

import boomd.mcaplog as mcaplog
from boomd.can import Codec, OperatorCommand, open_bus
from boomd.mcaplog import EVENT_BURST, EVENT_TOTAL_BURST, EventThrottle, McapLog, read_log
from daemon_harness import Rig, config_dict, udp_bus

REPO = Path(__file__).resolve().parents[1]


# --- the throttle alone ----------------------------------------------------------------------------

def test_the_throttle_passes_a_burst_then_counts_the_rest_per_window():
    th = EventThrottle(burst=3, total_burst=100, window_s=1.0)
    passed = []
    for i in range(1000):
        passed += th.admit(0.001 * i, 3, "operator frame dropped: bad CRC")
    assert passed == [(3, "operator frame dropped: bad CRC")] * 3
    assert th.due(0.999) == []
    assert th.due(1.0) == [(3, "… 997 more in 1 s: operator frame dropped: bad CRC")]
    assert th.due(5.0) == []  # told once
    # another kind in the same window has its own burst; a new window starts afresh
    assert th.admit(5.0, 2, "reset ignored in IDLE") == [(2, "reset ignored in IDLE")]
    assert th.admit(6.5, 3, "operator frame dropped: bad CRC") == [(3, "operator frame dropped: bad CRC")]


def test_texts_that_all_differ_are_bounded_together_but_errors_pass():
    th = EventThrottle(burst=5, total_burst=20, window_s=1.0)
    passed = [e for i in range(5000) for e in th.admit(0.0001 * i, 3, f"seek refused: no hole {i}")]
    assert len(passed) == 20
    passed += th.admit(0.6, 4, "IDLE -> FAULT: FEEDBACK_SILENT joint 2")
    assert passed[-1][1].startswith("IDLE -> FAULT")
    assert th.due(1.0) == [(3, "… 4,980 more events in 1 s (the last: seek refused: no hole 4999)")]
    assert len(th._kinds) <= 21  # held-back texts keep no entry each


def test_ten_thousand_bad_operator_frames_in_a_second_are_a_few_events(tmp_path, model):
    """Issue 11: 10,000 bad-CRC operator frames in one second became 10,004 log events. Now the
    log holds EVENT_BURST of them and one count of the rest; every frame is still counted in
    the drops, and `on_event` (the journal) sees the same bounded stream."""
    r = Rig(tmp_path, model, log=True).open()
    journal = []
    r.daemon.on_event = lambda level, text: journal.append(text)
    try:
        r.until("IDLE", 5)
        good = r.codec.encode_operator(OperatorCommand.SEEK, 0, 5)
        data = bytearray(good.data)
        data[0] ^= 0x55  # a wrong CRC
        bad = can.Message(arbitration_id=good.arbitration_id, data=bytes(data), is_extended_id=False)
        cycles_per_s = int(round(1.0 / r.dt))
        for _ in range(cycles_per_s):
            for _ in range(10_000 // cycles_per_s):
                r.panel_bus.send(bad)
            r.cycle()
        r.cycle(cycles_per_s + 1)
        assert r.daemon.stats.drops["operator_bad"] == 10_000
        r.daemon.shutdown("test")
    finally:
        r.close()
    events = [m["message"] for m in read_log(sorted((tmp_path / "logs").glob("*.mcap"))[-1]).topic("/boomd/log")]
    dropped = [e for e in events if "operator frame dropped" in e]
    held = 10_000 - EVENT_BURST
    assert len(dropped) == EVENT_BURST + 1, dropped[-3:]
    assert dropped[-1].startswith(f"… {held:,} more in 1 s: operator frame dropped: ") and "bad CRC" in dropped[-1]
    assert len(events) < EVENT_BURST + 20, len(events)
    assert [e for e in journal if "operator frame dropped" in e] == dropped


# --- the flush schedule -------------------------------------------------------------------------------

@pytest.mark.parametrize("jitter", [0.0, 0.003, 0.01])
def test_a_sigkill_can_lose_at_most_flush_interval_of_cycles(tmp_path, monkeypatch, jitter):
    """Cycles end every period ± jitter (wall clock, faked); each writes its record, then asks
    the log to flush. Killed at any instant, the records not yet on disk span at most
    flush_interval_s of cycles: the flush comes at the last cycle before the interval would be
    exceeded (before the fix, at the first after: one cycle more, 0.6 s of 0.5 s)."""
    period, interval = 0.1, 0.5
    now = [1000.0]
    monkeypatch.setattr(mcaplog.time, "monotonic", lambda: now[0])
    log = McapLog(tmp_path, {"m": {"k": "v"}}, flush_interval_s=interval)
    flushes = []
    real_flush = log._writer.flush

    def flush():
        flushes.append(cycle)
        real_flush()

    log._writer.flush = flush
    rng = np.random.default_rng(1)
    for cycle in range(1, 400):
        now[0] += period + rng.uniform(-jitter, jitter)
        log.write("/boomd/cycle", int(now[0] * 1e9), {"cycle": cycle})
        log.maybe_flush(ahead_s=period)
    log.close()
    # killed in cycle c before its flush: on disk are the cycles up to the last flush before c
    worst = max(c - max((f for f in flushes if f < c), default=0) for c in range(1, 400))
    assert flushes and worst <= round(interval / period), worst


# --- SIGKILL, measured -------------------------------------------------------------------------------

def test_sigkill_loses_at_most_flush_interval_of_cycles_measured_on_the_bus(tmp_path, model):
    """`boomd run` as a subprocess on a udp_multicast bus (no nodes: it logs a record every cycle
    while WAITING, and sends eight rate commands first), SIGKILLed mid-run. Every command frame
    it sent is read off the bus after the kill, so the cycles it ran are counted exactly, in its
    own cycles (daemon time; machine pauses skip cycles, they do not stretch the count). The cut
    file read with boomd's reader holds every cycle up to one at most flush_interval_s of cycles
    before the last one run."""
    pytest.importorskip("msgpack")
    bus_cfg = udp_bus()
    scale = 2.0
    cfg = tmp_path / "boomd.yaml"
    cfg.write_text(yaml.safe_dump(config_dict(bus=bus_cfg, logging={"dir": str(tmp_path / "logs")})))
    lg = config_dict()["logging"]
    dt = 1.0 / config_dict()["timing"]["rate_hz"]
    codec = Codec(model=model)
    joint1 = next(fid for fid, kind in codec._kind.items() if kind == ("command", 0))
    listener = open_bus(bus_cfg)
    env = dict(os.environ, PYTHONPATH=str(REPO))
    env.pop("NOTIFY_SOCKET", None)
    proc = subprocess.Popen([sys.executable, "-m", "boomd", "run", "--config", str(cfg), "--time-scale", str(scale)],
                            env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    sent = 0
    try:
        end = time.monotonic() + 60
        rng = np.random.default_rng()
        kill_after = 40 + int(rng.integers(0, 10))  # somewhere within a flush interval
        while time.monotonic() < end and sent < kill_after and proc.poll() is None:
            msg = listener.recv(0.5)
            if msg is not None and msg.arbitration_id == joint1:
                sent += 1
        assert proc.poll() is None, proc.stderr.read()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
        while (msg := listener.recv(0.3)) is not None:  # what it sent before it died
            sent += msg.arbitration_id == joint1
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.shutdown()
    files = sorted((tmp_path / "logs").glob("*.mcap"))
    content = read_log(files[-1])
    assert content.truncated  # no footer: it was killed
    numbers = [m["cycle"] for m in content.topic("/boomd/cycle")]
    assert numbers == list(range(1, len(numbers) + 1))  # every cycle up to the last one kept
    lost_cycles = sent - numbers[-1]
    print(f"SIGKILL after {sent} cycles: {numbers[-1]} read back, {lost_cycles} lost = "
          f"{lost_cycles * dt:.1f} s of daemon time (flush_interval_s {lg['flush_interval_s']:g})")
    assert 0 <= lost_cycles <= round(lg["flush_interval_s"] / dt), lost_cycles
