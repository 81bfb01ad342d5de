"""The limit layer, by property: whatever a controller asks, what is sent respects a_max and the
slew limit and never drives a joint past a position limit under the braking model."""

import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from boomd.limits import NONFINITE, POSITION, RATE, SLEW, LimitParams, enforce

DT = 0.1
LAG = 0.15
DEAD = 0.03


@pytest.fixture(scope="module")
def params(model):
    margin = np.where(model.prismatic, 5.0, np.deg2rad(0.5))
    return LimitParams.from_model(model, DT, valve_lag_s=LAG, dead_time_s=DEAD, gain_margin=0.05, margin=margin)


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
