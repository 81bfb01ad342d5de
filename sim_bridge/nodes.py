"""The eight joint nodes on the CAN bus: what each node's firmware does with frames.

A node receives its RateCommand frame (E2E checked through boomd's own codec, the one the
daemon uses), hands valid set-points to its valve, stops the joint when no valid command came
for `comm_lost_timeout_s`, reports CommLostStop and moves again only after Enable toggles
0 → 1. Every encoder period it sends its JointFeedback frame. Scripted faults (sim_bridge.faults)
act here, on the frames, or on the plant (a stuck joint).
"""

from __future__ import annotations

import heapq
import itertools

import can
import numpy as np

from boomd.can import AliveCounter, Codec, CommandFrame, CounterCheck, CounterMonitor, E2EError, NodeStatus
from sim_bridge.faults import FaultScript

FLOOD_ID = 0x055  # a foreign identifier of higher priority than every boomd frame (a babbling node)


class NodeLogic:
    """Command handling of one node, without a bus: enable, set-point and the comm-lost stop."""

    def __init__(self, timeout_s: float):
        self.timeout_s = timeout_s
        self.last_valid_s: float | None = None
        self.comm_lost = False
        self.fault = False  # the node refuses to move at all (e.g. a time-scale mismatch)
        self.enabled = False
        self.rate = 0.0
        self.monitor = CounterMonitor()
        self.rejected = 0  # frames refused (bad CRC, repeated counter)

    @property
    def status(self) -> int:
        if self.fault:
            return NodeStatus.FAULT
        return NodeStatus.COMM_LOST_STOP if self.comm_lost else NodeStatus.OK

    @property
    def output(self) -> float:
        """The set-point the valve should get now."""
        return self.rate if (self.enabled and not self.comm_lost and not self.fault) else 0.0

    def on_command(self, frame: CommandFrame, t: float) -> bool:
        """A decoded, CRC-valid command at simulated time t. Returns whether it was accepted."""
        if self.monitor.check(frame.counter) == CounterCheck.REPEATED:
            self.rejected += 1
            return False
        self.last_valid_s = t
        if self.comm_lost:
            # Moving again needs Enable to toggle: first a frame with Enable off clears the stop.
            if frame.enable:
                return True
            self.comm_lost = False
        self.enabled = frame.enable
        self.rate = frame.rate if frame.enable else 0.0
        return True

    def check(self, t: float) -> bool:
        """True when the node has just entered its comm-lost stop."""
        if self.comm_lost or self.last_valid_s is None:
            return False
        if t - self.last_valid_s > self.timeout_s + 1e-9:
            self.comm_lost = True
            self.enabled = False
            self.rate = 0.0
            self.monitor.reset()
            return True
        return False


class JointNodes:
    """All eight nodes on one python-can bus, over one Plant. Call `tick()` every encoder period."""

    def __init__(self, plant, codec: Codec, bus: can.BusABC, faults: FaultScript | None = None,
                 timeout_s: float = 0.3, rng: np.random.Generator | None = None):
        self.plant = plant
        self.codec = codec
        self.bus = bus
        self.faults = faults or FaultScript()
        n = plant.model.n_joints
        self.logic = [NodeLogic(timeout_s) for _ in range(n)]
        self.counters = [AliveCounter() for _ in range(n)]
        self.impostors = [AliveCounter() for _ in range(n)]  # second_sender: another node's own counter
        self.last_sent: list[can.Message | None] = [None] * n
        self.last_raw: list[int | None] = [None] * n  # the last encoder reading sent (counts)
        self.rng = rng or np.random.default_rng(plant.config.seed + 1)
        self._delayed: list[tuple[float, int, can.Message]] = []
        self._seq = itertools.count()
        self._flood_credit = 0.0
        self.stats = {"commands": 0, "bad_frames": 0, "foreign_frames": 0, "feedback_sent": 0, "flood_sent": 0,
                      "comm_lost": 0, "send_errors": 0}
        self.on_other = None  # callable(decoded frame) for valid frames that are not rate commands
        self.cycle_seen: float | None = None  # set when joint 1's command arrived (its send time, wall s)
        self.on_event = None  # callback(t, text)
        self.on_command = None  # callable(CommandFrame, t) for every CRC-valid rate command (tests record them)

    # --- receive -------------------------------------------------------------------------

    def receive(self, msg: can.Message, t: float) -> None:
        kind = self.codec.kind(msg.arbitration_id)
        if kind is None or msg.is_error_frame:
            self.stats["foreign_frames"] += 1
            return
        if kind[0] == "feedback":
            return  # the nodes' own traffic (a bus that echoes, or another bridge)
        try:
            frame = self.codec.decode(msg)
        except E2EError:
            self.stats["bad_frames"] += 1
            return
        if frame is None:
            self.stats["foreign_frames"] += 1
            return
        if not isinstance(frame, CommandFrame):
            if self.on_other is not None:
                self.on_other(frame)  # e.g. the operator panel hosted on this bus connection
            return
        if self.on_command is not None:
            self.on_command(frame, t)
        node = self.logic[frame.joint]
        if node.on_command(frame, t):
            self.stats["commands"] += 1
            self.plant.valves.command(frame.joint, node.output, t)
            if frame.joint == 0:
                self.cycle_seen = msg.timestamp or 0.0  # the bridge records the cycle after the drain

    def drain(self, t: float, limit: int = 10_000) -> int:
        """Read every frame waiting on the bus (a node reads its receive buffer each tick)."""
        n = 0
        while n < limit:
            msg = self.bus.recv(0.0)
            if msg is None:
                break
            self.receive(msg, t)
            n += 1
        return n

    # --- node checks -----------------------------------------------------------------------

    def check(self, t: float) -> None:
        for j, node in enumerate(self.logic):
            if node.check(t):
                self.plant.valves.hold(j)
                self.stats["comm_lost"] += 1
                self._event(t, f"joint {j + 1}: no valid command for {node.timeout_s * 1000:.0f} ms, comm-lost stop")
        stuck = np.array([self.faults.has("stuck_joint", j, t) for j in range(len(self.logic))]) if self.faults else None
        if stuck is not None:
            self.plant.stuck[:] = stuck

    # --- send --------------------------------------------------------------------------------

    def _send(self, msg: can.Message) -> None:
        try:
            self.bus.send(msg)
            self.stats["feedback_sent"] += 1
        except can.CanError:
            self.stats["send_errors"] += 1

    def feedback(self, t: float) -> None:
        """Sample the encoders and send every node's feedback frame (faults applied)."""
        faults = self.faults
        q = self.plant.sample().tolist()
        q_dot = self.plant.q_dot.tolist()
        resolution = self.plant.encoders.resolution.tolist()
        encode = self.codec.encode_feedback
        for j, node in enumerate(self.logic):
            if not faults:  # the common case, kept lean: it runs 800 times per simulated second
                raw = round(q[j] / resolution[j])
                msg = encode(j, q[j], q_dot[j], node.status, self.counters[j].next(), position_raw=raw)
                self.last_sent[j] = msg
                self.last_raw[j] = raw
                self._send(msg)
                continue
            if faults.has("node_silent", j, t):
                continue
            velocity = q_dot[j]
            if faults.has("stale_position", j, t) and self.last_raw[j] is not None:
                # The encoder's reading froze; the node itself is fine (fresh counter and CRC).
                raw, velocity = self.last_raw[j], 0.0
            else:
                position = q[j]
                sigma = faults.noise_sigma(j, t)
                if sigma > 0:
                    position += float(self.rng.normal(0.0, sigma))
                position += faults.drift(j, t) + (faults.offset("position_jump", j, t) or 0.0)
                if faults.has("out_of_range", j, t):
                    model = self.plant.model
                    position = float(model.q_max[j] + 0.1 * (model.q_max[j] - model.q_min[j]))
                raw = round(position / resolution[j])
                self.last_raw[j] = raw
            if faults.has("overspeed", j, t):
                velocity = 5.0 * float(self.plant.model.a_max[j])
            status = NodeStatus.FAULT if faults.has("node_fault", j, t) else node.status
            counter = self.counters[j]
            # frozen_counter: the counter stops, the data stays fresh; counter_skip: it jumps.
            count = counter.value if faults.has("frozen_counter", j, t) else counter.next()
            for _ in range(faults.skip(j, t) - 1):
                count = counter.next()
            msg = encode(j, raw * resolution[j], velocity, status, count, position_raw=raw)
            self.last_sent[j] = msg
            if faults.has("bad_crc", j, t):
                data = bytearray(msg.data)
                data[0] ^= 0x5A
                msg = can.Message(arbitration_id=msg.arbitration_id, data=data, is_extended_id=False)
            delay = faults.delay_s(j, t)
            if delay > 0:
                heapq.heappush(self._delayed, (t + delay, next(self._seq), msg))
            else:
                self._send(msg)
            other = faults.offset("second_sender", j, t)
            if other is not None:
                other_raw = round((q[j] + other) / resolution[j])
                self._send(encode(j, other_raw * resolution[j], 0.0, NodeStatus.OK, self.impostors[j].next(),
                                  position_raw=other_raw))
        while self._delayed and self._delayed[0][0] <= t + 1e-9:
            self._send(heapq.heappop(self._delayed)[2])

    def flood(self, t: float, period_s: float) -> None:
        rate = self.faults.flood_rate_hz(t) if self.faults else 0.0
        if rate <= 0:
            self._flood_credit = 0.0
            return
        self._flood_credit += rate * period_s
        while self._flood_credit >= 1.0:
            self._flood_credit -= 1.0
            try:
                self.bus.send(can.Message(arbitration_id=FLOOD_ID, data=bytes(self.rng.integers(0, 256, 8).tolist()),
                                          is_extended_id=False))
                self.stats["flood_sent"] += 1
            except can.CanError:
                self.stats["send_errors"] += 1

    def _event(self, t: float, text: str) -> None:
        if self.on_event is not None:
            self.on_event(t, text)
