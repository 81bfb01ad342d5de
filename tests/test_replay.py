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


@pytest.mark.parametrize("suffix", [".asc", ".blf", ".log", ".csv"])
def test_export_round_trips_frame_count_and_contents_through_can_logreader(demo, tmp_path, suffix, capsys):
    import can

    from boomd import replay

    _, _, log = demo
    run = replay.load_run([log])
    logged = replay.can_frames(run)
    assert len(logged) == sum(len(m["id"]) for t in ("/can/rx", "/can/tx") for m in run.can[t]) > 1000
    out = tmp_path / f"traffic{suffix}"
    assert main(["replay", log, "--export", str(out)]) == 0
    assert f"exported {len(logged)} frames" in capsys.readouterr().out
    back = list(can.LogReader(str(out)))
    assert len(back) == len(logged)
    for a, b in zip(logged, back):
        assert (a.arbitration_id, a.dlc, bytes(a.data)) == (b.arbitration_id, b.dlc, bytes(b.data))
        assert (b.timestamp - back[0].timestamp) == pytest.approx(a.timestamp - logged[0].timestamp, abs=2e-6)
        if suffix != ".csv":  # python-can's CSV has no direction column
            assert a.is_rx == b.is_rx
    assert {m.arbitration_id for m in back} >= {0x181, 0x101, 0x200}


def test_to_bus_sends_feedback_in_order_with_the_recorded_intervals_on_a_manual_clock(demo):
    import can

    from boomd import replay
    from boomd.can import Codec
    from boomd.clock import ManualClock

    _, _, log = demo
    run = replay.load_run([log])
    frames = replay.playback_frames(run)
    codec = Codec()
    assert frames and {codec.kind(m.arbitration_id)[0] for m in frames} == {"feedback"}  # by default: feedback only
    frames = frames[:400]
    sender, receiver = can.Bus(interface="virtual", channel="play-t"), can.Bus(interface="virtual", channel="play-t")
    try:
        clock = ManualClock(start=5.0)
        times = replay.play(frames, sender, clock, speed=2.0)
        got = [receiver.recv(0.0) for _ in frames]
        assert receiver.recv(0.0) is None
    finally:
        sender.shutdown()
        receiver.shutdown()
    assert [(m.arbitration_id, bytes(m.data)) for m in got] == [(m.arbitration_id, bytes(m.data)) for m in frames]
    sent = [s for _, s in times]
    assert sent[0] == 5.0 and all(d == s for d, s in times)  # a manual clock is never late
    recorded = [m.timestamp - frames[0].timestamp for m in frames]
    assert sent == pytest.approx([5.0 + r / 2.0 for r in recorded], abs=1e-9)
    # Several cycles' worth (a lock-step log stamps received frames with their cycle's time).
    assert len({round(s, 6) for s in sent}) >= 4


def test_to_bus_sends_commands_only_when_asked_and_warns(demo, capsys):
    from boomd import replay

    _, _, log = demo
    run = replay.load_run([log])
    with_commands = replay.playback_frames(run, with_commands=True)
    assert {m.arbitration_id for m in with_commands} >= {0x101, 0x108, 0x181}
    assert main(["replay", log, "--to-bus", "virtual:refused", "--ids", "0x101"]) == 2
    assert "--send-commands" in capsys.readouterr().err
    assert main(["replay", log, "--to-bus", "virtual:warned", "--ids", "0x010", "--send-commands", "--speed", "1000"]) == 0
    assert "WARNING" in capsys.readouterr().err


def test_rerun_of_the_logged_controller_diverges_by_exactly_zero_on_every_cycle(demo, tmp_path, capsys):
    from boomd.mcaplog import read_log

    _, _, log = demo
    assert main(["replay", log, "--rerun", "--json", str(tmp_path / "r.json")]) == 0
    r = json.loads((tmp_path / "r.json").read_text())["rerun"]
    enabled = [c for c in read_log(log, topics={"/boomd/cycle"}).topic("/boomd/cycle") if c["state"] in ("SEEKING", "ALIGNED")]
    assert r["controller"] == "resolved-rate" and r["cycles_compared"] == len(enabled) > 100
    assert r["cycles_differing"] == 0 and r["cycles_skipped"] == 0
    assert set(r["max_request_divergence"].values()) == {0.0} and set(r["max_sent_divergence"].values()) == {0.0}
    assert "0 differ" in capsys.readouterr().out


def test_rerun_of_another_controller_diverges_and_says_where(demo, tmp_path, capsys):
    _, _, log = demo
    assert main(["replay", log, "--rerun", "--controller", "ik-synchronized", "--json", str(tmp_path / "r.json")]) == 0
    r = json.loads((tmp_path / "r.json").read_text())["rerun"]
    assert r["controller"] == "ik-synchronized" and r["cycles_differing"] > 0
    assert max(r["max_request_divergence"].values()) > 0 and r["max_sent_divergence_of_a_max"] > 0.01
    top = r["largest"][0]
    assert top["of_a_max"] == r["max_sent_divergence_of_a_max"] and top["logged_sent"] != top["rerun_sent"]
    assert "re-run of ik-synchronized" in capsys.readouterr().out


def test_rerun_is_exact_where_the_keep_out_acts_on_the_logged_valve_flow(tmp_path, capsys):
    """Held-out T008 → T009 (a sweep along the face plane T008 left it on): the keep-out cuts
    resolved-rate's rates on many cycles, coasting on the daemon's modelled valve flow, which the log
    carries (`output_state.valve_flow`); the rerun rebuilds the same keep-out from it, to the bit."""
    from pathlib import Path

    import yaml

    from boomd.mcaplog import read_log

    held_out = yaml.safe_load((Path(__file__).resolve().parent.parent / "results/hil/heldout-seed606-n30.yaml").read_text())
    held_out["holes"] = [h for h in held_out["holes"] if h["id"] in ("T008", "T009")]
    plan = tmp_path / "t8t9.yaml"
    plan.write_text(yaml.safe_dump(held_out))
    out = tmp_path / "demo"
    assert main(["demo", "--plan", str(plan), "--log-dir", str(out), "--json", str(out / "demo.json"),
                 "--controller", "resolved-rate", "--quiet"]) == 0
    log = json.loads((out / "demo.json").read_text())["log"]
    cycles = list(read_log(log, topics={"/boomd/cycle"}).topic("/boomd/cycle"))
    assert sum(any("keep_out" in a for a in c["limits_acted"]) for c in cycles) > 50
    assert any(any(c["output_state"]["valve_flow"]) for c in cycles)
    assert main(["replay", log, "--rerun", "--json", str(tmp_path / "r.json")]) == 0
    r = json.loads((tmp_path / "r.json").read_text())["rerun"]
    assert r["cycles_differing"] == 0 and set(r["max_sent_divergence"].values()) == {0.0}
