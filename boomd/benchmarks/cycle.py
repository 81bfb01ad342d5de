"""`boomd bench cycle`: the daemon's per-cycle compute time and schedule jitter.

Compute = one whole cycle as the daemon runs it: receive and E2E-check the ~80 feedback
frames of the last 100 ms, decode, controller, limit layer, encode and send 10 frames, log
(MCAP with raw frames and transforms). Measured on a virtual bus, with a synchronous feeder
playing the eight joint nodes between cycles (it is not timed), seeking the plan's holes one
after another. Jitter = how late each cycle starts against its absolute deadline, in a real-time
run at 10 Hz. Rows: each controller (the shipped policy when it is there), log on and off, and the
first controller with the Foxglove live view on and a client subscribed to every channel (a
WebSocket client in its own process, as the Foxglove app is; needs the `live` extra and websockets,
the row is left out without them). The cycles run back to back, so the live view's publisher thread
competes with them all the time: harder than at 10 Hz, where it works in the cycle's slack.

Wall time counts what other processes take of the CPUs; the thread's CPU time does not. The bench
measures the machine's other load during the rows (/proc/stat, less this process and its client),
picks each row's repetition by its CPU p99, and judges the target on wall time when the machine was
quiet, on CPU time when it was not (OTHER_LOAD_CPUS), printing both. Housekeeping (finishing the
log's chunk, rotating) runs after the cycle, before the next one: its own column.
"""

from __future__ import annotations

import gc
import json
import os
import subprocess
import sys
import tempfile
import time
import uuid

import can
import numpy as np

from boomd.can import AliveCounter, Codec, E2EError, NodeStatus, OperatorCommand
from boomd.clock import ManualClock, ScaledClock
from boomd.config import load_config, resolve
from boomd.errors import BoomdError

TARGET_P99_MS = 2.0
OTHER_LOAD_CPUS = 0.25  # other processes' mean CPU use past which wall time is not boomd's alone
CYCLES = 600  # one minute of daemon time per repetition
JITTER_CYCLES = 50
# A Foxglove WebSocket client in its own process: subscribes to every channel the server advertises.
LIVE_CLIENT = """
import json, sys
from websockets.sync.client import connect
with connect(sys.argv[1], subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"]) as ws:
    for frame in ws:
        if isinstance(frame, str) and json.loads(frame)["op"] == "advertise":
            channels = json.loads(frame)["channels"]
            ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": c["id"], "channelId": c["id"]}
                                                                      for c in channels]}))
            print(len(channels), flush=True)
"""


class Feeder:
    """Eight joint nodes, just enough to keep the daemon busy: integrate the commanded rates,
    send 100 Hz feedback with alive counters and CRCs through the codec."""

    def __init__(self, bus, codec, model):
        self.bus, self.codec, self.model = bus, codec, model
        self.q = np.zeros(model.n_joints)
        self.rate = np.zeros(model.n_joints)
        self.counters = [AliveCounter() for _ in range(model.n_joints)]

    def advance(self, dt: float) -> None:
        while (msg := self.bus.recv(timeout=0.0)) is not None:
            kind = self.codec.kind(msg.arbitration_id)
            if kind and kind[0] == "command":
                try:
                    f = self.codec.decode(msg)
                except E2EError:
                    continue
                self.rate[f.joint] = f.rate if f.enable else 0.0
        for _ in range(int(round(dt / 0.01))):
            self.q = np.clip(self.q + self.rate * 0.01, self.model.q_min, self.model.q_max)
            for j in range(self.model.n_joints):
                self.bus.send(self.codec.encode_feedback(j, self.q[j], self.rate[j], NodeStatus.OK, self.counters[j].next()))


def _rig(controller: str, log: bool, clock, log_dir: str, live: bool = False):
    from boomd.daemon import Daemon
    from boomd.notify import Notifier

    config = load_config(None)
    config.controller = controller
    if live:
        config.foxglove.update(enabled=True, port=0)
    channel = f"bench-{uuid.uuid4().hex[:8]}"
    config.bus = {"interface": "virtual", "channel": channel}
    resolved = resolve(config)
    codec = Codec(model=resolved.model)
    daemon_bus = can.Bus(interface="virtual", channel=channel)  # as open_bus: no software filters
    node_bus = can.Bus(interface="virtual", channel=channel)
    daemon = Daemon(config, resolved, bus=daemon_bus, clock=clock, notifier=Notifier(enabled=False),
                    log_dir=log_dir, enable_log=log)
    feeder = Feeder(node_bus, codec, resolved.model)
    return daemon, feeder, codec, node_bus, daemon_bus, len(resolved.plan)


class _Seeker:
    """Plays the operator: seek hole 0, and the next one each time the boom is aligned (or
    after 300 cycles), so the controller is busy all the time."""

    def __init__(self, bus, codec, n_holes):
        self.bus, self.codec, self.n = bus, codec, n_holes
        self.hole = -1
        self.since = 0
        self.counter = 0

    def __call__(self, record):
        self.since += 1
        if record["state"] in ("IDLE", "ALIGNED") or self.since > 300:
            self.hole = (self.hole + 1) % self.n
            self.counter = (self.counter + 1) & 0xF
            self.bus.send(self.codec.encode_operator(OperatorCommand.SEEK, self.hole, self.counter))
            self.since = 0


def live_available() -> bool:
    try:
        import foxglove  # noqa: F401
        import websockets.sync.client  # noqa: F401
    except ImportError:
        return False
    return True


def _live_client(url: str) -> subprocess.Popen:
    """The client process, once it has subscribed to every channel."""
    proc = subprocess.Popen([sys.executable, "-c", LIVE_CLIENT, url], stdout=subprocess.PIPE, text=True)
    if not proc.stdout.readline().strip():
        proc.kill()
        raise BoomdError(f"bench cycle: the Foxglove client could not subscribe on {url}")
    time.sleep(0.3)  # the server has taken the subscriptions
    return proc


def _machine_busy_s() -> float | None:
    """CPU seconds all processes have used since boot (/proc/stat; None where there is none)."""
    try:
        with open("/proc/stat") as fh:
            fields = [int(x) for x in fh.readline().split()[1:]]
    except (OSError, ValueError):
        return None
    idle = fields[3] + (fields[4] if len(fields) > 4 else 0)  # idle, iowait
    return (sum(fields[:8]) - idle) / os.sysconf("SC_CLK_TCK")


def _own_cpu_s() -> float:
    """This process's CPU seconds, and its children's that have been waited for (the live client)."""
    t = os.times()
    return t.user + t.system + t.children_user + t.children_system


def _process_cpu_s() -> dict[int, tuple[float, int, str]]:
    """pid → (CPU seconds, nice, command line) of every process /proc shows."""
    out = {}
    tick = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100
    for entry in os.listdir("/proc") if os.path.isdir("/proc") else ():
        if not entry.isdigit():
            continue
        try:
            with open(f"/proc/{entry}/stat") as fh:
                fields = fh.read().rsplit(")", 1)[1].split()
            with open(f"/proc/{entry}/cmdline", "rb") as fh:
                cmd = fh.read().replace(b"\0", b" ").decode(errors="replace").strip()
        except OSError:
            continue
        out[int(entry)] = ((int(fields[11]) + int(fields[12])) / tick, int(fields[16]), cmd)
    return out


class OtherLoad:
    """The mean number of CPUs other processes kept busy between each `start` and `stop` (summed
    over the calls, one per row's repetition), and which processes those were."""

    def __init__(self):
        self.busy_s = self.own_s = self.wall_s = 0.0
        self.known = _machine_busy_s() is not None
        self._procs: dict[int, list] = {}  # pid → [CPU seconds within the windows, nice, command]

    def start(self) -> None:
        self._snap = _process_cpu_s()
        self._t = (_machine_busy_s() or 0.0, _own_cpu_s(), time.monotonic())

    def stop(self) -> None:
        busy, own, wall = self._t
        self.busy_s += (_machine_busy_s() or 0.0) - busy
        self.own_s += _own_cpu_s() - own
        self.wall_s += time.monotonic() - wall
        for pid, (cpu, nice, cmd) in _process_cpu_s().items():  # one that ended inside the window is missed
            entry = self._procs.setdefault(pid, [0.0, nice, cmd])
            entry[0] += cpu - self._snap.get(pid, (0.0,))[0]

    @property
    def cpus(self) -> float | None:
        if not self.known or self.wall_s <= 0:
            return None
        return max(0.0, self.busy_s - self.own_s) / self.wall_s

    def busiest(self, min_cpus: float = 0.1, width: int = 60) -> list[str]:
        """'COMMAND (nice N): X CPUs' of the other processes that used min_cpus or more on average."""
        if self.wall_s <= 0:
            return []
        out = sorted(((cpu / self.wall_s, nice, cmd) for pid, (cpu, nice, cmd) in self._procs.items()
                      if pid != os.getpid() and cmd and cpu / self.wall_s >= min_cpus), reverse=True)
        return [f"{cmd[:width]} (nice {nice}): {share:.2f} CPUs" for share, nice, cmd in out]


def compute_times(controller: str, log: bool, cycles: int, live: bool = False, other: OtherLoad | None = None):
    """Per-cycle compute, CPU, to-send and housekeeping times (ms), the states seen, and with `live`
    the live view's (published, dropped) counts. `other` measures the machine's other load over the
    cycles."""
    clock = ManualClock()
    with tempfile.TemporaryDirectory() as tmp:
        daemon, feeder, codec, node_bus, daemon_bus, n_holes = _rig(controller, log, clock, tmp, live)
        seeker = _Seeker(node_bus, codec, n_holes)
        daemon.open()
        client = _live_client(daemon.live.url) if live else None
        out = []
        cpu = []
        sent = []
        housekeeping = []
        housekeep = daemon._log_housekeeping

        def timed_housekeeping():
            t0 = time.perf_counter()
            housekeep()
            housekeeping.append((time.perf_counter() - t0) * 1000.0)
        daemon._log_housekeeping = timed_housekeeping
        states: dict[str, int] = {}
        if other is not None:
            other.start()
        gc.collect()
        gc.disable()  # as in Daemon.run: collections between cycles, not inside them
        try:
            for _ in range(cycles):
                feeder.advance(daemon.dt)
                clock.advance(daemon.dt)
                rec = daemon.step()
                out.append(rec["compute_ms"])
                cpu.append(rec["cpu_ms"])
                sent.append(rec["send_ms"])
                states[rec["state"]] = states.get(rec["state"], 0) + 1
                seeker(rec)
                gc.collect(0)
        finally:
            gc.enable()
            view = daemon.live
            daemon.shutdown("bench")
            node_bus.shutdown()
            daemon_bus.shutdown()
            if client is not None:
                client.kill()
                client.wait()
            if other is not None:
                other.stop()
    live_counts = (view.published, view.dropped) if view is not None else None
    return np.array(out), np.array(cpu), np.array(sent), np.array(housekeeping), states, live_counts


def jitter_times(controller: str, cycles: int) -> tuple[np.ndarray, int]:
    with tempfile.TemporaryDirectory() as tmp:
        daemon, feeder, codec, node_bus, daemon_bus, n_holes = _rig(controller, True, ScaledClock(1.0), tmp)
        seeker = _Seeker(node_bus, codec, n_holes)
        jit = []

        def on_cycle(rec):
            jit.append(rec["jitter_ms"])
            seeker(rec)
            feeder.advance(daemon.dt)

        daemon.on_cycle = on_cycle
        try:
            daemon.run(max_cycles=cycles, install_signals=False)
        finally:
            node_bus.shutdown()
            daemon_bus.shutdown()
    return np.array(jit), daemon.stats.overruns


def _controllers() -> list[str]:
    out = ["resolved-rate"]
    try:
        from boomd.controllers import make_controller
        from boomd.model import default_model

        make_controller("policy:default", default_model())
        out.insert(0, "policy:default")
    except (BoomdError, ImportError, OSError):
        pass
    return out


def run(args) -> int:
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    repeat = max(1, int(getattr(args, "repeat", 1) or 1))
    load = os.getloadavg()
    other = OtherLoad()
    rows = []
    cases = [(controller, log, False) for controller in _controllers() for log in (True, False)]
    if live_available():
        cases.insert(1, (_controllers()[0], True, True))
    else:
        print("(no live-view row: it needs the `live` extra and websockets)\n")
    for controller, log, live in cases:
        best = None
        for _ in range(repeat):
            times, cpu, sent, housekeeping, states, live_counts = compute_times(controller, log, CYCLES, live, other)
            c = np.percentile(cpu, [50, 99])
            if best is None or c[1] < best[2][1]:
                best = (np.percentile(times, [50, 99]), times.max(), c, np.percentile(sent, 99),
                        np.percentile(housekeeping, 99), states, live_counts)
        (p50, p99), mx, (c50, c99), s99, h99, states, live_counts = best
        rows.append({"controller": controller, "log": log, "live": live, "cycles": CYCLES, "p50_ms": p50,
                     "p99_ms": p99, "max_ms": mx, "cpu_p50_ms": c50, "cpu_p99_ms": c99, "send_p99_ms": s99,
                     "housekeeping_p99_ms": h99, "seeking_share": states.get("SEEKING", 0) / CYCLES,
                     "live_published": live_counts[0] if live_counts else None,
                     "live_dropped": live_counts[1] if live_counts else None})
    other_cpus = other.cpus
    jit, overruns = jitter_times(_controllers()[0], JITTER_CYCLES)
    jit_abs = np.abs(jit)
    print(f"cycle compute time, {CYCLES} cycles per row, best of {repeat} by CPU p99; load average at start "
          f"{load[0]:.2f} / {load[1]:.2f} / {load[2]:.2f} on {os.cpu_count()} CPUs; other processes kept "
          + (f"{other_cpus:.2f} CPUs busy during the rows" if other_cpus is not None else "an unknown share busy"))
    for line in other.busiest():
        print(f"  beside it: {line}")
    print()
    print("| controller | log | live view | cycles | seeking | compute p50 ms | p99 ms | max ms | CPU p50 ms "
          "| CPU p99 ms | to send p99 ms | housekeeping p99 ms |")
    print("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        live = (f"on: {r['live_published']} sent, {r['live_dropped']} dropped" if r["live"] else "off")
        print(f"| {r['controller']} | {'mcap' if r['log'] else 'off'} | {live} | {r['cycles']} | "
              f"{r['seeking_share']:.0%} | {r['p50_ms']:.3f} | {r['p99_ms']:.3f} | {r['max_ms']:.3f} | "
              f"{r['cpu_p50_ms']:.3f} | {r['cpu_p99_ms']:.3f} | {r['send_p99_ms']:.3f} | {r['housekeeping_p99_ms']:.3f} |")
    print("\ncompute = wall time of the whole cycle incl. logging (perf_counter); CPU = the thread's CPU time in it "
          "(the difference is time other processes and threads took: the live view's publisher among them); "
          "to send = cycle start → last frame sent; housekeeping = after the cycle: the log's chunk finished "
          "and written out, rotation (not in compute); live view: cycles published to the subscribed client / "
          "dropped at the full queue")
    print(f"\nschedule jitter ({_controllers()[0]}, log on, {JITTER_CYCLES} real-time cycles at 10 Hz): "
          f"p50 {np.percentile(jit_abs, 50):.3f} ms, p99 {np.percentile(jit_abs, 99):.3f} ms, "
          f"max {jit_abs.max():.3f} ms, overruns {overruns}")
    logged = [r for r in rows if r["log"]]
    worst = max(logged, key=lambda r: r["p99_ms"])
    worst_cpu = max(logged, key=lambda r: r["cpu_p99_ms"])
    quiet = other_cpus is not None and other_cpus < OTHER_LOAD_CPUS
    judged = worst["p99_ms"] if quiet else worst_cpu["cpu_p99_ms"]
    verdict = "meets" if judged <= TARGET_P99_MS else "MISSES"
    basis = ("on wall time (the machine was quiet)" if quiet else
             f"on CPU time (other processes kept {other_cpus:.2f} CPUs busy: wall time is not boomd's alone)"
             if other_cpus is not None else "on CPU time (the machine's other load is unknown)")
    live_rows = [r for r in logged if r["live"]]
    if live_rows:  # the issue's must-show: the first controller (the shipped policy) with the live view on
        r = live_rows[0]
        ok = (r["p99_ms"] if quiet else r["cpu_p99_ms"]) <= TARGET_P99_MS
        print(f"\n{_row_name(r)} with the log: p99 {r['p99_ms']:.3f} ms wall, {r['cpu_p99_ms']:.3f} ms CPU — "
              f"{'meets' if ok else 'MISSES'} the target of {TARGET_P99_MS:g} ms, judged {basis}")
    print(f"\nworst p99 with logging: {worst['p99_ms']:.3f} ms wall ({_row_name(worst)}), {worst_cpu['cpu_p99_ms']:.3f} ms "
          f"CPU ({_row_name(worst_cpu)}) — {verdict} the target of {TARGET_P99_MS:g} ms, judged {basis}")
    if getattr(args, "json", None):
        with open(args.json, "w") as fh:
            json.dump({"rows": rows, "jitter_ms": {"p50": float(np.percentile(jit_abs, 50)),
                                                    "p99": float(np.percentile(jit_abs, 99)), "max": float(jit_abs.max())},
                       "overruns": overruns, "loadavg": load, "other_load_cpus": other_cpus,
                       "other_processes": other.busiest(),
                       "judged_on": "wall" if quiet else "cpu", "judged_p99_ms": judged}, fh, indent=2, default=float)
    return 0 if judged <= TARGET_P99_MS else 1


def _row_name(r: dict) -> str:
    return f"{r['controller']}{', live view' if r['live'] else ''}"
