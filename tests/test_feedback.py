"""The feedback checks alone (boomd.feedback): frames' E2E verdicts, plausibility of readings,
freshness, stale position, comm-lost, health; no bus, no clock, no daemon."""

import dataclasses
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from boomd import feedback
from boomd.can import Codec, E2EError, FaultCode, FeedbackFrame, NodeStatus
from boomd.config import load_config
from boomd.feedback import FeedbackParams


@pytest.fixture(scope="module")
def codec(model):
    return Codec(model=model)


@pytest.fixture(scope="module")
def params(model, codec):
    return FeedbackParams.from_config(load_config().feedback, model, codec, load_config().actuator)


def reading(p, j, position, velocity=0.0, status=NodeStatus.OK):
    """A decoded frame as the codec gives it: the position on the encoder's grid."""
    raw = int(round(position / p.resolution[j]))
    return FeedbackFrame(j, raw * p.resolution[j], velocity, int(status), 0, raw)


def mid(model, j):
    return float(model.q_min[j] + model.q_max[j]) / 2.0


def feed_all(p, tracks, model, t, counter, positions=None):
    """One valid frame of every joint at time t; returns the faults found."""
    faults = []
    for j, tr in enumerate(tracks):
        v = feedback.check_frame(p, tr, j, t, counter)
        assert v.valid
        faults += feedback.check_reading(p, tr, reading(p, j, mid(model, j) if positions is None else positions[j]), t)
    return faults


def test_params_come_from_the_config_model_and_dbc(params, model, codec):
    fb = load_config().feedback
    assert params.max_age_s == fb["max_age_ms"] / 1000.0
    assert params.max_bad_in_row == fb["max_bad_in_row"]
    assert params.feedback_period_s == codec.feedback_msgs[0].cycle_time / 1000.0
    assert params.resolution == tuple(codec.resolution(j) for j in range(8))
    for j in range(8):
        assert params.range_lo[j] < model.q_min[j] < model.q_max[j] < params.range_hi[j]
    assert model.q_min[0] - params.range_lo[0] == pytest.approx(math.radians(fb["range_margin_deg"]))
    assert model.q_min[2] - params.range_lo[2] == pytest.approx(fb["range_margin_mm"])


# --- the frame verdict ---------------------------------------------------------------------

@settings(max_examples=60, deadline=None)
@given(steps=st.lists(st.tuples(st.integers(1, 3), st.floats(0.02, 1.0), st.floats(-1.0, 1.0)),
                      min_size=1, max_size=60),
       wait=st.floats(0.0, 0.99))
def test_a_valid_frame_stream_never_faults(params, model, steps, wait):
    """Any counter advance within counter_max_delta, any arrival gap up to max_age, any motion a
    joint can make: no fault, healthy."""
    p = params
    assert p.counter_max_delta == 3  # the strategy's counter advances
    tracks = feedback.new_tracks(p)
    q = [mid(model, j) for j in range(8)]
    t, counter = 0.0, 0
    for delta, gap, speed in steps:
        dt = gap * p.max_age_s
        t += dt
        counter = (counter + delta) & 0xF
        for j, tr in enumerate(tracks):
            v = p.a_max[j] * speed
            q[j] = min(max(q[j] + v * dt, float(model.q_min[j])), float(model.q_max[j]))
            first = tr.counter.last is None
            verdict = feedback.check_frame(p, tr, j, t, counter)
            assert verdict.valid and verdict.fault is None
            assert verdict.drop is None
            assert feedback.check_reading(p, tr, reading(p, j, q[j], v), t) == []
    now = t + wait * p.max_age_s
    assert feedback.check_cycle(p, tracks, now, started=True, enabled=True, enabled_cycles=len(steps)) == []
    assert feedback.healthy(p, tracks, now) == (True, "")


@settings(max_examples=80, deadline=None)
@given(max_bad=st.integers(1, 8),
       frames=st.lists(st.sampled_from(["good", "bad CRC", "length 6, expected 8", "repeat"]), max_size=40))
def test_bad_frames_in_a_row_fault_exactly_at_max_bad_in_row(params, max_bad, frames):
    """E2E failures and repeated counters count together; a valid frame clears the count; the
    frame that makes the run max_bad_in_row long, and each after it, faults with its own code."""
    p = dataclasses.replace(params, max_bad_in_row=max_bad, max_bad_in_window=1000)
    tr = feedback.new_tracks(p)[0]
    counter, run = 0, 0
    assert feedback.check_frame(p, tr, 0, 0.0, counter).valid
    for i, kind in enumerate(frames):
        t = 0.01 * (i + 1)
        if kind == "good":
            counter = (counter + 1) & 0xF
            verdict = feedback.check_frame(p, tr, 0, t, counter)
            run = 0
        elif kind == "repeat":
            verdict = feedback.check_frame(p, tr, 0, t, counter)
            run += 1
        else:
            verdict = feedback.check_frame(p, tr, 0, t, None, kind)
            run += 1
        assert verdict.valid == (kind == "good")
        assert tr.bad_in_row == run
        if run >= max_bad:
            code = FaultCode.FEEDBACK_FROZEN_COUNTER if kind == "repeat" else FaultCode.FEEDBACK_BAD_CRC
            assert verdict.fault is not None and verdict.fault.code == code and verdict.fault.joint == 0
        else:
            assert verdict.fault is None
        assert verdict.drop == {"good": None, "repeat": "counter_repeated", "bad CRC": "bad_crc",
                                "length 6, expected 8": "bad_length"}[kind]


def test_n_bad_crc_frames_fault_on_the_nth(params, codec):
    """With real frames through the codec: the max_bad_in_row-th corrupted frame faults, not before."""
    tr = feedback.new_tracks(params)[2]
    good = codec.encode_feedback(2, 0.1, 0.0, NodeStatus.OK, 5)
    assert feedback.check_frame(params, tr, 2, 0.0, codec.check_e2e(good.arbitration_id, good.data)).valid
    bad = bytearray(good.data)
    bad[3] ^= 0x01
    for n in range(1, params.max_bad_in_row + 2):
        with pytest.raises(E2EError) as exc:
            codec.check_e2e(good.arbitration_id, bad)
        verdict = feedback.check_frame(params, tr, 2, 0.01 * n, None, exc.value.reason)
        assert (verdict.fault is not None) == (n >= params.max_bad_in_row)
        assert verdict.drop == "bad_crc"
    assert verdict.fault.why == f"{params.max_bad_in_row + 1} frames in a row failed E2E (bad CRC)"
    assert tr.last_valid_t == 0.0 and tr.last_any_t == pytest.approx(0.01 * (params.max_bad_in_row + 1))


# --- the reading -----------------------------------------------------------------------------

def test_reading_out_of_range_and_implausible_speed(params, model):
    p = params
    tr = feedback.new_tracks(p)[0]
    faults = feedback.check_reading(p, tr, reading(p, 0, p.range_hi[0] + 0.01, velocity=1.01 * p.jump_factor * p.a_max[0]), 0.0)
    assert [f.code for f in faults] == [FaultCode.FEEDBACK_OUT_OF_RANGE, FaultCode.FEEDBACK_JUMP]
    assert "outside" in faults[0].why and "implausible" in faults[1].why
    tr = feedback.new_tracks(p)[0]
    assert feedback.check_reading(p, tr, reading(p, 0, p.range_hi[0] - 1e-4, velocity=p.jump_factor * p.a_max[0]), 0.0) == []
    assert tr.seen and tr.position == reading(p, 0, p.range_hi[0] - 1e-4).position


def test_a_jump_is_judged_over_the_elapsed_time_at_least_one_send_period(params, model):
    p = params
    j = 2  # prismatic
    allowed = p.jump_factor * p.a_max[j] * p.feedback_period_s + p.jump_counts * p.resolution[j]
    tr = feedback.new_tracks(p)[j]
    x = mid(model, j)
    assert feedback.check_reading(p, tr, reading(p, j, x), 0.0) == []
    # Two frames in the same instant are judged over one send period.
    assert feedback.check_reading(p, tr, reading(p, j, x + allowed - 2 * p.resolution[j]), 0.0) == []
    x = tr.position
    faults = feedback.check_reading(p, tr, reading(p, j, x + allowed + 2 * p.resolution[j]), 0.0)
    assert [f.code for f in faults] == [FaultCode.FEEDBACK_JUMP] and "jumped" in faults[0].why
    # Over a longer gap the same step is plausible.
    x = tr.position
    assert feedback.check_reading(p, tr, reading(p, j, x + allowed), 10 * p.feedback_period_s) == []


def test_node_fault_is_reported_when_it_begins(params, model):
    p = params
    tr = feedback.new_tracks(p)[1]
    x = mid(model, 1)
    assert feedback.check_reading(p, tr, reading(p, 1, x), 0.0) == []
    faults = feedback.check_reading(p, tr, reading(p, 1, x, status=NodeStatus.FAULT), 0.01)
    assert [f.code for f in faults] == [FaultCode.NODE_FAULT]
    assert feedback.check_reading(p, tr, reading(p, 1, x, status=NodeStatus.FAULT), 0.02) == []


# --- the cycle ---------------------------------------------------------------------------------

def test_silent_and_stale_joints(params, model):
    p = params
    tracks = feedback.new_tracks(p)
    assert feed_all(p, tracks, model, 0.0, 1) == []
    now = p.max_age_s * 1.5
    feedback.check_frame(p, tracks[4], 4, now, None, "bad CRC")  # joint 5 sends, but nothing valid
    faults = feedback.check_cycle(p, tracks, now, started=True, enabled=False, enabled_cycles=0)
    codes = {f.joint: f.code for f in faults}
    assert codes == {j: FaultCode.FEEDBACK_SILENT for j in range(8) if j != 4} | {4: FaultCode.FEEDBACK_STALE}
    # Before the daemon has started (STARTUP, WAITING) missing feedback is not a fault.
    assert feedback.check_cycle(p, tracks, now, started=False, enabled=False, enabled_cycles=0) == []
    assert not feedback.all_fresh(p, tracks, now) and feedback.all_fresh(p, tracks, p.max_age_s)


def test_node_fault_counts_before_start(params, model):
    p = params
    tracks = feedback.new_tracks(p)
    feed_all(p, tracks, model, 0.0, 1)
    feedback.check_reading(p, tracks[6], reading(p, 6, mid(model, 6), status=NodeStatus.FAULT), 0.0)
    faults = feedback.check_cycle(p, tracks, 0.0, started=False, enabled=False, enabled_cycles=0)
    assert [(f.code, f.joint) for f in faults] == [(FaultCode.NODE_FAULT, 6)]


def test_stale_position_while_commanded_to_move(params, model):
    p = params
    tracks = feedback.new_tracks(p)
    rates = [0.0] * 8
    rates[3] = p.stale_rate_fraction * p.a_max[3]  # just enough to count as commanded
    rates[5] = 0.99 * p.stale_rate_fraction * p.a_max[5]  # too little
    t, counter = 0.0, 0
    feed_all(p, tracks, model, t, counter)
    feedback.note_command(p, tracks, rates, True, t)
    assert tracks[3].moving_since == 0.0 and tracks[5].moving_since is None
    found = []
    while t < 2 * p.stale_position_s:
        t = round(t + 0.01, 9)
        counter = (counter + 1) & 0xF
        feed_all(p, tracks, model, t, counter)  # the encoder never moves
        found += [(t, f) for f in feedback.check_cycle(p, tracks, t, started=True, enabled=True, enabled_cycles=1)]
    assert found and {f.code for _, f in found} == {FaultCode.STALE_POSITION} and {f.joint for _, f in found} == {3}
    assert found[0][0] == pytest.approx(p.stale_position_s)
    # Commanding zero (or enable off) ends "moving".
    feedback.note_command(p, tracks, [0.0] * 8, True, t)
    assert feedback.check_cycle(p, tracks, t, started=True, enabled=True, enabled_cycles=2) == []


def test_encoder_noise_within_the_band_is_still_stale(params, model):
    p = params
    tracks = feedback.new_tracks(p)
    feed_all(p, tracks, model, 0.0, 0)
    feedback.note_command(p, tracks, [p.a_max[j] for j in range(8)], True, 0.0)
    base = [mid(model, j) for j in range(8)]
    t = 0.0
    for i in range(int(p.stale_position_s / 0.01) + 1):
        t = round(t + 0.01, 9)
        sign = 1 if i % 2 else -1
        wobble = [base[j] + sign * p.stale_position_counts * p.resolution[j] for j in range(8)]
        feed_all(p, tracks, model, t, (i + 1) & 0xF, wobble)
    faults = feedback.check_cycle(p, tracks, t, started=True, enabled=True, enabled_cycles=1)
    assert {f.code for f in faults} == {FaultCode.STALE_POSITION} and len(faults) == 8


def test_comm_lost_faults_after_the_grace(params, model):
    p = params
    tracks = feedback.new_tracks(p)
    grace = p.comm_lost_grace_cycles
    for cycle in range(1, grace + 3):
        t = 0.1 * cycle
        feed_all(p, tracks, model, t, cycle & 0xF)
        feedback.check_reading(p, tracks[7], reading(p, 7, mid(model, 7), status=NodeStatus.COMM_LOST_STOP), t)
        faults = feedback.check_cycle(p, tracks, t, started=True, enabled=True, enabled_cycles=cycle + grace)
        assert [f.code for f in faults] == ([FaultCode.NODE_COMM_LOST] if cycle > grace else []), cycle
    # Not enabled: the node is right to have stopped, and the count starts again.
    assert feedback.check_cycle(p, tracks, t, started=True, enabled=False, enabled_cycles=0) == []
    assert tracks[7].comm_lost_cycles == 0


def test_healthy_names_the_first_joint_and_reason(params, model):
    p = params
    tracks = feedback.new_tracks(p)
    assert feedback.healthy(p, tracks, 0.0) == (False, f"joint 1 ({p.joint_names[0]}): no fresh valid feedback")
    feed_all(p, tracks, model, 0.0, 1)
    assert feedback.healthy(p, tracks, 0.0) == (True, "")
    feedback.check_frame(p, tracks[1], 1, 0.0, None, "bad CRC")
    assert feedback.healthy(p, tracks, 0.0) == (False, f"joint 2 ({p.joint_names[1]}): its last frame was bad")
    tracks = feedback.new_tracks(p)
    feed_all(p, tracks, model, 0.0, 1)
    feedback.check_reading(p, tracks[2], reading(p, 2, p.range_hi[2] + 5.0), 0.0)
    assert feedback.healthy(p, tracks, 0.0) == (False, f"joint 3 ({p.joint_names[2]}): position out of range")
    assert feedback.healthy(p, tracks, p.max_age_s * 2)[1].endswith("no fresh valid feedback")


# --- bad frames over a window, counter skips, a second sender ------------------------------------

def test_a_counter_skip_beyond_max_delta_is_not_used(params):
    """Lost frames or a second sender: a frame whose counter advances past counter_max_delta is
    dropped (not used), and max_bad_in_row of them in a row fault."""
    p = params
    tr = feedback.new_tracks(p)[0]
    assert feedback.check_frame(p, tr, 0, 0.0, 0).valid
    counter, t = 0, 0.0
    for n in range(1, p.max_bad_in_row + 1):
        counter = (counter + p.counter_max_delta + 1) & 0xF
        t += 0.01
        verdict = feedback.check_frame(p, tr, 0, t, counter)
        assert not verdict.valid and verdict.drop == "counter_jump"
        assert (verdict.fault is not None) == (n >= p.max_bad_in_row)
    assert verdict.fault.code == FaultCode.FEEDBACK_COUNTER_SKIP and "skipped" in verdict.fault.why
    assert tr.last_valid_t == 0.0
    # in sequence again from the skipped value: used
    assert feedback.check_frame(p, tr, 0, t + 0.01, (counter + 1) & 0xF) == (True, None, None)


@settings(max_examples=40, deadline=None)
@given(every=st.integers(2, 6), kind=st.sampled_from(["bad CRC", "repeat"]))
def test_interleaved_bad_frames_fault_within_the_window(params, every, kind):
    """One bad frame in `every` never makes a run of max_bad_in_row, yet max_bad_in_window of
    them within bad_window_s fault; the same frames spread thinner than that never do."""
    p = params
    assert p.max_bad_in_row >= 2
    period = p.feedback_period_s

    def run(spacing_s):
        tr = feedback.new_tracks(p)[0]
        counter = 0
        feedback.check_frame(p, tr, 0, 0.0, counter)
        t, n, found = 0.0, 0, None
        while t < 3 * p.bad_window_s and found is None:
            n += 1
            t = n * spacing_s
            if n % every == 0:
                v = feedback.check_frame(p, tr, 0, t, counter if kind == "repeat" else None,
                                         None if kind == "repeat" else kind)
                assert not v.valid
            else:
                counter = (counter + 1) & 0xF
                v = feedback.check_frame(p, tr, 0, t, counter)
            assert tr.bad_in_row <= 1
            found = v.fault
        return found, t

    fault, t = run(period)
    assert fault is not None and fault.code == FaultCode.FEEDBACK_BAD_CRC and "within" in fault.why
    assert t <= p.max_bad_in_window * every * period + 1e-9
    sparse = 1.01 * p.bad_window_s / (every * (p.max_bad_in_window - 1))  # max_bad_in_window - 1 bad per window
    assert run(sparse)[0] is None


@pytest.mark.parametrize("offset", range(16))
def test_a_second_sender_on_a_joints_id_faults(params, codec, offset):
    """A second node with a valid CRC interleaved on joint 1's feedback id (its own alive counter,
    `offset` ahead, and another position): whatever its counter, the joint faults within one
    daemon cycle (100 ms) and the impostor's position is never the only one believed."""
    p = params
    tr = feedback.new_tracks(p)[0]
    real_q, other_q = -0.170, 0.030
    found, believed = None, set()
    for n in range(10):  # 100 ms of frames from both
        t = n * p.feedback_period_s
        for counter, q in ((n & 0xF, real_q), ((n + offset) & 0xF, other_q)):
            msg = codec.encode_feedback(0, q, 0.0, NodeStatus.OK, counter)
            verdict = feedback.check_frame(p, tr, 0, t, codec.check_e2e(msg.arbitration_id, msg.data))
            faults = [verdict.fault] if verdict.fault else []
            if verdict.valid:
                faults += feedback.check_reading(p, tr, codec.decode(msg, check=False), t)
                believed.add(round(tr.position, 3))
            found = found or (faults[0] if faults else None)
        if found:
            break
    assert found is not None, (offset, believed)
    assert found.joint == 0 and found.code in (FaultCode.FEEDBACK_BAD_CRC, FaultCode.FEEDBACK_COUNTER_SKIP,
                                               FaultCode.FEEDBACK_JUMP, FaultCode.FEEDBACK_FROZEN_COUNTER)


# --- motion against the command ------------------------------------------------------------------

def run_motion(p, j, rate_of, position_of, duration_s, enabled=True):
    """Cycles of the daemon's order on one joint: 10 frames (stamped as they arrive), the cycle's
    checks, then the rate sent. rate_of(t) is the rate sent at cycle t, position_of(t) the
    reading of a frame at t (model units). Returns (time, fault) of the first fault, or None."""
    tracks = feedback.new_tracks(p)
    tr = tracks[j]
    cycle_s = 0.1
    frames = int(round(cycle_s / p.feedback_period_s))
    counter, n = 0, 0
    for c in range(int(round(duration_s / cycle_s))):
        now = c * cycle_s
        for k in range(frames):
            t = now - cycle_s + (k + 1) * p.feedback_period_s
            counter = (counter + 1) & 0xF
            assert feedback.check_frame(p, tr, j, t, counter).valid
            assert feedback.check_reading(p, tr, reading(p, j, position_of(t)), t) == []
        for f in feedback.check_cycle(p, tracks, now, started=True, enabled=enabled, enabled_cycles=c):
            if f.joint == j and f.code == FaultCode.MOTION_DISAGREES:
                return now, f
        rates = [0.0] * 8
        rates[j] = rate_of(now)
        feedback.note_command(p, tracks, rates, enabled, now)
    return None


def test_a_slow_drift_against_the_command_faults_well_before_30_s(params, model):
    """Issue 11: joint 2's encoder drifts +0.02 rad/s for 30 s while the daemon commands −0.013
    rad/s (the joint does move that way): MOTION_DISAGREES within two seconds."""
    p, j = params, 1
    q0 = mid(model, j)
    found = run_motion(p, j, lambda t: -0.013, lambda t: q0 + (-0.013 + 0.02) * max(t - 0.0, 0.0), 30.0)
    assert found is not None
    t, fault = found
    assert t <= p.motion_window_s + feedback._memory_s(p) + 0.3, t
    assert "commanded -0.745 deg/s" in fault.why, fault.why


def test_moving_while_commanded_still_faults(params, model):
    p, j = params, 2  # the telescope, mm
    q0 = mid(model, j)
    found = run_motion(p, j, lambda t: 0.0, lambda t: q0 + 0.05 * p.a_max[j] * t, 5.0)
    assert found is not None and "moved" in found[1].why


@pytest.mark.parametrize("fraction", [0.06, 0.1, 0.2])
def test_a_stuck_joint_commanded_below_the_stale_fraction_faults(params, model, fraction):
    """Commanded steadily at less than stale_rate_fraction · a_max (the stale-position check's
    floor), a joint whose reading stays put (±1 count of noise) is caught by the motion check."""
    p, j = params, 3
    assert fraction < p.stale_rate_fraction and fraction >= p.motion_min_fraction
    q0 = mid(model, j)
    res = p.resolution[j]
    found = run_motion(p, j, lambda t: fraction * p.a_max[j], lambda t: q0 + res * (int(t * 100) % 3 - 1), 5.0)
    assert found is not None and "stale or stuck" in found[1].why, found


def test_with_enable_off_motion_is_not_judged(params, model):
    """IDLE: the daemon does not know what moves the boom (the operator's levers may)."""
    p, j = params, 0
    q0 = mid(model, j)
    assert run_motion(p, j, lambda t: 0.0, lambda t: q0 + 0.5 * p.a_max[j] * t, 5.0, enabled=False) is None


@settings(max_examples=40, deadline=None)
@given(rates=st.lists(st.floats(-1.0, 1.0), min_size=5, max_size=40), hold=st.integers(1, 10),
       gain=st.floats(-1.0, 1.0), dead=st.floats(0.0, 1.0), age=st.floats(0.0, 1.0),
       joint=st.integers(0, 7), seed=st.integers(0, 2**16))
def test_a_valve_within_the_actuator_allowances_never_disagrees(params, model, rates, hold, gain, dead, age, joint,
                                                                seed):
    """The joint follows the sent rates through a valve within the config's actuator: section (gain
    within 1 ± gain_error, first-order lag_s, dead time and feedback age up to theirs, the assumed
    deadband, ±1 count of encoder noise): never MOTION_DISAGREES, whatever the rates."""
    import numpy as np

    p, j = params, joint
    rng = np.random.default_rng(seed)
    deadband = float(np.max(load_config().actuator["deadband_fraction"])) * p.a_max[j]
    k = 1.0 + gain * p.gain_error
    dead_s, age_s = dead * p.dead_time_s, age * p.feedback_age_s
    plan = [r * p.a_max[j] for r in rates for _ in range(hold)]
    sent: list[tuple[float, float]] = []  # (t, rate) as the daemon sent them
    h = 0.001
    state = {"t": 0.0, "q": mid(model, j), "v": 0.0, "hist": [(0.0, mid(model, j))]}

    def rate_of(t):
        u = plan[min(int(round(t / 0.1)), len(plan) - 1)]
        sent.append((t, u))
        return u

    def position_of(t):
        while state["t"] < t - age_s - 1e-12:  # integrate the joint up to the sample instant
            s = state["t"]
            u = next((u for ts, u in reversed(sent) if ts + dead_s <= s), 0.0)
            target = 0.0 if abs(u) < deadband else k * u
            state["v"] += (target - state["v"]) * (1.0 - math.exp(-h / p.lag_s))
            state["q"] += state["v"] * h
            state["t"] = s + h
        return state["q"] + p.resolution[j] * int(rng.integers(-1, 2))

    assert run_motion(p, j, rate_of, position_of, 0.1 * len(plan)) is None
