"""The boomd CAN protocol: the codec over dbc/boom.dbc and bus creation through python-can."""

from boomd.can.bus import open_bus
from boomd.can.codec import (
    HOLE_NONE,
    N_JOINTS,
    AliveCounter,
    ClockFrame,
    Codec,
    CommandFrame,
    CounterCheck,
    CounterMonitor,
    DaemonState,
    E2EError,
    ErrorsFrame,
    FaultCode,
    FeedbackFrame,
    NodeStatus,
    OperatorCommand,
    OperatorFrame,
    StatusFrame,
    dbc_sha256,
    value_name,
    packaged_dbc_path,
)

__all__ = [
    "HOLE_NONE", "N_JOINTS", "AliveCounter", "ClockFrame", "Codec", "CommandFrame", "CounterCheck", "CounterMonitor",
    "DaemonState", "E2EError", "ErrorsFrame", "FaultCode", "FeedbackFrame", "NodeStatus", "OperatorCommand",
    "OperatorFrame", "StatusFrame", "dbc_sha256", "value_name", "open_bus", "packaged_dbc_path",
]
