"""Bad input from a user, file by file and argument by argument (issue 11, "Inputs"): each case is
refused with one line that names the file, key, hole or argument, and exit 2 — never a traceback,
never a hang, never the rejected value printed in full."""

import json
import uuid

import can
import numpy as np
import pytest
import yaml

from boomd.can import HOLE_NONE, Codec, OperatorCommand
from boomd.cli import main
from boomd.config import load_config
from boomd.errors import ValidationError
from boomd.model import default_model_path, load_model, parse_model
from boomd.plans import MAX_HOLE_ID_CHARS, default_plan_path, load_plan, parse_plan
from boomd.yamlfile import MAX_YAML_ALIASES, MAX_YAML_BYTES, MAX_YAML_DEPTH, load_yaml_file
from daemon_harness import config_dict
from sim_bridge.config import load_bridge_config, parse_bridge_config, parse_bus_spec
from sim_bridge.faults import load_faults, parse_faults

MESSAGE_MAX_CHARS = 400  # a refusal is one readable line, whatever the file held


def refused(argv, capsys) -> str:
    """Run the CLI; it must exit 2 with exactly one line on stderr."""
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and "Traceback" not in err, err
    assert len(err) < MESSAGE_MAX_CHARS, err[:500]
    return err


def one_line(exc: BaseException) -> str:
    text = str(exc)
    assert "\n" not in text and len(text) < MESSAGE_MAX_CHARS, text[:500]
    return text


# --- the one YAML reader, through every loader ---------------------------------------------

LOADERS = {"daemon config": load_config, "drill plan": load_plan, "boom model": load_model,
           "bridge config": load_bridge_config, "fault script": load_faults}


def _alias_bomb(levels=9, width=9) -> str:
    lines = [f"l0: &l0 [{', '.join(['x'] * width)}]"]
    for k in range(1, levels):
        lines.append(f"l{k}: &l{k} [{', '.join([f'*l{k - 1}'] * width)}]")
    return "\n".join(lines) + f"\nvalue: *l{levels - 1}\n"


BAD_FILES = {
    "non_utf8": (b"name: caf\xe9\nholes: []\n", "not UTF-8"),
    "alias_bomb": (_alias_bomb().encode(), "expands to more than"),
    "many_aliases": (("a: &a 1\nb: [" + ", ".join(["*a"] * (MAX_YAML_ALIASES + 1)) + "]\n").encode(), "aliases"),
    "recursive_alias": (b"a: &a [1, *a]\n", "refers to itself"),
    "deep_nesting": (("a: " + "[" * (MAX_YAML_DEPTH + 5) + "]" * (MAX_YAML_DEPTH + 5) + "\n").encode(), "nested deeper"),
    "huge_int": (("a: " + "9" * 400 + "\n").encode(), "digits"),
    "longer_int_than_python_converts": (("a: " + "9" * 5000 + "\n").encode(), "digits"),
    "not_yaml": (b"a: [unclosed\n", "not valid YAML"),
}


@pytest.mark.parametrize("what", LOADERS)
@pytest.mark.parametrize("case", BAD_FILES)
def test_every_loader_refuses_a_bad_file_with_one_line_naming_it(tmp_path, what, case):
    content, phrase = BAD_FILES[case]
    path = tmp_path / "input.yaml"
    path.write_bytes(content)
    with pytest.raises(ValidationError) as info:
        LOADERS[what](path)
    text = one_line(info.value)
    assert str(path) in text and phrase in text, text


@pytest.mark.parametrize("what", LOADERS)
def test_every_loader_refuses_a_file_too_large_before_reading_it(tmp_path, what):
    path = tmp_path / "big.yaml"
    with open(path, "wb") as f:
        f.truncate(MAX_YAML_BYTES + 1)  # sparse: the refusal must come from its size alone
    with pytest.raises(ValidationError) as info:
        LOADERS[what](path)
    text = one_line(info.value)
    assert str(path) in text and "larger than" in text, text


def test_the_refusal_says_where_a_huge_integer_is(tmp_path):
    path = tmp_path / "x.yaml"
    path.write_text("a: 1\nb: " + "7" * 400 + "\n")
    with pytest.raises(ValidationError, match="line 2"):
        load_yaml_file(path, "test file")


def test_anchors_and_aliases_within_the_limits_still_load(tmp_path):
    path = tmp_path / "x.yaml"
    path.write_text("a: &v [1, 2, 3]\nb: *v\nc: {<<: {k: 1}, j: 2}\n")
    assert load_yaml_file(path, "test file") == {"a": [1, 2, 3], "b": [1, 2, 3], "c": {"k": 1, "j": 2}}


def test_non_utf8_config_on_the_command_line(tmp_path, capsys):
    path = tmp_path / "boomd.yaml"
    path.write_bytes(yaml.safe_dump(config_dict()).replace("virtual", "virtu\xe9l").encode("latin-1"))
    for argv in (["config", "check", str(path)], ["run", "--config", str(path), "--no-log", "--max-cycles", "1"],
                 ["status", "--config", str(path)]):
        err = refused(argv, capsys)
        assert str(path) in err and "not UTF-8" in err


def test_non_utf8_plan_and_fault_script_on_the_command_line(tmp_path, capsys):
    plan = tmp_path / "plan.yaml"
    plan.write_bytes(b"name: \xff\nholes: []\n")
    assert str(plan) in refused(["plan", "check", str(plan)], capsys)
    faults = tmp_path / "faults.yaml"
    faults.write_bytes(b"faults:\n  - {at_s: 1, kind: node_silent, joint: 1} # \xfe\n")
    assert "not UTF-8" in refused(["sim", "--check", "--faults", str(faults)], capsys)


# --- numbers, strings and long values -------------------------------------------------------

HUGE = 10 ** 400


@pytest.mark.parametrize("section, key", [("timing", "rate_hz"), ("logging", "chunk_kb"), ("timing", "sched_priority")])
def test_config_refuses_a_huge_integer_without_overflow(section, key):
    data = config_dict(**{section: {key: HUGE}})
    with pytest.raises(ValidationError) as info:
        from boomd.config import parse_config
        parse_config(data, "boomd.yaml")
    text = one_line(info.value)
    assert f"boomd.yaml: {section}.{key}" in text and "above the maximum" in text and "401 digits" in text


def test_unbounded_numbers_refuse_a_huge_integer_too():
    raw = yaml.safe_load(default_plan_path().read_text())
    raw["holes"][3]["collar_mm"][0] = HUGE
    with pytest.raises(ValidationError) as info:
        parse_plan(raw, "plan.yaml")
    assert "collar_mm[0]" in one_line(info.value) and "too large" in str(info.value)
    with pytest.raises(ValidationError) as info:
        parse_bridge_config({"seed": HUGE}, "bridge.yaml")
    assert "bridge.yaml: seed" in one_line(info.value)
    with pytest.raises(ValidationError) as info:
        parse_faults({"faults": [{"at_s": HUGE, "kind": "node_silent", "joint": 1}]}, "f.yaml")
    assert "faults[0].at_s" in one_line(info.value)


def test_long_values_are_cut_in_messages():
    long_text = "x" * 1_000_000
    for change, where in (({"model": long_text}, "cannot read"), ({"timing": {"sched_fifo": long_text}}, "sched_fifo"),
                          ({"bus": {"interface": "virtual", "channel": [long_text]}}, "bus.channel"),
                          ({"bus": {"interface": long_text, "channel": "x"}}, "bus.interface")):
        with pytest.raises(ValidationError) as info:
            from boomd.config import parse_config, resolve
            resolve(parse_config(config_dict(**change), "boomd.yaml"))
        text = one_line(info.value)
        assert where in text and "…" in text
    with pytest.raises(ValidationError) as info:
        parse_config(config_dict(**{long_text: 1}), "boomd.yaml")
    assert "unknown key" in one_line(info.value) and "…" in str(info.value)


def test_fault_kind_that_is_not_a_string_is_refused_naming_the_key():
    with pytest.raises(ValidationError) as info:
        parse_faults({"faults": [{"at_s": 1, "kind": ["node_silent"], "joint": 1}]}, "f.yaml")
    assert "f.yaml: faults[0].kind" in one_line(info.value)
    with pytest.raises(ValidationError) as info:
        parse_faults({"faults": [{"at_s": 1, "kind": {"a": 1}, "joint": 1}]}, "f.yaml")
    assert "faults[0].kind" in one_line(info.value)
    with pytest.raises(ValidationError) as info:
        parse_faults({"faults": [{"at_s": 1, "kind": "z" * 100_000, "joint": 1}]}, "f.yaml")
    assert "faults[0].kind" in one_line(info.value) and "…" in str(info.value)
    with pytest.raises(ValidationError) as info:
        parse_faults({"faults": [{"at_s": 1, "kind": "node_silent", "joint": HUGE}]}, "f.yaml")
    assert "faults[0].joint" in one_line(info.value)


def test_fault_kind_list_in_a_file_names_its_line(tmp_path, capsys):
    path = tmp_path / "faults.yaml"
    path.write_text("faults:\n  - at_s: 1\n    kind: [node_silent]\n    joint: 1\n")
    err = refused(["sim", "--check", "--faults", str(path)], capsys)
    assert "faults[0].kind" in err and "line 3" in err


# --- plan ids and plan size ------------------------------------------------------------------

@pytest.fixture
def raw_plan():
    return yaml.safe_load(default_plan_path().read_text())


BAD_IDS = {"null": None, "list": ["C01"], "empty": "", "huge": "H" * 1_000_000, "control": "C\x0701",
           "newline": "C01\nWATCHDOG=trigger", "tab": "C\t01", "too_long": "H" * (MAX_HOLE_ID_CHARS + 1),
           "bool": True, "number": 12, "padded": " C01"}


@pytest.mark.parametrize("case", BAD_IDS)
def test_plan_id_must_be_a_short_printable_string(raw_plan, case):
    raw_plan["holes"][2]["id"] = BAD_IDS[case]
    with pytest.raises(ValidationError) as info:
        parse_plan(raw_plan, "plan.yaml")
    text = one_line(info.value)
    assert "plan.yaml: hole #3.id" in text, text


def test_plan_id_refusal_on_the_command_line(raw_plan, tmp_path, capsys):
    raw_plan["holes"][4]["id"] = "C05\nSTATUS=all fine"
    path = tmp_path / "plan.yaml"
    path.write_text(yaml.safe_dump(raw_plan))
    err = refused(["plan", "check", str(path)], capsys)
    assert "hole #5.id" in err and "printable" in err


def test_plan_name_is_checked_like_an_id(raw_plan):
    raw_plan["name"] = "face\nWATCHDOG=trigger"
    with pytest.raises(ValidationError, match=r"plan\.yaml: name"):
        parse_plan(raw_plan, "plan.yaml")


def _holes(n):
    return [{"id": f"H{i}", "collar_mm": [6800.0, 0.0, float(i % 7)], "toe_mm": [9800.0, 0.0, float(i % 7)]} for i in range(n)]


def test_plan_beyond_what_hole_index_addresses_is_refused_up_front():
    addressable = Codec().addressable_holes
    assert addressable == HOLE_NONE  # HoleIndex's top value is "no hole": 0 … top − 1 address holes
    assert len(parse_plan({"name": "full", "holes": _holes(addressable)}, "p.yaml")) == addressable
    holes = _holes(addressable + 1)
    holes[0]["collar_mm"] = "not even checked"  # refused for its size before any hole is parsed
    with pytest.raises(ValidationError) as info:
        parse_plan({"name": "over", "holes": holes}, "p.yaml")
    text = one_line(info.value)
    assert "p.yaml: holes" in text and f"{addressable + 1} holes" in text and "HoleIndex" in text
    assert f"at most {addressable}" in text


# --- the boom model against the protocol -------------------------------------------------------

@pytest.fixture
def raw_model():
    return yaml.safe_load(default_model_path().read_text())


@pytest.mark.parametrize("joint, a_max", [(0, 5.0), (1, 1e300), (2, 1e6), (4, HUGE)])
def test_model_a_max_beyond_the_rate_setpoint_is_refused(raw_model, joint, a_max):
    raw_model["joints"][joint]["a_max"] = a_max
    with pytest.raises(ValidationError) as info:
        parse_model(raw_model, "boom.yaml")
    text = one_line(info.value)
    assert f"boom.yaml: joints[{joint}].a_max" in text
    if a_max != HUGE:
        assert "RateSetpoint" in text and f"RateCommand{joint + 1}" in text


def test_model_a_max_up_to_the_rate_setpoint_is_accepted(raw_model):
    codec = Codec()
    for j, joint in enumerate(raw_model["joints"]):
        joint["a_max"] = codec.rate_limit(j)
    model = parse_model(raw_model, "boom.yaml")
    assert model.a_max[0] == pytest.approx(np.deg2rad(32.767))  # 2^15 − 1 counts of 0.001 deg/s


# --- bus options -------------------------------------------------------------------------------

def test_unknown_bus_options_are_refused_by_config_check(tmp_path, capsys):
    path = tmp_path / "boomd.yaml"
    path.write_text(yaml.safe_dump(config_dict(bus={"options": {"rx_queue_size": 64, "colour": "red"}})))
    err = refused(["config", "check", str(path)], capsys)
    assert f"{path}: bus.options.colour" in err and "rx_queue_size" in err  # names what virtual accepts
    path.write_text(yaml.safe_dump(config_dict(bus={"options": {"rx_queue_size": 64}})))
    assert main(["config", "check", str(path)]) == 0
    path.write_text(yaml.safe_dump(config_dict(bus={"options": {"channel": "other"}})))
    assert "bus.options.channel" in refused(["config", "check", str(path)], capsys)


def test_unknown_bus_options_are_refused_in_bus_specs_and_bridge_configs():
    assert parse_bus_spec("udp_multicast:239.74.163.2,port=43200")["options"] == {"port": 43200}
    with pytest.raises(ValidationError, match=r"--bus.*colour"):
        parse_bus_spec("udp_multicast:239.74.163.2,colour=red")
    with pytest.raises(ValidationError, match=r"bridge\.yaml: bus\.options\.colour"):
        parse_bridge_config({"bus": {"interface": "virtual", "channel": "x", "options": {"colour": 1}}}, "bridge.yaml")


# --- boomd seek ---------------------------------------------------------------------------------

@pytest.fixture
def digit_plan_config(tmp_path):
    """A config whose plan's ids are digits in another order than the indices: id "2" is index 0."""
    raw = yaml.safe_load(default_plan_path().read_text())
    holes = raw["holes"][:3]
    for hole, hole_id in zip(holes, ("2", "0", "1")):
        hole["id"] = hole_id
    (tmp_path / "plan.yaml").write_text(yaml.safe_dump({"name": "digits", "holes": holes}))
    channel = f"seek-{uuid.uuid4().hex[:8]}"
    path = tmp_path / "boomd.yaml"
    path.write_text(yaml.safe_dump(config_dict(plan="plan.yaml", bus={"interface": "virtual", "channel": channel})))
    return path, channel


def _sent_hole_index(argv, channel) -> int:
    listener = can.Bus(interface="virtual", channel=channel)
    try:
        assert main(argv) == 0
        msg = listener.recv(timeout=1.0)
        frame = Codec().decode(msg)
        assert frame.command == OperatorCommand.SEEK
        return frame.hole_index
    finally:
        listener.shutdown()


def test_seek_takes_a_hole_id_first(digit_plan_config):
    path, channel = digit_plan_config
    assert _sent_hole_index(["seek", "2", "--config", str(path), "--no-wait"], channel) == 0
    assert _sent_hole_index(["seek", "1", "--config", str(path), "--no-wait"], channel) == 2
    assert _sent_hole_index(["seek", "--index", "2", "--config", str(path), "--no-wait"], channel) == 2


@pytest.mark.parametrize("argv, phrase", [
    (["seek", "²"], "no hole '²'"),
    (["seek", "7"], "no hole '7'"),
    (["seek", "Z" * 100_000], "…"),
    (["seek", "--index", "3"], "--index 3"),
    (["seek", "--index", "-1"], "--index -1"),
    (["seek", "--index", str(10 ** 400)], "--index"),
])
def test_seek_refuses_what_the_plan_does_not_have(digit_plan_config, capsys, argv, phrase):
    path, _ = digit_plan_config
    err = refused([*argv, "--config", str(path), "--no-wait"], capsys)
    assert phrase in err, err


@pytest.mark.parametrize("argv", [["seek"], ["seek", "2", "--index", "1"], ["seek", "--index", "²"],
                                  ["status", "--timeout", "nan"], ["status", "--timeout", "-1"],
                                  ["status", "--count", "-3"]])
def test_operator_arguments_are_checked(digit_plan_config, capsys, argv):
    path, _ = digit_plan_config
    with pytest.raises(SystemExit) as info:  # argparse: usage and one error line, exit 2
        main([*argv, "--config", str(path)])
    assert info.value.code == 2
    assert "Traceback" not in capsys.readouterr().err


# --- policy and MCAP files ------------------------------------------------------------------------

def _policy_with_metadata(path, metadata: str):
    np.savez(path, metadata=np.array(metadata), W0=np.zeros((8, 4)), b0=np.zeros(8))


def test_policy_metadata_nested_too_deep_is_refused(tmp_path, capsys):
    path = tmp_path / "deep.npz"
    _policy_with_metadata(path, "[" * 100_000 + "]" * 100_000)
    err = refused(["eval", "--controller", f"policy:{path}", "--plan", str(default_plan_path())], capsys)
    assert str(path) in err and "metadata" in err


def test_policy_file_too_large_is_refused_before_reading(tmp_path):
    from boomd.policy import MAX_POLICY_BYTES, read_policy_file
    path = tmp_path / "big.npz"
    with open(path, "wb") as f:
        f.truncate(MAX_POLICY_BYTES + 1)
    with pytest.raises(ValidationError) as info:
        read_policy_file(path)
    assert str(path) in one_line(info.value) and "larger than" in str(info.value)


def test_policy_that_unpacks_too_large_is_refused_before_unpacking(tmp_path):
    from boomd.policy import MAX_POLICY_BYTES, read_policy_file
    path = tmp_path / "bomb.npz"
    np.savez_compressed(path, metadata=np.array(json.dumps({"format": "x"})),
                        W0=np.zeros(MAX_POLICY_BYTES // 8 + 1), b0=np.zeros(1))
    assert path.stat().st_size < MAX_POLICY_BYTES // 100
    with pytest.raises(ValidationError) as info:
        read_policy_file(path)
    assert str(path) in one_line(info.value) and "unpacks to more than" in str(info.value)


@pytest.mark.parametrize("content", [b"", b"\x89MCAP0\r\n" + bytes(range(256)) * 4, b"\xff" * 4096])
def test_a_file_that_is_not_an_mcap_log_is_refused(tmp_path, capsys, content):
    path = tmp_path / "run.mcap"
    path.write_bytes(content)
    assert str(path) in refused(["log", str(path)], capsys)


def test_long_controller_and_joint_names_are_cut(raw_model, tmp_path, capsys):
    path = tmp_path / "boomd.yaml"
    path.write_text(yaml.safe_dump(config_dict(controller="magic" * 200_000)))
    err = refused(["config", "check", str(path)], capsys)
    assert f"{path}: controller" in err and "unknown controller" in err and "…" in err
    raw_model["joints"][1]["name"] = raw_model["joints"][0]["name"] = "j" * 1_000_000
    with pytest.raises(ValidationError) as info:
        parse_model(raw_model, "boom.yaml")
    assert "joints[1].name" in one_line(info.value) and "…" in str(info.value)
    raw_model["joints"] = "x" * 1_000_000
    with pytest.raises(ValidationError) as info:
        parse_model(raw_model, "boom.yaml")
    assert "boom.yaml: joints" in one_line(info.value)
