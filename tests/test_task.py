import math

import numpy as np
import pytest

from boomd.kinematics import forward
from boomd.plans import Hole
from boomd.task import (KinematicBoom, ObservationLayout, REPRESENTATIONS, episode_metrics, hole_errors, paper_reward,
                        steps_to_align)

# At home the bit is at (6500, 0, 300) pointing +x.
HOLE = Hole("H1", np.array([6800.0, 100.0, 300.0]), np.array([9800.0, 100.0, 700.0]))


def test_errors_at_home_by_hand(model):
    err = hole_errors(forward(model, model.home), HOLE.collar_mm, HOLE.toe_mm)
    length = math.hypot(3000.0, 400.0)
    np.testing.assert_allclose(err.current_mm, [-300.0, -100.0, 0.0], atol=1e-9)
    np.testing.assert_allclose(err.preview_mm, [6500.0 + length - 9800.0, -100.0, -400.0], atol=1e-9)
    np.testing.assert_allclose(err.angle, [1 - 3000.0 / length, 0.0, -400.0 / length], atol=1e-12)


def test_paper_reward_by_hand(model):
    err = hole_errors(forward(model, model.home), HOLE.collar_mm, HOLE.toe_mm)
    rates = np.array([0.08, 0, 20.0, 0, 0, 0, 0, 0])
    expected = -3 * math.hypot(300, 100) / 1000 - 3 * np.linalg.norm(err.preview_mm) / 1000 - 0.005 * math.hypot(0.08, 20.0)
    assert paper_reward(err.current_mm, err.preview_mm, rates) == pytest.approx(expected, rel=1e-12)


def test_dh_preview_observation_by_hand(model):
    obs = ObservationLayout("dh-preview", "paper").build(model, model.home, HOLE.collar_mm, HOLE.toe_mm)
    # Joint part: q scaled to [-1, 1] over its range. Home q = 0.
    expected_joints = [(0 - (lo + hi) / 2) / ((hi - lo) / 2) for lo, hi in zip(model.q_min, model.q_max)]
    np.testing.assert_allclose(obs[:8], expected_joints)
    assert obs[2] == pytest.approx(-1.0)  # the telescope's range starts at 0
    np.testing.assert_allclose(obs[8:11], [-0.3, -0.1, 0.0], atol=1e-12)
    length = math.hypot(3000.0, 400.0)
    np.testing.assert_allclose(obs[11:14], [(6500.0 + length - 9800.0) / 1000, -0.1, -0.4], atol=1e-12)


def test_precision_scaling_adds_clipped_gains(model):
    layout = ObservationLayout("dh-preview", "precision")
    obs = layout.build(model, model.home, HOLE.collar_mm, HOLE.toe_mm)
    assert obs.shape == (layout.dim,) == (26,)
    np.testing.assert_allclose(obs[14:20], np.clip(100 * obs[8:14], -1, 1))
    np.testing.assert_allclose(obs[20:26], np.clip(1000 * obs[8:14], -1, 1))
    near = Hole("near", np.array([6500.0, 0.0, 300.4]), np.array([9500.0, 0.0, 300.0]))
    obs = layout.build(model, model.home, near.collar_mm, near.toe_mm)
    assert obs[10] == pytest.approx(-0.0004)
    assert obs[22] == pytest.approx(-0.4)  # 0.4 mm is plainly visible at the mm gain


def test_centimetre_scaling_keeps_the_cm_gain_and_drops_the_mm_one(model):
    layout = ObservationLayout("dh-preview", "centimetre")
    near = Hole("near", np.array([6500.0, 0.0, 300.4]), np.array([9500.0, 0.0, 300.0]))
    obs = layout.build(model, model.home, near.collar_mm, near.toe_mm)
    assert obs.shape == (layout.dim,) == (26,) and len(layout.names()) == 26
    assert layout.names()[14].startswith("clip10_") and layout.names()[20].startswith("clip100_")
    np.testing.assert_allclose(obs[14:20], np.clip(10 * obs[8:14], -1, 1))
    np.testing.assert_allclose(obs[20:26], np.clip(100 * obs[8:14], -1, 1))
    assert obs[22] == pytest.approx(-0.04)  # 0.4 mm: a tenth of what the precision scaling's mm gain shows
    assert ObservationLayout.from_dict(layout.to_dict()) == layout
    coarse = ObservationLayout("dh-preview", "coarse").build(model, model.home, near.collar_mm, near.toe_mm)
    np.testing.assert_allclose(coarse[14:26], np.clip(np.concatenate([3 * obs[8:14], 30 * obs[8:14]]), -1, 1))


def test_nonpreview_and_cartesian_layouts(model, rng):
    q = rng.uniform(model.q_min, model.q_max)
    pose = forward(model, q)
    for name in REPRESENTATIONS:
        layout = ObservationLayout(name, "paper")
        obs = layout.build(model, q, HOLE.collar_mm, HOLE.toe_mm)
        assert obs.shape == (layout.dim,) and len(layout.names()) == layout.dim
    cart = ObservationLayout("cart-nonpreview", "paper").build(model, q, HOLE.collar_mm, HOLE.toe_mm)
    np.testing.assert_allclose(cart[:24].reshape(8, 3), pose.joint_origins_mm / 5000.0)
    err = hole_errors(pose, HOLE.collar_mm, HOLE.toe_mm)
    np.testing.assert_allclose(cart[27:30], err.angle)
    assert ObservationLayout.from_dict(ObservationLayout("cart-preview").to_dict()) == ObservationLayout("cart-preview")


def test_batched_observation_equals_single(model, rng):
    qs = rng.uniform(model.q_min, model.q_max, (6, 8))
    layout = ObservationLayout()
    batch = layout.build(model, qs, np.tile(HOLE.collar_mm, (6, 1)), np.tile(HOLE.toe_mm, (6, 1)))
    np.testing.assert_allclose(batch[3], layout.build(model, qs[3], HOLE.collar_mm, HOLE.toe_mm))


def test_kinematic_transition_clips_to_range(model):
    boom = KinematicBoom(model)
    boom.reset(model.home)
    q = boom.step(np.array([0.08, -0.08, 20, 0, 0, 0, 0, -20]))
    np.testing.assert_allclose(q, [0.008, -0.008, 2.0, 0, 0, 0, 0, 0])


def test_steps_to_align_and_moving_steps():
    current = np.array([50, 20, 9, 12, 8, 5, 5, 5.0])
    preview = np.array([50, 20, 9, 9, 9, 9, 9, 9.0])
    assert steps_to_align(current, preview, 10.0) == 5  # after step 5 it stays inside
    assert steps_to_align(current, preview, 4.0) is None
    rates = np.zeros((8, 8))
    a_max = np.full(8, 1.0)
    rates[:3, 0] = 0.5
    rates[:6, 1] = 0.02  # above 1 %
    rates[:, 2] = 0.005  # below 1 %: not moving
    m = episode_metrics(current, preview, rates, a_max)
    assert m.moving_steps_integrated == 6 and m.moving_steps_hierarchical == 9
    assert m.steps_to_align == 5 and m.aligned
