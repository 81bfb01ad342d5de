import numpy as np
import pytest

from boomd import ik
from boomd.benchmarks.baselines import HELD_OUT_HOLES, HELD_OUT_SEED
from boomd.errors import ValidationError
from boomd.kinematics import forward
from boomd.plans import Hole, default_plan_path, load_plan, parse_plan, sample_plan

from conftest import random_postures


def fk_errors(model, q, hole):
    """Independent check with the foundation's forward kinematics."""
    pose = forward(model, q)
    return (np.linalg.norm(pose.tip_mm - hole.collar_mm),
            np.linalg.norm(pose.preview_point_mm(hole.length_mm) - hole.toe_mm))


@pytest.mark.parametrize("plan", [load_plan(), sample_plan(HELD_OUT_SEED, HELD_OUT_HOLES)], ids=["default", "held-out"])
def test_ik_reaches_every_hole_within_ranges(model, plan):
    for hole in plan.holes:
        result = ik.solve_hole(model, hole)
        assert result.reached, f"{hole.id}: {result.message}"
        collar, toe = fk_errors(model, result.q, hole)
        assert collar <= ik.TOL_MM and toe <= ik.TOL_MM, hole.id
        model.check_posture(result.q, hole.id)  # raises if outside a joint range


def test_ik_from_random_starts_stays_in_range_and_prefers_the_nearest(model, rng):
    holes = sample_plan(5, 12).holes
    starts = random_postures(model, rng, len(holes))
    step = ik.step_size(model)
    for hole, q0 in zip(holes, starts):
        result = ik.solve_hole(model, hole, q0)
        assert result.reached, result.message
        assert max(fk_errors(model, result.q, hole)) <= ik.TOL_MM
        model.check_posture(result.q)
        # nearer the start (in steps of travel) than the answer from home, measured from this start
        from_home = ik.solve_hole(model, hole)
        assert np.linalg.norm((result.q - q0) / step) <= np.linalg.norm((from_home.q - q0) / step) + 1e-6
        # and the nearest of every reaching posture its restarts found
        if result.all_reached.sum() > 1:
            d = np.linalg.norm((result.all_q[result.all_reached] - q0) / step, axis=1)
            assert np.linalg.norm((result.q - q0) / step) == pytest.approx(d.min())


def test_a_start_on_the_hole_is_kept(model):
    hole = load_plan().holes[3]
    on_hole = ik.solve_hole(model, hole).q
    again = ik.solve_hole(model, hole, on_hole)
    assert again.reached and np.max(np.abs(again.q - on_hole) / ik.step_size(model)) < 0.01


def test_restarts_rescue_a_bad_start(model):
    """From a start whose own solve fails (or even if it doesn't), the batch of seeds is tried and
    the result still reaches; forcing a single useless seed shows the failure is reported."""
    hole = load_plan().holes[0]
    bad_seed = model.q_min.copy()
    single = ik.solve(model, hole.collar_mm, hole.toe_mm, model.home, seeds=bad_seed[None], max_iter=2)
    assert not single.reached and "unreachable" in single.message
    full = ik.solve_hole(model, hole, bad_seed)
    assert full.reached


def test_unreachable_hole_says_how_far_it_stays(model):
    # passes the coarse test (close to the pivot, pointing at the face) but no posture reaches it
    hole = Hole("U1", np.array([3000.0, 0.0, 0.0]), np.array([6000.0, 0.0, 0.0]))
    result = ik.solve_hole(model, hole)
    assert not result.reached
    assert result.collar_error_mm > 100.0
    assert f"{result.collar_error_mm:.1f} mm from the collar" in result.message
    assert "toe" in result.message
    # the errors reported are those of the posture returned
    collar, toe = fk_errors(model, result.q, hole)
    assert collar == pytest.approx(result.collar_error_mm, abs=1e-6)


def test_plan_validation_uses_the_exact_reach_check(model):
    import yaml

    raw = yaml.safe_load(default_plan_path().read_text())
    raw["holes"][4]["collar_mm"] = [3000.0, 0.0, 0.0]
    raw["holes"][4]["toe_mm"] = [6000.0, 0.0, 0.0]
    with pytest.raises(ValidationError) as info:
        parse_plan(raw, "plan.yaml", model)
    message = str(info.value)
    assert f"hole {raw['holes'][4]['id']}" in message and "mm from the collar" in message


def test_error_and_jacobian_match_the_foundation(model, rng):
    from boomd.kinematics import jacobian

    hole = load_plan().holes[7]
    q = random_postures(model, rng, 5)
    err, jac = ik.error_and_jacobian(model, q, hole.collar_mm, hole.toe_mm, hole.length_mm)
    np.testing.assert_allclose(jac, jacobian(model, q, hole.length_mm), atol=1e-9)
    pose = forward(model, q)
    np.testing.assert_allclose(err[:, :3], hole.collar_mm - pose.tip_mm, atol=1e-9)
    np.testing.assert_allclose(err[:, 3:], hole.toe_mm - pose.preview_point_mm(hole.length_mm), atol=1e-9)
