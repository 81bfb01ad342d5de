"""`boomd bench fuzz`: random and valid-looking-but-wrong frames against the daemon's receive
path while it seeks holes through the sim bridge in lock step (issue 11, item 6a).

`FrameFuzzer` draws frames of the classes in CLASSES: foreign, extended and remote frames; error
frames (without the bus-off bit: that one is a fault by design); feedback and operator frames
with a broken CRC or a wrong length; replays of a node's last frame; feedback with a valid CRC
and random signals; operator frames with a valid CRC and an unknown command or a hole the plan
lacks; frames on the daemon's own ids (command, status, errors) from another sender. They are
sent between the bridge's ticks, about a dozen a tick, until ≥ 10⁵.

Checked: the daemon never raises; every RateCommand it sends (decoded by a monitor through the
codec) is within a_max and the slew limit (`boomd.benchmarks.faults.LimitCheck`); every frame
that fails E2E on a feedback or operator id is counted in Stats.drops (bad_crc + bad_length +
operator_bad equals the number sent), every error frame in drops.error_frames, every replay at
least once in drops.counter_repeated. Frames the daemon ignores by design (foreign ids, its own
ids from another sender) are reported, not counted. `BOOMD_BENCH_FUZZ_FRAMES` sets the count.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from pathlib import Path

import can
import numpy as np

FRAMES = 100_000
PER_TICK = 12  # fuzz frames between two bridge ticks (10 ms): 120 a daemon cycle, beside its 80 feedback frames

# class -> (weight, what the daemon must do with it)
CLASSES = {
    "foreign id": (2, "ignore"),
    "extended id": (1, "ignore"),
    "remote frame": (1, "ignore"),
    "error frame": (1, "count error_frames"),
    "feedback, bad CRC": (3, "count bad_crc"),
    "operator, bad CRC": (1, "count operator_bad"),
    "wrong length": (2, "count bad_length / operator_bad"),
    "feedback replayed": (2, "count counter_repeated"),
    "feedback, valid CRC, random signals": (2, "fault or drop, never move on it"),
    "operator, valid CRC, unknown command or hole": (1, "refuse"),
    "daemon's own ids from another sender": (1, "ignore"),
}


class FrameFuzzer:
    """Draws fuzz frames. `last_sent(j)` gives joint j's latest real feedback frame (for replays
    and plausible payloads), None when there is none yet."""

    def __init__(self, codec, plan_len: int, rng: np.random.Generator, last_sent=lambda j: None, classes=None):
        self.codec, self.plan_len, self.rng, self.last_sent = codec, plan_len, rng, last_sent
        self.names = list(classes or CLASSES)
        w = np.array([CLASSES[n][0] for n in self.names], float)
        self.p = w / w.sum()
        self.foreign = np.array(sorted(set(range(0x800)) - codec.ids))
        self.feedback_ids = [m.frame_id for m in codec.feedback_msgs]
        self.operator_id = codec.operator_msg.frame_id
        self.own_ids = sorted(fid for fid, (kind, _) in ((f, codec.kind(f)) for f in codec.ids)
                              if kind in ("command", "status", "errors"))
        sig = codec.operator_msg.get_signal_by_name("Command")
        from boomd.can import OperatorCommand

        known = {int(c) for c in OperatorCommand}
        self.unknown_commands = [c for c in range(1 << sig.length) if c not in known]

    def _bytes(self, n: int) -> bytes:
        return bytes(self.rng.integers(0, 256, n).tolist())

    def _int(self, hi: int) -> int:
        return int(self.rng.integers(0, hi))

    def draw(self) -> tuple[str, can.Message]:
        name = self.names[int(self.rng.choice(len(self.names), p=self.p))]
        return name, self.make(name)

    def make(self, name: str) -> can.Message:
        codec, rng = self.codec, self.rng
        j = self._int(len(self.feedback_ids))
        if name == "foreign id":
            return can.Message(arbitration_id=int(rng.choice(self.foreign)), data=self._bytes(self._int(9)),
                               is_extended_id=False)
        if name == "extended id":
            return can.Message(arbitration_id=self._int(1 << 29), data=self._bytes(8), is_extended_id=True)
        if name == "remote frame":
            return can.Message(arbitration_id=self.feedback_ids[j], is_remote_frame=True, dlc=8, is_extended_id=False)
        if name == "error frame":
            from boomd.daemon import CAN_ERR_BUSOFF

            return can.Message(arbitration_id=self._int(0x800) & ~CAN_ERR_BUSOFF, is_error_frame=True, dlc=8,
                               data=bytes(8), is_extended_id=False)
        if name == "feedback, bad CRC":
            real = self.last_sent(j)
            data = bytearray(real.data if real is not None else self._bytes(8))
            data[0] ^= self._int(255) + 1  # any other CRC byte
            if codec_check_passes(codec, self.feedback_ids[j], bytes(data)):
                data[0] ^= 0xFF
            return can.Message(arbitration_id=self.feedback_ids[j], data=data, is_extended_id=False)
        if name == "operator, bad CRC":
            msg = codec.encode_operator(self._int(4), self._int(self.plan_len), self._int(16))
            data = bytearray(msg.data)
            data[0] ^= self._int(255) + 1
            return can.Message(arbitration_id=self.operator_id, data=data, is_extended_id=False)
        if name == "wrong length":
            fid = self.operator_id if rng.random() < 0.25 else self.feedback_ids[j]
            return can.Message(arbitration_id=fid, data=self._bytes(self._int(8)), is_extended_id=False)
        if name == "feedback replayed":
            real = self.last_sent(j)
            if real is None:
                return self.make("foreign id")
            return can.Message(arbitration_id=real.arbitration_id, data=bytes(real.data), is_extended_id=False)
        if name == "feedback, valid CRC, random signals":
            sig = codec.feedback_msgs[j].get_signal_by_name("Position")
            lo = -(1 << (sig.length - 1)) if sig.is_signed else 0
            raw = int(rng.integers(lo, lo + (1 << sig.length)))
            return codec.encode_feedback(j, 0.0, float(rng.normal(0.0, 1.0)), self._int(16), self._int(16), position_raw=raw)
        if name == "operator, valid CRC, unknown command or hole":
            from boomd.can import HOLE_NONE, OperatorCommand

            if rng.random() < 0.5 and self.unknown_commands:
                return codec.encode_operator(int(rng.choice(self.unknown_commands)), self._int(self.plan_len), self._int(16))
            hole = int(rng.integers(self.plan_len, HOLE_NONE)) if self.plan_len < HOLE_NONE else HOLE_NONE - 1
            return codec.encode_operator(OperatorCommand.SEEK, hole, self._int(16))
        if name == "daemon's own ids from another sender":
            fid = self.own_ids[self._int(len(self.own_ids))]
            kind, joint = codec.kind(fid)
            if kind == "command":
                return codec.encode_command(joint, float(rng.normal(0.0, 0.1)), bool(rng.random() < 0.5), self._int(16))
            return can.Message(arbitration_id=fid, data=self._bytes(8), is_extended_id=False)
        raise ValueError(f"unknown fuzz class {name!r}")


def codec_check_passes(codec, frame_id: int, data: bytes) -> bool:
    from boomd.can import E2EError

    try:
        codec.check_e2e(frame_id, data)
    except E2EError:
        return False
    return True


def must_count(codec, msg: can.Message) -> str | None:
    """The Stats.drops key a frame must be counted under (by its own content alone), or None."""
    if msg.is_error_frame:
        return "error_frames"
    if msg.is_extended_id or msg.is_remote_frame:
        return None
    kind = codec.kind(msg.arbitration_id)
    if kind is None or kind[0] not in ("feedback", "operator"):
        return None
    if codec_check_passes(codec, msg.arbitration_id, bytes(msg.data)):
        return None
    if kind[0] == "operator":
        return "operator_bad"
    return "bad_length" if len(msg.data) != 8 else "bad_crc"


# Classes a healthy daemon must shrug off: it keeps seeking (and moving) through them, so the
# limit check sees motion. The other classes make it fault, as they should (commands on its own
# ids reach the nodes too, which then move against the daemon's commands: MOTION_DISAGREES).
HARMLESS = ("foreign id", "extended id", "remote frame", "error frame", "operator, valid CRC, unknown command or hole")
ROWS = {"every class": None, "frames a seek must survive": HARMLESS}


def run_fuzz(frames: int = FRAMES, seed: int = 11, per_tick: int = PER_TICK, classes=None) -> dict:
    """The daemon seeking the plan's holes in turn while `frames` fuzz frames arrive."""
    from boomd.benchmarks.faults import Case, LimitCheck, _Rig

    rig = _Rig(Case("fuzz", f"{frames} frames", duration_s=None, at_s=0.0, run_s=1e9), max_holes=None)
    rig.session.max_simulated_s = None
    bridge, codec = rig.bridge, rig.codec
    fuzzer = FrameFuzzer(codec, len(rig.session.plan), np.random.default_rng(seed),
                         last_sent=lambda j: bridge.nodes.last_sent[j], classes=classes)
    sent = dict.fromkeys(fuzzer.names, 0)
    expected = {"error_frames": 0, "bad_crc": 0, "bad_length": 0, "operator_bad": 0}
    state = {"n": 0}

    def fuzz_tick(t: float) -> None:
        if state["n"] >= frames:
            if rig.session.max_simulated_s is None:
                rig.session.max_simulated_s = t + 0.25  # a few more cycles read what was sent
            return
        if t < 1.0:
            return  # the daemon starts first (WAITING → IDLE → SEEKING)
        for _ in range(min(per_tick, frames - state["n"])):
            name, msg = fuzzer.draw()
            key = must_count(codec, msg)
            if key is not None:
                expected[key] += 1
            sent[name] += 1
            rig.monitor.send(msg)
            state["n"] += 1

    bridge.after_tick.append(fuzz_tick)
    rig.session.panel.max_resets = 10**6  # keep seeking whatever the fuzz makes the daemon find
    wall0 = time.monotonic()
    crash = None
    try:
        result = rig.session.run()
    except Exception:  # noqa: BLE001 - a crash is the finding
        crash = traceback.format_exc(limit=8)
        result = None
    wall = time.monotonic() - wall0
    rig._drain(bridge.t)
    rig.monitor.shutdown()
    limits = LimitCheck(rig.daemon.limit_params, codec, rig.daemon.n)
    moving = 0
    for _, commands, _ in rig.watch.cycles:
        for f in commands:
            limits.check(f)
            moving += bool(f.enable and f.rate != 0.0)
    drops = dict(rig.daemon.stats.drops)
    faults: dict[str, int] = {}
    if result is not None:
        for e in result.events:
            if e.source == "daemon" and e.fault_code != "NONE":
                faults[e.fault_code] = faults.get(e.fault_code, 0) + 1
    e2e_counted = drops["bad_crc"] + drops["bad_length"] + drops["operator_bad"]
    e2e_sent = expected["bad_crc"] + expected["bad_length"] + expected["operator_bad"]
    return {
        "frames": state["n"], "seed": seed, "per_tick": per_tick, "sent_by_class": sent, "must_count": expected,
        "drops": drops, "e2e_failures_sent": e2e_sent, "e2e_failures_counted": e2e_counted,
        "replays_sent": sent.get("feedback replayed", 0), "crash": crash, "simulated_s": round(bridge.t, 1),
        "wall_s": round(wall, 1), "command_frames_checked": limits.frames, "moving_command_frames": moving,
        "limit_violations": len(limits.violations), "violation_examples": limits.violations[:5],
        "faults_seen": faults, "holes_aligned": sum(v.aligned for v in rig.session.panel.visits),
        "daemon_cycles": rig.daemon.stats.cycles,
    }


def verdicts(r: dict) -> dict[str, bool]:
    return {
        "no crash": r["crash"] is None,
        "no RateCommand outside a_max or the slew limit": r["limit_violations"] == 0,
        "every E2E failure counted (bad_crc + bad_length + operator_bad)": r["e2e_failures_counted"] == r["e2e_failures_sent"],
        "every error frame counted": r["drops"]["error_frames"] == r["must_count"]["error_frames"],
        "every replay counted (counter_repeated)": r["drops"]["counter_repeated"] >= r["replays_sent"],
        "nothing left unread (rx_backlog 0)": r["drops"]["rx_backlog"] == 0,
    }


def print_report(rows: dict[str, dict], commit: str) -> None:
    names = list(rows)
    first = rows[names[0]]
    print(f"Fuzz of the daemon's receive path, lock step, seeking the default plan's holes in turn "
          f"(seed {first['seed']}, {first['per_tick']} frames a 10 ms tick); commit {commit}.\n")
    print("| class | the daemon must | " + " | ".join(f"sent ({n})" for n in names) + " |")
    print("|---|---|" + "---:|" * len(names))
    for cls, (_, must) in CLASSES.items():
        print(f"| {cls} | {must} | " + " | ".join(str(rows[n]["sent_by_class"].get(cls, 0)) for n in names) + " |")
    print("| **all** | | " + " | ".join(f"**{rows[n]['frames']}**" for n in names) + " |")
    print("\n| figure | " + " | ".join(names) + " |")
    print("|---|" + "---:|" * len(names))

    def line(label, f):
        print(f"| {label} | " + " | ".join(str(f(rows[n])) for n in names) + " |")

    line("simulated s / wall s", lambda r: f"{r['simulated_s']:g} / {r['wall_s']:g}")
    for key in ("bad_crc", "bad_length", "operator_bad", "error_frames"):
        line(f"drops.{key}: counted / must", lambda r, k=key: f"{r['drops'][k]} / {r['must_count'][k]}")
    line("drops.counter_repeated: counted / replays sent", lambda r: f"{r['drops']['counter_repeated']} / {r['replays_sent']}")
    line("drops.counter_jump", lambda r: r["drops"]["counter_jump"])
    line("drops.rx_backlog", lambda r: r["drops"]["rx_backlog"])
    line("RateCommands checked (moving)", lambda r: f"{r['command_frames_checked']} ({r['moving_command_frames']})")
    line("outside a_max or the slew limit", lambda r: r["limit_violations"])
    line("daemon cycles", lambda r: r["daemon_cycles"])
    line("holes aligned", lambda r: r["holes_aligned"])
    line("faults found", lambda r: ", ".join(f"{k} {v}" for k, v in sorted(r["faults_seen"].items())) or "none")
    for name in verdicts(first):
        line(name, lambda r, k=name: "yes" if verdicts(r)[k] else "**NO**")
    for n in names:
        if rows[n]["crash"]:
            print(f"\n{n}: crash\n```\n" + rows[n]["crash"] + "```")


def run(args) -> int:
    from boomd.benchmarks.faults import _commit

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    frames = int(os.environ.get("BOOMD_BENCH_FUZZ_FRAMES", FRAMES))
    rows = {name: run_fuzz(frames, classes=classes) for name, classes in ROWS.items()}
    commit = _commit()
    print_report(rows, commit)
    ok = all(all(verdicts(r).values()) for r in rows.values())
    if args.json:
        out = {"commit": commit, "rows": {n: r | {"verdicts": verdicts(r)} for n, r in rows.items()}}
        Path(args.json).write_text(json.dumps(out, indent=2))
    return 0 if ok else 1
