import json
import subprocess
import sys
from argparse import Namespace

import numpy as np
import pytest

from boomd import bound, ik
from boomd.controllers import make_controller
from boomd.evaluate import evaluate, make_backend, run_hole
from boomd.kinematics import forward, jacobian
from boomd.plans import Hole, Plan, load_plan, sample_plan
from boomd.task import ALIGN_TOL_MM

from conftest import random_postures

# held-out plans for these tests, different from the benchmark's sample
TEST_SEED = 424242


def test_resolved_rate_on_a_held_out_plan(model):
    plan = sample_plan(TEST_SEED, 30)
    s = evaluate(model, plan, make_controller("resolved-rate", model), progress=False, bound=False)["summary"]
    assert s["eps_current_mm"] <= 0.5 and s["eps_preview_mm"] <= 0.5
    assert s["aligned_fraction"] >= 0.99


def test_ik_sequential_moves_one_joint_at_a_time_in_order(model):
    sim = make_backend("kinematic", model)
    for hole in sample_plan(TEST_SEED + 1, 6).holes:
        controller = make_controller("ik-sequential", model)
        result, _, trace = run_hole(model, controller, sim, hole, model.home, max_steps=1500)
        singles = controller.single_move_steps(model.home)
        moving = np.abs(trace["rates"]) > 1e-12
        assert moving.sum(1).max() == 1  # never two joints in one step
        order = np.flatnonzero(moving.any(1))
        joints = moving[order].argmax(1)
        assert np.all(np.diff(joints) >= 0)  # joint 1, 2, …, 8 in turn
        # its steps are the sum of the joints' single moves at a_max (a last step below the
        # paper's 1 % moving threshold is not counted, hence ≤ one per joint)
        assert singles.sum() - 8 <= result.moving_steps_hierarchical <= singles.sum()
        assert result.moving_steps_integrated == singles.max()
        assert moving.sum() == singles.sum()
        assert result.aligned and result.steps_to_align <= singles.sum() and result.current_mm <= ik.TOL_MM


def test_ik_synchronized_joints_arrive_together(model):
    sim = make_backend("kinematic", model)
    hole = load_plan().holes[10]
    controller = make_controller("ik-synchronized", model)
    result, _, trace = run_hole(model, controller, sim, hole, model.home)
    n = controller.single_move_steps(model.home).max()
    moving = np.abs(trace["rates"]) > 1e-12
    for j in np.flatnonzero(moving.any(0)):  # every moving joint moves in steps 1…n and then stops
        assert moving[:n, j].all() and not moving[n:, j].any()
    assert np.allclose(trace["q"][n], controller.target)
    assert result.aligned and result.steps_to_align <= n


def test_no_controller_beats_the_bound(model, rng):
    """Over many holes and starts, steps_to_align ≥ time_optimal_steps − 1 for every controller.
    The bound here is solved alone (no controller posture as a seed), so this checks the solver."""
    holes = sample_plan(TEST_SEED + 2, 14).holes
    starts = [model.home] * 7 + list(random_postures(model, rng, 7))
    sim = make_backend("kinematic", model)
    checked = 0
    for hole, q0 in zip(holes, starts):
        b = bound.time_optimal_hole(model, hole, q0, tol_mm=ALIGN_TOL_MM)
        for name, horizon in (("ik-sequential", 2000), ("ik-synchronized", 600), ("resolved-rate", 600)):
            result, _, _ = run_hole(model, make_controller(name, model), sim, hole, q0, max_steps=horizon)
            if result.aligned:
                checked += 1
                assert result.steps_to_align >= b.steps - 1, (name, hole.id, result.steps_to_align, b.steps)
    assert checked >= 35


def _fk_check(model, q, hole, tol):
    pose = forward(model, q)
    assert np.linalg.norm(pose.tip_mm - hole.collar_mm) <= tol
    assert np.linalg.norm(pose.preview_point_mm(hole.length_mm) - hole.toe_mm) <= tol
    model.check_posture(q)


def test_bound_posture_reaches_the_hole(model, rng):
    holes = load_plan().holes[::11]
    for hole, q0 in zip(holes, [model.home, *random_postures(model, rng, len(holes) - 1)]):
        exact = bound.time_optimal_hole(model, hole, q0)
        _fk_check(model, exact.q, hole, ik.TOL_MM)
        travel = np.abs(exact.q - q0) / ik.step_size(model)
        assert travel.max() == pytest.approx(exact.steps_real)
        assert exact.steps == int(np.ceil(exact.steps_real - 1e-6))
        assert set(exact.limiting_joints) == set(np.flatnonzero(travel >= travel.max() * (1 - 1e-3)) + 1)
        # better than (or equal to) simply driving to the IK answer
        assert exact.steps_real <= ik.solve_hole(model, hole, q0).travel_steps + 1e-6
        within = bound.time_optimal_hole(model, hole, q0, tol_mm=ALIGN_TOL_MM)
        _fk_check(model, within.q, hole, ALIGN_TOL_MM)
        assert within.steps <= exact.steps


def test_bound_agrees_with_an_independent_solve(model):
    pytest.importorskip("scipy")
    holes = [load_plan().hole(i) for i in ("C05", "C10", "L03", "S07", "X05")] + list(sample_plan(TEST_SEED + 3, 3).holes)
    for hole in holes:
        ours = bound.time_optimal_hole(model, hole)
        other = bound.time_optimal_hole(model, hole, method="slsqp")
        _fk_check(model, other.q, hole, ik.TOL_MM)
        assert abs(ours.steps_real - other.steps_real) <= 0.03 * other.steps_real, (hole.id, ours.steps_real, other.steps_real)


def test_unreachable_hole_gives_a_clear_result(model):
    hole = Hole("U1", np.array([3000.0, 0.0, 0.0]), np.array([6000.0, 0.0, 0.0]))
    with pytest.raises(bound.UnreachableHole, match="mm from the collar"):
        bound.time_optimal_hole(model, hole)
    result = evaluate(model, Plan("u", (hole,)), make_controller("ik-sequential", model), max_steps=20, progress=False)
    h = result["holes"][0]
    assert not h["aligned"] and h["time_optimal_steps"] is None
    assert h["final_q"] == [0.0] * 8  # held still instead of wandering
    assert "hole U1" in result["controller"]["failure"] and "mm from the collar" in result["controller"]["failure"]


def test_eval_reports_the_bound(model, tmp_path):
    plan = Plan("three", load_plan().holes[:3])
    result = evaluate(model, plan, make_controller("ik-synchronized", model), progress=False)
    ratios = []
    for h, hole in zip(result["holes"], plan.holes):
        assert h["time_optimal_steps"] == bound.cached_time_optimal(model, hole, model.home, tol_mm=ALIGN_TOL_MM).steps
        assert 0 < h["time_optimal_steps"] <= h["steps_to_align"] + 1
        ratios.append(h["steps_to_align"] / h["time_optimal_steps"])
    assert result["summary"]["steps_ratio_to_bound_mean"] == pytest.approx(np.mean(ratios))
    off = evaluate(model, plan, make_controller("ik-synchronized", model), progress=False, bound=False)
    assert off["summary"]["steps_ratio_to_bound_mean"] is None and off["holes"][0]["time_optimal_steps"] is None
    out = tmp_path / "e.json"
    plan_path = tmp_path / "p.yaml"
    plan_path.write_text(plan.to_yaml())
    proc = subprocess.run([sys.executable, "-m", "boomd", "eval", "--plan", str(plan_path), "--controller", "ik-sequential",
                           "--max-steps", "1500", "--json", str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    assert "time-optimal bound" in proc.stdout
    data = json.loads(out.read_text())
    assert data["summary"]["steps_ratio_to_bound_mean"] > 1.0


def test_resolved_rate_null_space_pushes_away_from_limits_without_moving_the_task(model):
    hole = load_plan().holes[20]
    q = 0.5 * (model.q_min + model.q_max) + 0.45 * (model.q_max - model.q_min) * np.array([1, -1, 0, 1, 1, -1, 0, 0])
    with_push = make_controller("resolved-rate", model).command(q, hole)
    without = make_controller("resolved-rate", model, limit_gain=0.0).command(q, hole)
    extra = with_push - without
    assert np.any(np.abs(extra) > 1e-3 * model.a_max)
    assert np.all(np.abs(with_push) <= model.a_max * (1 + 1e-9))
    # the extra motion is in the task's null space: tip and preview point don't move with it
    task_speed = np.linalg.norm(jacobian(model, q, hole.length_mm) @ extra)
    joint_speed = np.linalg.norm(jacobian(model, q, hole.length_mm)) * np.linalg.norm(extra)
    assert task_speed <= 1e-6 * joint_speed
    push = make_controller("resolved-rate", model).limit_push(q)
    assert np.dot(extra / model.a_max, push) > 0  # and it goes the way the push asks


def test_resolved_rate_null_space_keeps_joints_off_their_limits(model):
    rng = np.random.default_rng(3)
    mid, half = 0.5 * (model.q_max + model.q_min), 0.5 * (model.q_max - model.q_min)
    sim = make_backend("kinematic", model)
    excess = {}
    for gain in (0.0, 1.0):
        controller = make_controller("resolved-rate", model, limit_gain=gain)
        rng = np.random.default_rng(3)
        total = 0.0
        for hole in sample_plan(41, 6).holes:
            q0 = mid + half * np.sign(rng.uniform(-1, 1, 8)) * rng.uniform(0.8, 0.95, 8)
            q0[[2, 7]] = model.q_min[[2, 7]] + 10.0
            result, _, trace = run_hole(model, controller, sim, hole, q0)
            assert result.aligned  # from these awkward starts too
            rho = np.abs(trace["q"] - mid) / half
            total += np.clip((rho - 0.6) / 0.4, 0.0, 1.0).sum(1).mean()
        excess[gain] = total
    assert excess[1.0] < 0.97 * excess[0.0]


def test_bench_baselines_small(monkeypatch, tmp_path, capsys, model):
    from boomd.benchmarks import baselines

    small = Plan("small", load_plan().holes[:2])
    monkeypatch.setattr(baselines, "load_plan", lambda path, model: small)
    monkeypatch.setattr(baselines, "HELD_OUT_HOLES", 2)
    monkeypatch.setattr(baselines, "CONTROLLERS", (("ik-sequential", 1200), ("ik-synchronized", 400), ("resolved-rate", 400)))
    monkeypatch.setattr(baselines, "IK_MEDIAN_TARGET_MS", float("inf"))  # speed is the benchmark's verdict, not a test's
    out = tmp_path / "b.json"
    rc = baselines.run(Namespace(repeat=1, json=str(out)))
    text = capsys.readouterr().out
    assert rc == 0, text[-600:]
    assert "| small | ik-sequential" in text and "time-optimal bound" in text and "All targets met" in text
    data = json.loads(out.read_text())
    assert [p["holes"] for p in data["plans"]] == [2, 2]
    assert data["plans"][1]["plan"] == f"held-out-seed{baselines.HELD_OUT_SEED}"
    ctl = data["plans"][0]["controllers"]
    assert ctl["ik-sequential"]["moving_steps_hierarchical_mean"] > ctl["resolved-rate"]["moving_steps_integrated_mean"]


def test_bench_baselines_takes_a_learned_policy(monkeypatch, tmp_path, capsys):
    """Table II's point is the learned integrated controller against the hierarchical one: a
    policy given by --controller gets its own row under the same protocol, and its postures seed
    the bound (so the bound stays a lower bound of every row)."""
    from boomd.benchmarks import baselines
    from boomd.commands import bench

    small = Plan("small", load_plan().holes[:2])
    monkeypatch.setattr(baselines, "load_plan", lambda path, model: small)
    monkeypatch.setattr(baselines, "HELD_OUT_HOLES", 1)
    monkeypatch.setattr(baselines, "CONTROLLERS", (("resolved-rate", 400),))
    monkeypatch.setattr(baselines, "IK_MEDIAN_TARGET_MS", float("inf"))
    seeded = []
    exact = baselines.bnd.time_optimal_hole
    monkeypatch.setattr(baselines.bnd, "time_optimal_hole",
                        lambda model, hole, q, known=None, **kw: seeded.append(len(known)) or exact(model, hole, q, known=known, **kw))
    out = tmp_path / "b.json"
    rc = bench.run(Namespace(name="baselines", repeat=1, json=str(out), controller=["policy:default"]))
    text = capsys.readouterr().out
    assert rc == 0, text[-600:]
    assert "| small | policy:default (horizon 600)" in text
    assert "--controller policy:default" in text  # the command line that made the table says so
    data = json.loads(out.read_text())
    for plan in data["plans"]:
        assert set(plan["controllers"]) == {"resolved-rate", "policy:default"}
        assert plan["controllers"]["policy:default"]["aligned_fraction"] == 1.0
        assert plan["controllers"]["policy:default"]["holes_beating_bound"] == 0
    assert seeded and set(seeded) == {2}  # the bound is seeded with both controllers' final postures


def test_bench_refuses_a_controller_it_does_not_take():
    from boomd.commands import bench

    with pytest.raises(SystemExit, match="--controller is not taken by this benchmark.*baselines"):
        bench.run(Namespace(name="kinematics", repeat=1, json=None, controller=["policy:default"]))


@pytest.mark.parametrize("spec", ["resolved-rate", "policy:default"])
def test_a_controller_uses_the_pose_it_is_given(spec, model):
    """Given forward(q) it answers as without it; given another posture's pose its answer changes:
    it used the pose, not FK of its own."""
    from boomd.plans import default_plan_path

    hole = load_plan(default_plan_path()).holes[0]
    q = model.home
    q_other = model.home + 0.1 * (model.q_max - model.q_min)
    controller = make_controller(spec, model)
    plain = controller.command(q, hole)
    np.testing.assert_allclose(controller.command(q, hole, pose=forward(model, q)), plain, rtol=1e-12, atol=1e-12)
    assert not np.allclose(controller.command(q, hole, pose=forward(model, q_other)), plain)
