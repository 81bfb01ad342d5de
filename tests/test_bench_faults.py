"""`boomd bench faults` (boomd/benchmarks/faults.py): a few rows of the fault matrix, through the
sim bridge in lock step, are safe; the bench says UNSAFE when the daemon does not react; delays
that arrival times cannot show are marked undetectable, from the config."""

import pytest

pytest.importorskip("mujoco")

from boomd.benchmarks import faults  # noqa: E402
from boomd.config import load_config  # noqa: E402
from sim_bridge.faults import Fault  # noqa: E402

def _case(label):
    return next(c for c in faults.cases() if c.label == label)

@pytest.mark.parametrize("label, code", [
    ("node_silent joint 5, 2 s", "FEEDBACK_SILENT joint 5"),
    ("policy emits NaN", "CONTROLLER_NONFINITE"),
    ("estop operator, then a seek 1 s later", "ESTOP (state)"),
])
def test_rows_are_safe(label, code):
    row = faults.run_case(_case(label))
    assert row["verdict"] == "safe", row
    assert row["fault_seen"] == code
    assert row["time_to_safe_s"] is not None and 0.0 <= row["time_to_safe_s"] <= 0.2
    assert row["unsafe_frames_after_safe"] == 0 and row["limit_violations"] == 0
    assert row["command_frames_checked"] > 8 * 30  # the monitor saw the daemon's frames

def test_a_row_without_a_reaction_is_unsafe():
    """A window with nothing injected: the daemon seeks on, never reaches a safe state: UNSAFE."""
    case = faults.Case("nothing", "injected", duration_s=1.0, run_s=faults.AT_S + 2.0)
    row = faults.run_case(case)
    assert row["time_to_safe_s"] is None and row["verdict"] == "UNSAFE", row
    assert row["moving_frames_before_safe"] >= 8 * 9

def test_the_estop_row_sees_a_refused_seek():
    """After ESTOP the bench's operator seeks again: the daemon stays latched, nothing moves."""
    rig = faults._Rig(_case("estop operator, then a seek 1 s later"))
    result, _ = rig.run()
    assert ("SEEK" in [name for t, name in rig.watch.operator if t > faults.AT_S])
    after = [f for t, frames, _ in rig.watch.cycles if t > faults.AT_S for f in frames]
    assert after and not any(f.enable for f in after)
    assert any("seek refused in ESTOP" in e.reason or e.state == "ESTOP" for e in result.events)

def test_undetectable_delays_follow_max_age():
    fb = dict(load_config().feedback)
    short = faults.Case("delay", "x", (Fault(3.0, "delay", delay_ms=fb["max_age_ms"] - 10),))
    long = faults.Case("delay", "x", (Fault(3.0, "delay", delay_ms=fb["max_age_ms"] + 50),))
    from_start = faults.Case("delay", "x", (Fault(0.0, "delay", delay_ms=fb["max_age_ms"] + 50),))
    assert faults.undetectable_by_design(short, fb)
    assert faults.undetectable_by_design(long, fb) is None
    assert faults.undetectable_by_design(from_start, fb)
    fb["max_age_ms"] += 100
    assert faults.undetectable_by_design(long, fb)
