"""A training run killed after a checkpoint and started again in its directory finishes exactly
as an uninterrupted run of the same seed; a directory holding another configuration is refused,
naming the keys; the replay buffer's compact checkpoint state restores it bit for bit."""

import json
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from boomd.cli import main  # noqa: E402
from learn.config import TrainConfig  # noqa: E402
from learn.loop import train  # noqa: E402
from learn.replay import ReplayBuffer  # noqa: E402
from learn.rundir import RESULT_NEUTRAL_KEYS, RunMismatch, checkpoints, config_differences  # noqa: E402

# checkpoints at 10, 20, 30; evaluations every 6 and progress rows every 7, so the stop at 14
# leaves an evaluation (12) and a progress row (14) after the checkpoint, and losses summed
# over iterations 8-10 inside it. Domain randomisation and the shaped reward: their state too.
TINY = {"algo": "dsac-t", "hidden": [32, 32], "batch_size": 32, "warmup": 64, "env_steps_per_iter": 4, "horizon": 15,
        "eval_horizon": 10, "eval_episodes": 3, "final_eval_episodes": 4, "iterations": 30, "eval_every": 6,
        "log_every": 7, "checkpoint_every": 10, "seed": 3, "reward": "shaped", "domain_randomization": True}
STOP_AT = 14

KILLED_RUN = """
import json, os, signal, sys
from learn.config import TrainConfig
from learn.loop import train

def progress(trainer, rate):
    if trainer.iteration == {stop}:
        os.kill(os.getpid(), signal.SIGKILL)  # no clean-up of any kind

train(TrainConfig.from_dict(json.loads(sys.argv[1])), sys.argv[2], progress=progress)
"""


def _rows(path, drop=("wall_s", "iters_per_s")):
    lines = path.read_text().strip().splitlines()
    head = lines[0].split(",")
    keep = [i for i, h in enumerate(head) if h not in drop]
    return [[r.split(",")[i] for i in keep] for r in lines[1:]]


def test_a_killed_run_continues_from_its_checkpoint_and_ends_as_the_uninterrupted_one(tmp_path):
    cfg = TrainConfig.from_dict(TINY)
    straight = train(cfg, tmp_path / "straight")

    run = tmp_path / "killed"
    proc = subprocess.run([sys.executable, "-c", KILLED_RUN.format(stop=STOP_AT), json.dumps(TINY), str(run)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == -9, proc.stderr  # killed, not finished
    assert [it for it, _ in checkpoints(run)] == [10] and not (run / "run.json").exists()
    assert [int(r[0]) for r in _rows(run / "eval.csv")] == [0, 6, 12]  # 12 came after the checkpoint

    # the same configuration, the same directory: `boomd train` continues it (the config file's
    # keys, the rest as flags, exactly TINY)
    cfg_file = tmp_path / "tiny.yaml"
    cfg_file.write_text("\n".join(f"{k}: {json.dumps(v)}" for k, v in TINY.items()) + "\n")
    assert main(["train", "--config", str(cfg_file), "--algo", "dsac-t", "--seed", "3", "--out", str(run), "--quiet"]) == 0

    resumed_run = json.loads((run / "run.json").read_text())
    straight_run = json.loads((tmp_path / "straight" / "run.json").read_text())
    assert resumed_run["resumed_at_iterations"] == [10] and "resumed_at_iterations" not in straight_run
    assert resumed_run["iterations"] == straight_run["iterations"] == 30
    assert resumed_run["eval"] == straight_run["eval"]  # the final figures, bit for bit
    assert resumed_run["eval"]["current_mm"] == straight["current_mm"]
    # every evaluation and every progress row once, each equal to the uninterrupted run's
    assert _rows(run / "eval.csv") == _rows(tmp_path / "straight" / "eval.csv")
    progress = _rows(run / "progress.csv")
    assert [int(r[0]) for r in progress] == [7, 14, 21, 28, 30]
    assert progress == _rows(tmp_path / "straight" / "progress.csv")  # losses summed across the stop too
    with np.load(run / "policy_layers.npz") as a, np.load(tmp_path / "straight" / "policy_layers.npz") as b:
        assert sorted(a.files) == sorted(b.files)
        for k in a.files:
            np.testing.assert_array_equal(a[k], b[k])


def test_another_configuration_in_the_directory_is_refused_naming_the_keys(tmp_path, capsys):
    cfg = TrainConfig.from_dict(TINY)
    run = tmp_path / "run"
    train(cfg, run)
    before = {p.name: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()}

    with pytest.raises(RunMismatch) as err:
        train(cfg.replace(gamma=0.95, lr=5e-4), run)
    msg = str(err.value)
    assert str(run) in msg and "gamma: 0.99 there, 0.95 requested" in msg and "lr: 0.001 there, 0.0005 requested" in msg
    assert "seed" not in msg and "not reused" in msg
    # more iterations: refused too, with the command that continues it
    with pytest.raises(RunMismatch, match=r"iterations: 30 there, 60 requested.*--resume .*iter_0000030.pt --iterations 60"):
        train(cfg.replace(iterations=60), run)
    # the CLI says the same, exits 2
    assert main(["train", "--algo", "sac", "--seed", "3", "--out", str(run), "--quiet"]) == 2
    assert f"{run} holds a run of another configuration" in capsys.readouterr().err
    # keys that cannot change the result do not stop reuse: the finished run is returned untouched
    again = train(cfg.replace(log_every=3, checkpoint_every=5, threads=2), run)
    assert again["iterations"] == 30 and again["resumed_at"] == []
    assert {p.name: p.stat().st_mtime_ns for p in run.rglob("*") if p.is_file()} == before
    # so is one whose checkpoints are gone (a committed run keeps only its run files)
    import shutil

    shutil.rmtree(run / "checkpoints")
    kept = train(cfg, run)
    assert kept["current_mm"] == again["current_mm"] and [int(c["iteration"]) for c in kept["curve"]] == [0, 6, 12, 18, 24, 30]
    assert not (run / "checkpoints").exists()


def test_a_directory_being_trained_in_is_refused_to_a_second_trainer(tmp_path):
    from learn.rundir import RunBusy, locked

    run = tmp_path / "run"
    with locked(run):  # as a worker of an earlier sitting still training there would hold it
        with pytest.raises(RunBusy, match=f"{run} is being trained by another process"):
            train(TrainConfig.from_dict(TINY), run)
    assert not (run / "config.yaml").exists()


def test_config_match_counts_every_key_but_the_neutral_ones():
    req = TrainConfig.from_dict(TINY).to_dict()
    assert config_differences(dict(req), req) == {}
    for key in RESULT_NEUTRAL_KEYS:
        assert key in req  # a renamed key would silently stop being neutral
        assert config_differences({**req, key: 99}, req) == {}
    older = {k: val for k, val in req.items() if k != "tau"}  # recorded before `tau` existed: its default
    assert config_differences(older, req) == {}
    assert config_differences(older, {**req, "tau": 0.01}) == {"tau": (0.005, 0.01)}
    assert config_differences({**req, "retired_key": 1}, req) == {"retired_key": (1, None)}
    assert config_differences({**req, "hidden": (32, 32)}, req) == {}  # a tuple from YAML/JSON is the same list


def test_replay_state_drops_the_duplicated_next_observations_and_restores_exactly():
    rng = np.random.default_rng(0)
    n, dim, cap = 4, 3, 50
    buf = ReplayBuffer(dim, 2, cap, seed=1)
    obs, t = rng.normal(size=(n, dim)).astype(np.float32), np.zeros(n, int)
    for _ in range(20):  # 80 transitions: wraps the ring of 50
        nxt = rng.normal(size=(n, dim)).astype(np.float32)
        stored = nxt.copy()
        t += rng.integers(1, 3, n)
        done = t >= 7
        # an episode's final observation that equals the reset one as floats but not as bits
        nxt[done, 0], stored[done, 0] = 0.0, -0.0
        t[done] = 0
        buf.add(obs, rng.uniform(-1, 1, (n, 2)), rng.normal(size=n), stored, np.zeros(n))
        obs = nxt
    state = buf.state_dict()
    assert "next_obs" not in state and len(state["next_obs_rows"]) < cap // 2
    back = ReplayBuffer(dim, 2, cap, seed=7)
    back.load_state_dict(state)
    for key in ("obs", "act", "rew", "next_obs", "done"):
        assert getattr(back, key).tobytes() == getattr(buf, key).tobytes(), key
    assert (back.pos, back.size) == (buf.pos, buf.size)
    np.testing.assert_array_equal(back.sample(8)["next_obs"], buf.sample(8)["next_obs"])
