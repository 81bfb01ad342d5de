"""Plans in the tunnel's frame: moved to the boom base by the daemon config's rig_pose, then
validated as a boom-base plan (lengths, reach), every message naming the hole."""

import numpy as np
import pytest
import yaml

from boomd.cli import main
from boomd.config import parse_config, resolve
from boomd.errors import ValidationError
from boomd.plans import RIG_POSE_KEYS, RigPose, load_plan, parse_plan
from daemon_harness import config_dict

POSE = RigPose(x_mm=125_000.0, y_mm=-3_200.0, z_mm=450.0, yaw_deg=12.5, pitch_deg=1.2, roll_deg=-0.8)


def pose_dict(pose: RigPose) -> dict:
    return {k: getattr(pose, k) for k in RIG_POSE_KEYS}


def tunnel_plan(plan, pose: RigPose) -> dict:
    """The boom-base plan `plan` written in tunnel coordinates for a rig at `pose`."""
    holes = [{"id": h.id, "kind": h.kind, "collar_mm": pose.to_tunnel(h.collar_mm).tolist(),
              "toe_mm": pose.to_tunnel(h.toe_mm).tolist()} for h in plan.holes]
    return {"name": plan.name, "frame": "tunnel", "units": "mm", "holes": holes}


@pytest.fixture(scope="module")
def base_plan(model):
    return load_plan(None, model)


def assert_same_plan(got, want):
    assert [h.id for h in got.holes] == [h.id for h in want.holes]
    assert [h.kind for h in got.holes] == [h.kind for h in want.holes]
    for g, w in zip(got.holes, want.holes):
        np.testing.assert_allclose(g.collar_mm, w.collar_mm, atol=1e-6)
        np.testing.assert_allclose(g.toe_mm, w.toe_mm, atol=1e-6)


def test_a_tunnel_frame_plan_is_the_boom_base_plan_it_came_from(model, base_plan):
    moved = parse_plan(tunnel_plan(base_plan, POSE), "tunnel.yaml", model, POSE)
    assert_same_plan(moved, base_plan)
    assert not np.allclose(tunnel_plan(base_plan, POSE)["holes"][0]["collar_mm"], base_plan.holes[0].collar_mm)


def test_through_the_daemon_config(model, base_plan, tmp_path):
    plan_path = tmp_path / "tunnel.yaml"
    plan_path.write_text(yaml.safe_dump(tunnel_plan(base_plan, POSE)))
    data = config_dict(plan=str(plan_path), controller="resolved-rate")
    data["rig_pose"] = pose_dict(POSE)
    config = parse_config(data, "rig.yaml", tmp_path)
    assert config.rig_pose == POSE
    assert_same_plan(resolve(config).plan, base_plan)
    cfg_path = tmp_path / "boomd.yaml"
    cfg_path.write_text(yaml.safe_dump(data))
    assert main(["plan", "check", str(plan_path), "--config", str(cfg_path)]) == 0


def test_the_rotation_convention():
    yawed = RigPose(x_mm=10.0, yaw_deg=90.0)
    np.testing.assert_allclose(yawed.to_tunnel([1000.0, 0.0, 0.0]), [10.0, 1000.0, 0.0], atol=1e-9)
    pitched = RigPose(pitch_deg=90.0)  # right-handed about y: the face direction tips down
    np.testing.assert_allclose(pitched.to_tunnel([1000.0, 0.0, 0.0]), [0.0, 0.0, -1000.0], atol=1e-9)
    rolled = RigPose(roll_deg=90.0)
    np.testing.assert_allclose(rolled.to_tunnel([0.0, 1000.0, 0.0]), [0.0, 0.0, 1000.0], atol=1e-9)
    np.testing.assert_allclose(POSE.to_base(POSE.to_tunnel([1.0, 2.0, 3.0])), [1.0, 2.0, 3.0], atol=1e-9)


def test_a_tunnel_frame_plan_without_the_rigs_pose_is_refused(model, base_plan):
    with pytest.raises(ValidationError) as err:
        parse_plan(tunnel_plan(base_plan, POSE), "tunnel.yaml", model)
    assert "tunnel.yaml: frame" in str(err.value) and "rig_pose" in str(err.value)


def test_reach_is_checked_after_the_transform_naming_the_hole(model, base_plan):
    """The same tunnel coordinates with the rig parked 3 m further back: C01 is out of reach."""
    back = RigPose(**{**pose_dict(POSE), "x_mm": POSE.x_mm - 3000.0})
    with pytest.raises(ValidationError) as err:
        parse_plan(tunnel_plan(base_plan, POSE), "tunnel.yaml", model, back)
    text = str(err.value)
    assert "hole C01" in text and "outside the boom's reach (tunnel frame" in text and "x_mm 122000" in text


@pytest.mark.parametrize("change, where, what", [
    (lambda p: p.pop("roll_deg"), "rig_pose.roll_deg", "missing key"),
    (lambda p: p.update(heading_deg=3.0), "rig_pose.heading_deg", "unknown key"),
    (lambda p: p.update(pitch_deg=95.0), "rig_pose.pitch_deg", "above the maximum 90"),
    (lambda p: p.update(x_mm="far"), "rig_pose.x_mm", "expected a number"),
])
def test_a_bad_rig_pose_is_refused_by_key(change, where, what):
    pose = pose_dict(POSE)
    change(pose)
    data = config_dict()
    data["rig_pose"] = pose
    with pytest.raises(ValidationError) as err:
        parse_config(data, "rig.yaml")
    assert f"rig.yaml: {where}" in str(err.value) and what in str(err.value)


def test_the_packaged_config_has_no_rig_pose(tmp_path):
    from boomd.config import load_config

    assert load_config().rig_pose is None
