"""`boomd run` as systemd runs it: a SIGTERM at any moment from the installation of its handlers
ends with exit 0 (with the safe frames once the bus is open), the log directory under
LogsDirectory=, log retention, and journald-friendly output (one line per event, priority prefix)."""

import os
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import can
import numpy as np
import pytest
import yaml

from boomd.can import Codec, CommandFrame, DaemonState, StatusFrame
from daemon_harness import config_dict, near_plan

REPO = Path(__file__).resolve().parents[1]


def _udp_bus() -> dict:
    rng = np.random.default_rng()
    group = f"239.{rng.integers(1, 255)}.{rng.integers(1, 255)}.{rng.integers(1, 255)}"
    return {"interface": "udp_multicast", "channel": group, "receive_own_messages": False,
            "options": {"port": int(rng.integers(20000, 60000))}}


def _env(**extra) -> dict:
    env = dict(os.environ, PYTHONPATH=str(REPO), **extra)
    for key in ("NOTIFY_SOCKET", "JOURNAL_STREAM", "LOGS_DIRECTORY", "WATCHDOG_USEC"):
        if key not in extra:
            env.pop(key, None)
    return env


def _handlers_installed(pid: int) -> bool:
    """SIGTERM is caught (SigCgt in /proc/PID/status): the process installed its handler."""
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except OSError:
        return False
    caught = int(next(line.split()[1] for line in status.splitlines() if line.startswith("SigCgt:")), 16)
    return bool(caught >> (signal.SIGTERM - 1) & 1)


class Listener:
    """Every frame the daemon sends on the bus, decoded, in a thread."""

    def __init__(self, bus_cfg):
        self.bus = can.Bus(interface=bus_cfg["interface"], channel=bus_cfg["channel"], **bus_cfg["options"])
        self.codec = Codec()
        self.frames = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self):
        while not self._stop.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None and self.codec.kind(msg.arbitration_id):
                try:
                    self.frames.append(self.codec.decode(msg))
                except Exception:  # noqa: BLE001 - not the daemon's frame
                    pass

    def statuses(self):
        return [f for f in self.frames if isinstance(f, StatusFrame)]

    def close(self):
        time.sleep(0.3)
        self._stop.set()
        self._thread.join()
        self.bus.shutdown()

    def assert_safe_stop(self):
        assert self.statuses() and self.statuses()[-1].state == DaemonState.SHUTDOWN, self.statuses()[-3:]
        last = {}
        for f in self.frames:
            if isinstance(f, CommandFrame):
                last[f.joint] = (f.rate, f.enable)
        assert sorted(last) == list(range(8)) and all(r == 0.0 and not en for r, en in last.values()), last


@pytest.fixture
def daemon_files(tmp_path, model):
    pytest.importorskip("msgpack")  # python-can's udp_multicast
    bus = _udp_bus()
    try:
        can.Bus(interface="udp_multicast", channel=bus["channel"], **bus["options"]).shutdown()
    except Exception as exc:  # noqa: BLE001 - no multicast here
        pytest.skip(f"udp_multicast unavailable: {exc}")
    plan = near_plan(tmp_path, model)
    cfg = tmp_path / "boomd.yaml"
    cfg.write_text(yaml.safe_dump(config_dict(bus=bus, plan=str(plan), controller="resolved-rate",
                                              logging={"dir": str(tmp_path / "logs")})))
    return bus, cfg, plan


def _start(cfg, **env):
    return subprocess.Popen([sys.executable, "-m", "boomd", "run", "--config", str(cfg)], env=_env(**env),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _wait(predicate, timeout=30.0, proc=None):
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return True
        if proc is not None and proc.poll() is not None:
            return False
        time.sleep(0.002)
    return False


def test_sigterm_before_the_bus_opens(daemon_files, tmp_path):
    """The plan is a FIFO nobody writes yet: the daemon, handlers installed, is held reading its
    config's files. SIGTERM there, then the plan: exit 0, the bus never opened."""
    bus, cfg, plan = daemon_files
    fifo = tmp_path / "plan-fifo.yaml"
    os.mkfifo(fifo)
    data = yaml.safe_load(cfg.read_text())
    data["plan"] = str(fifo)
    cfg.write_text(yaml.safe_dump(data))
    listener = Listener(bus)
    proc = _start(cfg)
    try:
        assert _wait(lambda: _handlers_installed(proc.pid), proc=proc), proc.communicate()
        proc.send_signal(signal.SIGTERM)
        with open(fifo, "w") as f:
            f.write(plan.read_text())
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.close()
    assert proc.returncode == 0, err
    assert "stopped before the bus was opened" in err
    assert listener.frames == []


def test_sigterm_right_after_ready(daemon_files, tmp_path):
    bus, cfg, _ = daemon_files
    path = str(tmp_path / "notify.sock")
    sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    sock.bind(path)
    sock.settimeout(30)
    listener = Listener(bus)
    proc = _start(cfg, NOTIFY_SOCKET=path)
    try:
        assert sock.recv(4096).startswith(b"READY=1")
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        sock.close()
        if proc.poll() is None:
            proc.kill()
        listener.close()
    assert proc.returncode == 0, err
    listener.assert_safe_stop()


def test_sigterm_during_the_cycles(daemon_files):
    bus, cfg, _ = daemon_files
    listener = Listener(bus)
    proc = _start(cfg)
    try:
        assert _wait(lambda: len(listener.statuses()) >= 15, proc=proc), proc.communicate()
        proc.send_signal(signal.SIGTERM)
        _, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        listener.close()
    assert proc.returncode == 0, err
    listener.assert_safe_stop()
    assert len(listener.statuses()) >= 16


def _run_virtual(tmp_path, cycles, stderr=None, **env):
    cfg = tmp_path / "virtual.yaml"
    cfg.write_text(yaml.safe_dump(config_dict(controller="resolved-rate",
                                              bus={"interface": "virtual", "channel": f"run-{os.getpid()}"})))
    return subprocess.run([sys.executable, "-m", "boomd", "run", "--config", str(cfg), "--time-scale", "10",
                           "--max-cycles", str(cycles)], cwd=tmp_path, env=_env(**env), stderr=stderr,
                          stdout=subprocess.PIPE, text=True, timeout=120)


def test_a_relative_log_dir_lies_in_the_logs_directory(tmp_path):
    logs = tmp_path / "var-log-boomd"
    logs.mkdir()
    proc = _run_virtual(tmp_path, 3, stderr=subprocess.PIPE, LOGS_DIRECTORY=str(logs))
    assert proc.returncode == 0, proc.stderr
    assert list((logs / "boomd-logs").glob("boomd-*.mcap"))  # the packaged logging.dir, inside it
    assert not (tmp_path / "boomd-logs").exists()


def test_journal_output_one_line_per_event_with_priorities(tmp_path):
    """With JOURNAL_STREAM naming stderr, every line carries a priority prefix; the lines are the
    run's events, as many for 40 cycles as for 4; the stats are words, not a dict."""
    lines = {}
    for cycles in (4, 40):
        err = tmp_path / f"err-{cycles}.txt"
        with open(err, "w") as f:
            st = os.fstat(f.fileno())
            proc = _run_virtual(tmp_path, cycles, stderr=f, JOURNAL_STREAM=f"{st.st_dev}:{st.st_ino}")
        assert proc.returncode == 0, err.read_text()
        lines[cycles] = err.read_text().splitlines()
    assert len(lines[4]) == len(lines[40]) >= 3
    assert all(line[:1] == "<" and line[1].isdigit() and line[2] == ">" for line in lines[40]), lines[40]
    assert "stopped after 40 cycles" in lines[40][-1] and "{" not in lines[40][-1]


def test_plain_output_when_stderr_is_not_the_journal(tmp_path):
    with open(tmp_path / "other.txt", "w") as other:
        st = os.fstat(other.fileno())
        proc = _run_virtual(tmp_path, 3, stderr=subprocess.PIPE, JOURNAL_STREAM=f"{st.st_dev}:{st.st_ino}")
    assert proc.returncode == 0, proc.stderr
    assert all(line.startswith("boomd: ") for line in proc.stderr.splitlines()), proc.stderr
    assert "dropped frames: none" in proc.stderr


def test_log_line_priorities(tmp_path, monkeypatch):
    import syslog

    from boomd.notify import log_line

    with open(tmp_path / "j.txt", "w+") as stream:
        st = os.fstat(stream.fileno())
        monkeypatch.setenv("JOURNAL_STREAM", f"{st.st_dev}:{st.st_ino}")
        log_line(syslog.LOG_WARNING, "two\nlines")
        log_line(syslog.LOG_ERR, "bad", stream=stream)
        stream.seek(0)
        assert stream.read() == "<3>bad\n"
        monkeypatch.delenv("JOURNAL_STREAM")
        log_line(syslog.LOG_WARNING, "two\nlines", stream=stream)
        stream.seek(0)
        assert stream.read().splitlines()[-1] == "boomd: warning: two lines"


def test_retention_removes_the_oldest_logs_past_size_age_or_run_count(tmp_path):
    from boomd.mcaplog import McapLog, prune_logs

    now = time.time()

    def make(name, size, age_s):
        p = tmp_path / name
        p.write_bytes(b"x" * size)
        os.utime(p, (now - age_s, now - age_s))
        return p

    old = make("boomd-20240101-000000-1-000.mcap", 400, 3000)
    mid = make("boomd-20240102-000000-2-000.mcap", 400, 2000)
    new = make("boomd-20240103-000000-3-000.mcap", 400, 1000)
    other = make("notes.mcap", 10_000, 9000)  # not a boomd log: never touched
    assert prune_logs(tmp_path, keep_bytes=900) == [old]
    assert prune_logs(tmp_path, keep_s=1500) == [mid]
    assert prune_logs(tmp_path) == [] and new.exists() and other.exists()
    make("boomd-20240104-000000-4-000.mcap", 100, 500)
    make("boomd-20240104-000000-4-001.mcap", 100, 400)
    assert prune_logs(tmp_path, keep_runs=1) == [new]  # the newest run, both of its files, stays
    # at open time, with the daemon's limits: the new file is spared however small the limit
    log = McapLog(tmp_path, {"config": {"source": "test"}}, keep_bytes=1.0)
    try:
        assert sorted(p.name for p in tmp_path.glob("boomd-*.mcap")) == [log.path.name]
        assert len(log.pruned) == 2
    finally:
        log.close()


def test_the_daemon_config_carries_the_retention_limits(tmp_path):
    from boomd.config import load_config
    from boomd.errors import ValidationError

    cfg = load_config(None)
    assert cfg.logging["keep_mb"] > 0 and cfg.logging["keep_days"] > 0
    path = tmp_path / "c.yaml"
    path.write_text(yaml.safe_dump(config_dict(logging={"keep_mb": -1})))
    with pytest.raises(ValidationError, match="keep_mb"):
        load_config(path)
