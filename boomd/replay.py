"""What a daemon log says, read back: the run's summary, its CAN traffic (export to python-can's
log formats, or played back onto a bus with its original timing) and a re-run of a controller
on the logged feedback.

A run is one MCAP file or a folder of rotated files (`boomd-<start>-<pid>-NNN.mcap`), also cut
short by a crash: `boomd.mcaplog.read_log` reads every whole message, and the summary says
what was lost. Daemon time (the cycle records' `t`) is the time base throughout; a message's
log time maps onto it by one offset (`Daemon.clock.wall_ns` is daemon time plus an epoch).
"""

from __future__ import annotations

import math
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from boomd.task import ALIGN_TOL_MM

from boomd.errors import BoomdError

ENABLED = ("SEEKING", "ALIGNED")
CAN_TOPICS = ("/can/rx", "/can/tx")


@dataclass
class LogFile:
    path: str
    truncated: bool
    size_bytes: int
    lost_bytes: int
    cut_reason: str
    cycles: int
    first_cycle: int | None
    last_cycle: int | None


@dataclass
class Run:
    """Every whole message of one run's files, by topic, in file order."""

    files: list[LogFile]
    metadata: dict
    cycles: list[dict]
    cycle_ns: list[int]
    can: dict[str, list[dict]]  # /can/rx, /can/tx: boomd.CanFrames messages
    events: list[tuple[int, dict]]  # (log time ns, foxglove.Log)
    truth: list[dict] = field(default_factory=list)  # /sim/true_q (HIL demo logs)
    visits: list[dict] = field(default_factory=list)  # /sim/visit

    @property
    def epoch_ns(self) -> int:
        """Log time minus daemon time (the same for every message of a run)."""
        return self.cycle_ns[0] - round(self.cycles[0]["t"] * 1e9) if self.cycles else 0

    def daemon_t(self, ns: int) -> float:
        return (ns - self.epoch_ns) / 1e9

    @property
    def truncated(self) -> bool:
        return any(f.truncated for f in self.files)


def log_paths(targets) -> list[Path]:
    """The MCAP files named, a folder standing for its *.mcap files in name order (rotation order)."""
    out: list[Path] = []
    for target in targets:
        p = Path(target)
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
            if not found:
                raise BoomdError(f"{p}: no .mcap files in this folder")
            out += found
        elif p.is_file():
            out.append(p)
        else:
            raise BoomdError(f"{p}: no such file or folder")
    return out


def load_run(targets) -> Run:
    from boomd.mcaplog import read_log

    files, cycles, cycle_ns, events, truth, visits = [], [], [], [], [], []
    frames: dict[str, list[dict]] = {t: [] for t in CAN_TOPICS}
    metadata: dict = {}
    prefixes = set()
    for path in log_paths(targets):
        try:
            content = read_log(path)
        except OSError as exc:
            raise BoomdError(f"{path}: cannot read: {exc.strerror or exc}") from None
        if not content.metadata and not content.messages:
            raise BoomdError(f"{path}: not an MCAP log of boomd (no records)")
        prefixes.add(path.name.rsplit("-", 1)[0])
        metadata = metadata or content.metadata
        mine = []
        for m in content.messages:
            if m.topic == "/boomd/cycle":
                mine.append(m.data)
                cycle_ns.append(m.log_time_ns)
            elif m.topic in frames:
                frames[m.topic].append(m.data)
            elif m.topic == "/boomd/log":
                events.append((m.log_time_ns, m.data))
            elif m.topic == "/sim/true_q":
                truth.append(m.data)
            elif m.topic == "/sim/visit":
                visits.append(m.data)
        cycles += mine
        numbers = [c["cycle"] for c in mine]
        files.append(LogFile(str(path), content.truncated, content.size_bytes, content.lost_bytes, content.cut_reason,
                             len(mine), numbers[0] if numbers else None, numbers[-1] if numbers else None))
    if len(prefixes) > 1:
        raise BoomdError(f"{', '.join(sorted(str(t) for t in targets))}: files of {len(prefixes)} runs "
                         f"({', '.join(sorted(prefixes))}); replay one run at a time")
    return Run(files, metadata, cycles, cycle_ns, frames, events, truth, visits)


# --- the summary -----------------------------------------------------------------------------

def _stats(values) -> dict | None:
    a = np.asarray([v for v in values if v is not None], dtype=float)
    if a.size == 0:
        return None
    return {"p50": float(np.percentile(a, 50)), "p99": float(np.percentile(a, 99)), "max": float(a.max())}


def _norm(v) -> float | None:
    return float(np.linalg.norm(v)) if v else None


def seeks(cycles: list[dict]) -> list[dict]:
    """One entry per seek the daemon acted on: a new seek is an enabled cycle whose step count is 1
    (the daemon resets it on every seek) or whose hole changed; it ends when the daemon leaves
    SEEKING/ALIGNED (stop, fault) or the log ends."""
    out: list[dict] = []
    cur = None
    for c in cycles:
        enabled = c["state"] in ENABLED
        if enabled and (cur is None or c["step_count"] == 1 or c["hole_index"] != cur["hole_index"]):
            if cur is not None:
                cur["ended_by"] = "next seek"
            cur = {"hole_index": c["hole_index"], "hole_id": c["hole_id"], "start_t": c["t"], "end_t": c["t"],
                   "steps": c["step_count"], "aligned": False, "steps_to_aligned": None, "ended_by": "log end"}
            out.append(cur)
        if enabled:
            cur.update(end_t=c["t"], steps=c["step_count"], collar_mm=_norm(c["delta_current_mm"]),
                       toe_mm=_norm(c["delta_preview_mm"]))
            if c["state"] == "ALIGNED" and not cur["aligned"]:
                cur["aligned"], cur["steps_to_aligned"] = True, c["step_count"]
        elif cur is not None:
            cur["ended_by"] = c["state"] + (f" ({c['fault']})" if c["state"] == "FAULT" and c["fault"] else "")
            cur = None
    return out


def state_changes(cycles: list[dict]) -> list[dict]:
    out, prev = [], None
    for c in cycles:
        if c["state"] != prev:
            out.append({"t": c["t"], "cycle": c["cycle"], "from": prev, "to": c["state"], "hole_id": c["hole_id"]})
            prev = c["state"]
    return out


def fault_events(cycles: list[dict]) -> list[dict]:
    """Each fault cause (code and joint) the cycle it first appears; a latched one repeats every cycle."""
    out, before = [], set()
    for c in cycles:
        keys = set()
        for text in c["faults"]:
            key = text.split(":", 1)[0]
            keys.add(key)
            if key not in before:
                out.append({"t": c["t"], "cycle": c["cycle"], "fault": text})
        before = keys
    return out


def limit_activity(cycles: list[dict], joint_names) -> dict[str, dict[str, int]]:
    """Per joint, the cycles in which each limit of boomd.limits acted."""
    from boomd.limits import LIMIT_NAMES

    out = {name: dict.fromkeys(LIMIT_NAMES.values(), 0) for name in joint_names}
    for c in cycles:
        for name, acted in zip(joint_names, c["limits_acted"]):
            for limit in acted:
                out[name][limit] += 1
    return out


def joint_names(run: Run) -> list[str]:
    model = logged_model(run, required=False)
    if model is not None:
        return list(model.joint_names)
    n = len(run.cycles[0]["q"]) if run.cycles else 0
    return [f"joint_{j + 1}" for j in range(n)]


def lost(run: Run) -> list[str]:
    """What a cut file lost, in words."""
    out = []
    total_bytes = sum(f.size_bytes - f.lost_bytes for f in run.files)
    per_cycle = total_bytes / len(run.cycles) if run.cycles else 0.0
    for i, f in enumerate(run.files):
        if not f.truncated:
            continue
        where = (f"its last whole cycle is {f.last_cycle}" if f.last_cycle is not None else "no whole cycle")
        if f.last_cycle is not None:
            t = next(c["t"] for c in reversed(run.cycles) if c["cycle"] == f.last_cycle)
            where += f" (daemon time {t:.2f} s)"
        estimate = f", about {f.lost_bytes / per_cycle:.0f} cycles at this log's {per_cycle / 1000:.1f} kB a cycle" \
            if per_cycle else ""
        later = " (the run went on in the next file)" if i + 1 < len(run.files) else \
            "; the daemon's shutdown was not logged: it was killed or lost power"
        out.append(f"{f.path}: cut short ({f.cut_reason}); {where}; {f.lost_bytes} bytes after the last whole "
                   f"message lost{estimate}{later}")
    return out


def summarize(run: Run) -> dict:
    cycles = run.cycles
    numbers = [c["cycle"] for c in cycles]
    t = np.array([c["t"] for c in cycles])
    meta = run.metadata
    names = joint_names(run)
    out = {
        "files": [vars(f) for f in run.files],
        "truncated": run.truncated,
        "lost": lost(run),
        "cycles": len(cycles),
        "first_cycle": numbers[0] if numbers else None,
        "last_cycle": numbers[-1] if numbers else None,
        "missing_cycles": int(sum(b - a - 1 for a, b in zip(numbers, numbers[1:]) if b > a + 1)),
        "daemon_s": float(t[-1] - t[0]) if len(t) else 0.0,
        "controller": meta.get("controller", {}).get("name"),
        "policy_sha256": meta.get("policy", {}).get("sha256"),
        "boom_fingerprint": meta.get("boom_model", {}).get("fingerprint"),
        "boomd": meta.get("software", {}).get("boomd"),
        "timing": {
            "period_ms": _stats(np.diff(t) * 1000.0) if len(t) > 1 else None,
            "jitter_ms": _stats(c["jitter_ms"] for c in cycles),
            "compute_ms": _stats(c.get("compute_ms") for c in cycles[1:]),
            "overruns": int(cycles[-1]["overruns"] - cycles[0]["overruns"]) if cycles else 0,
        },
        "states": dict(Counter(c["state"] for c in cycles)),
        "state_changes": state_changes(cycles),
        "faults": fault_events(cycles),
        "events": [{"t": run.daemon_t(ns), "level": e.get("level"), "message": e.get("message")} for ns, e in run.events],
        "seeks": seeks(cycles),
        "holes_sought": list(dict.fromkeys(c["hole_id"] for c in cycles if c["state"] in ENABLED)),
        "limits": limit_activity(cycles, names),
    }
    if run.truth:
        out["true"] = true_errors(run)
    return out


# --- the log's own model, plan, config -----------------------------------------------------------

def logged_model(run: Run, required: bool = True):
    """The boom model the daemon ran with (its YAML is in the log's metadata)."""
    import yaml

    from boomd.model import parse_model

    meta = run.metadata.get("boom_model", {})
    text = meta.get("yaml")
    if not text:
        if required:
            raise BoomdError(f"{run.files[0].path}: the log's metadata holds no boom model")
        return None
    model = parse_model(yaml.safe_load(text), f"{run.files[0].path}: boom_model")
    if meta.get("fingerprint") and model.fingerprint != meta["fingerprint"]:
        raise BoomdError(f"{run.files[0].path}: boom model fingerprint {model.fingerprint} is not the logged "
                         f"{meta['fingerprint']}")
    return model


def logged_plan(run: Run, model):
    """The daemon's plan: its file when it is still there and agrees with every hole the log saw,
    else rebuilt from the cycle records (id, collar, toe of each hole sought)."""
    from boomd.plans import Hole, Plan, load_plan

    seen: dict[int, tuple] = {}
    for c in run.cycles:
        if c["hole_index"] is not None and c["target_collar_mm"]:
            seen.setdefault(c["hole_index"], (c["hole_id"], c["target_collar_mm"], c["target_toe_mm"]))
    meta = run.metadata.get("plan", {})
    source = meta.get("source")
    if source and Path(source).is_file():
        try:
            plan = load_plan(source, model)
        except BoomdError:
            plan = None
        if plan is not None and all(i < len(plan) and plan.holes[i].id == hid and plan.holes[i].collar_mm.tolist() == col
                                    and plan.holes[i].toe_mm.tolist() == toe for i, (hid, col, toe) in seen.items()):
            return plan
    n = max(int(meta.get("holes", 0) or 0), max(seen, default=-1) + 1)
    holes = []
    for i in range(n):
        hid, col, toe = seen.get(i, (f"#{i}", [0.0, 0.0, 0.0], [0.0, 0.0, 1.0]))
        holes.append(Hole(hid, np.array(col, dtype=float), np.array(toe, dtype=float)))
    return Plan(meta.get("name", "from the log"), tuple(holes), f"{run.files[0].path}: rebuilt from the cycle records")


def logged_config(run: Run):
    import yaml

    from boomd.config import parse_config, upgrade_logged

    text = run.metadata.get("config", {}).get("yaml")
    if not text:
        raise BoomdError(f"{run.files[0].path}: the log's metadata holds no daemon config")
    source = run.metadata["config"].get("source") or "config"
    return parse_config(upgrade_logged(yaml.safe_load(text)), f"{run.files[0].path}: config ({source})",
                        Path(source).parent if source and Path(source).parent.is_dir() else None)


def true_errors(run: Run) -> dict:
    """The demo's per-hole true errors, recomputed from the simulator's posture in the log: the
    same function the demo uses (sim_bridge.hil), on the same samples and hole visits."""
    from types import SimpleNamespace

    from sim_bridge import hil
    from sim_bridge.operator_panel import HoleVisit

    model = logged_model(run)
    plan = logged_plan(run, model)
    tol = ALIGN_TOL_MM  # the paper's steps-to-align metric, as the demo reports it
    a = logged_config(run).alignment
    precision = (a["precision_collar_mm"], a["precision_toe_mm"])
    samples = [SimpleNamespace(t=s["t"], q=np.array(s["q"]), rates=np.array(s["rates"])) for s in run.truth]
    visits = [HoleVisit(**v) for v in run.visits]
    results, extras = hil.hole_results(model, plan, visits, samples, tol, bound=False, precision_mm=precision)
    report = hil.report(results, extras, 0.0, plan, {"name": run.metadata.get("controller", {}).get("name")},
                        "?", tol)
    return {"summary": report["summary"], "holes": report["holes"], "tol_mm": tol}


def _fmt(x, spec=".1f", none="-") -> str:
    return none if x is None else format(x, spec)


def format_summary(s: dict) -> str:
    lines = [f"{len(s['files'])} file(s), {s['cycles']} cycles ({s['first_cycle']}…{s['last_cycle']}, "
             f"{s['missing_cycles']} missing), {s['daemon_s']:.1f} s daemon time; controller {s['controller']}, "
             f"boom {s['boom_fingerprint']}, boomd {s['boomd']}"]
    lines += [f"LOST: {text}" for text in s["lost"]]
    tm = s["timing"]

    def st(d):
        return "-" if d is None else f"p50 {d['p50']:.3f} p99 {d['p99']:.3f} max {d['max']:.3f} ms"
    lines.append(f"timing: period {st(tm['period_ms'])}; jitter {st(tm['jitter_ms'])}; compute {st(tm['compute_ms'])}; "
                 f"overruns {tm['overruns']}")
    lines.append("states: " + ", ".join(f"{k} {v} cycles" for k, v in s["states"].items()))
    lines.append("")
    lines.append(f"holes sought: {len(s['holes_sought'])} ({' '.join(s['holes_sought'])})")
    lines.append(f"{'hole':<8}{'from s':>9}{'to s':>9}{'steps':>7}{'aligned at':>12}{'collar mm':>11}{'toe mm':>9}  ended by")
    for k in s["seeks"]:
        lines.append(f"{str(k['hole_id']):<8}{k['start_t']:>9.1f}{k['end_t']:>9.1f}{k['steps']:>7}"
                     f"{_fmt(k['steps_to_aligned'], 'd'):>12}{_fmt(k.get('collar_mm'), '.2f'):>11}"
                     f"{_fmt(k.get('toe_mm'), '.2f'):>9}  {k['ended_by']}")
    if "true" in s:
        lines.append("")
        lines.append(f"true errors (the simulated boom, /sim/true_q; the demo's figures):")
        lines.append(f"{'hole':<8}{'collar mm':>11}{'toe mm':>10}{'steps':>7}  daemon")
        for h in s["true"]["holes"]:
            lines.append(f"{h['id']:<8}{h['current_mm']:>11.3f}{h['preview_mm']:>10.3f}"
                         f"{_fmt(h['daemon_steps'], 'd'):>7}  {'aligned' if h['daemon_aligned'] else 'NOT aligned'}")
    lines.append("")
    lines.append("state changes and faults (daemon time):")
    for e in sorted([(c["t"], f"{c['from'] or '—'} -> {c['to']}" + (f" (hole {c['hole_id']})" if c["to"] in ENABLED else ""))
                     for c in s["state_changes"]]
                    + [(f["t"], f"fault {f['fault']}") for f in s["faults"]]):
        lines.append(f"  [{e[0]:9.2f} s] {e[1]}")
    lines.append("")
    names = list(s["limits"])
    kinds = list(next(iter(s["limits"].values()), {}))
    lines.append("limit activity, cycles per joint: " + "".join(f"{k:>10}" for k in kinds))
    for name in names:
        lines.append(f"  {name:<32}" + "".join(f"{s['limits'][name][k]:>10}" for k in kinds))
    return "\n".join(lines)


# --- CAN traffic: export and playback ------------------------------------------------------------

def can_frames(run: Run, topics=CAN_TOPICS):
    """The logged frames as python-can Messages in time order (a cycle's received frames before
    what it sent), time-stamped epoch + daemon time (wall-clock time for a run at time scale 1).
    /can/rx frames are `is_rx`, /can/tx ones not."""
    import can

    epoch_s = run.epoch_ns / 1e9
    keyed = []
    for order, topic in enumerate(topics):
        rx = topic == "/can/rx"
        for msg in run.can.get(topic, []):
            for t_us, fid, dlc, data in zip(msg["t_us"], msg["id"], msg["dlc"], msg["data"]):
                keyed.append((t_us, msg["cycle"], order, can.Message(
                    timestamp=epoch_s + t_us / 1e6, arbitration_id=fid, is_extended_id=fid > 0x7FF, dlc=dlc,
                    data=bytes.fromhex(data), is_rx=rx, channel=0)))
    keyed.sort(key=lambda k: k[:3])  # stable: a cycle's frames keep their logged order
    return [k[3] for k in keyed]


EXPORT_SUFFIXES = (".asc", ".blf", ".log", ".csv")


def export_format(path: str | Path) -> Path:
    path = Path(path)
    if path.suffix.lower() not in EXPORT_SUFFIXES:
        raise BoomdError(f"--export {path}: unknown suffix {path.suffix!r}; one of {', '.join(EXPORT_SUFFIXES)}")
    return path


def export_can(run: Run, path: str | Path) -> int:
    """Write /can/rx and /can/tx in a format python-can writes (by suffix); returns the frame count."""
    import can

    path = export_format(path)
    frames = can_frames(run)
    if not frames:
        raise BoomdError(f"{run.files[0].path}: the log holds no CAN frames (logging.raw_frames off?)")
    with can.Logger(str(path)) as writer:
        for m in frames:
            writer.on_message_received(m)
    return len(frames)


MOVING_KINDS = ("command", "operator")  # frames that move a boom: the daemon's rates, the operator's seeks


def playback_frames(run: Run, ids=None, with_commands: bool = False):
    """The frames `--to-bus` sends: by default the nodes' feedback only (what a daemon under test
    needs); `ids` picks frame ids instead. Rate and operator commands move a boom on a real bus:
    they go only with `with_commands`."""
    from boomd.can import Codec

    codec = Codec()
    frames = can_frames(run)
    if ids is None:
        pick = [m for m in frames if (codec.kind(m.arbitration_id) or ("",))[0] == "feedback"]
        if with_commands:
            pick = [m for m in frames if (codec.kind(m.arbitration_id) or ("",))[0] in ("feedback", *MOVING_KINDS)]
        return pick
    wanted = set(ids)
    moving = sorted(i for i in wanted if (codec.kind(i) or ("",))[0] in MOVING_KINDS)
    if moving and not with_commands:
        raise BoomdError(f"--ids {', '.join(f'0x{i:03X}' for i in moving)}: rate/operator commands move a boom; "
                         "add --send-commands to send them")
    return [m for m in frames if m.arbitration_id in wanted]


def play(frames, bus, clock, speed: float = 1.0) -> list[tuple[float, float]]:
    """Send `frames` on `bus` with their logged intervals divided by `speed` (as canplayer does),
    on `clock` (now(), sleep_until(t); boomd.clock's). Returns (due, sent) clock times per frame."""
    import can

    if not speed > 0:
        raise BoomdError(f"--speed {speed:g}: must be positive")
    times = []
    if not frames:
        return times
    t0, start = frames[0].timestamp, clock.now()
    for m in frames:
        due = start + (m.timestamp - t0) / speed
        clock.sleep_until(due)
        out = can.Message(arbitration_id=m.arbitration_id, is_extended_id=m.is_extended_id, dlc=m.dlc, data=m.data)
        bus.send(out, timeout=0.1)
        times.append((due, clock.now()))
    return times


# --- re-running a controller on the logged feedback --------------------------------------------------

def logged_controller_spec(run: Run) -> str:
    """The controller the daemon ran: its policy file (by path) or its registry name."""
    meta = run.metadata
    if "policy" in meta and meta["policy"].get("path"):
        return f"policy:{meta['policy']['path']}"
    name = meta.get("controller", {}).get("name")
    if not name:
        raise BoomdError(f"{run.files[0].path}: the log's metadata names no controller; give --controller")
    from boomd.controllers.finish import SUFFIX

    return name.removesuffix(SUFFIX)  # the finish stage comes from the logged config (rerun)


def _floats(values) -> np.ndarray:
    """A logged array (null or text for a non-finite value) as floats (NaN there)."""
    return np.array([float(v) if v is not None else math.nan for v in values], dtype=float)


def _diff(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """|a − b| per joint, NaN against NaN counting as equal (a NaN request is logged as such)."""
    both = np.isnan(a) & np.isnan(b)
    with np.errstate(invalid="ignore"):
        d = np.abs(a - b)
    return np.where(both, 0.0, np.where(np.isnan(d), np.inf, d))


def output_stage(daemon, request, q, qd, u_prev, prev_record, record, hole, pose, seeking: bool):
    """The daemon's own output stage (Daemon.output_stage, built from the logged config) with the
    state the log holds: the previous cycle's sent rates, compensation hysteresis and valve flow,
    and this seek's face keep-out plane. A log from before the flow was logged coasts on the last
    rates sent (the flow were they held)."""
    n = len(u_prev)
    before = (prev_record or {}).get("output_state") or {}
    engaged = np.array(before.get("engaged") or [0] * n, dtype=np.int64)
    flow = np.array(before["valve_flow"], dtype=float) if before.get("valve_flow") else np.asarray(u_prev, float)
    keep_out = None
    if seeking and record.get("delta_current_mm"):
        start_x = (record.get("output_state") or {}).get("start_tip_x_mm")
        keep_out = daemon.keep_out_for(hole, pose, float(np.linalg.norm(record["delta_current_mm"])),
                                       -math.inf if start_x is None else float(start_x), flow, u_prev)
    return daemon.output_stage(request, q, qd, u_prev, engaged, keep_out)


def rerun(run: Run, controller_spec: str | None = None, top: int = 5) -> dict:
    """Run a controller cycle by cycle on the logged feedback (q, q̇, target of each
    /boomd/cycle record), through the daemon's output stage, and compare with what the daemon
    asked for (controller_output) and sent (limited_output).

    Which cycles asked the controller is read off the records: the daemon asks it when it is
    SEEKING at decision time, i.e. in a cycle that ends SEEKING/ALIGNED (or faults on the
    request), unless the one before ended ALIGNED and no new seek came (a seek resets the step
    count: step_count 1); a new seek resets the controller on that cycle's posture, as the daemon does."""
    from boomd.clock import ManualClock
    from boomd.config import Resolved
    from boomd.controllers import finish, make_controller
    from boomd.daemon import Daemon
    from boomd.kinematics import forward
    from boomd.notify import Notifier
    from boomd.plans import Hole

    model = logged_model(run)
    plan = logged_plan(run, model)
    config = logged_config(run)
    spec = controller_spec or logged_controller_spec(run)
    controller = make_controller(spec, model, control_hz=config.timing["rate_hz"])
    if str(run.metadata.get("controller", {}).get("name", "")).endswith(finish.SUFFIX):
        controller = finish.wrap(controller, config, model)  # the daemon ran its finish stage: so does the re-run
    daemon = Daemon(config, Resolved(config, model, plan, controller), clock=ManualClock(),
                    notifier=Notifier(enabled=False), enable_log=False)
    n = model.n_joints
    d_request = np.zeros(n)
    d_sent = np.zeros(n)
    compared = differ = skipped = 0
    worst: list[tuple] = []
    prev = None
    for rec in run.cycles:
        enabled = rec["state"] in ENABLED or any(f.startswith("CONTROLLER_NONFINITE") or
                                                  (f.startswith("CONTROLLER_ERROR") and "command failed" in f)
                                                  for f in rec["faults"])
        if not enabled:
            prev = rec
            continue
        if prev is not None and prev["cycle"] == rec["cycle"] - 1:
            u_prev = np.array(prev["limited_output"], dtype=float)
        elif rec["cycle"] == 1:
            u_prev = np.zeros(n)
        else:
            skipped += 1  # the cycle before is not in the log (a later rotated file alone)
            prev = rec
            continue
        q, qd = _floats(rec["q"]), _floats(rec["qd"])
        i = rec["hole_index"]
        hole = plan.holes[i] if i is not None and i < len(plan) and plan.holes[i].collar_mm.tolist() == rec["target_collar_mm"] \
            else Hole(rec["hole_id"], np.array(rec["target_collar_mm"]), np.array(rec["target_toe_mm"]))
        asked = not (prev is not None and prev["state"] == "ALIGNED" and rec["step_count"] != 1)
        request = np.zeros(n)
        if asked:
            try:
                if rec["step_count"] == 1:
                    controller.reset(q, hole)
                request = np.asarray(controller.command(q, hole, pose=forward(model, q), previous=u_prev), dtype=float)
            except Exception:  # noqa: BLE001 - as the daemon: a failing controller is a NaN request
                request = np.full(n, math.nan)
        pose = forward(model, q) if np.all(np.isfinite(q)) else None
        res = output_stage(daemon, request, q, qd, u_prev, prev, rec, hole, pose, asked)
        sent = np.zeros(n) if res.fault else res.rates
        dr = _diff(request, _floats(rec["controller_output"]))
        ds = _diff(sent, np.array(rec["limited_output"], dtype=float))
        d_request, d_sent = np.maximum(d_request, dr), np.maximum(d_sent, ds)
        compared += 1
        if dr.any() or ds.any():
            differ += 1
            j = int(np.argmax(ds / model.a_max))
            worst.append((float(ds[j] / model.a_max[j]), rec["t"], rec["cycle"], rec["hole_id"], j,
                          float(rec["limited_output"][j]), float(sent[j])))
        prev = rec
    worst.sort(reverse=True)
    names = list(model.joint_names)
    return {
        "controller": spec, "logged_controller": run.metadata.get("controller", {}).get("name"),
        "cycles_compared": compared, "cycles_differing": differ, "cycles_skipped": skipped,
        "max_request_divergence": dict(zip(names, d_request.tolist())),
        "max_sent_divergence": dict(zip(names, d_sent.tolist())),
        "max_sent_divergence_of_a_max": float(np.max(d_sent / model.a_max)) if compared else 0.0,
        "largest": [{"t": t, "cycle": c, "hole_id": h, "joint": names[j], "logged_sent": a, "rerun_sent": b,
                     "of_a_max": f} for f, t, c, h, j, a, b in worst[:top]],
    }


def format_rerun(r: dict) -> str:
    lines = [f"re-run of {r['controller']} on the logged feedback (logged controller {r['logged_controller']}): "
             f"{r['cycles_compared']} cycles compared, {r['cycles_differing']} differ"
             + (f", {r['cycles_skipped']} skipped (no cycle before them in the log)" if r["cycles_skipped"] else "")]
    lines.append(f"{'joint':<18}{'max |Δ request|':>18}{'max |Δ sent|':>16}")
    for name, dr in r["max_request_divergence"].items():
        lines.append(f"{name:<18}{dr:>18.6g}{r['max_sent_divergence'][name]:>16.6g}")
    lines.append(f"largest divergence of the sent rates: {r['max_sent_divergence_of_a_max'] * 100:.2f} % of a_max")
    for w in r["largest"]:
        lines.append(f"  [{w['t']:9.2f} s] cycle {w['cycle']} hole {w['hole_id']} {w['joint']}: sent {w['logged_sent']:.4g}, "
                     f"re-run {w['rerun_sent']:.4g} ({w['of_a_max'] * 100:.1f} % of a_max)")
    return "\n".join(lines)
