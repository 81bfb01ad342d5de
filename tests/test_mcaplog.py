"""The MCAP log: channels, metadata, rotation, truncated files, and a SIGKILL mid-run."""

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import yaml

from boomd.can import OperatorCommand
from boomd.kinematics import forward
from boomd.mcaplog import McapLog, frame_transforms, read_log
from daemon_harness import Rig, config_dict

REPO = Path(__file__).resolve().parents[1]


def rotation_from_quaternion(q):
    x, y, z, w = q
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def test_frame_transforms_compose_to_the_forward_kinematics(model, rng):
    for _ in range(20):
        q = rng.uniform(model.q_min, model.q_max)
        frames = forward(model, q).frames
        tf = frame_transforms(model, q, 123)["transforms"]
        assert [t["child_frame_id"] for t in tf][-1] == "drill_end" and len(tf) == 9
        # Composing the chain gives the drill end in the base frame (metres).
        T = np.eye(4)
        for t in tf[1:]:
            step = np.eye(4)
            r = t["rotation"]
            step[:3, :3] = rotation_from_quaternion([r["x"], r["y"], r["z"], r["w"]])
            step[:3, 3] = [t["translation"][k] for k in "xyz"]
            T = T @ step
        assert np.allclose(T[:3, 3] * 1000.0, frames[8, :3, 3], atol=1e-6)
        assert np.allclose(T[:3, :3], frames[8, :3, :3], atol=1e-9)


def test_a_chunk_is_written_out_between_cycles_not_inside_a_write(tmp_path):
    """Writes only fill the chunk in memory; maybe_flush (the daemon's housekeeping, after the
    cycle) finishes it once it holds chunk_size bytes, even with the flush timer far off."""
    from boomd.mcaplog import CHUNK_CAP

    log = McapLog(tmp_path, {"x": {"a": "b"}}, chunk_size=4096, flush_interval_s=1e9)
    start = log.path.stat().st_size
    for i in range(100):  # ~8 kB: past chunk_size, short of where the writer would finish it itself
        log.write("/boomd/cycle", i, {"cycle": i, "pad": "x" * 30})
    assert 4096 < log._chunk_bytes < CHUNK_CAP * 4096
    assert log.path.stat().st_size == start  # nothing written out by the writes
    log.maybe_flush()
    assert log.path.stat().st_size > start + 7000
    for i in range(100, 110):
        log.write("/boomd/cycle", i, {"cycle": i})
        log.maybe_flush()  # under chunk_size: held
    held = log.path.stat().st_size
    log.close()
    assert log.path.stat().st_size > held
    assert [d["cycle"] for d in read_log(log.path).topic("/boomd/cycle")] == list(range(110))


def test_a_run_logs_every_cycle_with_metadata(tmp_path, model):
    r = Rig(tmp_path, model, log=True).open()
    try:
        r.until("IDLE", 5)
        r.operator(OperatorCommand.SEEK, 0)
        r.until("ALIGNED", 300)
        n = r.daemon.stats.cycles
        r.daemon.shutdown("test")
    finally:
        r.close()
    files = r.daemon.log.files
    content = read_log(files[0])
    assert not content.truncated
    cycles = content.topic("/boomd/cycle")
    assert [c["cycle"] for c in cycles] == list(range(1, n + 1))
    states = {c["state"] for c in cycles}
    assert {"IDLE", "SEEKING", "ALIGNED"} <= states
    seek = next(c for c in cycles if c["state"] == "SEEKING")
    for key in ("t", "jitter_ms", "compute_ms", "q", "qd", "target_collar_mm", "delta_current_mm", "delta_preview_mm",
                "controller_output", "limited_output", "limits_acted", "faults"):
        assert key in seek
    rx = content.topic("/can/rx")
    tx = content.topic("/can/tx")
    assert sum(len(m["id"]) for m in rx) >= 8 * 10 * (n - 1)  # 100 Hz from 8 joints
    assert all(len(m["id"]) >= 8 and len(m["data"]) == len(m["id"]) for m in tx)
    assert content.topic("/tf")[0]["transforms"][0]["parent_frame_id"] == "tunnel"
    assert content.topic("/boomd/joint_states")[0]["name"] == list(model.joint_names)
    scene = content.topic("/boomd/scene")[-1]["entities"]
    assert [e["id"] for e in scene] == ["boom", "target_hole"] and len(scene[0]["lines"][0]["points"]) == 9
    logs = [m["message"] for m in content.topic("/boomd/log")]
    assert any("WAITING -> IDLE" in m for m in logs) and any("IDLE -> SEEKING" in m for m in logs)
    assert any("SHUTDOWN" in m for m in logs)
    only = read_log(files[0], topics={"/boomd/cycle"})
    assert [m.topic for m in only.messages] == ["/boomd/cycle"] * n and only.metadata == content.metadata
    schemas = {m.topic: m.schema for m in content.messages}
    assert schemas["/tf"] == "foxglove.FrameTransforms" and schemas["/boomd/log"] == "foxglove.Log"
    assert schemas["/boomd/scene"] == "foxglove.SceneUpdate"
    meta = content.metadata
    dbc = (REPO / "dbc" / "boom.dbc").read_bytes()
    assert meta["dbc"]["sha256"] == hashlib.sha256(dbc).hexdigest()
    assert meta["boom_model"]["fingerprint"] == model.fingerprint and "joints" in meta["boom_model"]["yaml"]
    assert yaml.safe_load(meta["config"]["yaml"])["controller"] == "resolved-rate"
    assert meta["software"]["boomd"]


def test_truncated_file_reads_up_to_the_last_whole_record(tmp_path):
    log = McapLog(tmp_path, {"x": {"a": "b"}}, chunk_size=512, flush_interval_s=0.0)
    for i in range(200):
        log.write("/boomd/cycle", i * 1000, {"cycle": i, "pad": "x" * 50})
        log.maybe_flush()
    log.close()
    data = log.path.read_bytes()
    whole = read_log(log.path)
    assert not whole.truncated and len(whole.messages) == 200
    counts = []
    for cut in (len(data) // 4, len(data) // 2, len(data) - 100, len(data) - 1):
        p = tmp_path / f"cut{cut}.mcap"
        p.write_bytes(data[:cut])
        got = read_log(p)
        assert got.truncated and got.metadata["x"] == {"a": "b"}
        cycles = [d["cycle"] for d in got.topic("/boomd/cycle")]
        assert cycles == list(range(len(cycles)))  # a prefix, in order
        counts.append(len(cycles))
    assert counts == sorted(counts) and counts[0] > 0 and counts[-1] >= 190


def test_rotation_by_size(tmp_path):
    log = McapLog(tmp_path, {"m": {"k": "v"}}, rotate_bytes=20_000, chunk_size=1024, flush_interval_s=0.0)
    for i in range(600):
        log.write("/boomd/cycle", i, {"cycle": i, "pad": "y" * 100})
        log.maybe_flush()
    log.close()
    assert len(log.files) >= 3
    seen = []
    for f in log.files:
        c = read_log(f)
        assert not c.truncated and c.metadata["m"] == {"k": "v"}
        seen += [d["cycle"] for d in c.topic("/boomd/cycle")]
    assert seen == list(range(600))


def test_sigkill_loses_at_most_about_a_second(tmp_path):
    """A daemon on a virtual bus (no nodes: it logs every cycle while WAITING), SIGKILLed."""
    cfg = tmp_path / "boomd.yaml"
    cfg.write_text(yaml.safe_dump(config_dict(bus={"interface": "virtual", "channel": f"kill-{uuid.uuid4().hex[:6]}"},
                                              logging={"dir": str(tmp_path / "logs")})))
    env = dict(os.environ, PYTHONPATH=str(REPO))
    env.pop("NOTIFY_SOCKET", None)
    proc = subprocess.Popen([sys.executable, "-m", "boomd", "run", "--config", str(cfg)], env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    try:
        end = time.monotonic() + 30
        while time.monotonic() < end:
            files = list((tmp_path / "logs").glob("*.mcap"))
            if files and read_log(files[0]).topic("/boomd/cycle")[-1:] and \
                    read_log(files[0]).topic("/boomd/cycle")[-1]["cycle"] >= 20:
                break
            time.sleep(0.2)
        time.sleep(0.35)
        killed_at = time.time()
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        if proc.poll() is None:
            proc.kill()
    content = read_log(files[0])
    assert content.truncated  # no footer: it was killed
    cycles = [m for m in content.messages if m.topic == "/boomd/cycle"]
    numbers = [m.data["cycle"] for m in cycles]
    assert numbers == list(range(1, len(numbers) + 1))  # every cycle up to the last one kept
    lost_s = killed_at - cycles[-1].log_time_ns / 1e9
    print(f"SIGKILL: {len(numbers)} cycles read back, the last {lost_s:.2f} s before the kill lost")
    assert lost_s <= 1.0, f"{lost_s:.2f} s of log lost"
    assert "dbc" in content.metadata


def _policy_file(path: Path, model) -> Path:
    from boomd.task import ObservationLayout

    layout = ObservationLayout("dh-preview", "precision")
    rng = np.random.default_rng(0)
    meta = {"format": "boomd-policy/1", "boom_fingerprint": model.fingerprint, "control_hz": 10.0, "observation": layout.to_dict(),
            "action_scale": model.a_max.tolist(), "activation": "relu", "algo": "test"}
    np.savez(path, metadata=np.array(json.dumps(meta)), W0=rng.normal(0, 0.1, (16, layout.dim)), b0=np.zeros(16),
             W1=rng.normal(0, 0.1, (8, 16)), b1=np.zeros(8))
    return path


def test_policy_metadata_and_sha256_are_logged(tmp_path, model):
    policy = _policy_file(tmp_path / "p.npz", model)
    r = Rig(tmp_path, model, log=True, controller=f"policy:{policy}").open()
    try:
        r.cycle(2)
        r.daemon.shutdown("test")
    finally:
        r.close()
    meta = read_log(r.daemon.log.path).metadata
    assert meta["policy"]["sha256"] == hashlib.sha256(policy.read_bytes()).hexdigest()
    assert json.loads(meta["policy"]["metadata"])["algo"] == "test"


def test_unwritable_log_dir_is_a_clear_error(tmp_path, capsys):
    from boomd.cli import main

    blocker = tmp_path / "file"
    blocker.write_text("not a directory")
    cfg = tmp_path / "boomd.yaml"
    cfg.write_text(yaml.safe_dump(config_dict(bus={"interface": "virtual", "channel": "logdir"},
                                              logging={"dir": str(blocker / "logs")})))
    assert main(["run", "--config", str(cfg), "--max-cycles", "1"]) == 2
    assert "logging.dir" in capsys.readouterr().err


def test_a_failing_log_faults_and_keeps_the_frames_safe(tmp_path, model):
    r = Rig(tmp_path, model, log=True).open()
    try:
        r.until("IDLE", 5)
        r.operator(OperatorCommand.SEEK, 1)
        r.cycle(3)

        def broken(*args, **kwargs):
            raise OSError(28, "No space left on device")

        r.daemon.log.write = broken
        r.cycle()  # its frames went out before the log failed; the fault shows from now on
        assert r.daemon.state.name == "FAULT" and r.daemon.log is None
        from boomd.can import FaultCode

        assert r.daemon.fault_code == FaultCode.LOG_ERROR
        t = r.nodes.t
        r.cycle(2)
        after = r.commands_since(t + r.dt)
        assert after and all(rate == 0.0 and not en for _, _, rate, en in after)
    finally:
        r.close()


def test_rotation_by_duration(tmp_path):
    log = McapLog(tmp_path, {"m": {"k": "v"}}, rotate_s=0.15, chunk_size=1 << 20, flush_interval_s=0.02)
    end = time.monotonic() + 0.5
    i = 0
    while time.monotonic() < end:
        log.write("/boomd/cycle", i, {"cycle": i})
        log.maybe_flush()
        i += 1
        time.sleep(0.005)
    log.close()
    assert 3 <= len(log.files) <= 5
    seen = [d["cycle"] for f in log.files for d in read_log(f).topic("/boomd/cycle")]
    assert seen == list(range(i))


def test_log_command_summarises_a_run_and_a_cut_file(tmp_path, model, capsys):
    from boomd.cli import main

    r = Rig(tmp_path, model, log=True).open()
    try:
        r.until("IDLE", 5)
        r.nodes.inject(3, "node_silent")
        r.cycle(3)
        r.daemon.shutdown("test")
    finally:
        r.close()
    path = r.daemon.log.path
    assert main(["log", str(path), "--json", str(tmp_path / "s.json")]) == 0
    out = capsys.readouterr().out
    assert "4 cycles (1…4, 0 missing)" in out and "FEEDBACK_SILENT joint 4" in out
    summary = json.loads((tmp_path / "s.json").read_text())
    assert summary["states"] == {"IDLE": 1, "FAULT": 3} and summary["boom_fingerprint"] == model.fingerprint
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(path.read_bytes()[:-200])
    assert main(["log", str(cut)]) == 0
    assert "cut short" in capsys.readouterr().out
    (tmp_path / "junk.mcap").write_bytes(b"nope")
    assert main(["log", str(tmp_path / "junk.mcap")]) == 2


def test_a_waiting_only_log_is_strict_json_within_its_schemas(tmp_path, model):
    """Before the first feedback the posture is unknown (NaN in memory): null in the log."""
    from log_checks import check_standard, strict_loads

    r = Rig(tmp_path, model, log=True).open()
    try:
        r.cycle(5, nodes=False)  # no node answers: WAITING
        assert r.daemon.state.name == "WAITING"
        r.daemon.shutdown("test")
    finally:
        r.close()
    counts = check_standard(r.daemon.log.path)
    assert counts["/boomd/cycle"] == 5
    cycles = read_log(r.daemon.log.path).topic("/boomd/cycle")
    assert cycles[0]["q"] == [None] * model.n_joints  # not NaN, which no strict parser reads
    strict_loads(json.dumps(cycles[0]).encode())


def test_strict_json_encoder_keeps_finite_numbers_and_nulls_the_rest():
    from boomd.mcaplog import encode_json
    from log_checks import strict_loads

    obj = {"q": [1.5, float("nan"), float("inf"), -float("inf")], "n": 3, "s": "nan", "nested": [{"x": float("nan")}]}
    assert strict_loads(encode_json(obj)) == {"q": [1.5, None, None, None], "n": 3, "s": "nan", "nested": [{"x": None}]}


def test_strict_json_encoder_gives_the_standard_librarys_values(rng):
    """encode_json (orjson, and the standard encoder for what orjson does not take: numpy scalars,
    keys that are not strings) reads back to what the standard library's strict encoding of the
    same message reads back to; text is UTF-8."""
    from boomd.mcaplog import encode_json
    from log_checks import strict_loads

    floats = [float(x) for x in rng.standard_normal(200) * 10.0 ** rng.integers(-20, 20, 200)] + [1e-05, 1e16, -0.0]
    msg = {"q": floats, "state": "SEEKING", "n": 2**62, "nested": {"a": [True, None, "0…4 → é"]}}
    standard = json.dumps(msg, separators=(",", ":"), allow_nan=False)
    assert strict_loads(encode_json(msg)) == json.loads(standard)
    assert "0…4 → é".encode() in encode_json(msg)
    assert strict_loads(encode_json({"x": np.float64(1.5), 3: [float("nan")]})) == {"x": 1.5, "3": [None]}


def test_the_mcap_library_reads_a_killed_log_front_to_back(tmp_path):
    """The reader call docs/logs.md names: make_reader's seeking reader fails on a file without
    its footer; NonSeekingReader(...).iter_messages(log_time_order=False) yields every whole
    message up to the cut, then raises there."""
    import struct

    import pytest
    from mcap.exceptions import McapError
    from mcap.reader import NonSeekingReader, make_reader

    log = McapLog(tmp_path, {"x": {"a": "b"}}, chunk_size=512, flush_interval_s=0.0)
    for i in range(200):
        log.write("/boomd/cycle", i * 1000, {"cycle": i, "pad": "x" * 50})
        log.maybe_flush()
    log.close()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(log.path.read_bytes()[:-700])
    with open(cut, "rb") as f, pytest.raises(McapError):
        list(make_reader(f).iter_messages())
    seen = []
    with open(cut, "rb") as f, pytest.raises((McapError, struct.error)):
        for _, channel, message in NonSeekingReader(f).iter_messages(log_time_order=False):
            seen.append(json.loads(message.data)["cycle"])
    assert seen == list(range(len(seen))) and len(seen) >= 150
    got = read_log(cut)
    assert got.truncated and [d["cycle"] for d in got.topic("/boomd/cycle")] == seen
    assert got.lost_bytes > 0 and got.whole_bytes + got.lost_bytes == got.size_bytes == cut.stat().st_size
