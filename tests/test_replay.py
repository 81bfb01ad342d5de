"""`boomd replay`: a demo log read back reproduces the demo's per-hole figures; every message is
standard JSON; a log cut short is replayed and says what it lost; CAN export and playback;
the controller re-run."""

import json

import pytest

pytest.importorskip("mujoco")

from boomd.cli import main  # noqa: E402
from log_checks import check_standard  # noqa: E402


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    code = main(["demo", "--holes", "2", "--log-dir", str(out), "--json", str(out / "demo.json"),
                 "--controller", "resolved-rate", "--quiet"])
    assert code == 0
    result = json.loads((out / "demo.json").read_text())
    return out, result, result["log"]


def test_every_message_of_a_demo_log_is_strict_json_within_its_schema(demo):
    _, _, log = demo
    counts = check_standard(log)
    assert counts["/boomd/cycle"] > 100 and counts["/sim/true_q"] >= counts["/boomd/cycle"] - 2
    assert counts["/sim/visit"] == 2


def test_replay_of_a_demo_log_reproduces_the_demos_per_hole_true_errors(demo, tmp_path, capsys):
    out, result, _ = demo
    assert main(["replay", str(out), "--json", str(tmp_path / "r.json")]) == 0
    text = capsys.readouterr().out
    replayed = json.loads((tmp_path / "r.json").read_text())
    assert [h["id"] for h in replayed["true"]["holes"]] == ["C01", "C02"]
    for mine, theirs in zip(replayed["true"]["holes"], result["holes"]):
        for key in ("id", "current_mm", "preview_mm", "steps_to_align", "moving_steps_integrated",
                    "moving_steps_hierarchical", "daemon_aligned", "daemon_steps", "seconds", "cycles", "faults"):
            assert mine[key] == theirs[key], key  # exactly: the same samples through the same function
    for key in ("eps_current_mm", "eps_preview_mm", "aligned_fraction", "steps_to_align_mean"):
        assert replayed["true"]["summary"][key] == result["summary"][key]
    # The daemon's own view: each hole sought, aligned after the steps the panel saw.
    assert replayed["holes_sought"] == ["C01", "C02"]
    assert [k["steps_to_aligned"] for k in replayed["seeks"]] == [h["daemon_steps"] for h in result["holes"]]
    assert replayed["timing"]["overruns"] == 0 and replayed["missing_cycles"] == 0
    assert replayed["truncated"] is False and not replayed["lost"]
    for h in result["holes"]:
        assert f"{h['current_mm']:.3f}" in text
    assert "IDLE -> SEEKING (hole C01)" in text and "limit activity" in text


def test_a_truncated_log_is_replayed_and_says_what_was_lost(demo, tmp_path, capsys):
    _, _, log = demo
    data = open(log, "rb").read()
    cut = tmp_path / "boomd-cut-000.mcap"
    cut.write_bytes(data[: len(data) * 3 // 5])
    assert main(["replay", str(cut), "--json", str(tmp_path / "r.json")]) == 0
    text = capsys.readouterr().out
    s = json.loads((tmp_path / "r.json").read_text())
    assert s["truncated"] and s["files"][0]["truncated"]
    assert 0 < s["cycles"] < demo[1]["daemon"]["cycles"] and s["cycles"] == s["last_cycle"]  # a prefix of the run, in order
    (line,) = s["lost"]
    assert f"its last whole cycle is {s['last_cycle']}" in line and "shutdown was not logged" in line
    assert s["files"][0]["lost_bytes"] > 0 and f"{s['files'][0]['lost_bytes']} bytes" in line
    assert "LOST:" in text and s["seeks"][0]["hole_id"] == "C01"


def test_replay_refuses_what_is_not_a_log(tmp_path, capsys):
    (tmp_path / "junk.mcap").write_bytes(b"nope")
    assert main(["replay", str(tmp_path / "junk.mcap")]) == 2
    assert "junk.mcap" in capsys.readouterr().err
    assert main(["replay", str(tmp_path / "none")]) == 2
    (tmp_path / "empty").mkdir()
    assert main(["replay", str(tmp_path / "empty")]) == 2
