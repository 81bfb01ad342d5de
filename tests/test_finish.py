"""The finish stage (boomd/controllers/finish.py): which joints carry the last millimetre, what it
sends through the output stage, and what it reaches through the simulated valves."""

import json

import numpy as np
import pytest

from boomd import actuator
from boomd.config import load_config, resolve, with_settings
from boomd.controllers import make_controller
from boomd.controllers.finish import Finisher, wrap
from boomd.ik import error_and_jacobian
from boomd.kinematics import forward
from boomd.limits import Compensation, compensate
from boomd.model import default_model
from boomd.plans import Hole


@pytest.fixture(scope="module")
def model():
    return default_model()


@pytest.fixture(scope="module")
def config():
    return load_config()


def _hole_near(model, q, offset_mm, turn_rad=0.0, length_mm=3000.0):
    """A hole whose collar is `offset_mm` from the bit at q, its axis turned by `turn_rad` about z."""
    pose = forward(model, q)
    c, s = np.cos(turn_rad), np.sin(turn_rad)
    axis = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ pose.direction
    collar = pose.tip_mm + np.asarray(offset_mm, float)
    return Hole("H", collar, collar + length_mm * axis)


def _finisher(config, model):
    from boomd.benchmarks.finish import finisher

    return finisher(config, model)


def _plan(f, model, q, hole):
    err, jac = error_and_jacobian(model, q[None], hole.collar_mm, hole.toe_mm, hole.length_mm)
    return f.fine_rates(err[0], jac[0])


JOINTS = ["boom_swing", "boom_lift", "boom_telescope", "boom_rotation", "feed_swing", "feed_tilt", "feed_roll",
          "feed_extension"]
FINE = [2, 6, 7]  # telescope, feed roll, feed extension: ~0.05 mm at the bit per smallest pulse


def test_a_sub_millimetre_offset_is_carried_by_the_short_lever_joints_alone(config, model):
    f = _finisher(config, model)
    q = model.home
    # (At home no short-lever joint moves the bit vertically: a pure vertical 0.4 mm is left as it is.)
    for offset in ([0.0, 0.3, 0.0], [0.4, 0.0, 0.0], [0.2, -0.3, 0.05]):
        hole = _hole_near(model, q, offset)
        err, jac = error_and_jacobian(model, q[None], hole.collar_mm, hole.toe_mm, hole.length_mm)
        smallest_move_mm = np.linalg.norm(jac[0], axis=0) * f.min_rate * f.dt  # at the bit, per joint
        rates = f.fine_rates(err[0], jac[0])
        moving = np.flatnonzero(rates)
        assert moving.size, offset
        # Only joints whose smallest pulse is finer than the correction move; swing and lift
        # (~1.5 mm per pulse) stay still, and the fine joints take part.
        assert np.all(smallest_move_mm[moving] < np.linalg.norm(offset)), (offset, dict(zip(JOINTS, rates)))
        assert rates[0] == 0.0 and rates[1] == 0.0 and set(moving) & set(FINE)


def test_a_direction_error_moves_the_revolute_joints_and_larger_offsets_use_them_too(config, model):
    f = _finisher(config, model)
    q = np.zeros(model.n_joints)
    turned = _plan(f, model, q, _hole_near(model, q, [0.0, 0.0, 0.0], turn_rad=0.003))
    assert np.any(turned[[0, 1, 3, 4, 5]] != 0.0)  # the toe is 9 mm off: only a joint that turns the feed helps
    far = _plan(f, model, q, _hole_near(model, q, [0.0, 8.0, 5.0]))
    assert np.count_nonzero(far) > len(FINE)


def test_every_rate_it_sends_passes_the_deadband_and_stays_within_its_share_of_a_max(config, model):
    f = _finisher(config, model)
    rng = np.random.default_rng(3)
    q = np.zeros(model.n_joints)
    cap = f.p.max_rate_fraction * model.a_max
    for _ in range(50):
        hole = _hole_near(model, q, rng.normal(0.0, 2.0, 3), turn_rad=rng.normal(0.0, 0.001))
        rates = _plan(f, model, q, hole)
        moving = rates != 0.0
        assert np.all(np.abs(rates[moving]) >= f.min_rate[moving] * (1 - 1e-12))
        assert np.all(np.abs(rates) <= cap * (1 + 1e-12))
        # The packaged calibration lifts past the largest deadband the bridge may draw (±25 %).
        assert np.all(f.min_rate >= 1.25 * 0.02 * model.a_max)


def test_through_the_compensation_the_output_stage_sends_exactly_the_planned_rates(config, model):
    comp = Compensation.from_config(config, model)
    assert comp is not None  # packaged: compensation on
    f = _finisher(config, model)
    rng = np.random.default_rng(5)
    for _ in range(50):
        planned = np.where(rng.random(model.n_joints) < 0.5, 0.0, rng.choice([-1, 1], model.n_joints) *
                           f.min_rate * rng.uniform(1.0, 3.0, model.n_joints))
        sent, _ = compensate(comp, f.request_for(planned), np.zeros(model.n_joints, np.int64), model.a_max)
        np.testing.assert_allclose(sent, planned, rtol=1e-12, atol=1e-15)


def test_without_compensation_the_stage_lifts_its_own_pulses(config, model):
    off = with_settings(config, ["output.deadband_compensation=false"])
    f = wrap(make_controller("resolved-rate", model), off, model)
    assert f.request_for is None
    np.testing.assert_allclose(f.min_rate, 0.02 * model.a_max * (1 + off.output["compensation_margin"]))


def test_the_prediction_counts_the_whole_pulse_the_valves_still_carry(config, model):
    f = _finisher(config, model)
    pulse = f.min_rate * 2.0
    moved = f._advance(pulse)  # one period on the pulse (after the dead time)
    zero = np.zeros(model.n_joints)
    total = moved + f.pending(pulse)  # the pulse still drives the next dead time, then nothing
    # A first-order lag keeps the area: the pulse's whole displacement is rate × period.
    np.testing.assert_allclose(total, pulse * f.dt, rtol=1e-9)
    d, v = actuator.control_step(zero, pulse, f.flow, f.valves, f.dt)
    assert np.all(d > 0) and np.all(np.abs(v) < np.abs(f.flow))


def test_the_prediction_counts_the_output_stages_ramp_down(config, model):
    """At speed the sent rates cannot fall to zero in one cycle: the predicted travel is what the
    daemon's own limit layer (`enforce`, slew limit and compensation lift) sends for zero requests,
    through the nominal valves — more than 0.1 m at the collar beyond the valves' lag alone."""
    from boomd.kinematics import jacobian
    from boomd.limits import LimitParams, enforce

    f = _finisher(config, model)
    full = np.asarray(model.a_max, float) * 0.9
    for _ in range(10):  # the valves at speed
        f._advance(full)
    predicted = f.pending(full)
    # The reference: the limit layer cycle by cycle (mid-range posture: no braking), the valves stepped.
    params, comp = LimitParams.from_config(config, model), Compensation.from_config(config, model)
    q = 0.5 * (model.q_min + model.q_max)
    flow, sent, engaged, travel = f.flow.copy(), full.copy(), np.sign(full).astype(np.int64), np.zeros(model.n_joints)
    for _ in range(50):
        res = enforce(params, np.zeros(model.n_joints), q, flow, sent, compensation=comp, engaged=engaged)
        d, flow = actuator.control_step(res.rates, sent, flow, f.valves, f.dt)
        travel, sent, engaged = travel + d, res.rates, res.engaged
    travel = travel + flow * f.valves.lag_s[0]
    # The prediction takes each step's lift on the bare ramp (limits.ramp_down): within 3 % of the
    # daemon's travel, and nearer to it than the bare slew ramp without the compensation.
    np.testing.assert_allclose(predicted, travel, rtol=0.03)
    bare = Finisher.__new__(Finisher)
    bare.__dict__.update(f.__dict__, output_stage=(params, None))
    assert np.all(np.abs(predicted - travel) < 0.7 * np.abs(bare.pending(full) - travel))
    lag_only = f.valves.lag_s[0] * f.flow + f.valves.dead_time_s[0] * actuator.target_flow(full, f.valves)
    jac = np.asarray(jacobian(model, model.home, 3000.0)).reshape(6, model.n_joints)
    extra_mm = np.linalg.norm(jac[:3] @ (predicted - lag_only))
    assert extra_mm > 100.0  # what a lag-only prediction would miss at the collar, at 0.9 a_max


def test_a_centimetre_is_shared_by_speed_and_the_last_millimetre_by_fineness(config, model):
    """Above coarse_above_mm the correction is spread by a_max (the coarse joints move too and it is
    done in fewer cycles); within it the short-lever joints carry it (the test above)."""
    f = _finisher(config, model)
    q = np.zeros(model.n_joints)
    hole = _hole_near(model, q, [0.0, 8.0, 5.0])
    err, jac = error_and_jacobian(model, q[None], hole.collar_mm, hole.toe_mm, hole.length_mm)
    assert max(np.linalg.norm(err[0][:3]), np.linalg.norm(err[0][3:])) > f.p.coarse_above_mm
    by_speed = f.fine_rates(err[0], jac[0])
    fineness_only = Finisher.__new__(Finisher)
    fineness_only.__dict__.update(f.__dict__)
    fineness_only.p = type(f.p)(**{**f.p.__dict__, "coarse_above_mm": float("inf")})
    by_fineness = fineness_only.fine_rates(err[0], jac[0])
    bit_speed = lambda rates: np.linalg.norm(jac[0] @ rates)  # noqa: E731 - mm/s at the collar and toe
    assert bit_speed(by_speed) > 1.5 * bit_speed(by_fineness)
    assert by_speed[0] != 0.0 or by_speed[1] != 0.0  # swing or lift takes part


def test_finish_off_leaves_the_controller_as_it_is(config, model):
    off = with_settings(config, ["finish.enabled=false"])
    assert not isinstance(resolve(off).controller, Finisher)
    on = resolve(config).controller
    assert isinstance(on, Finisher) and on.name.endswith("+finish") and on.policy is not None


@pytest.mark.parametrize("finish", [True, False])
def test_hil_reaches_sub_millimetre_precision_only_with_the_finish_stage(tmp_path, finish):
    pytest.importorskip("mujoco")
    from boomd.cli import main

    out = tmp_path / "demo.json"
    code = main(["demo", "--holes", "3", "--controller", "resolved-rate", "--set",
                 f"finish.enabled={str(finish).lower()}", "--log-dir", str(tmp_path), "--json", str(out), "--quiet"])
    assert code == 0
    holes = json.loads(out.read_text())["holes"]
    if finish:
        assert all(h["daemon_aligned"] for h in holes)
        assert max(h["current_mm"] for h in holes) <= 0.5 and max(h["preview_mm"] for h in holes) <= 0.8
    else:  # the approach alone dithers a millimetre or more: no hole reaches the packaged precision
        assert not any(h["daemon_aligned"] for h in holes)


def test_a_joint_in_its_braking_band_is_not_asked_further_out_and_the_others_take_its_share(config, model):
    f = _finisher(config, model)
    q = model.home.copy()
    hole = _hole_near(model, q, [0.0, 0.3, 0.0])
    err, jac = error_and_jacobian(model, q[None], hole.collar_mm, hole.toe_mm, hole.length_mm)
    free = f.fine_rates(err[0], jac[0], q)
    j = int(np.argmax(np.abs(free) / model.a_max))  # the joint carrying most of it
    f.upper, f.lower = f.upper.copy(), f.lower.copy()
    if free[j] > 0:  # the same posture, with joint j's braking band starting right here
        f.upper[j] = q[j]
    else:
        f.lower[j] = q[j]
    rates = f.fine_rates(err[0], jac[0], q)
    assert rates[j] == 0.0 and np.count_nonzero(rates) > 0


# Where resolved-rate's approach left the boom on a hole straight ahead of home (logged in a scaled
# real-time HIL run that then timed out): no joint's own share of that is worth half a pulse (the
# lift's and the feed tilt's pulses are 1.5-2 mm at the bit), so the shares alone send nothing, for
# good. `boomd bench finish` times the search from there.
from boomd.benchmarks.finish import STALLED_Q, STRAIGHT_AHEAD  # noqa: E402


def _within(config, err):
    a = config.alignment
    return np.linalg.norm(err[:3]) <= a["precision_collar_mm"] and np.linalg.norm(err[3:]) <= a["precision_toe_mm"]


def test_where_no_share_is_worth_a_pulse_a_combination_of_whole_pulses_reaches_the_tolerance(config, model):
    f = _finisher(config, model)
    hole, q = STRAIGHT_AHEAD, STALLED_Q
    err, jac = error_and_jacobian(model, q[None], hole.collar_mm, hole.toe_mm, hole.length_mm)
    err, jac = err[0], jac[0]
    assert not _within(config, err) and abs(err[2]) > 0.8  # a vertical millimetre
    rates = f.fine_rates(err, jac, q)
    moving = np.flatnonzero(rates)
    assert moving.size >= 2  # more than one joint: pulses against each other
    assert np.allclose(np.abs(rates[moving]), f.min_rate[moving])  # whole smallest pulses
    assert _within(config, err - jac @ (rates * f.dt))  # what they leave is within the ALIGNED rule
    # Already within the tolerances: nothing (no pulse hunting in the encoders' noise).
    assert not np.any(f.pulse_combination(err - jac @ (rates * f.dt), jac, q))
    # A pulse into a braking band is not chosen.
    f.upper, f.lower = f.upper.copy(), f.lower.copy()
    for j in moving:
        if rates[j] > 0:
            f.upper[j] = q[j]
        else:
            f.lower[j] = q[j]
    blocked = f.pulse_combination(err, jac, q)
    assert not np.any(np.sign(blocked[moving]) == np.sign(rates[moving]))


def test_hil_from_the_stalled_posture_the_boom_reaches_precision(tmp_path):
    """Lock step through the simulated valves, from where the boom used to stall for good."""
    visit = _hil_visit_from(tmp_path, STRAIGHT_AHEAD, STALLED_Q, max_simulated_s=30)
    assert visit.aligned and visit.steps is not None


def _hil_visit_from(tmp_path, hole, start_q, max_simulated_s):
    """One hole in a lock-step HIL session (resolved-rate, the packaged daemon), the boom starting at start_q."""
    pytest.importorskip("mujoco")
    import dataclasses

    from sim_bridge.config import load_bridge_config
    from sim_bridge.session import Session

    cfg = load_config()
    plan_path = tmp_path / "one.yaml"
    c, t = hole.collar_mm.tolist(), hole.toe_mm.tolist()
    plan_path.write_text(f"name: one\nholes:\n  - {{id: {hole.id}, collar_mm: {c}, toe_mm: {t}}}\n")
    cfg.plan, cfg.controller = str(plan_path), "resolved-rate"
    cfg.logging["enabled"] = False
    cfg.systemd["notify"] = False
    bridge = dataclasses.replace(load_bridge_config(), start_q=tuple(start_q))
    session = Session(cfg, bridge, time_scale=None, max_simulated_s=max_simulated_s)
    session.run()
    return session.panel.visits[0]


def test_boomd_bench_finish_times_each_part_and_the_search_pulses_several_joints(capsys):
    from boomd.cli import main

    assert main(["bench", "finish", "--repeat", "1"]) == 0
    out = capsys.readouterr().out
    rows = {line.split(" | ")[0].lstrip("| "): line for line in out.splitlines() if line.startswith("| ") and "---" not in line}
    search = next(v for k, v in rows.items() if k.startswith("whole-pulse search"))
    share = next(v for k, v in rows.items() if k.startswith("share solve"))
    assert int(search.split(" | ")[2].split()[0]) >= 2 and int(share.split(" | ")[2].split()[0]) >= 1
    assert all(float(v.split(" | ")[1]) > 0.0 for k, v in rows.items() if k != "part")


# Where a policy's approach left the boom on T012 of the held-out HIL plan (b-pm-w30 of results/time-cost,
# HIL, before the reposition): the telescope and the feed extension parked at their braking stops, the bit
# 3.9 mm too far forward, and no linear step of the other joints worth a pulse.
PARKED_Q = np.array([0.013374675, -0.051461950, 4.947656443, -0.801487750, -0.046123064, 0.023586526,
                     -0.823584777, 4.935525426])


def _reach_end_hole(model):
    """T012 of the held-out HIL plan: its collar 0.7 mm past the boom's straight-ahead reach."""
    from pathlib import Path

    from boomd.plans import load_plan

    plan = load_plan(Path(__file__).resolve().parent.parent / "results" / "hil" / "heldout-seed606-n30.yaml", model)
    return next(h for h in plan.holes if h.id == "T012")


def test_a_hole_that_needs_a_parked_joint_is_reached_by_repositioning_inside_the_braking_margins(config, model):
    """At PARKED_Q no linear step is worth a pulse (the stage used to stand still there); it solves the
    hole inside the braking margins and drives every joint there at once, then finishes."""
    f = _finisher(config, model)
    q = PARKED_Q.copy()
    hole = _reach_end_hole(model)
    err, jac = error_and_jacobian(model, q[None], hole.collar_mm, hole.toe_mm, hole.length_mm)
    assert not _within(config, err[0])
    assert f._into_band(q, -f.pulse)[[2, 7]].all()  # the telescope and the feed extension at their stops
    # The shares alone: one cycle of motion, then nothing for good (the old behaviour).
    stalled = q.copy()
    for _ in range(20):
        e, j = error_and_jacobian(model, stalled[None], hole.collar_mm, hole.toe_mm, hole.length_mm)
        stalled = stalled + f.fine_rates(e[0], j[0], stalled) * f.dt
    e, _ = error_and_jacobian(model, stalled[None], hole.collar_mm, hole.toe_mm, hole.length_mm)
    assert np.linalg.norm(e[0][:3]) > 3.0
    # The whole stage, on the kinematic model (each sent rate moves the joint for one period).
    f = _finisher(config, model)
    f.reset(q, hole)
    f.valves = actuator.ValveDraw(gain=np.ones(8), deadband=np.zeros(8), limit=f.valves.limit, lag_s=np.array([1e-9]),
                                  dead_time_s=np.array([0.0]))  # the exact model: the prediction is the posture
    f.feedback_age_s, f.request_for = 0.0, None
    moved, rates = set(), np.zeros(8)
    for _ in range(150):
        rates = f.command(q, hole, previous=rates)
        moved |= set(np.flatnonzero(rates))
        q = np.clip(q + rates * f.dt, model.q_min, model.q_max)
    err, _ = error_and_jacobian(model, q[None], hole.collar_mm, hole.toe_mm, hole.length_mm)
    assert _within(config, err[0]) and f.repositions >= 1
    assert {3, 6} <= moved  # the boom rotation and the feed roll carry the reposition
    assert q[2] >= f.lower[2] - 1e-9 and q[7] >= f.lower[7] - 1e-9  # the prismatics left their braking bands


def test_hil_at_the_short_end_of_the_reach_the_boom_reaches_precision(tmp_path):
    """Lock step through the simulated valves, from where a policy's approach left the boom on T012."""
    from boomd.model import default_model

    visit = _hil_visit_from(tmp_path, _reach_end_hole(default_model()), PARKED_Q, max_simulated_s=40)
    assert visit.aligned and visit.steps is not None


class _Stalled:
    """An approach that has settled on a fixed point: it asks for nothing (or says it holds on purpose)."""

    name = "stalled"

    def __init__(self, failure=None):
        self.failure = failure

    def reset(self, q, hole):
        pass

    def describe(self):
        return {"name": self.name}

    def command(self, q, hole, pose=None, previous=None):
        return np.zeros(8)


@pytest.mark.parametrize("failure", [None, "hole H: no posture"])
def test_a_stalled_approach_outside_the_entry_radii_is_taken_over_unless_it_holds_on_purpose(config, model, failure):
    """70 mm out (beyond the 20 / 30 mm entry radii) and nothing asked: after STALL_S the stage's coarse solve
    brings the bit in to the ALIGNED tolerances; a controller that says it holds still (failure) is left alone."""
    from boomd.controllers.finish import STALL_S

    f = _finisher(config, model)
    f.inner = _Stalled(failure)
    f.valves = actuator.ValveDraw(gain=np.ones(8), deadband=np.zeros(8), limit=f.valves.limit, lag_s=np.array([1e-9]),
                                  dead_time_s=np.array([0.0]))  # the exact model: the prediction is the posture
    f.feedback_age_s, f.request_for = 0.0, None
    q = model.home.copy()
    hole = _hole_near(model, q, [0.0, 60.0, -36.0], turn_rad=0.01)
    f.reset(q, hole)
    first_move, rates = None, np.zeros(8)
    for cycle in range(300):
        rates = f.command(q, hole, previous=rates)
        if first_move is None and rates.any():
            first_move = cycle
        q = np.clip(q + rates * f.dt, model.q_min, model.q_max)
    err, _ = error_and_jacobian(model, q[None], hole.collar_mm, hole.toe_mm, hole.length_mm)
    if failure is None:
        assert first_move is not None and (first_move + 1) * f.dt >= STALL_S - 1e-9  # not before the stall time
        assert _within(config, err[0])
    else:
        assert first_move is None


def test_a_reposition_solve_that_found_nothing_is_not_repeated_at_the_same_posture(config, model, monkeypatch):
    """A stall where no posture helps would otherwise solve the hole again every 100 ms cycle."""
    import boomd.controllers.finish as finish

    calls = []

    def unreached(model_, collar, toe, seeds, **kw):
        calls.append(seeds.copy())
        return seeds, np.array([5.0]), np.array([5.0]), 1  # nothing reaches the hole

    monkeypatch.setattr(finish, "solve_batch", unreached)
    f = _finisher(config, model)
    f.reset(PARKED_Q, _reach_end_hole(model))
    hole = _reach_end_hole(model)
    assert f.reposition_target(PARKED_Q, hole) is None and f.reposition_target(PARKED_Q, hole) is None
    assert len(calls) == 1
    moved = PARKED_Q + 2 * f.half_pulse  # the boom has moved since: solve again
    assert f.reposition_target(moved, hole) is None and len(calls) == 2
