import numpy as np
import pytest

from boomd.kinematics import forward
from tests.conftest import random_postures

mujoco = pytest.importorskip("mujoco")
from sim_bridge.mjcf import build_mjcf, joint_scale  # noqa: E402
from sim_bridge.mujoco_boom import MujocoBoom  # noqa: E402


def test_drill_end_site_matches_dh_at_random_postures(model, rng):
    boom = MujocoBoom(model)
    for q in random_postures(model, rng, 150):
        boom.set_posture(q)
        tip, direction = boom.drill_end_mm()
        pose = forward(model, q)
        np.testing.assert_allclose(tip, pose.tip_mm, atol=1e-6)
        np.testing.assert_allclose(direction, pose.direction, atol=1e-9)


def test_joints_and_ranges_come_from_the_model(model):
    boom = MujocoBoom(model)
    mj = boom.mj
    assert mj.njnt == 8
    for j, name in enumerate(model.joint_names):
        joint = mj.joint(name)
        expected_type = mujoco.mjtJoint.mjJNT_SLIDE if model.prismatic[j] else mujoco.mjtJoint.mjJNT_HINGE
        assert joint.type[0] == expected_type
        np.testing.assert_allclose(joint.range, [model.q_min[j] * joint_scale(model)[j], model.q_max[j] * joint_scale(model)[j]])
    assert "drill_end" in build_mjcf(model)


def test_rates_are_followed_under_gravity(model):
    boom = MujocoBoom(model)
    boom.reset(model.home)
    rates = 0.5 * model.a_max * np.array([1, 1, 1, -1, 1, 1, 1, 1])
    for _ in range(30):
        q = boom.step(rates)
    expected = rates * 3.0
    # The servos follow within a few per cent against gravity.
    np.testing.assert_allclose(q, expected, rtol=0.05, atol=1e-3)


def test_end_stops_hold(model):
    boom = MujocoBoom(model)
    boom.reset(model.home)
    for _ in range(150):
        q = boom.step(-model.a_max)
    at_stop = np.array([0, 1, 2, 4, 5, 7])  # joints that reach their lower stop within 15 s
    np.testing.assert_allclose(q[at_stop], model.q_min[at_stop], atol=0.1)
    assert np.all(q[at_stop] >= model.q_min[at_stop] - np.where(model.prismatic[at_stop], 0.1, 1e-4))
