"""The precision rule and what feeds it: the daemon's ALIGNED at sub-millimetre tolerances, a
hole that cannot reach them ends with its reason, the policy runs at the rate it was trained at,
and a HIL session warns when the daemon assumes a gentler valve than the bridge simulates."""

import math

import pytest
import yaml

from boomd.can import OperatorCommand
from boomd.config import load_config
from boomd.errors import ValidationError
from daemon_harness import Rig, config_dict


def test_aligned_means_within_the_precision_tolerances(tmp_path, model):
    rig = Rig(tmp_path, model, alignment={"precision_collar_mm": 0.3, "precision_toe_mm": 0.3}).open()
    try:
        rig.until("IDLE", 5)
        rig.operator(OperatorCommand.SEEK, 0)
        rig.until("ALIGNED", 400)
        rec = rig.daemon.last_record
        assert math.dist(rec["delta_current_mm"], [0, 0, 0]) <= 0.3
        assert math.dist(rec["delta_preview_mm"], [0, 0, 0]) <= 0.3
    finally:
        rig.close()


def test_a_hole_that_cannot_reach_precision_ends_with_its_reason(tmp_path, model):
    # 1 µm is below one encoder count at the bit: no controller gets there.
    rig = Rig(tmp_path, model, alignment={"precision_collar_mm": 0.01, "precision_toe_mm": 0.01, "time_limit_s": 4.0})
    rig.open()
    try:
        rig.until("IDLE", 5)
        rig.operator(OperatorCommand.SEEK, 0)
        rig.cycle(3)
        assert rig.daemon.state.name == "SEEKING"
        cycles = rig.until("IDLE", 60)
        assert 30 <= cycles <= 45  # the 4 s limit, at 10 Hz
        ended = [text for _, text in rig.daemon._events if "precision not reached" in text]
        assert ended, rig.daemon._events
        assert "collar" in ended[-1] and "toe" in ended[-1] and "joints asked to move" in ended[-1]
        assert rig.daemon.hole_index == 0  # the panel sees which hole ended
    finally:
        rig.close()


def test_a_policy_is_refused_at_another_control_rate(tmp_path):
    path = tmp_path / "boomd.yaml"
    path.write_text(yaml.safe_dump(config_dict(controller="policy:policies/alt/bptt-dh-preview-v1.npz",
                                               timing={"rate_hz": 20.0})))
    from boomd.config import resolve

    cfg = load_config(path)
    cfg.base_dir = __import__("pathlib").Path.cwd()
    with pytest.raises(ValidationError, match=r"trained at 10 Hz but timing.rate_hz is 20 Hz"):
        resolve(cfg)
    path.write_text(yaml.safe_dump(config_dict(controller="policy:policies/alt/bptt-dh-preview-v1.npz")))
    resolve(load_config(path))  # at 10 Hz it loads


def test_controllers_step_at_the_configured_rate(tmp_path):
    from boomd.config import resolve

    path = tmp_path / "boomd.yaml"
    path.write_text(yaml.safe_dump(config_dict(controller="resolved-rate", timing={"rate_hz": 20.0})))
    assert resolve(load_config(path)).controller.dt == pytest.approx(0.05)


def test_release_above_engage_is_refused(tmp_path):
    path = tmp_path / "boomd.yaml"
    path.write_text(yaml.safe_dump(config_dict(output={"engage_fraction": 0.1, "release_fraction": 0.2})))
    with pytest.raises(ValidationError, match="release_fraction"):
        load_config(path)


def test_session_warns_when_the_daemon_assumes_a_gentler_valve(tmp_path):
    pytest.importorskip("mujoco")
    from sim_bridge.config import actuator_assumption_warnings, load_bridge_config

    bridge = load_bridge_config(None)
    assert actuator_assumption_warnings(load_config(None), bridge) == []  # the packaged pair agrees
    path = tmp_path / "boomd.yaml"
    path.write_text(yaml.safe_dump(config_dict(actuator={"lag_s": 0.05, "deadband_fraction": 0.01})))
    lines = actuator_assumption_warnings(load_config(path), bridge)
    assert any("actuator.lag_s (0.05)" in line for line in lines)
    assert any("compensation lifts" in line for line in lines)
