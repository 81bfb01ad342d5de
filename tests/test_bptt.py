"""The model-based trainer (learn/bptt.py): it learns, its actuator model behaves, it resumes exactly."""

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from boomd.errors import BoomdError  # noqa: E402
from learn.bptt import BpttConfig, Trainer  # noqa: E402
from learn.export import RUN_JSON, RUN_LAYERS  # noqa: E402

V6 = str(Path(__file__).resolve().parent.parent / "policies" / "alt" / "bptt-dh-preview-hil-v6.npz")  # no face inputs


def tiny(**kw):
    base = dict(rollouts=32, window=10, horizon=100, eval_targets=16, hidden=[64, 64], lr=2e-3, target_pool=200,
                eval_every=10_000, checkpoint_every=10_000)
    base.update(kw)
    return BpttConfig(**base)


def test_learns_to_move_toward_the_targets_in_a_short_run(model, tmp_path):
    torch.set_num_threads(1)
    trainer = Trainer(tiny(iterations=100), model, tmp_path)
    before = trainer.evaluate()
    for _ in range(100):
        row = trainer.train_step()
        assert np.isfinite(row["loss"]) and np.isfinite(row["grad_norm"])
    after = trainer.evaluate()
    # From home, 100 steps: the untrained (near-zero) actor barely moves; the trained one closes most of the gap.
    assert after["eval_current_mm"] < 0.6 * before["eval_current_mm"]
    assert after["eval_preview_mm"] < 0.6 * before["eval_preview_mm"]


def test_resume_continues_exactly(model, tmp_path):
    cfg = tiny(iterations=6, domain_randomization=True)
    straight = Trainer(cfg, model, tmp_path / "a")
    for _ in range(6):
        straight.train_step()
    first = Trainer(cfg, model, tmp_path / "b")
    (tmp_path / "b").mkdir()
    for _ in range(3):
        first.train_step()
    first.save_checkpoint()
    assert_resumes_exactly(straight, cfg, model, tmp_path / "b" / "checkpoint.pt", tmp_path / "c", steps=3)


def assert_resumes_exactly(trainer, cfg, model, checkpoint, out, steps):
    """A trainer loaded from `checkpoint` and stepped `steps` times has `trainer`'s actor, bit for bit."""
    resumed = Trainer(cfg, model, out)
    resumed.load_checkpoint(checkpoint)
    for _ in range(steps):
        resumed.train_step()
    for (w1, b1), (w2, b2) in zip(trainer.actor.export_layers(), resumed.actor.export_layers()):
        np.testing.assert_array_equal(w1, w2)
        np.testing.assert_array_equal(b1, b2)


def test_boomd_train_algo_bptt_writes_a_run(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "boomd", "train", "--algo", "bptt", "--seed", "5", "--iterations", "3",
                           "--eval-every", "2", "--horizon", "40", "--domain-randomization", "--quiet", "--out", str(out)],
                          capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr
    run = json.loads((out / RUN_JSON).read_text())
    assert run["algo"] == "bptt" and run["seed"] == 5 and run["iterations"] == 3
    assert run["config"]["domain_randomization"] is True
    assert "boomd train --algo bptt" in run["command"]
    assert run["limits_slew"] == "per_joint"  # the packaged limit layer it trained behind (the daemon checks it)
    from boomd.model import load_model
    from boomd.policy import load_policy
    from learn.export import export_run

    exported = export_run(out, tmp_path / "p.npz", load_model(None), onnx=False)
    assert load_policy(exported["policy"], load_model(None)).metadata["limits_slew"] == "per_joint"
    for name in (RUN_LAYERS, "log.csv", "learning_curve.png", "checkpoint.pt"):
        assert (out / name).exists(), name
    rows = (out / "log.csv").read_text().splitlines()
    assert rows[0].startswith("iteration,") and len(rows) >= 2


def test_domain_randomisation_covers_the_asked_fraction_of_rollouts(model, tmp_path):
    for fraction in (0.5, 0.75, 1.0):
        roll = Trainer(tiny(domain_randomization=True, dr_fraction=fraction), model, tmp_path).roll
        assert float(roll.dr.double().mean()) == fraction
        # both kinds of start get the actuator model
        assert roll.dr[roll.home_start].any() and roll.dr[~roll.home_start].any()


def test_distance_weight_adds_its_cost_per_metre_of_collar_and_toe_error(model, tmp_path):
    from boomd.kinematics import forward

    q = torch.zeros(2, model.n_joints, dtype=torch.float64)
    pose = forward(model, q, xp=torch)
    collar = pose.tip_mm + torch.tensor([[100.0, 0.0, 0.0], [0.0, 300.0, 0.0]], dtype=torch.float64)
    toe = collar + 3000.0 * pose.direction
    rates = torch.zeros_like(q)
    plain, dc, dp = Trainer(tiny(), model, tmp_path / "a").step_cost(pose, collar, toe, rates)
    pressed, _, _ = Trainer(tiny(distance_weight=30.0), model, tmp_path / "b").step_cost(pose, collar, toe, rates)
    torch.testing.assert_close(pressed - plain, 30.0 * (dc + dp) / 1000.0)
    assert torch.all(dc > 99.0)  # the offsets are real errors, so the term is not zero
    # "max": twice the larger error, so closing only the smaller one earns nothing
    larger, _, _ = Trainer(tiny(distance_weight=30.0, distance_form="max"), model, tmp_path / "c").step_cost(pose, collar, toe, rates)
    torch.testing.assert_close(larger - plain, 60.0 * torch.maximum(dc, dp) / 1000.0)


def test_range_weight_costs_a_joint_parked_at_its_limit_and_nothing_mid_range(model, tmp_path):
    """A joint in the last range_margin of its range costs range_weight × its depth there (1 at the
    end); away from the ends nothing (a parked telescope leaves the finish stage no axial correction)."""
    from boomd.kinematics import forward

    trainer = Trainer(tiny(range_weight=0.2, range_margin=0.05), model, tmp_path / "a")
    plain = Trainer(tiny(), model, tmp_path / "b")
    lo, hi = torch.tensor(model.q_min, dtype=torch.float64), torch.tensor(model.q_max, dtype=torch.float64)
    mid = (lo + hi) / 2
    parked = mid.clone()
    parked[2] = lo[2]  # the telescope at its lower end
    halfway = mid.clone()
    halfway[7] = hi[7] - 0.025 * (hi[7] - lo[7])  # the feed extension half-way into the last 5 %
    q = torch.stack([mid, parked, halfway])
    pose = forward(model, q, xp=torch)
    collar = pose.tip_mm + 100.0
    u = prev = torch.zeros_like(q)
    start_x = pose.tip_mm[:, 0]
    args = (pose, torch.full((3,), 100.0, dtype=torch.float64), u, prev, collar, start_x)
    extra = trainer.extra_cost(*args, q) - plain.extra_cost(*args, q)
    torch.testing.assert_close(extra, torch.tensor([0.0, 0.2, 0.1], dtype=torch.float64))
    torch.testing.assert_close(trainer.extra_cost(*args), plain.extra_cost(*args))  # without q: not counted


def test_face_observation_shows_the_rollouts_their_own_face_plane_and_v6_weights_carry_over(model, tmp_path):
    """With --face-observation the trainer's observation ends with the gap to each rollout's own face
    plane (its collar's x or where its episode began, whichever is further), as the runtime builds it;
    a policy file without those inputs initialises the new columns at zero (its behaviour unchanged)."""
    from boomd.kinematics import forward
    from boomd.controllers import make_controller
    from boomd.task import face_plane_x_mm
    from learn.bptt import train_bptt

    cfg = tiny(face_observation=True, previous_command=True, iterations=1, rollouts=8, window=2)
    trainer = Trainer(cfg, model, tmp_path / "t")
    assert trainer.layout.face_gap and trainer.layout.dim == trainer.actor.net[0].in_features
    r = trainer.roll
    plane = face_plane_x_mm(r.collar[:, 0], r.start_x, xp=torch)
    obs = trainer.layout.build(model, r.q, r.collar, r.toe, xp=torch, previous=r.prev_u, face_x_mm=plane)
    torch.testing.assert_close(obs[:, -2], (plane - forward(model, r.q, xp=torch).tip_mm[:, 0]) / 1000.0)
    # fine-tuning v6 (no face inputs; v7 was made so) with them: the first layer's new columns start at 0
    v6 = make_controller(f"policy:{V6}", model).policy
    shipped_cfg = dataclasses.replace(cfg, iterations=0, hidden=[256, 256])
    meta = train_bptt(shipped_cfg, tmp_path / "ft", model, progress=False, init_from=V6)
    layers = np.load(tmp_path / "ft" / RUN_LAYERS)
    shipped = v6.layers
    assert layers["W0"].shape[1] == shipped[0][0].shape[1] + 2 and not layers["W0"][:, -2:].any()
    np.testing.assert_allclose(layers["W0"][:, :-2], shipped[0][0], rtol=1e-6)
    assert meta["config"]["face_observation"] is True
    assert json.loads((tmp_path / "ft" / RUN_JSON).read_text())["observation"]["face_gap"] is True


def test_range_push_weight_costs_a_request_into_the_nearer_range_end_with_a_gradient_when_parked(model, tmp_path):
    """A parked joint gets no gradient from the depth cost (the clamp and the braking cut it), so the
    request toward its end costs depth × request/a_max: a push out of the end, or mid-range, costs
    nothing, and the cost reaches the request's gradient even at the clamp."""
    from boomd.kinematics import forward

    trainer = Trainer(tiny(range_push_weight=0.5, range_margin=0.05), model, tmp_path / "a")
    plain = Trainer(tiny(), model, tmp_path / "b")
    lo, hi = torch.tensor(model.q_min, dtype=torch.float64), torch.tensor(model.q_max, dtype=torch.float64)
    a_max = torch.tensor(model.a_max, dtype=torch.float64)
    mid = (lo + hi) / 2
    parked = mid.clone()
    parked[6] = lo[6]  # the roll at its lower end
    q = torch.stack([mid, parked, parked])
    request = torch.zeros_like(q)
    request[0, 6] = -a_max[6]     # mid-range: free
    request[1, 6] = -a_max[6]     # into the end at full rate: 0.5 × 1 × 1
    request[2, 6] = 0.5 * a_max[6]  # out of it: free
    request.requires_grad_(True)
    pose = forward(model, q, xp=torch)
    args = (pose, torch.full((3,), 100.0, dtype=torch.float64), torch.zeros_like(q), torch.zeros_like(q),
            pose.tip_mm + 100.0, pose.tip_mm[:, 0])
    extra = trainer.extra_cost(*args, q, request) - plain.extra_cost(*args, q, request)
    torch.testing.assert_close(extra.detach(), torch.tensor([0.0, 0.5, 0.0], dtype=torch.float64))
    extra.sum().backward()
    assert request.grad[1, 6] < 0.0 and request.grad[0].abs().sum() == 0.0  # d cost / d request: push less


def test_short_reach_fraction_draws_that_part_of_the_pool_at_the_near_face(model):
    """--short-reach-fraction: that share of the training targets has its face within the nearest 5 % of
    the face distances (the telescope and feed extension at their lower ends); 0 leaves the pool as it was."""
    from boomd.plans import FACE_DISTANCE_MM, sample_holes
    from learn.bptt import Rollouts

    lo, hi = FACE_DISTANCE_MM
    plain = Rollouts(model, tiny(rollouts=4), np.random.default_rng(3))
    expected = sample_holes(np.random.default_rng(3), 200)
    np.testing.assert_array_equal(plain.pool_collar.numpy(), np.array([h.collar_mm for h in expected]))
    short = Rollouts(model, tiny(rollouts=4, short_reach_fraction=0.25), np.random.default_rng(3))
    near = short.pool_collar[-50:, 0].numpy()
    assert near.min() >= lo - 1e-9 and near.max() <= lo + 0.05 * (hi - lo) + 1e-9
    assert (plain.pool_collar[:, 0].numpy() <= lo + 0.05 * (hi - lo)).mean() < 0.15


def test_time_weight_costs_the_slowest_joints_steps_to_the_goal_posture_nearest_the_start(model, tmp_path):
    """--time-weight: each rollout gets the reaching posture nearest its start (solved at reset, in
    steps of travel); the cost is the slowest joint's steps to go there (a soft max), so its gradient
    falls on the joint that limits the move, and none is left near the hole or where no goal was found."""
    from boomd.ik import residuals

    trainer = Trainer(tiny(time_weight=0.1, time_softness_steps=1.0, time_gate_mm=20.0), model, tmp_path / "a")
    r = trainer.roll
    assert r.goal_ok.all()
    for i in range(len(r.q)):
        ec, ep = residuals(model, r.goal[i].numpy(), r.collar[i].numpy(), r.toe[i].numpy())
        assert ec <= 10.0 and ep <= 10.0  # the goal reaches the rollout's own hole
    step = torch.tensor(model.a_max, dtype=torch.float64) * trainer.dt
    q = r.goal.clone()
    q[0, 2] -= 50 * step[2]  # the telescope 50 steps short, every other joint one step off
    q[0, [0, 1, 3, 4, 5, 6, 7]] += step[[0, 1, 3, 4, 5, 6, 7]]
    q.requires_grad_(True)
    far = torch.full((len(q),), 100.0, dtype=torch.float64)
    ttg = trainer.time_to_go(q, far, far)
    assert 50.0 <= float(ttg[0].detach()) <= 50.0 + 1e-6 + float(np.log(8))  # the soft max of 50 and seven 1s
    ttg[0].backward()
    grad = q.grad[0] * step  # per step of travel
    assert grad[2] < -0.99 and grad[[0, 1, 3, 4, 5, 6, 7]].abs().max() < 1e-6  # the telescope, toward its goal
    near = torch.full((len(q),), 5.0, dtype=torch.float64)  # collar + toe 10 mm: within the gate
    assert float(trainer.time_to_go(q, near, near).abs().max()) == 0.0
    r.goal_ok[1:] = False
    assert (trainer.time_to_go(q, far, far)[1:] == 0.0).all()


def test_time_per_move_divides_the_time_cost_by_the_moves_own_length(model, tmp_path):
    """--time-per-move: the fraction of the move still to go (at the start 1 for a move of 10 steps or
    more), so a short move's delay costs as much as a long one's."""
    from boomd import ik

    trainer = Trainer(tiny(time_weight=1.0, time_per_move=True, time_softness_steps=1e-3), model, tmp_path / "a")
    r = trainer.roll
    travel = (np.abs(r.goal.numpy() - r.q.numpy()) / ik.step_size(model)).max(-1)
    torch.testing.assert_close(r.goal_steps, torch.as_tensor(travel, dtype=torch.float64))
    far = torch.full((len(r.q),), 100.0, dtype=torch.float64)
    at_start = trainer.time_to_go(r.q, far, far)
    expected = torch.as_tensor(travel / np.maximum(travel, 10.0), dtype=torch.float64)
    torch.testing.assert_close(at_start, expected, atol=1e-2, rtol=0)


def test_time_goal_bound_takes_the_time_optimal_posture_no_longer_a_move_than_the_nearest(model, tmp_path):
    """--time-goal bound: the goal is boomd.bound's time-optimal posture from each start (within the 10 mm
    metric), seeded with the nearest one, so its move is never longer."""
    from boomd.bound import time_optimal
    from boomd.ik import residuals

    nearest = Trainer(tiny(rollouts=8, time_weight=1.0), model, tmp_path / "a").roll
    bound = Trainer(tiny(rollouts=8, time_weight=1.0, time_goal="bound"), model, tmp_path / "b").roll
    torch.testing.assert_close(bound.q, nearest.q)  # the same starts and holes (same seed)
    assert bound.goal_ok.all()
    assert (bound.goal_steps <= nearest.goal_steps + 1e-9).all() and (bound.goal_steps < nearest.goal_steps).any()
    i = 0
    ref = time_optimal(model, bound.collar[i].numpy(), bound.toe[i].numpy(), bound.q[i].numpy(),
                       known=nearest.goal[i].numpy()[None], tol_mm=10.0)
    assert float(bound.goal_steps[i]) == pytest.approx(ref.steps_real)
    ec, ep = residuals(model, bound.goal[i].numpy(), bound.collar[i].numpy(), bound.toe[i].numpy())
    assert ec <= 10.0 and ep <= 10.0


def test_time_every_joint_pulls_a_joint_that_does_not_limit_the_move(model, tmp_path):
    """--time-every-joint: the soft max leaves a joint that is not limiting without a gradient; the mean
    over joints gives each one its own pull toward the goal (w / 8 per step of travel)."""
    trainer = Trainer(tiny(time_weight=1.0, time_every_joint=0.5, time_softness_steps=1.0), model, tmp_path / "a")
    step = torch.tensor(model.a_max, dtype=torch.float64) * trainer.dt
    q = trainer.roll.goal.clone()
    q[0, 2] -= 50 * step[2]  # the telescope limits the move
    q[0, 7] += 10 * step[7]  # the feed extension 10 steps past its goal
    q.requires_grad_(True)
    far = torch.full((len(q),), 100.0, dtype=torch.float64)
    trainer.time_to_go(q, far, far)[0].backward()
    grad = q.grad[0] * step
    assert float(grad[7]) == pytest.approx(0.5 / 8, rel=1e-3)   # pulled back toward its goal
    assert float(grad[2]) == pytest.approx(-1.0 - 0.5 / 8, rel=1e-3)


def test_an_unknown_time_goal_is_refused_by_name(model, tmp_path):
    from boomd.errors import BoomdError

    with pytest.raises(BoomdError, match="time_goal 'fastest': choose nearest or bound"):
        Trainer(tiny(time_weight=1.0, time_goal="fastest"), model, tmp_path / "a")


def test_near_fraction_draws_the_next_hole_about_as_far_from_the_base_as_the_bit(model):
    """--near-fraction: a sequential restart so marked gets a pool hole whose collar's distance from the base
    is within near_radial_mm of the bit's (a short move for the revolute joints); 0 draws from the whole pool."""
    from boomd.kinematics import forward
    from learn.bptt import Rollouts

    def radial_gaps(near_fraction):
        cfg = tiny(rollouts=64, home_fraction=0.0, sequential_fraction=1.0, near_fraction=near_fraction,
                   near_radial_mm=100.0, target_pool=2000)
        roll = Rollouts(model, cfg, np.random.default_rng(5))
        roll.q[:] = torch.as_tensor(np.tile(model.home, (64, 1)))  # every rollout ended at home
        roll.reset(np.arange(64))
        tip = forward(model, roll.q, xp=torch).tip_mm
        gap = (roll.collar.norm(dim=1) - tip.norm(dim=1)).abs().numpy()
        apart = (roll.collar - tip).norm(dim=1).numpy()
        return gap, apart

    gap, apart = radial_gaps(1.0)
    assert gap.max() <= 100.0 + 1e-9 and apart.min() > 10.0
    plain, _ = radial_gaps(0.0)
    assert np.mean(plain <= 100.0) < 0.5  # without it most draws are further out or in


def test_replay_keeps_the_slowest_moves_and_restarts_on_them(model):
    """--replay-fraction: ended episodes enter the slow-move pool by steps to the 10 mm metric per step of
    their goal (never aligned counts as the horizon); a replaying restart takes its start posture and hole
    from the pool, and the move leaves the pool."""
    from learn.bptt import Rollouts

    cfg = tiny(rollouts=8, home_fraction=0.0, sequential_fraction=1.0, replay_fraction=1.0, replay_pool=3,
               time_weight=1.0, horizon=100)
    roll = Rollouts(model, cfg, np.random.default_rng(3))
    roll.goal_ok[:] = True
    roll.goal_steps[:] = torch.tensor([10.0, 10.0, 20.0, 40.0, 10.0, 10.0, 50.0, 10.0], dtype=torch.float64)
    roll.first_aligned[:] = [9, 29, 59, 19, -1, 14, 49, 11]  # steps 10, 30, 60, 20, never (100), 15, 50, 12
    roll.started[:] = True
    roll.started[7] = False  # a staggered first episode: its start is not a real one
    starts = roll.start_q.clone()
    holes = roll.collar.clone()
    roll.record_moves(np.arange(8))
    # ratios 1, 3, 3, 0.5, 10, 1.5, 1, (1.2 not counted): the three slowest are rollouts 4, 1 and 2
    assert sorted(roll.replay_ratio.tolist(), reverse=True) == [10.0, 3.0, 3.0]
    kept = {tuple(np.round(c.numpy(), 6)) for c in roll.replay_collar}
    assert kept == {tuple(np.round(holes[i].numpy(), 6)) for i in (4, 1, 2)}
    roll.reset(np.array([0, 5]))  # two replaying restarts take two of the three
    assert len(roll.replay_ratio) == 1
    for i in (0, 5):
        match = [j for j in (4, 1, 2) if torch.equal(roll.collar[i], holes[j])]
        assert match and torch.equal(roll.q[i], starts[match[0]]) and torch.equal(roll.start_q[i], starts[match[0]])


def test_replay_needs_the_time_goal(model, tmp_path):
    from boomd.errors import BoomdError

    with pytest.raises(BoomdError, match="replay_fraction needs the time cost's goal"):
        Trainer(tiny(replay_fraction=0.5), model, tmp_path)


def test_imitation_pulls_the_actor_toward_the_demonstrated_rates(model, tmp_path):
    """--imitate: the imitation term alone moves the actor's rates toward the demonstrations' on their
    own observations (a demonstration file in learn.face_bound's format)."""
    rng = np.random.default_rng(0)
    n = 64
    q = rng.uniform(model.q_min, model.q_max, (n, model.n_joints)) * 0.3
    from boomd.kinematics import forward

    tip = forward(model, q).tip_mm
    demos = {"q": q, "collar": tip + 500.0, "toe": tip + [1500.0, 500.0, 500.0], "face_x_mm": tip[:, 0] + 500.0,
             "previous": np.zeros((n, model.n_joints)), "rates": np.tile(0.5 * model.a_max, (n, 1))}
    path = tmp_path / "demos.npz"
    np.savez(path, **demos)
    trainer = Trainer(tiny(imitate=str(path), imitate_weight=1.0, imitate_batch=64, previous_command=True,
                           face_observation=True, lr=1e-2), model, tmp_path / "run")
    before = float(trainer.imitation_loss().detach())
    for _ in range(60):
        loss = trainer.imitation_loss()
        trainer.opt.zero_grad()
        loss.backward()
        trainer.opt.step()
    assert float(trainer.imitation_loss().detach()) < 0.1 * before
    row = trainer.train_step()
    assert row["imitation"] is not None and np.isfinite(row["loss"])


def test_align_weight_costs_a_step_outside_the_10mm_metric_and_almost_nothing_inside(model, tmp_path):
    """The larger error decides: a step with the collar at 2 mm and the toe at 30 mm is outside the
    metric and costs about align_weight; both at 2 mm costs almost nothing; the gradient pulls the
    larger error down."""
    trainer = Trainer(tiny(align_weight=30.0), model, tmp_path / "a")
    dc = torch.tensor([2.0, 2.0, 30.0], dtype=torch.float64, requires_grad=True)
    dp = torch.tensor([30.0, 2.0, 2.0], dtype=torch.float64)
    cost = 30.0 * trainer.align_cost(dc, dp)
    assert cost[0] > 29.9 and cost[2] > 29.9
    assert cost[1] < 0.05 * 30.0
    near = torch.tensor([8.0], dtype=torch.float64, requires_grad=True)
    (30.0 * trainer.align_cost(near, torch.tensor([1.0], dtype=torch.float64))).sum().backward()
    assert near.grad.item() > 1.0  # at 8 mm, a millimetre less is worth more than a step's paper cost


def test_align_weight_per_move_needs_the_time_cost(model, tmp_path):
    with pytest.raises(BoomdError, match="align_weight"):
        Trainer(tiny(align_weight=30.0, time_per_move=True), model, tmp_path / "a")


def test_align_weight_reaches_the_windows_cost(model, tmp_path):
    """The same rollouts and actor: the window's loss grows by the align cost (the booms start far
    outside the 10 mm metric, so every step of the window counts, the last one terminal_weight more)."""
    def window_loss(**kw):
        trainer = Trainer(tiny(**kw), model, tmp_path / str(len(kw)))
        r = trainer.roll
        return trainer._window(r.q, r.flow, r.prev_u, r.collar, r.toe, r.dr, r.gain, r.deadband, r.lag, r.dead,
                               r.engaged)[0].item()

    cfg = tiny()
    plain, aligned = window_loss(), window_loss(align_weight=30.0)
    assert aligned - plain == pytest.approx(30.0 * (cfg.window + cfg.terminal_weight) / cfg.window, rel=0.05)


def test_value_critic_learns_the_discounted_cost_to_go_and_warms_up_before_the_actor_moves(model, tmp_path):
    """With value_weight, the critic's error on its own targets falls during the warm-up while the actor is
    held; after the warm-up the actor learns; a checkpoint carries the critic, so a resume continues exactly."""
    torch.set_num_threads(1)
    cfg = tiny(iterations=40, value_weight=1.0, terminal_weight=0.0, value_warmup=20, value_steps=8,
               domain_randomization=True, time_weight=1.0, time_per_move=True)
    (tmp_path / "a").mkdir()
    trainer = Trainer(cfg, model, tmp_path / "a")
    frozen = [w.copy() for w, _ in trainer.actor.export_layers()]
    losses = [trainer.train_step()["critic_loss"] for _ in range(20)]
    for w, (w2, _) in zip(frozen, trainer.actor.export_layers()):
        np.testing.assert_array_equal(w, w2)  # the warm-up: the critic alone learns
    assert np.mean(losses[-5:]) < 0.5 * np.mean(losses[:3])
    trainer.save_checkpoint()
    rows = [trainer.train_step() for _ in range(5)]
    assert all(np.isfinite(r["loss"]) and r["critic_loss"] is not None for r in rows)
    assert any(not np.array_equal(w, w2) for w, (w2, _) in zip(frozen, trainer.actor.export_layers()))
    assert_resumes_exactly(trainer, cfg, model, tmp_path / "a" / "checkpoint.pt", tmp_path / "b", steps=5)


def test_value_weight_adds_the_critics_discounted_value_at_the_windows_end(model, tmp_path):
    """The same rollouts: the loss with the critic is the discounted window cost plus value_weight · γ^H ·
    V(end), which the trainer's own critic gives for the end state it returns."""
    cfg = tiny(value_weight=2.0, terminal_weight=0.0, value_gamma=0.9)
    trainer = Trainer(cfg, model, tmp_path)
    r = trainer.roll
    out = trainer._window(r.q, r.flow, r.prev_u, r.collar, r.toe, r.dr, r.gain, r.deadband, r.lag, r.dead, r.engaged)
    seen, costs, end, v_end = out[-1]
    dc, dp = out[4], out[5]
    assert seen.shape[:2] == costs.shape == (cfg.window, cfg.rollouts)
    discounted = sum(0.9 ** k * costs[k] for k in range(cfg.window))
    far = ((dc + dp).detach() > cfg.value_gate_mm).double()
    assert far.sum() > 0  # the booms start far from their holes
    expected = (discounted + 2.0 * 0.9 ** cfg.window * trainer.value(end).detach() * far).mean() / cfg.window
    assert out[0].item() == pytest.approx(expected.item(), rel=1e-9)
    # within the gate the value does not count
    gated = Trainer(tiny(value_weight=2.0, terminal_weight=0.0, value_gamma=0.9, value_gate_mm=1e9), model, tmp_path / "n")
    r = gated.roll
    loss = gated._window(r.q, r.flow, r.prev_u, r.collar, r.toe, r.dr, r.gain, r.deadband, r.lag, r.dead, r.engaged)[0]
    assert loss.item() == pytest.approx((discounted.mean() / cfg.window).item(), rel=1e-9)
    with pytest.raises(BoomdError, match="value_gamma"):
        Trainer(tiny(value_weight=1.0, value_gamma=1.0), model, tmp_path / "g")


def test_output_settings_train_behind_the_limit_layer_they_name(model, tmp_path):
    """`--set limits.slew=direction`: the trainer's limit layer is the packaged one with that change
    (the very `boomd.limits.bound` the daemon runs); a setting the daemon config lacks is refused."""
    from boomd.errors import ValidationError
    from boomd.limits import bound

    trainer = Trainer(tiny(output_settings=["limits.slew=direction"]), model, tmp_path / "d")
    assert trainer.limits.slew == "direction"
    assert Trainer(tiny(), model, tmp_path / "p").limits.slew == "per_joint"
    rated = torch.zeros(1, model.n_joints, dtype=torch.float64)
    rated[0, 0], rated[0, 2] = 0.2 * model.a_max[0], model.a_max[2]
    q = torch.as_tensor((model.q_min + model.q_max) / 2, dtype=torch.float64).unsqueeze(0)
    zero = torch.zeros_like(rated)
    sent = bound(trainer.limits, rated, q, zero, zero, xp=torch)[1]
    assert float(sent[0, 0] / sent[0, 2]) == pytest.approx(float(rated[0, 0] / rated[0, 2]))  # the asked direction
    with pytest.raises(ValidationError, match="limits.jerk"):
        Trainer(tiny(output_settings=["limits.jerk=1"]), model, tmp_path / "bad")


def test_limit_gradient_straight_through_reaches_a_request_the_slew_limit_cuts(model, tmp_path):
    """--limit-gradient straight-through: the rates sent are the limit layer's exactly (out of rest, the slew
    step, through the compensation's final bound as well), but the gradient reaches the whole request, where
    the exact gradient of a request the slew limit cuts is zero; an unknown value is refused by name."""
    q = torch.as_tensor((model.q_min + model.q_max) / 2, dtype=torch.float64).repeat(2, 1)
    zero = torch.zeros_like(q)
    through = torch.tensor([False, True])
    sent, grads = {}, {}
    for mode in ("exact", "straight-through"):
        trainer = Trainer(tiny(limit_gradient=mode, compensation=True), model, tmp_path / mode)
        request = torch.as_tensor(np.stack([model.a_max] * 2), dtype=torch.float64).requires_grad_(True)  # full rate, from rest
        u, _ = trainer.output_stage(request, q, zero, zero, torch.zeros_like(q, dtype=torch.long), through)
        (u * torch.arange(1.0, model.n_joints + 1, dtype=torch.float64)).sum().backward()
        sent[mode], grads[mode] = u.detach().numpy(), request.grad.numpy()
    np.testing.assert_array_equal(sent["exact"], sent["straight-through"])
    assert np.all(sent["exact"] < 0.5 * model.a_max)  # the slew step out of rest cut every joint
    assert not grads["exact"].any()
    weights = np.arange(1.0, model.n_joints + 1)
    np.testing.assert_allclose(grads["straight-through"][0], weights)
    slope = grads["straight-through"][1] / weights  # through the compensation: its inverse deadband's own slope
    assert np.all((slope > 0.9) & (slope <= 1.0))
    with pytest.raises(BoomdError, match="limit_gradient 'soft'"):
        Trainer(tiny(limit_gradient="soft"), model, tmp_path / "bad")


def test_tanh_gradient_floor_lets_a_saturated_output_hear_the_cost_and_leaves_the_actor_as_it_is(model, tmp_path):
    """--tanh-gradient-floor: the actor's outputs are tanh's exactly, the backward pass takes tanh's derivative
    at least the floor (a saturated output's gradient ~1e-9 of the cost's becomes the floor's share)."""
    exact = Trainer(tiny(), model, tmp_path / "e")
    floored = Trainer(tiny(tanh_gradient_floor=0.1), model, tmp_path / "f")
    floored.actor.load_state_dict(exact.actor.state_dict())
    obs = torch.zeros(2, exact.layout.dim)
    grads = []
    for trainer in (exact, floored):
        with torch.no_grad():  # one output far into saturation, one near zero
            trainer.actor.net[-1].bias.copy_(torch.tensor([10.0, 0.0] + [0.0] * (model.n_joints - 2)))
        a = trainer.actor(obs)
        assert torch.equal(a, torch.tanh(trainer.actor.net(obs)))
        a[0].sum().backward()
        grads.append(trainer.actor.net[-1].bias.grad.numpy().copy())  # ∂a/∂(the output's pre-activation)
    assert grads[0][0] < 1e-7 and grads[1][0] == pytest.approx(0.1)
    assert grads[1][1] == pytest.approx(grads[0][1]) and grads[0][1] > 0.9  # unsaturated: tanh's own derivative
    assert floored.actor.export_layers()[0][0].shape == exact.actor.export_layers()[0][0].shape


def extra_cost_at_home(trainer, model):
    """(cost(collar offset from the bit, seek's start x) → the trainer's extra cost with the boom at home and
    at rest, the bit's position): the face-side costs as a function of where the collar is."""
    from boomd.kinematics import Pose, forward

    q = torch.as_tensor(model.home, dtype=torch.float64).unsqueeze(0)
    pose = forward(model, q, xp=torch)
    tip = pose.tip_mm[0]
    u = torch.zeros(1, model.n_joints, dtype=torch.float64)

    def cost(collar_offset, start_x):
        collar = (tip + torch.tensor(collar_offset, dtype=torch.float64)).unsqueeze(0)
        dc = torch.linalg.norm(pose.tip_mm - collar, dim=-1)
        return float(trainer.extra_cost(Pose(pose.frames), dc, u, u, collar, torch.tensor([start_x], dtype=torch.float64)))

    return cost, tip


def test_funnel_costs_a_bit_nearer_the_face_than_the_cone_and_nothing_behind_it(model, tmp_path):
    """--funnel-weight: per mm by which the bit is nearer the collar's x than funnel_slope × its distance
    from the collar along the face (y, z); nothing on or behind that cone, nothing once at the collar."""
    trainer = Trainer(tiny(funnel_weight=2.0, funnel_slope=0.1, smooth_weight=0.0, face_weight=0.0), model, tmp_path / "f")
    cost, tip = extra_cost_at_home(trainer, model)

    # the collar 500 mm along the face and 20 mm in front of the bit: the cone wants 50 mm, 30 are missing
    assert cost([20.0, 500.0, 0.0], -1e9) == pytest.approx(2.0 * 30.0)
    assert cost([60.0, 0.0, 500.0], -1e9) == 0.0  # 60 mm behind the plane: on the safe side of the cone
    assert cost([0.0, 5.0, 0.0], -1e9) == 0.0  # within 10 mm of the collar: aligned, the cone no longer applies
    # the cone is the collar's, even where the seek began further out (an uneven face): 100 mm inside the collar's
    # x, 500 mm along the face, is 150 mm nearer than the cone's 50 mm behind
    assert cost([-100.0, 500.0, 0.0], float(tip[0]) + 300.0) == pytest.approx(2.0 * 150.0)


def test_face_margin_costs_the_bit_inside_a_tapered_margin_behind_the_seeks_plane(model, tmp_path):
    """--face-margin-weight: per mm by which the bit is nearer the seek's face plane than min(face_margin_mm,
    face_margin_slope × its distance from the collar along the face); the seek's plane, so a seek that began
    past the collar's x keeps its margin behind where it began; nothing once at the collar."""
    trainer = Trainer(tiny(face_margin_weight=3.0, face_margin_mm=25.0, face_margin_slope=0.1, smooth_weight=0.0,
                           face_weight=0.0), model, tmp_path / "m")
    cost, tip = extra_cost_at_home(trainer, model)

    # 2 m along the face and 10 mm behind the plane: the margin is its full 25 mm, 15 are missing
    assert cost([10.0, 2000.0, 0.0], -1e9) == pytest.approx(3.0 * 15.0)
    # 100 mm along the face: the margin tapers to 10 mm, which 10 mm behind the plane keeps
    assert cost([10.0, 0.0, 100.0], -1e9) == pytest.approx(0.0, abs=1e-9)
    assert cost([0.0, 5.0, 0.0], -1e9) == 0.0  # within 10 mm of the collar: aligned, no margin
    # the seek began 300 mm past the collar's x: the margin is behind that plane (the bit 300 mm inside the
    # collar's x, on its start plane, misses the whole 25 mm), not 325 mm behind the collar
    assert cost([-300.0, 2000.0, 0.0], float(tip[0])) == pytest.approx(3.0 * 25.0)


def test_keep_out_weight_costs_the_difference_from_the_daemons_keep_out_where_it_acts(model, tmp_path):
    """--keep-out-weight: per step, keep_out_weight × ‖(rates after the limit layer − the daemon's keep-out of
    them)/a_max‖², the keep-out the daemon's own (face_keep_out, enforce, the packaged config) on each rollout's
    posture, valve flow, last rates and seek's plane; nothing where it leaves the rates alone (out of its reach,
    behind the plane the seek began at, within keep_out_until_mm of the collar); the label carries no gradient."""
    from boomd.kinematics import Pose, forward, tip_x_jacobian_from_frames
    from boomd.limits import committed_travel, enforce, face_keep_out, keep_out_reach_mm

    trainer = Trainer(tiny(keep_out_weight=4.0), model, tmp_path / "k")
    limits, output = trainer.guard
    n = 4
    q = torch.as_tensor(np.stack([model.home] * n), dtype=torch.float64)
    pose = forward(model, q, xp=torch)
    tip = pose.tip_mm.detach()
    jx = tip_x_jacobian_from_frames(model, pose.frames[0].numpy())
    toward = np.sign(jx) * model.a_max  # each joint's direction toward the face, at a_max
    flow_n, prev_n = 0.12 * toward, 0.1 * toward  # moving toward it already: the coast counts (flow ≠ last rates)
    asked = 0.25 * toward  # within a slew step of the last rates
    sent = enforce(limits, asked, model.home, flow_n, prev_n).rates
    reach = float(keep_out_reach_mm(limits, jx, sent, committed_travel(limits, flow_n, prev_n)))
    # 0: the collar 1 m along the face, its x half the keep-out's reach ahead of the bit (the rates cut, not
    # stopped); 1: its x just beyond the reach; 2: on the bit's x, but the seek began 500 mm further out;
    # 3: on the bit's x, 5 mm from the collar
    collar = tip + torch.tensor([[0.5 * reach, 1000.0, 0.0], [reach + 0.5, 1000.0, 0.0], [0.0, 1000.0, 0.0],
                                 [0.0, 5.0, 0.0]], dtype=torch.float64)
    start_x = torch.tensor([-1e9, -1e9, float(tip[2, 0]) + 500.0, -1e9], dtype=torch.float64)
    flow = torch.as_tensor(np.stack([flow_n] * n), dtype=torch.float64)
    prev = torch.as_tensor(np.stack([prev_n] * n), dtype=torch.float64)
    request = torch.as_tensor(np.stack([asked] * n), dtype=torch.float64).requires_grad_(True)
    cost = trainer.keep_out_cost(q, pose, flow, prev, collar, start_x, request, trainer.limited(request, q, flow, prev))
    value = cost.detach().numpy()
    k = face_keep_out(limits, output, model, float(collar[0, 0]), Pose(pose.frames[0].detach().numpy()),
                      1000.0, -1e9, flow_n, prev_n)
    label = enforce(limits, asked, model.home, flow_n, prev_n, keep_out=k).rates
    assert value[0] == pytest.approx(4.0 * float(np.sum(((sent - label) / model.a_max) ** 2)), rel=1e-9)
    assert value[0] > 0.01
    assert np.abs(label).sum() > 0.1 * np.abs(sent).sum()  # cut, not stopped: the coast (flow, last rates) decides how far
    k_beyond = face_keep_out(limits, output, model, float(collar[1, 0]), Pose(pose.frames[1].detach().numpy()),
                             1000.0, -1e9, flow_n, prev_n)
    assert np.array_equal(enforce(limits, asked, model.home, flow_n, prev_n, keep_out=k_beyond).rates, sent)
    assert value[1] == 0.0 and value[2] == 0.0 and value[3] == 0.0
    cost.sum().backward()  # the gradient pulls the rates toward the label
    np.testing.assert_allclose(-request.grad[0].numpy() * model.a_max ** 2 / (2 * 4.0), label - sent, rtol=1e-9, atol=1e-12)
    assert not request.grad[1:].any()
    with pytest.raises(BoomdError, match="keep-out is off"):
        Trainer(tiny(keep_out_weight=1.0, output_settings=["output.keep_out=false"]), model, tmp_path / "off")
    with pytest.raises(BoomdError, match="no-limit-layer"):
        Trainer(tiny(keep_out_weight=1.0, limit_layer=False), model, tmp_path / "free")
    assert np.isfinite(trainer.train_step()["loss"])


def test_expert_costs_the_difference_from_resolved_rates_own_rates_inside_the_radius_only(model, tmp_path):
    """--expert resolved-rate: per step, expert_weight × ‖(request − resolved-rate's task rates)/a_max‖² where
    the collar is nearer than expert_radius_mm, and nothing further out; each rollout's label is resolved-rate's
    own command (null-space push off) for its own posture and hole, a joint at its stop included, and carries
    no gradient."""
    from boomd.controllers.resolved_rate import ResolvedRate
    from boomd.kinematics import forward
    from boomd.plans import Hole

    trainer = Trainer(tiny(expert="resolved-rate", expert_weight=3.0, expert_radius_mm=300.0), model, tmp_path / "e")
    parked = model.home.copy()
    parked[2] = model.q_min[2]  # the telescope at its stop: resolved-rate drops it and resolves again
    postures = np.stack([model.home, parked, 0.5 * (model.home + model.q_max)])
    q = torch.as_tensor(postures, dtype=torch.float64)
    pose = forward(model, q, xp=torch)
    tip = pose.tip_mm.detach()
    collar = tip + torch.tensor([[100.0, 50.0, 0.0], [-150.0, 0.0, 120.0], [100.0, 400.0, 0.0]], dtype=torch.float64)
    toe = collar + torch.tensor([[1500.0, 0.0, 100.0], [2500.0, 300.0, 0.0], [1500.0, 0.0, 0.0]], dtype=torch.float64)
    request = torch.zeros(3, model.n_joints, dtype=torch.float64, requires_grad=True)
    cost = trainer.expert_cost(q, pose, collar, toe, request)
    value = cost.detach().numpy()
    expert = ResolvedRate(model, limit_gain=0.0)
    wanted = [expert.command(postures[i], Hole(f"H{i}", collar[i].numpy(), toe[i].numpy())) / model.a_max for i in range(3)]
    for i in (0, 1):  # inside the radius, each with its own posture, hole and length
        assert value[i] == pytest.approx(3.0 * float(np.sum(wanted[i] ** 2)), rel=1e-9)
        assert value[i] > 0.1
    assert wanted[1][2] == 0.0  # the parked telescope would be asked further in: dropped, the rest resolved again
    assert value[2] == 0.0  # 400 mm from its collar: outside
    cost.sum().backward()  # the gradient reaches the request and pulls it toward the expert's rates
    for i in (0, 1):
        assert np.allclose(-request.grad[i].numpy() * model.a_max, 2 * 3.0 * wanted[i], rtol=1e-9)
    assert not request.grad[2].any()
    with pytest.raises(BoomdError, match="expert 'nope'"):
        Trainer(tiny(expert="nope", expert_weight=1.0), model, tmp_path / "bad")
    row = trainer.train_step()
    assert np.isfinite(row["loss"])
