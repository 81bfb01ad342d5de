import json
import math
import subprocess
import sys

import numpy as np
import pytest

from boomd.cli import main
from boomd.kinematics import forward, jacobian
from tests.conftest import random_postures

# An independent DH implementation: the SPEC §1 table typed in again, one matrix at a time.
R = math.pi / 2
SPEC_TABLE = [  # (revolute?, theta offset, d offset, a, alpha)
    (True, 0, 0, 250, R), (True, R, 0, 0, R), (False, 0, 3600, 0, 0), (True, R, 400, 0, R),
    (True, R, 0, 250, R), (True, R, 0, 0, R), (True, 0, 0, 300, 0), (False, 0, 2000, 0, 0),
]


def reference_fk(q):
    m = np.eye(4)
    for (rev, th0, d0, a, al), qi in zip(SPEC_TABLE, q):
        th, d = (th0 + qi, d0) if rev else (th0, d0 + qi)
        rz = np.array([[math.cos(th), -math.sin(th), 0, 0], [math.sin(th), math.cos(th), 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]])
        tz = np.eye(4)
        tz[2, 3] = d
        tx = np.eye(4)
        tx[0, 3] = a
        rx = np.array([[1, 0, 0, 0], [0, math.cos(al), -math.sin(al), 0], [0, math.sin(al), math.cos(al), 0], [0, 0, 0, 1]])
        m = m @ rz @ tz @ tx @ rx
    return m


def test_spec_test_vectors(model):
    home = forward(model, np.zeros(8))
    np.testing.assert_allclose(home.tip_mm, [6500, 0, 300], atol=1e-6)
    np.testing.assert_allclose(home.direction, [1, 0, 0], atol=1e-12)
    q = np.array([0, math.radians(15.5), 231.8, 0, 0, math.radians(-15.5), 0, 231.8])
    pose = forward(model, q)
    np.testing.assert_allclose(pose.tip_mm, [6800.6, 0, 1497.7], atol=0.05)
    np.testing.assert_allclose(pose.direction, [1, 0, 0], atol=1e-12)


def test_fk_matches_independent_dh_at_random_postures(model, rng):
    qs = random_postures(model, rng, 200)
    batch = forward(model, qs)
    for q, tip, direction in zip(qs, batch.tip_mm, batch.direction):
        ref = reference_fk(q)
        np.testing.assert_allclose(tip, ref[:3, 3], atol=1e-6)
        np.testing.assert_allclose(direction, ref[:3, 2], atol=1e-12)
    single = forward(model, qs[7])
    np.testing.assert_allclose(single.tip_mm, batch.tip_mm[7], atol=1e-9)


def test_joint_origins_and_preview_point(model, rng):
    q = random_postures(model, rng, 1)[0]
    pose = forward(model, q)
    assert pose.joint_origins_mm.shape == (8, 3)
    np.testing.assert_allclose(pose.joint_origins_mm[-1], pose.tip_mm)
    np.testing.assert_allclose(pose.preview_point_mm(3000.0), pose.tip_mm + 3000.0 * pose.direction)
    # Frame 1's origin sits a1 = 250 mm from the pivot, in the horizontal plane.
    assert np.linalg.norm(pose.joint_origins_mm[0]) == pytest.approx(250.0)
    assert pose.joint_origins_mm[0][2] == pytest.approx(0.0, abs=1e-9)


def test_jacobian_matches_finite_differences(model, rng):
    for q in random_postures(model, rng, 20):
        length = rng.uniform(1000, 5000)

        def task(x):
            p = forward(model, x)
            return np.concatenate([p.tip_mm, p.preview_point_mm(length)])
        h = np.where(model.prismatic, 1e-4, 1e-7)
        numeric = np.stack([(task(q + h[j] * np.eye(8)[j]) - task(q - h[j] * np.eye(8)[j])) / (2 * h[j]) for j in range(8)], 1)
        analytic = jacobian(model, q, length)
        np.testing.assert_allclose(analytic, numeric, rtol=1e-6, atol=1e-4)


def test_batched_jacobian_shape(model, rng):
    qs = random_postures(model, rng, 5)
    jac = jacobian(model, qs, np.full(5, 3000.0))
    assert jac.shape == (5, 6, 8)
    np.testing.assert_allclose(jac[2], jacobian(model, qs[2], 3000.0))


def test_fk_cli_json_exact_keys(capsys):
    assert main(["fk", "0", "15.5", "231.8", "0", "0", "-15.5", "0", "231.8", "--deg", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert set(out) == {"tip_mm", "direction"}
    np.testing.assert_allclose(out["tip_mm"], [6800.6, 0, 1497.7], atol=0.05)
    np.testing.assert_allclose(out["direction"], [1, 0, 0], atol=1e-9)


def test_fk_cli_radians_by_default(capsys, model, rng):
    q = random_postures(model, rng, 1)[0]
    assert main(["fk", *(str(float(x)) for x in q), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    np.testing.assert_allclose(out["tip_mm"], reference_fk(q)[:3, 3], atol=1e-6)


@pytest.mark.parametrize("args, joint", [
    (["0", "60", "0", "0", "0", "0", "0", "0", "--deg"], "joint 2 (boom_lift)"),
    (["0", "0", "1300", "0", "0", "0", "0", "0"], "joint 3 (boom_telescope)"),
    (["0", "0", "0", "0", "0", "0", "0", "-1"], "joint 8 (feed_extension)"),
    (["0", "0", "0"], "joint 4 (boom_rotation)"),
    (["0", "0", "0", "x", "0", "0", "0", "0"], "joint 4 (boom_rotation)"),
])
def test_fk_cli_refuses_bad_values_naming_the_joint(args, joint):
    proc = subprocess.run([sys.executable, "-m", "boomd", "fk", *args], capture_output=True, text=True)
    assert proc.returncode != 0
    assert joint in proc.stderr
