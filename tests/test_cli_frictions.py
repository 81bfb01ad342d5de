"""Rough edges a new user met (issue 12): each error names what is wrong where the user typed it."""

import re
from pathlib import Path

import pytest

from boomd.cli import main
from boomd.errors import ValidationError, key_path

REPO = Path(__file__).resolve().parents[1]


def refused(argv, capsys) -> str:
    assert main(argv) == 2
    return capsys.readouterr().err


def test_key_paths_are_set_apart_from_the_file_name(tmp_path, capsys):
    plan = tmp_path / "typo-top.yaml"
    plan.write_text("name: t\nholes:\n  - {id: A, collar_mm: [1, 2, 3], toe_mm: [1, 2, 3]}\nhole: 3\n")
    err = refused(["plan", "check", str(plan)], capsys)
    assert f"{plan}: hole: unknown key" in err and "typo-top.yaml.hole" not in err
    assert key_path("p.yaml.holes[3].id") == "p.yaml: holes[3].id"
    assert key_path("p.yml[2]") == "p.yml: [2]"
    assert key_path("/etc/x.yaml.d/boomd.yaml.bus.interface") == "/etc/x.yaml.d/boomd.yaml: bus.interface"
    assert key_path("--bus") == "--bus" and key_path("p.yaml: holes") == "p.yaml: holes"
    assert str(ValidationError("b.yaml.seed", "bad")) == "b.yaml: seed: bad"


def test_demo_blames_its_controller_argument(capsys):
    pytest.importorskip("mujoco")
    err = refused(["demo", "--controller", "nosuch", "--holes", "1", "--quiet"], capsys)
    assert err.startswith("boomd demo: error: --controller: ") and "nosuch" in err
    assert "boomd.yaml" not in err


def test_sim_refuses_a_duration_that_is_not_positive(capsys):
    pytest.importorskip("mujoco")
    for value in ("-1", "0"):
        err = refused(["sim", f"--duration={value}", "--check"], capsys)
        assert "--duration" in err and "positive" in err


@pytest.mark.parametrize("command", ["demo", "sim", "run"])
def test_help_has_a_description(command, capsys):
    with pytest.raises(SystemExit):
        main([command, "--help"])
    out = capsys.readouterr().out
    described = out.split("\n\n")[1]  # usage, then the description, then the options
    assert not described.lstrip().startswith("options") and len(described.split()) > 10, out


def test_the_demo_keeps_the_logs_of_its_last_runs(tmp_path):
    """The demo prunes its log dir to KEEP_RUNS runs (this one included) before it writes."""
    from boomd.commands.demo import KEEP_RUNS
    from boomd.mcaplog import prune_logs

    for i in range(KEEP_RUNS + 2):
        (tmp_path / f"boomd-20240101-00000{i}-{100 + i}-000.mcap").write_bytes(b"x")
    import os
    import time

    for i, p in enumerate(sorted(tmp_path.glob("*.mcap"))):
        os.utime(p, (time.time() - 100 + i, time.time() - 100 + i))
    prune_logs(tmp_path, keep_runs=KEEP_RUNS - 1)
    left = sorted(p.name for p in tmp_path.glob("*.mcap"))
    assert len(left) == KEEP_RUNS - 1 and left[-1].startswith(f"boomd-20240101-00000{KEEP_RUNS + 1}")


def test_the_demo_installs_what_its_figure_needs():
    """./scripts/demo installs the `sim` extra; the PNG needs matplotlib, so `sim` carries it."""
    import tomllib

    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    extra = re.search(r"scripts/bootstrap (\w+)", (REPO / "scripts" / "demo").read_text()).group(1)
    assert any(dep.startswith("matplotlib") for dep in project["optional-dependencies"][extra])
    assert not any(dep.startswith("matplotlib") for dep in project["dependencies"])  # not on the rig
