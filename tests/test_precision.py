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
        seen = []
        rig.daemon.on_event = lambda *args: seen.append(args[-1])
        rig.operator(OperatorCommand.SEEK, 0)
        rig.cycle(3)
        assert rig.daemon.state.name == "SEEKING"
        cycles = rig.until("IDLE", 60)
        assert 30 <= cycles <= 45  # the 4 s limit, at 10 Hz
        ended = [text for text in seen if "precision not reached" in str(text)]
        assert ended, seen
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


def test_the_warning_reads_the_lift_the_daemons_compensation_applies(tmp_path):
    """The lifted fraction is Compensation.from_config's floor over a_max (here a calibration under
    the bridge's worst deadband); limits.rate_scale, a speed limit, does not shrink it: the
    deadband is the valve's."""
    pytest.importorskip("mujoco")
    from boomd.limits import Compensation
    from boomd.model import load_model
    from sim_bridge.config import actuator_assumption_warnings, load_bridge_config

    bridge = load_bridge_config(None)
    worst = bridge.valve.deadband_fraction * (1 + bridge.valve.deadband_spread)

    def lift(path):
        config = load_config(path)
        model = load_model(config.path(config.model))
        return config, model, min(Compensation.from_config(config, model).floor / model.a_max)

    packaged = tmp_path / "packaged.yaml"
    packaged.write_text(yaml.safe_dump(config_dict()))
    slow = tmp_path / "slow.yaml"
    slow.write_text(yaml.safe_dump(config_dict(limits={"rate_scale": 0.5})))
    assert lift(slow)[2] == pytest.approx(lift(packaged)[2]) and lift(slow)[2] >= worst
    assert not [line for line in actuator_assumption_warnings(lift(slow)[0], bridge, lift(slow)[1]) if "small commands may stall" in line]

    low = tmp_path / "low.yaml"
    low.write_text(yaml.safe_dump(config_dict(actuator={"deadband_fraction": 0.018})))
    config, model, lifted = lift(low)
    assert lifted == pytest.approx(0.018 * (1 + config.output["compensation_margin"])) and lifted < worst
    lines = actuator_assumption_warnings(config, bridge, model)
    stall = [line for line in lines if "small commands may stall" in line]
    assert len(stall) == 1 and f"lifts to {lifted:.4g} of a_max" in stall[0] and f"reaches {worst:.4g}" in stall[0]
    assert actuator_assumption_warnings(config, bridge) == lines  # the model loaded from the config


def test_demo_set_changes_one_config_value_and_refuses_unknown_keys():
    from boomd.config import with_settings

    changed = with_settings(load_config(None), ["output.deadband_compensation=false", "alignment.time_limit_s=30"])
    assert changed.output["deadband_compensation"] is False and changed.alignment["time_limit_s"] == 30
    with pytest.raises(ValidationError, match="SECTION.KEY=VALUE"):
        with_settings(load_config(None), ["output.nosuch=1"])
    with pytest.raises(ValidationError, match="time_limit_s"):
        with_settings(load_config(None), ["alignment.time_limit_s=-1"])  # validated like the file


def test_keep_out_lets_a_seek_slide_along_the_plane_it_started_on(params=None):
    """A seek that starts on the face plane (the last hole's collar) and a controller that pushes into
    it: the keep-out removes the push, the sideways motion goes on (scaling the whole command froze it)."""
    import numpy as np

    from boomd.limits import KeepOut, LimitParams, enforce
    from boomd.model import default_model

    model = default_model()
    p = LimitParams.from_model(model, 0.1)
    q = (p.q_min + p.q_max) / 2
    jx = np.array([0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0])
    k = KeepOut(x_limit_mm=6765.4, tip_x_mm=6765.6, jacobian_x=jx, committed=np.zeros(8))  # 0.2 mm past (noise), at rest
    request = 0.2 * p.rate_limit
    sent = enforce(p, request, q, np.zeros(8), request, keep_out=k).rates
    assert sent[2] <= 0.0 < request[2]  # no more push (back toward the plane as fast as the slew limit allows)
    assert np.allclose(np.delete(sent, 2), np.delete(request, 2))  # the rest goes on
