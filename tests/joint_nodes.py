"""Scripted joint nodes for the daemon tests (the sim bridge plays them for real).

Eight nodes on a python-can bus, each: takes its RateCommand (E2E-checked through the codec),
moves its joint by a first-order valve lag, stops and reports comm-lost when no valid command
came for 300 ms (and moves again only after enable toggles), and sends JointFeedback every
10 ms of daemon time. Faults are switched per joint with `inject(joint, kind, **args)`.

Deterministic use with a ManualClock: `nodes.advance(dt)` consumes the commands on the bus,
moves the joints over dt and sends the feedback frames of that interval; then the test steps
the daemon. Threaded use with a ScaledClock: `nodes.start(clock)` / `nodes.stop()`.
"""

from __future__ import annotations

import math
import threading

import can
import numpy as np

from boomd.can import AliveCounter, Codec, E2EError, NodeStatus

FEEDBACK_PERIOD_S = 0.010
COMM_TIMEOUT_S = 0.300
FAULTS = ("silent", "bad_crc", "frozen_counter", "jump", "out_of_range", "freeze_position", "node_fault", "stale",
          "overspeed")


class JointNodes:
    def __init__(self, bus: can.BusABC, codec: Codec, model, q0=None, lag_s: float = 0.05):
        self.bus = bus
        self.codec = codec
        self.model = model
        self.n = model.n_joints
        self.q = np.zeros(self.n) if q0 is None else np.array(q0, dtype=float)
        self.v = np.zeros(self.n)
        self.lag_s = lag_s
        self.t = 0.0
        self.rate = np.zeros(self.n)
        self.enable = np.zeros(self.n, bool)
        self.last_cmd_t = np.full(self.n, -math.inf)
        self.comm_lost = np.ones(self.n, bool)  # no command yet
        self.counters = [AliveCounter() for _ in range(self.n)]
        self.faults: dict[int, tuple[str, dict]] = {}
        self.frozen_q = {}
        self.commands: list[tuple[float, int, float, bool]] = []  # (t, joint, rate, enable) received
        self.bad_commands = 0
        self.rng = np.random.default_rng(0)
        self._thread = None
        self._stop = threading.Event()

    def inject(self, joint: int, kind: str, **args) -> None:
        assert kind in FAULTS, kind
        self.faults[joint] = (kind, args)
        if kind == "freeze_position":
            self.frozen_q[joint] = self.q[joint]
        if kind == "jump":
            self.q[joint] += args.get("delta", 50.0 if self.model.prismatic[joint] else 0.05)

    def clear(self, joint: int | None = None) -> None:
        for j in ([joint] if joint is not None else list(self.faults)):
            self.faults.pop(j, None)
            self.frozen_q.pop(j, None)

    # --- one node step ------------------------------------------------------------------

    def _take_commands(self) -> None:
        while True:
            msg = self.bus.recv(timeout=0.0)
            if msg is None:
                return
            kind = self.codec.kind(msg.arbitration_id)
            if kind is None or kind[0] != "command":
                continue
            try:
                f = self.codec.decode(msg)
            except E2EError:
                self.bad_commands += 1
                continue
            j = f.joint
            self.commands.append((self.t, j, f.rate, f.enable))
            if self.comm_lost[j]:
                if not f.enable:
                    self.comm_lost[j] = False  # enable seen low: the next high one may move
                self.enable[j] = False
                self.rate[j] = 0.0
            else:
                self.enable[j] = f.enable
                self.rate[j] = f.rate if f.enable else 0.0
            self.last_cmd_t[j] = self.t

    def _tick(self, h: float) -> None:
        self.t += h
        lost = self.t - self.last_cmd_t > COMM_TIMEOUT_S
        self.comm_lost |= lost
        target = np.where(self.comm_lost | ~self.enable, 0.0, self.rate)
        a = 1.0 - math.exp(-h / self.lag_s) if self.lag_s > 0 else 1.0
        self.v += (target - self.v) * a
        self.q = np.clip(self.q + self.v * h, self.model.q_min, self.model.q_max)  # physical end stops
        for j in range(self.n):
            self._send_feedback(j)

    def _send_feedback(self, j: int) -> None:
        kind, args = self.faults.get(j, (None, {}))
        if kind == "silent":
            return
        status = NodeStatus.COMM_LOST_STOP if self.comm_lost[j] else NodeStatus.OK
        if kind == "node_fault":
            status = NodeStatus.FAULT
        counter = self.counters[j].value if kind == "frozen_counter" else self.counters[j].next()
        q = self.q[j]
        if kind == "freeze_position":
            q = self.frozen_q[j]
            noise = args.get("noise_counts", 0)  # a stuck joint still shows its encoder's noise
            if noise:
                q += self.codec.resolution(j) * int(self.rng.integers(-noise, noise + 1))
        if kind == "out_of_range":
            q = self.model.q_max[j] + args.get("by", 0.2 if not self.model.prismatic[j] else 100.0)
        v = 5.0 * self.model.a_max[j] if kind == "overspeed" else self.v[j]
        msg = self.codec.encode_feedback(j, q, v, status, counter)
        if kind == "bad_crc":
            data = bytearray(msg.data)
            data[0] ^= 0xFF
            msg = can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)
        if kind == "stale":  # frames arrive, but every one is a corrupt copy: none valid
            data = bytearray(msg.data)
            data[7] ^= 0x01
            msg = can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)
        self.bus.send(msg)

    def advance(self, dt: float) -> None:
        """Consume commands, then move and report for dt seconds of daemon time."""
        self._take_commands()
        steps = max(1, int(round(dt / FEEDBACK_PERIOD_S)))
        for _ in range(steps):
            self._tick(dt / steps)

    # --- threaded (real-time or scaled) -----------------------------------------------

    def start(self, clock) -> None:
        self._stop.clear()

        def loop():
            self.t = clock.now()
            next_t = self.t
            while not self._stop.is_set():
                next_t += FEEDBACK_PERIOD_S
                clock.sleep_until(next_t)
                self._take_commands()
                self._tick(max(clock.now() - self.t, 1e-4))

        self._thread = threading.Thread(target=loop, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
