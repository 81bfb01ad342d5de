"""The jumbo's operator panel, simulated: seek each hole of the plan in turn, as an operator would.

It is one more node on the bus. It sends OperatorCommand frames (seek hole N, reset, stop) and
reads the daemon's BoomdStatus and BoomdErrors frames, all through boomd's codec. It can have
its own bus connection, or share the bridge's (`host(bridge)`: one process, one connection, as
a gateway hosting several nodes would; it saves a copy of every frame on python-can's virtual bus). Per hole:
seek → wait until the daemon reports ALIGNED on that hole (held for `dwell_s`) → next hole. A
hole the daemon does not align within `hole_timeout_s` is given up. On FAULT the panel waits
`fault_wait_s`, sends a reset, and seeks the hole again once the daemon is IDLE (at most
`max_resets` times per hole). Call `poll(t)` often (t: simulated seconds).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import can

from boomd.can import AliveCounter, Codec, DaemonState, E2EError, ErrorsFrame, FaultCode, OperatorCommand, StatusFrame, value_name


@dataclass
class HoleVisit:
    index: int
    id: str
    seek_s: float  # when the seek was sent
    start_s: float | None = None  # when the daemon first reported SEEKING it
    end_s: float | None = None
    aligned: bool = False
    gave_up: bool = False  # the daemon ended the seek (precision not reached within its time limit)
    steps: int | None = None  # the daemon's step count when it reported ALIGNED
    daemon_collar_mm: float | None = None
    daemon_toe_mm: float | None = None
    faults: list[str] = field(default_factory=list)
    resets: int = 0

    @property
    def seconds(self) -> float | None:
        start = self.start_s if self.start_s is not None else self.seek_s
        return None if self.end_s is None else self.end_s - start


class OperatorPanel:
    def __init__(self, codec: Codec, bus: can.BusABC | None, hole_ids: list[str], dwell_s: float = 0.5,
                 hole_timeout_s: float = 75.0, fault_wait_s: float = 1.0, max_resets: int = 3,
                 ack_timeout_s: float = 1.0, on_event=None, plan_indices: list[int] | None = None):
        self.codec = codec
        self.bus = bus  # None: hosted on another node's bus connection (`host`)
        self.host_bus = None
        self.hole_ids = list(hole_ids)
        # The daemon's plan index of each hole the panel visits (the same plan, maybe a part of it).
        self.plan_indices = list(plan_indices) if plan_indices is not None else list(range(len(self.hole_ids)))
        self.dwell_s = dwell_s
        self.hole_timeout_s = hole_timeout_s
        self.fault_wait_s = fault_wait_s
        self.max_resets = max_resets
        self.ack_timeout_s = ack_timeout_s
        self.on_event = on_event
        self.counter = AliveCounter()
        self.status: StatusFrame | None = None
        self.errors: ErrorsFrame | None = None
        self.visits: list[HoleVisit] = []
        self.index = 0
        self.phase = "wait_ready"  # wait_ready | seeking | dwell | prepare | fault | wait_idle | done
        self._since = 0.0
        self._last_state: int | None = None
        self._last_fault: int | None = None
        self.bad_frames = 0
        self.finished = False
        self.prepare = None  # callable(t) -> bool, between holes: True when the next seek may go

    # --- bus ---------------------------------------------------------------------------

    def host(self, bridge) -> "OperatorPanel":
        """Share the bridge's bus connection: it hands over the daemon's status frames."""
        self.bus, self.host_bus = None, bridge.bus
        bridge.nodes.on_other = self.take
        return self

    def send(self, command: int, hole_index: int | None = None) -> None:
        (self.bus or self.host_bus).send(self.codec.encode_operator(command, hole_index, self.counter.next()))

    def _read(self) -> None:
        if self.bus is None:
            return  # hosted: the host's bus connection hands frames to `take`
        while (msg := self.bus.recv(0.0)) is not None:
            try:
                frame = self.codec.decode(msg)
            except E2EError:
                self.bad_frames += 1
                continue
            self.take(frame)

    def take(self, frame) -> None:
        """A decoded frame from the bus (the panel keeps the daemon's latest status and errors)."""
        if isinstance(frame, StatusFrame):
            self.status = frame
        elif isinstance(frame, ErrorsFrame):
            self.errors = frame

    def _event(self, t: float, text: str) -> None:
        if self.on_event is not None:
            self.on_event(t, text)

    # --- the operator --------------------------------------------------------------------

    @property
    def current(self) -> HoleVisit | None:
        return self.visits[-1] if self.visits and self.visits[-1].index == self._target else None

    @property
    def _target(self) -> int:
        return self.plan_indices[min(self.index, len(self.plan_indices) - 1)]

    def _seek(self, t: float) -> None:
        if self.current is None:
            self.visits.append(HoleVisit(self._target, self.hole_ids[self.index], t))
        self.send(OperatorCommand.SEEK, self._target)
        self.phase, self._since = "seeking", t

    def _next(self, t: float) -> None:
        self.index += 1
        if self.index >= len(self.hole_ids):
            self.send(OperatorCommand.STOP)
            self.phase, self.finished = "done", True
            self._event(t, "operator: plan finished")
        elif self.prepare is not None:
            self.send(OperatorCommand.STOP)  # the daemon lets go (IDLE, enable off) ...
            self.phase, self._since = "prepare", t  # ... while e.g. the boom is driven home by hand
        else:
            self._seek(t)

    def poll(self, t: float) -> None:
        self._read()
        s = self.status
        if s is None or self.phase == "done":
            return
        if s.state != self._last_state or s.fault_code != self._last_fault:
            self._last_state, self._last_fault = s.state, s.fault_code
        visit = self.current
        if s.state == DaemonState.FAULT and self.phase in ("seeking", "dwell"):
            reason = value_name(FaultCode, s.fault_code) + (f" joint {s.fault_joint}" if s.fault_joint else "")
            if visit is not None:
                visit.faults.append(reason)
            self.phase, self._since = "fault", t
            return
        if s.state == DaemonState.ESTOP and self.phase != "done":
            self.phase, self.finished = "done", True
            self._event(t, "operator: daemon in emergency stop, panel stops")
            return
        if self.phase == "wait_ready":
            if s.state == DaemonState.IDLE:
                self._seek(t)
        elif self.phase == "seeking":
            on_hole = s.hole_index == self._target
            if on_hole and s.state == DaemonState.SEEKING and visit.start_s is None:
                visit.start_s = t
            if on_hole and s.state == DaemonState.ALIGNED:
                visit.steps = s.step_count
                self.phase, self._since = "dwell", t
            elif on_hole and visit.start_s is not None and s.state == DaemonState.IDLE:
                # The daemon ended the hole itself: precision not reached in its time limit (its log says why).
                visit.end_s, visit.gave_up = t, True
                self._event(t, f"operator: the daemon ended hole {visit.id} without precision, next hole")
                self._next(t)
            elif visit.start_s is None and t - self._since > self.ack_timeout_s:
                self.send(OperatorCommand.SEEK, self._target)  # not taken up: say it again
                self._since = t
            elif visit.start_s is not None and t - visit.start_s > self.hole_timeout_s:
                visit.end_s = t
                self._event(t, f"operator: hole {visit.id} not aligned after {self.hole_timeout_s:g} s, next hole")
                self.send(OperatorCommand.STOP)
                self._next(t)
        elif self.phase == "prepare":
            if s.state == DaemonState.IDLE and self.prepare(t):
                self._seek(t)
        elif self.phase == "dwell":
            if s.hole_index == self._target and s.state == DaemonState.SEEKING:
                self.phase = "seeking"  # the daemon saw the boom drift out of tolerance and seeks again
            elif t - self._since >= self.dwell_s:
                visit.end_s, visit.aligned = t, True
                if self.errors is not None:
                    visit.daemon_collar_mm = self.errors.collar_error_mm
                    visit.daemon_toe_mm = self.errors.toe_error_mm
                self._next(t)
        elif self.phase == "fault":
            if t - self._since >= self.fault_wait_s:
                if visit is not None and visit.resets >= self.max_resets:
                    visit.end_s = t
                    self._event(t, f"operator: hole {visit.id} given up after {visit.resets} resets")
                    self._next_after_fault(t)
                    return
                if visit is not None:
                    visit.resets += 1
                self.send(OperatorCommand.RESET)
                self.phase, self._since = "wait_idle", t
        elif self.phase == "wait_idle":
            if s.state == DaemonState.IDLE:
                self._seek(t)
            elif t - self._since >= self.fault_wait_s:
                self.phase, self._since = "fault", t  # reset refused (feedback not healthy yet): try again

    def _next_after_fault(self, t: float) -> None:
        self.index += 1
        if self.index >= len(self.hole_ids):
            self.phase, self.finished = "done", True
            self._event(t, "operator: plan finished")
        else:
            self.send(OperatorCommand.RESET)
            self.phase, self._since = "wait_idle", t
            self.visits.append(HoleVisit(self._target, self.hole_ids[self.index], t))
