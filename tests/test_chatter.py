import numpy as np
import pytest

pytest.importorskip("torch")

from learn.chatter import chatter, main, render  # noqa: E402


def test_a_limit_cycle_reverses_every_step_and_a_settling_command_never():
    steps, n, joints = 50, 3, 8
    cycle = 0.25 * (-1.0) ** np.arange(steps)[:, None, None] * np.ones((steps, n, joints))
    settle = np.exp(-0.1 * np.arange(steps))[:, None, None] * np.ones((steps, n, joints))
    c, s = chatter(cycle), chatter(settle)
    assert c["reversals_per_step"] == pytest.approx(1.0)
    assert c["mean_abs_change"] == pytest.approx(0.5)
    assert s["reversals_per_step"] == 0.0
    assert s["mean_abs_change"] < 0.1


def test_the_table_has_a_row_per_network():
    row = {"run": "r", "iteration": 10, "network": "actor", "current_mm_100": 5.0, "preview_mm": 4.0,
           "reversals_per_step": 0.5, "mean_abs_change": 0.3, "mean_abs_action": 0.2}
    out = render([row, {**row, "network": "actor_target"}])
    assert out.count("\n") == 4 and "| r | 10 | actor_target | 5.0 | 4.0 | 0.50 | 0.300 | 0.200 |" in out


def test_a_change_without_a_continuation_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit):
        main([str(tmp_path / "x.pt"), "--set", "tau=0.01"])
    assert "--set needs --continue-to" in capsys.readouterr().err


def test_a_checkpoint_measured_as_is_and_continued_with_a_change(tmp_path):
    """Both DSAC-T networks get a row; a continuation trains to the asked iteration and names its change;
    the run it started from is left as it was."""
    from learn.config import TrainConfig
    from learn.loop import train

    tiny = {"algo": "dsac-t", "hidden": [16, 16], "batch_size": 16, "warmup": 32, "env_steps_per_iter": 4, "horizon": 15,
            "eval_horizon": 10, "eval_episodes": 2, "final_eval_episodes": 2, "iterations": 10, "eval_every": 10,
            "log_every": 5, "checkpoint_every": 10, "seed": 5}
    train(TrainConfig.from_dict(tiny), tmp_path / "run")
    ck = tmp_path / "run" / "checkpoints" / "iter_0000010.pt"
    before = sorted(p.name for p in (tmp_path / "run").rglob("*"))
    out = tmp_path / "chatter.md"
    assert main([str(ck), "--episodes", "3", "--horizon", "30", "--out", str(out)]) == 0
    assert main([str(ck), "--episodes", "3", "--horizon", "30", "--continue-to", "14", "--set", "tau=0.01",
                 "--out", str(out)]) == 0
    lines = out.read_text().splitlines()
    assert sum("| iteration |" in line for line in lines) == 1  # one header for both calls
    body = [line for line in lines if line.startswith("| ") and "| iteration |" not in line]
    assert [line.split(" | ")[1:3] for line in body] == [["10", "actor"], ["10", "actor_target"],
                                                        ["14", "actor"], ["14", "actor_target"]]
    assert "tau=0.01 from iter_0000010" in body[2]
    # averaging switched on for a continuation of a run that had none: the average starts at the checkpoint's
    # actor and gets its own row, apart from the online actor's
    assert main([str(ck), "--episodes", "3", "--horizon", "30", "--continue-to", "14", "--set", "actor_average_iterations=2",
                 "--out", str(out)]) == 0
    rows = [line.split(" | ") for line in out.read_text().splitlines()[len(lines):]]
    assert [r[2] for r in rows] == ["actor", "actor_target", "actor_average"]
    assert rows[2][3:] != rows[0][3:]
    assert sorted(p.name for p in (tmp_path / "run").rglob("*")) == before


def test_a_setting_is_read_as_a_number_where_it_is_one():
    from learn.chatter import _setting

    assert _setting("lr=1e-4") == ("lr", 1e-4)
    assert _setting("batch_size=1024") == ("batch_size", 1024)
    assert _setting("scaling=paper") == ("scaling", "paper")


def test_the_critics_view_credits_a_critic_that_values_closing_the_error():
    """critic_view's move closes the asked share of the (collar, preview) error in the real kinematics: stepped
    in the environment it leaves (1 − share) of the error; and a critic whose Q is minus the error after the
    step gets a gain of that share of the error."""
    import torch

    from boomd import ik
    from boomd.model import default_model
    from learn.chatter import SHARES, closing_action, critic_view, linearised_task
    from learn.envs import eval_holes
    from sim_bridge.envs import BatchedHoleSeekingEnv

    model = default_model()
    holes = eval_holes(7, 4)
    env = BatchedHoleSeekingEnv(4, model, "dh-preview", "coarse", "home", 100, seed=1)
    env.collar = np.array([h.collar_mm for h in holes])
    env.toe = np.array([h.toe_mm for h in holes])
    env.q = np.array([ik.solve(model, h.collar_mm, h.toe_mm).q for h in holes]) + 0.5 * ik.step_size(model)
    err, jac = linearised_task(model, env)
    q0 = env.q.copy()
    _, _, _, _, info = env.step(np.clip(0.5 * closing_action(jac, err), -1.0, 1.0))
    assert np.all(info["current_mm"] < 0.6 * np.linalg.norm(err[:, :3], axis=1))  # half closed, to the linearisation
    env.q = q0

    class Critic:
        def __call__(self, obs, act):  # minus the (collar, preview) error after the linearised step
            return -torch.as_tensor(np.linalg.norm(err - np.einsum("kij,kj->ki", jac, act.numpy()), axis=1))

    class Net:
        def deterministic(self, obs):
            return torch.zeros(len(obs), 8)

    class Agent:
        critic1 = Critic()

    size = np.linalg.norm(err, axis=1)
    row = critic_view(Agent(), Net(), model, env, env.observe(), gamma=0.99)
    for share in SHARES:
        assert row[f"q_gain_{share:g}"] == pytest.approx(share * np.median(size), rel=1e-4)  # float32 actions
        assert row[f"worth_{share:g}"] > 0
    # a policy that stands still keeps what the largest closing step gained
    assert row["closed_after_1_mm"] == pytest.approx(row["closed_after_20_mm"])
    assert row["closed_after_1_mm"] < 0.6 * row["closed_standing_mm"]
    assert np.array_equal(env.q, q0)
