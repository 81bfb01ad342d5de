"""A rig's calibrated boom (small DH offsets on the packaged structure): the shipped policy runs on
it, the kinematics use the offsets, offsets beyond the tolerances are refused by key and value,
and `boomd policy check` says whether the daemon with a config would run a policy file."""

import copy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from boomd.cli import main
from boomd.controllers import make_controller
from boomd.errors import ValidationError
from boomd.kinematics import forward
from boomd.model import CALIBRATION_TOLERANCE, default_model_path, parse_model

ROOT = Path(__file__).resolve().parent.parent
CALIBRATED = ROOT / "results" / "hil" / "calibrated" / "boom-calibrated.yaml"


@pytest.fixture
def raw():
    return yaml.safe_load(default_model_path().read_text())


def calibrated(raw, **offsets):
    """The packaged boom with calibration offsets {joint: {DH key: offset}}."""
    data = copy.deepcopy(raw)
    data["calibration"] = {"joints": offsets}
    return data


def test_calibration_keeps_the_structure_and_moves_the_kinematics(raw, model):
    cal = parse_model(calibrated(raw, boom_swing={"theta_offset_deg": 0.4, "a_mm": 15.0},
                                 boom_telescope={"d_offset_mm": -18.0}))
    assert cal.fingerprint == model.fingerprint
    assert cal.geometry_fingerprint != model.geometry_fingerprint
    assert cal.a_mm[0] == pytest.approx(model.a_mm[0] + 15.0)
    assert cal.d_offset_mm[2] == pytest.approx(model.d_offset_mm[2] - 18.0)
    assert cal.theta_offset[0] == pytest.approx(model.theta_offset[0] + np.deg2rad(0.4))
    moved = np.linalg.norm(forward(cal, model.home).tip_mm - forward(model, model.home).tip_mm)
    assert 10.0 < moved < 100.0
    assert cal.calibrated and not model.calibrated


def test_uncalibrated_fingerprints_are_the_old_full_model_one(raw, model):
    """Policy files exported before the split store the full-model fingerprint of the uncalibrated
    boom; for that boom the structure and geometry fingerprints are that value."""
    assert model.fingerprint == model.geometry_fingerprint
    zero = parse_model(calibrated(raw, boom_lift={"alpha_deg": 0.0}))
    assert zero.fingerprint == zero.geometry_fingerprint == model.fingerprint
    shipped = make_controller("policy:default", model)
    assert shipped.policy.metadata["boom_fingerprint"] == model.geometry_fingerprint


def test_the_shipped_policy_runs_on_the_committed_calibrated_boom(model):
    from boomd.model import load_model

    cal = load_model(CALIBRATED)
    assert cal.calibrated and cal.fingerprint == model.fingerprint
    controller = make_controller("policy:default", cal)
    assert controller.model is cal


@pytest.mark.parametrize("key", sorted(CALIBRATION_TOLERANCE))
def test_an_offset_beyond_its_tolerance_is_refused_naming_key_and_value(raw, key):
    too_far = CALIBRATION_TOLERANCE[key] * 1.5
    parse_model(calibrated(raw, feed_swing={key: CALIBRATION_TOLERANCE[key]}), "rig.yaml")  # at the tolerance: fine
    with pytest.raises(ValidationError) as err:
        parse_model(calibrated(raw, feed_swing={key: -too_far}), "rig.yaml")
    text = str(err.value)
    assert f"rig.yaml: calibration.joints.feed_swing.{key}" in text
    assert f"{-too_far:g}" in text and f"±{CALIBRATION_TOLERANCE[key]:g}" in text


@pytest.mark.parametrize("offsets, where, what", [
    ({"boom_swivel": {"a_mm": 1.0}}, "calibration.joints.boom_swivel", "no joint of that name"),
    ({"boom_swing": {"range": 1.0}}, "calibration.joints.boom_swing.range", "unknown key"),
    ({"boom_swing": {"a_mm": "5 mm"}}, "calibration.joints.boom_swing.a_mm", "expected a number"),
])
def test_bad_calibration_entries_are_refused(raw, offsets, where, what):
    with pytest.raises(ValidationError) as err:
        parse_model(calibrated(raw, **offsets), "rig.yaml")
    assert where in str(err.value) and what in str(err.value)


def write_config(tmp_path, **changes) -> Path:
    """The packaged daemon config with `changes` ({"model": …, "timing.rate_hz": …})."""
    from boomd.config import default_config_path

    data = yaml.safe_load(default_config_path().read_text())
    for dotted, value in changes.items():
        *heads, last = dotted.split(".")
        node = data
        for head in heads:
            node = node[head]
        node[last] = value
    path = tmp_path / "boomd.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def test_policy_check_accepts_the_shipped_policy_on_a_calibrated_rig(tmp_path, capsys):
    config = write_config(tmp_path, model=str(CALIBRATED))
    assert main(["policy", "check", "default", "--config", str(config)]) == 0
    out = capsys.readouterr().out
    assert "ok" in out and "calibrated: " in out and "10 Hz" in out


def test_policy_check_refuses_another_rate_and_another_boom(tmp_path, raw, capsys):
    config = write_config(tmp_path, **{"timing.rate_hz": 20.0})
    assert main(["policy", "check", "default", "--config", str(config)]) == 2
    assert "control rate" in capsys.readouterr().err
    other = copy.deepcopy(raw)
    other["joints"][0]["range"] = [-30, 40]  # another structure
    boom = tmp_path / "other-boom.yaml"
    boom.write_text(yaml.safe_dump(other))
    config = write_config(tmp_path, model=str(boom))
    assert main(["policy", "check", "default", "--config", str(config)]) == 2
    assert "boom fingerprint" in capsys.readouterr().err


def test_policy_check_is_a_command_line(tmp_path):
    """As an operator runs it: its own process, one error line and exit 2 on refusal."""
    config = write_config(tmp_path, **{"timing.rate_hz": 5.0})
    out = subprocess.run([sys.executable, "-m", "boomd", "policy", "check", "default", "--config", str(config)],
                         capture_output=True, text=True, cwd=ROOT)
    assert out.returncode == 2 and len(out.stderr.strip().splitlines()) == 1 and "5 Hz" in out.stderr
