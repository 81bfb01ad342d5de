"""The daemon configuration: the packaged default, and every kind of bad input refused with
the key path (or file, or hole) named and a non-zero exit."""

import yaml
import pytest

from boomd.cli import main
from boomd.config import default_config_path, load_config, resolve
from daemon_harness import config_dict


def write(tmp_path, data, name="boomd.yaml"):
    path = tmp_path / name
    path.write_text(yaml.safe_dump(data) if not isinstance(data, str) else data)
    return path


def run_cli(argv, capsys):
    rc = main(argv)
    out = capsys.readouterr()
    return rc, out.out, out.err


def test_packaged_default_config(capsys):
    config = load_config(None)
    assert config.bus["interface"] == "virtual" and config.plan is None  # the packaged plan
    r = resolve(config)
    assert r.controller is not None
    assert len(r.plan) > 0 and r.model.n_joints == 8
    rc, out, _ = run_cli(["config", "show"], capsys)
    assert rc == 0 and yaml.safe_load(out) == yaml.safe_load(default_config_path().read_text())
    rc, out, _ = run_cli(["config", "check", str(default_config_path())], capsys)
    assert rc == 0 and "ok" in out


def test_shown_config_is_a_working_starting_point(tmp_path, capsys):
    rc, out, _ = run_cli(["config", "show"], capsys)
    path = write(tmp_path, out)
    assert run_cli(["config", "check", str(path)], capsys)[0] == 0


BAD = [
    ({"extra": 1}, "boomd.yaml: extra", "unknown key"),
    ({"limits": {"jerk": 2}}, "boomd.yaml: limits.jerk", "unknown key"),
    ({"limits": {"slew": "sideways"}}, "boomd.yaml: limits.slew", "per_joint"),
    ({"timing": {"rate_hz": 1000}}, "boomd.yaml: timing.rate_hz", "above the maximum"),
    ({"timing": {"time_scale": 0}}, "boomd.yaml: timing.time_scale", "below the minimum"),
    ({"timing": {"sched_fifo": "yes"}}, "boomd.yaml: timing.sched_fifo", "true or false"),
    ({"feedback": {"max_bad_in_row": 2.5}}, "boomd.yaml: feedback.max_bad_in_row", "integer"),
    ({"limits": {"rate_scale": 1.5}}, "boomd.yaml: limits.rate_scale", "above the maximum"),
    ({"bus": {"interface": "nosuchcan", "channel": "x"}}, "boomd.yaml: bus.interface", "not a python-can interface"),
    ({"bus": {"interface": "virtual", "channel": "x", "fd": True}}, "boomd.yaml: bus.fd", "classic CAN"),
    ({"bus": {"interface": "virtual"}}, "boomd.yaml: bus.channel", "missing key"),
    ({"controller": "magic"}, "boomd.yaml: controller", "unknown controller"),
    ({"timing": {"sched_fifo": True, "time_scale": 2.0}}, "boomd.yaml: timing.time_scale", "must be 1.0"),
    ({"timing": {"rate_hz": 50}}, "boomd.yaml: actuator.dead_time_s", "longer than the control period"),
]


@pytest.mark.parametrize("change,where,what", BAD, ids=[b[1].split(".", 2)[-1] + ":" + b[2] for b in BAD])
def test_bad_config_is_refused_with_its_key_path(tmp_path, capsys, change, where, what):
    data = config_dict(**change)
    if change.get("bus") == {"interface": "virtual"}:
        data["bus"] = {"interface": "virtual"}
    path = write(tmp_path, data)
    for argv in (["config", "check", str(path)], ["run", "--config", str(path), "--max-cycles", "1", "--no-log"]):
        rc, _, err = run_cli(argv, capsys)
        assert rc == 2, err
        assert where.replace("boomd.yaml", str(path)) in err and what in err, err


def test_missing_section_key(tmp_path, capsys):
    data = config_dict()
    del data["alignment"]["hold_cycles"]
    rc, _, err = run_cli(["config", "check", str(write(tmp_path, data))], capsys)
    assert rc == 2 and "alignment.hold_cycles: missing key" in err


def test_not_yaml_and_missing_file(tmp_path, capsys):
    rc, _, err = run_cli(["config", "check", str(write(tmp_path, "bus: [unclosed"))], capsys)
    assert rc == 2 and "not valid YAML" in err
    rc, _, err = run_cli(["run", "--config", str(tmp_path / "nope.yaml")], capsys)
    assert rc == 2 and "nope.yaml: cannot read" in err


def test_bad_plan_names_the_hole(tmp_path, capsys):
    plan = {"name": "bad", "holes": [{"id": "H7", "collar_mm": [6800, 0, 0], "toe_mm": [6900, 0, 0]}]}
    write(tmp_path, plan, "plan.yaml")
    path = write(tmp_path, config_dict(plan="plan.yaml"))  # relative: beside the config
    for argv in (["config", "check", str(path)], ["run", "--config", str(path), "--no-log"]):
        rc, _, err = run_cli(argv, capsys)
        assert rc == 2 and "hole H7" in err and "hole length" in err, err


def test_bad_policy_file_is_named(tmp_path, capsys):
    (tmp_path / "junk.npz").write_bytes(b"not a zip file")
    path = write(tmp_path, config_dict(controller="policy:junk.npz"))
    rc, _, err = run_cli(["run", "--config", str(path), "--no-log"], capsys)
    assert rc == 2 and "junk.npz" in err and "not a boomd policy file" in err, err
    path = write(tmp_path, config_dict(controller="policy:missing-policy.npz"))
    rc, _, err = run_cli(["config", "check", str(path)], capsys)
    assert rc == 2 and "missing-policy.npz" in err and "not found" in err, err


def test_time_scale_flag_is_checked(capsys):
    rc, _, err = run_cli(["run", "--time-scale", "0", "--no-log", "--max-cycles", "1"], capsys)
    assert rc == 2 and "--time-scale" in err
