"""The limit layer, by property: whatever a controller asks, what is sent respects a_max and the
slew limit and never drives a joint past a position limit under the braking model."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from boomd.limits import (COMPENSATED, KEEP_OUT, KEEP_OUT_TOLERANCE_MM, NONFINITE, POSITION, RATE, SLEW, SLEW_MODES, Compensation, KeepOut,
                          LimitParams, bound, committed_travel, compensate, enforce, keep_out_horizon_s, keep_out_reach_mm, keep_out_scale,
                          nominal_valves, ramp_down, valve_flow_after)

DT = 0.1
LAG = 0.15
DEAD = 0.03


@pytest.fixture(scope="module", params=SLEW_MODES)
def params(model, request):
    """Every property holds in both slew modes (`limits.slew`)."""
    margin = np.where(model.prismatic, 5.0, np.deg2rad(0.5))
    return LimitParams.from_model(model, DT, lag_s=LAG, dead_time_s=DEAD, feedback_age_s=0.0, gain_error=0.05, margin=margin,
                                  slew=request.param)


def plant_step(q, v, c, h, tau=LAG):
    """Exact first-order lag v' = (c − v)/τ with constant input c over h seconds."""
    e = math.exp(-h / tau)
    q_next = q + c * h + (v - c) * tau * (1.0 - e)
    v_next = c + (v - c) * e
    return q_next, v_next


def peak_in_segment(q, v, c, h, tau=LAG, n=8):
    """Extremes of q over the segment (q is monotone unless v and c differ in sign)."""
    qs = [plant_step(q, v, c, h * i / n, tau)[0] for i in range(n + 1)]
    return min(qs), max(qs)


anything = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.floats(-1e6, 1e6),
    st.sampled_from([0.0, 1e308, -1e308, 1.0, -1.0, 20.0, -20.0, 0.08, -0.08]),
)
big_swings = st.sampled_from([1e9, -1e9, 25.0, -25.0, 0.2, -0.2, 0.0])


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(data=st.data())
def test_reachable_states_never_pass_a_limit(params, model, data):
    """From rest anywhere in the range, an adversarial request sequence never takes any joint
    past its limit in the plant the braking model describes (valve lag, dead time, gain error)."""
    n = model.n_joints
    frac = np.array(data.draw(st.lists(st.floats(0.0, 1.0), min_size=n, max_size=n)))
    q = params.q_min + frac * (params.q_max - params.q_min)
    v = np.zeros(n)
    u_prev = np.zeros(n)
    gain = data.draw(st.floats(0.95, 1.05))
    steps = data.draw(st.integers(5, 60))
    # Adversarial: mostly full pushes in one direction with occasional reversals and junk.
    seq = data.draw(st.lists(st.lists(st.one_of(big_swings, anything), min_size=n, max_size=n),
                             min_size=steps, max_size=steps))
    tol = 1e-9 * np.maximum(1.0, np.abs(params.q_max))
    for request in seq:
        res = enforce(params, request, q, v, u_prev)
        if not np.all(np.isfinite(request)):
            assert res.fault and np.all(res.rates == 0.0)
            assert np.all(res.acted[~np.isfinite(request)] & NONFINITE)
            u = np.zeros(n)  # FAULT: enable off, the valves close
        else:
            u = res.rates
            assert not res.fault
            assert np.all(np.abs(u) <= params.rate_limit * (1 + 1e-12))
            assert np.all(np.abs(u - u_prev) <= params.accel * DT * (1 + 1e-9) + 1e-12), "slew limit broken"
        lo_hi = []
        for j in range(n):
            qa, va = q[j], v[j]
            lo1, hi1 = peak_in_segment(qa, va, gain * u_prev[j], DEAD)
            qa, va = plant_step(qa, va, gain * u_prev[j], DEAD)
            lo2, hi2 = peak_in_segment(qa, va, gain * u[j], DT - DEAD)
            qa, va = plant_step(qa, va, gain * u[j], DT - DEAD)
            lo_hi.append((min(lo1, lo2), max(hi1, hi2)))
            q[j], v[j] = qa, va
        lo = np.array([a for a, _ in lo_hi])
        hi = np.array([b for _, b in lo_hi])
        assert np.all(hi <= params.q_max + tol), f"past q_max: {hi - params.q_max}"
        assert np.all(lo >= params.q_min - tol), f"past q_min: {params.q_min - lo}"
        u_prev = u
        if res.fault:
            break


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_any_state_any_request(params, model, data):
    """For any joint state at all (even past a limit, moving fast), the output is finite, within
    a_max, within the slew limit unless braking had to override it, and past a limit it only
    points back into the range."""
    n = model.n_joints
    span = params.q_max - params.q_min
    q = params.q_min + np.array(data.draw(st.lists(st.floats(-0.2, 1.2), min_size=n, max_size=n))) * span
    v = np.array(data.draw(st.lists(st.floats(-2.0, 2.0), min_size=n, max_size=n))) * params.rate_limit
    u_prev = np.array(data.draw(st.lists(st.floats(-1.0, 1.0), min_size=n, max_size=n))) * params.rate_limit
    request = np.array(data.draw(st.lists(anything, min_size=n, max_size=n)))
    res = enforce(params, request, q, v, u_prev)
    if not np.all(np.isfinite(request)):
        assert res.fault and np.all(res.rates == 0.0)
        return
    u = res.rates
    assert np.all(np.isfinite(u)) and not res.fault
    assert np.all(np.abs(u) <= params.rate_limit * (1 + 1e-12))
    slew_ok = np.abs(u - u_prev) <= params.accel * DT * (1 + 1e-9) + 1e-12
    assert np.all(slew_ok | (res.acted & POSITION).astype(bool))
    assert np.all(u[q >= params.q_max] <= 0.0)
    assert np.all(u[q <= params.q_min] >= 0.0)
    # Where braking cut a request toward a limit, the stopping bound fits the remaining room.
    toward_max = (u > 0) & (res.acted & POSITION).astype(bool)
    d = params.stopping_distance(u, np.maximum(v, 0), np.maximum(u_prev, 0))
    assert np.all(d[toward_max] <= (params.q_max - q)[toward_max] * (1 + 1e-9) + 1e-9)


def test_free_motion_is_untouched(params, model):
    q = (params.q_min + params.q_max) / 2
    request = 0.3 * params.rate_limit
    res = enforce(params, request, q, np.zeros(8), request)
    assert np.array_equal(res.rates, request) and not res.acted.any()


def test_each_limit_reports_itself(params, model):
    q = (params.q_min + params.q_max) / 2
    res = enforce(params, 10 * params.rate_limit, q, np.zeros(8), params.rate_limit)
    assert np.all(res.acted & RATE) and np.allclose(res.rates, params.rate_limit)
    res = enforce(params, params.rate_limit, q, np.zeros(8), np.zeros(8))
    assert np.all(res.acted & SLEW) and np.allclose(res.rates, params.accel * DT)
    at_max = params.q_max.copy()
    res = enforce(params, params.rate_limit, at_max, np.zeros(8), params.rate_limit)
    assert np.all(res.acted & POSITION) and np.all(res.rates <= 0)
    back = enforce(params, -params.rate_limit, at_max + 0.01, np.zeros(8), -params.rate_limit)
    assert np.allclose(back.rates, -params.rate_limit)  # back into range is allowed


def test_brake_rate_is_the_inverse_of_the_stopping_distance(params):
    rng = np.random.default_rng(0)
    for _ in range(50):
        room = rng.uniform(0, 50, 8) * params.rate_limit
        v = rng.uniform(0, 1, 8) * params.rate_limit
        up = rng.uniform(0, 1, 8) * params.rate_limit
        u = params.brake_rate(room, v, up)
        fits = room / params.gain - LAG * v - DEAD * up > 0
        assert np.allclose(params.stopping_distance(u, v, up)[fits], room[fits], rtol=1e-9)
        assert np.all(u[~fits] == 0)


# --- deadband compensation and the face keep-out -------------------------------------------

def _compensation(params, margin=0.3):
    return Compensation.from_calibration(0.02 * params.rate_limit, margin, engage_fraction=0.1, release_fraction=0.05)


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_compensation_plus_limits_never_exceed_a_max_slew_or_braking(params, model, data):
    """Whatever the request and the hysteresis state, the compensated output stays within a_max,
    within the slew limit of the last sent rate (unless braking overrides) and inside the braking band."""
    n = model.n_joints
    span = params.q_max - params.q_min
    q = params.q_min + np.array(data.draw(st.lists(st.floats(-0.1, 1.1), min_size=n, max_size=n))) * span
    v = np.array(data.draw(st.lists(st.floats(-1.5, 1.5), min_size=n, max_size=n))) * params.rate_limit
    u_prev = np.array(data.draw(st.lists(st.floats(-1.0, 1.0), min_size=n, max_size=n))) * params.rate_limit
    small = st.floats(-0.05, 0.05)
    request = np.array(data.draw(st.lists(st.one_of(small, st.floats(-2.0, 2.0)), min_size=n, max_size=n))) * params.rate_limit
    engaged = np.array(data.draw(st.lists(st.sampled_from([-1, 0, 1]), min_size=n, max_size=n)))
    res = enforce(params, request, q, v, u_prev, compensation=_compensation(params), engaged=engaged)
    u = res.rates
    assert np.all(np.abs(u) <= params.rate_limit * (1 + 1e-12))
    slew_ok = np.abs(u - u_prev) <= params.accel * DT * (1 + 1e-9) + 1e-12
    assert np.all(slew_ok | (res.acted & POSITION).astype(bool))
    down, up = params.braking_band(q, v, u_prev)
    assert np.all(u <= up * (1 + 1e-12) + 1e-15) and np.all(u >= -down * (1 + 1e-12) - 1e-15)
    assert set(np.unique(res.engaged)) <= {-1, 0, 1}


def test_compensation_lifts_small_requests_past_the_deadband_with_hysteresis(params):
    c = _compensation(params)
    rate = params.rate_limit
    tiny = 0.005 * rate  # a quarter of the 2 % deadband: the valve alone would pass nothing
    out, eng = compensate(c, tiny, np.zeros(8, dtype=np.int64), rate)
    assert np.all(out >= 0.02 * rate * 1.3 - 1e-15) and np.all(eng == 1)
    # Below the engage threshold from rest: nothing; once engaged it holds down to the release one.
    between = 0.5 * (c.engage + c.release)
    out, eng = compensate(c, between, np.zeros(8, dtype=np.int64), rate)
    assert np.all(out == 0) and np.all(eng == 0)
    out, eng = compensate(c, between, np.ones(8, dtype=np.int64), rate)
    assert np.all(out > 0) and np.all(eng == 1)
    out, eng = compensate(c, 0.5 * c.release, np.ones(8, dtype=np.int64), rate)
    assert np.all(out == 0) and np.all(eng == 0)
    # Full rate stays full rate (monotone, continuous above the floor).
    out, _ = compensate(c, rate, np.zeros(8, dtype=np.int64), rate)
    np.testing.assert_allclose(out, rate)
    q = (params.q_min + params.q_max) / 2
    res = enforce(params, tiny, q, np.zeros(8), tiny, compensation=c)
    assert np.all(res.acted & COMPENSATED) and np.all(res.rates > 0.02 * rate)


def gain_corners(params, n=8):
    """Every corner of the box of per-joint flow gains (each 1 ± the gain error): 2^n draws, among
    them the one that carries the bit furthest toward the face under any command."""
    e = params.gain - 1.0
    bits = (np.arange(2 ** n)[:, None] >> np.arange(n)) & 1
    return 1.0 + e * (2.0 * bits - 1.0)


def travel_mm(params, jx, u, committed, gains):
    """The bit's travel toward the face with these gains: the joints' committed travel, then
    keep_out_horizon_s · ẋ on u."""
    coast = max(float(jx @ (gains * committed)), 0.0)
    return coast, keep_out_horizon_s(params) * float(jx @ (gains * u))


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_keep_out_keeps_the_predicted_bit_behind_the_face(params, model, data):
    """For every draw of the joints' own gains (every corner of the box), not just one gain for all:
    a sweep whose joints cancel along x must not creep past on a few per cent of mismatch."""
    n = model.n_joints
    unit = st.lists(st.floats(-1.0, 1.0), min_size=n, max_size=n)
    jx = np.array(data.draw(st.lists(st.floats(-3000.0, 3000.0), min_size=n, max_size=n)))
    u = np.array(data.draw(unit)) * params.rate_limit
    committed = committed_travel(params, np.array(data.draw(unit)) * params.rate_limit, np.array(data.draw(unit)) * params.rate_limit)
    gap = data.draw(st.floats(-5.0, 200.0))  # mm behind the plane (negative: already past it)
    k = KeepOut(x_limit_mm=6800.0, tip_x_mm=6800.0 - gap, jacobian_x=jx, committed=committed)
    s = keep_out_scale(params, k, u)
    assert 0.0 <= s <= 1.0
    draws = gain_corners(params, n)
    worst_coast = max(travel_mm(params, jx, u, committed, g)[0] for g in draws)
    for g in draws:
        coast, push = travel_mm(params, jx, s * u, committed, g)
        scale_tol = 1e-9 * (abs(k.tip_x_mm) + abs(push) + coast)
        if gap - worst_coast >= 0:
            assert k.tip_x_mm + coast + push <= k.x_limit_mm + KEEP_OUT_TOLERANCE_MM + scale_tol
        else:  # already past (or coasting past): nothing more toward the face (beyond the tolerance)
            assert s == 0.0 or push <= KEEP_OUT_TOLERANCE_MM + scale_tol


def test_keep_out_removes_only_the_motion_toward_the_face(params):
    q = (params.q_min + params.q_max) / 2
    jx = np.zeros(8)
    jx[2] = 1.0  # the telescope pushes the bit straight at the face; the other joints move it sideways
    u = 0.1 * params.rate_limit
    k = KeepOut(x_limit_mm=6800.0, tip_x_mm=6800.0 - 0.1, jacobian_x=jx, committed=committed_travel(params, u, u))
    res = enforce(params, u, q, np.zeros(8), u, keep_out=k)
    assert res.acted[2] & KEEP_OUT and res.rates[2] < u[2]
    np.testing.assert_allclose(np.delete(res.rates, 2), np.delete(u, 2))  # sideways motion goes on
    assert keep_out_scale(params, k, res.rates) == pytest.approx(1.0)


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_keep_out_through_enforce_never_pushes_the_predicted_bit_past(params, model, data):
    """Through the whole layer (limits, then the keep-out, then compensation's lift and the final
    bound), with the boom moving and the bit on either side of the plane, at every gain corner."""
    n = model.n_joints
    unit = st.lists(st.floats(-1.0, 1.0), min_size=n, max_size=n)
    q = params.q_min + (np.array(data.draw(unit)) + 1.0) / 2.0 * (params.q_max - params.q_min)
    jx = np.array(data.draw(st.lists(st.floats(-3000.0, 3000.0), min_size=n, max_size=n)))
    u_prev = np.array(data.draw(unit)) * params.rate_limit
    v = np.array(data.draw(unit)) * params.rate_limit
    flow = np.array(data.draw(unit)) * params.rate_limit
    request = np.array(data.draw(unit)) * 1.5 * params.rate_limit
    gap = data.draw(st.floats(-5.0, 200.0))
    compensation = data.draw(st.sampled_from([None, Compensation.from_calibration(0.02 * params.rate_limit, 0.1, 0.5, 0.25)]))
    committed = committed_travel(params, flow, u_prev)
    k = KeepOut(x_limit_mm=6800.0, tip_x_mm=6800.0 - gap, jacobian_x=jx, committed=committed)
    engaged = np.array(data.draw(st.lists(st.sampled_from([-1, 0, 1]), min_size=n, max_size=n)))
    u = enforce(params, request, q, v, u_prev, keep_out=k, compensation=compensation, engaged=engaged).rates
    corners = gain_corners(params, n)
    coast = max(travel_mm(params, jx, u, committed, g)[0] for g in corners)
    for g in corners:
        push = travel_mm(params, jx, u, committed, g)[1]
        if gap - coast >= 0:
            assert k.tip_x_mm + coast + push <= k.x_limit_mm + KEEP_OUT_TOLERANCE_MM + 1e-9 * (abs(k.tip_x_mm) + abs(push))
        else:  # already past: nothing more toward the face than the tolerance
            assert push <= KEEP_OUT_TOLERANCE_MM + 1e-9 * (abs(k.tip_x_mm) + abs(push))


def closed_loop_furthest_past_mm(params, jx, request, gains, behind_mm: float, cycles: int = 300):
    """The daemon's loop on a straight boom (constant ∂x/∂q): each cycle the keep-out sees the bit's
    true x, coasts on its own valve-flow estimate (valve_flow_after, as the daemon keeps it) and the
    joint node's valve model (boomd.actuator) moves the boom with these gains. Returns (the furthest
    the bit went past the plane, mm; the last rates sent)."""
    from boomd import actuator

    n = len(jx)
    plant = actuator.ValveDraw(gain=gains, deadband=np.zeros(n), limit=np.full(n, np.inf), lag_s=np.full(1, params.lag_s),
                               dead_time_s=np.full(1, params.dead_time_s))
    estimate = nominal_valves(params, n)
    q = (params.q_min + params.q_max) / 2
    plane, x = 6800.0, 6800.0 - behind_mm
    u_prev, flow, flow_seen, furthest = np.zeros(n), np.zeros(n), np.zeros(n), -np.inf
    for _ in range(cycles):
        k = KeepOut(x_limit_mm=plane, tip_x_mm=x, jacobian_x=jx, committed=committed_travel(params, flow_seen, u_prev))
        u = enforce(params, request, q, flow, u_prev, keep_out=k).rates
        moved, flow = actuator.control_step(u, u_prev, flow, plant, params.dt)
        flow_seen = valve_flow_after(params, estimate, u, u_prev, flow_seen)
        x += float(jx @ moved)
        q = q + moved
        u_prev = u
        furthest = max(furthest, x - plane)
    return furthest, u


def test_keep_out_holds_a_sweep_along_the_face_with_mismatched_gains(params):
    """Each joint's gain at the corner that pushes the bit out: two joints sweep the bit along the
    face, their x motions (±40 mm/s at the bit) cancelling to a slight push, from the plane. With one
    gain for every joint assumed, 5 % of mismatch left ~4 mm/s uncancelled and the bit settled ~1 mm
    past the plane."""
    n = 8
    jx = np.zeros(n)
    jx[0], jx[1] = 4000.0, -4000.0  # mm of bit x per rad
    request = np.zeros(n)
    request[0] = request[1] = 0.01  # rad/s: each alone 40 mm/s toward (joint 0) and away from (joint 1) the face
    request[0] *= 1.02  # a net push of 0.8 mm/s, as a controller's sweep would ask
    e = params.gain - 1.0
    furthest, u = closed_loop_furthest_past_mm(params, jx, request, np.where(jx * request > 0, 1.0 + e, 1.0 - e), 0.0)
    assert abs(u[0]) > 0.5 * request[0]  # still sweeping, not frozen
    assert furthest <= 2 * KEEP_OUT_TOLERANCE_MM


@pytest.mark.parametrize("rate_mm_s", [15.0, 60.0, 200.0])
def test_keep_out_stops_an_approach_straight_at_the_face(params, rate_mm_s):
    """The telescope drives the bit straight at the face from 60 mm behind, its valve 5 % fast. While
    the keep-out cuts the rate each cycle the valve's flow lags above the last rate sent: coasting
    on that rate (not on the flow the valve model gives) let the bit 0.2 mm past at 15 mm/s."""
    jx = np.zeros(8)
    jx[2] = 1.0
    request = np.zeros(8)
    request[2] = min(rate_mm_s, float(params.rate_limit[2]))
    furthest, u = closed_loop_furthest_past_mm(params, jx, request, np.full(8, params.gain), 60.0)
    assert -1.0 < furthest <= KEEP_OUT_TOLERANCE_MM  # it arrives (within a millimetre), and not past


def test_bound_is_the_same_in_numpy_and_torch(params, model):
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(3)
    tp = params.to(lambda a: torch.as_tensor(a, dtype=torch.float64))
    for _ in range(20):
        q = params.q_min + rng.uniform(-0.1, 1.1, 8) * (params.q_max - params.q_min)
        v, up, req = (rng.uniform(-1.5, 1.5, (3, 8)) * params.rate_limit)
        a = bound(params, req, q, v, up)[2]
        b = bound(tp, *(torch.as_tensor(x) for x in (req, q, v, up)), xp=torch)[2]
        np.testing.assert_allclose(b.numpy(), a, rtol=0, atol=1e-12)


def test_keep_out_on_the_plane_from_rest_still_moves_sideways(params):
    """From rest on the plane with a request that pushes into it, the slew limit clips the projected
    command; the layer must still find a sideways move (a single projection then scaling froze here)."""
    q = (params.q_min + params.q_max) / 2
    rng = np.random.default_rng(9)
    for _ in range(20):
        jx = rng.uniform(-3000, 3000, 8)
        request = rng.uniform(-1, 1, 8) * params.rate_limit
        if jx @ request <= 0:
            request = -request
        k = KeepOut(x_limit_mm=6852.8, tip_x_mm=6852.8, jacobian_x=jx, committed=np.zeros(8))
        sent = enforce(params, request, q, np.zeros(8), np.zeros(8), keep_out=k).rates
        assert np.any(sent != 0)  # it moves
        assert max(travel_mm(params, jx, sent, np.zeros(8), g)[1] for g in gain_corners(params)) <= 0.011  # nothing toward the face beyond the tolerance (mm)


def test_the_keep_outs_jacobian_row_is_the_full_jacobians_bit_for_bit(model, rng):
    """The daemon's keep-out takes ∂x/∂q from tip_x_jacobian_from_frames (one row, for speed): the
    very numbers of jacobian_from_frames' first row, so the keep-out decides as before; batched (the
    trainer's labels), each posture's row the same bits as alone."""
    from boomd.kinematics import forward, jacobian_from_frames, tip_x_jacobian_from_frames

    postures = rng.uniform(model.q_min, model.q_max, (300, model.n_joints))
    for q in postures:
        f = forward(model, q).frames
        assert np.array_equal(tip_x_jacobian_from_frames(model, f), jacobian_from_frames(model, f, 0.0)[0])
    batch = tip_x_jacobian_from_frames(model, forward(model, postures).frames)
    assert batch.shape == postures.shape
    assert np.array_equal(batch, np.stack([tip_x_jacobian_from_frames(model, forward(model, q).frames) for q in postures]))


@settings(max_examples=300, deadline=None)
@given(data=st.data())
def test_keep_out_leaves_the_command_alone_beyond_its_reach(params, model, data):
    """keep_out_reach_mm bounds what the keep-out predicts: with more room to the plane than it (plus the
    tolerance) the command passes unscaled, so the trainer may skip such rollouts; and it holds the travel
    at every joint's worst gain."""
    n = model.n_joints
    unit = st.lists(st.floats(-1.0, 1.0), min_size=n, max_size=n)
    jx = np.array(data.draw(st.lists(st.floats(-3000.0, 3000.0), min_size=n, max_size=n)))
    u = np.array(data.draw(unit)) * params.rate_limit
    committed = committed_travel(params, np.array(data.draw(unit)) * params.rate_limit, np.array(data.draw(unit)) * params.rate_limit)
    reach = float(keep_out_reach_mm(params, jx, u, committed))
    extra = data.draw(st.floats(0.0, 100.0))
    k = KeepOut(x_limit_mm=6800.0, tip_x_mm=6800.0 - reach - KEEP_OUT_TOLERANCE_MM - extra, jacobian_x=jx, committed=committed)
    assert keep_out_scale(params, k, u) == 1.0
    worst = np.where(jx * u > 0, params.gain, 2.0 - params.gain)  # each joint's gain that pushes toward the face
    coast_gains = np.where(jx * committed > 0, params.gain, 2.0 - params.gain)
    pushed = keep_out_horizon_s(params) * float(jx @ (worst * u)) + float(jx @ (coast_gains * committed))
    assert pushed <= reach + 1e-9 * (1.0 + reach)


# --- the slew modes (`limits.slew`) ---------------------------------------------------------

@settings(max_examples=200, deadline=None)
@given(data=st.data())
def test_direction_slew_keeps_the_requested_changes_direction(model, data):
    """`direction`: the change sent is the change asked, scaled by one factor in (0, 1] that brings
    every joint inside its step, with the joint that needs it most exactly at its step."""
    p = LimitParams.from_model(model, DT, slew="direction")
    n = model.n_joints
    u_prev = np.array(data.draw(st.lists(st.floats(-1.0, 1.0), min_size=n, max_size=n))) * p.rate_limit
    rated = np.array(data.draw(st.lists(st.floats(-1.0, 1.0), min_size=n, max_size=n))) * p.rate_limit
    sent = bound(p, rated, (p.q_min + p.q_max) / 2, np.zeros(n), u_prev, band=(p.rate_limit, p.rate_limit))[1]
    asked, change = rated - u_prev, sent - u_prev
    assert np.all(np.abs(change) <= p.slew_step * (1 + 1e-12))
    need = np.max(np.abs(asked) / p.slew_step)
    if need <= 1.0:
        assert np.array_equal(sent, rated)  # inside every step: exactly as asked
    else:
        np.testing.assert_allclose(change, asked / need, rtol=1e-9, atol=1e-12 * float(np.max(p.rate_limit)))
        j = int(np.argmax(np.abs(asked) / p.slew_step))
        assert abs(change[j]) == pytest.approx(p.slew_step[j], rel=1e-12)


def test_per_joint_slew_turns_the_change_and_direction_slew_does_not(model):
    """A big telescope change with a small swing change: per joint, the telescope is clipped and the
    swing passes whole, so the sent change points elsewhere; along the change, both shrink together."""
    rated = np.zeros(model.n_joints)
    rated[0], rated[2] = 0.2 * model.a_max[0], model.a_max[2]
    cosine = {}
    for mode in SLEW_MODES:
        p = LimitParams.from_model(model, DT, slew=mode)
        sent = bound(p, rated, (p.q_min + p.q_max) / 2, np.zeros(model.n_joints), np.zeros(model.n_joints),
                     band=(p.rate_limit, p.rate_limit))[1]
        scaled = sent / p.rate_limit, rated / p.rate_limit
        cosine[mode] = float(scaled[0] @ scaled[1] / np.linalg.norm(scaled[0]) / np.linalg.norm(scaled[1]))
    assert cosine["direction"] == pytest.approx(1.0, abs=1e-12)
    assert cosine["per_joint"] < 0.9


@pytest.mark.parametrize("mode", SLEW_MODES)
def test_ramp_down_is_what_the_layer_sends_for_zero_requests(model, mode):
    """The finish stage's stopping prediction (ramp_down, no compensation) is, cycle for cycle, what
    the limit layer sends when every request is zero, in either slew mode."""
    p = LimitParams.from_model(model, DT, slew=mode)
    rng = np.random.default_rng(4)
    q = (p.q_min + p.q_max) / 2
    for _ in range(10):
        u = rng.uniform(-1, 1, model.n_joints) * p.rate_limit
        predicted = ramp_down(p, None, u)
        sent, rows = u, []
        while np.any(sent != 0) and len(rows) < 100:
            sent = enforce(p, np.zeros(model.n_joints), q, np.zeros(model.n_joints), sent).rates
            rows.append(sent)
        np.testing.assert_allclose(predicted, np.array(rows), rtol=0, atol=1e-12 * float(np.max(p.rate_limit)))
