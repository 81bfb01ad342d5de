"""Each algorithm learns a tiny task through the real training loop; exact checkpoint resume;
`boomd train` end to end (run files per learn.export's contract, logs, figure, resume)."""

import json

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from learn.config import TrainConfig  # noqa: E402
from learn.loop import Trainer  # noqa: E402


class ReachEnv:
    """A point in 2-D reaching a random target in 25 steps of ≤ 0.15: the tiny task."""

    def __init__(self, n=8, dim=2, horizon=25, seed=0):
        self.n, self.dim, self.horizon = n, dim, horizon
        self.obs_dim, self.act_dim = 2 * dim, dim
        self.rng = np.random.default_rng(seed)
        self.pos, self.target, self.t = np.zeros((n, dim)), np.zeros((n, dim)), np.zeros(n, int)

    def _reset(self, idx):
        self.pos[idx] = self.rng.uniform(-1, 1, (len(idx), self.dim))
        self.target[idx] = self.rng.uniform(-1, 1, (len(idx), self.dim))
        self.t[idx] = 0

    def _obs(self):
        return np.concatenate([self.target - self.pos, self.pos], 1)

    def reset(self):
        self._reset(np.arange(self.n))
        return self._obs()

    def step(self, a):
        self.pos = np.clip(self.pos + 0.15 * np.clip(a, -1, 1), -1.5, 1.5)
        self.t += 1
        dist = np.linalg.norm(self.pos - self.target, axis=1)
        obs, trunc = self._obs(), self.t >= self.horizon
        info = {"current_mm": dist * 1000, "preview_mm": dist * 1000, "paper_reward": -dist}
        done = np.flatnonzero(trunc)
        if done.size:
            info["final_obs"] = obs[done].copy()
            self._reset(done)
            obs[done] = self._obs()[done]
        return obs, -dist, np.zeros(self.n, bool), trunc, info

    def get_state(self):
        return {"rng": self.rng.bit_generator.state, "pos": self.pos.copy(), "target": self.target.copy(), "t": self.t.copy()}

    def set_state(self, s):
        self.rng.bit_generator.state = s["rng"]
        self.pos, self.target, self.t = s["pos"].copy(), s["target"].copy(), s["t"].copy()


def rollout(act, episodes=64, seed=123):
    env = ReachEnv(episodes, seed=seed)
    obs, ret = env.reset(), np.zeros(episodes)
    for _ in range(env.horizon):
        obs, r, _, _, info = env.step(act(obs))
        ret += r
    return ret.mean(), info["current_mm"].mean() / 1000


@pytest.mark.parametrize("algo", ["dsac-t", "sac", "td3", "ddpg"])
def test_each_algorithm_learns_the_reach_task(algo):
    cfg = TrainConfig(algo=algo, hidden=[64, 64], batch_size=64, warmup=400, env_steps_per_iter=8, gamma=0.9,
                      log_alpha_init=-2.0, iterations=500, seed=0)
    tr = Trainer(cfg, None, env=ReachEnv(8, seed=0))
    zero_return, zero_dist = rollout(lambda o: np.zeros((len(o), 2)))
    init_return, _ = rollout(tr.act_numpy)
    for _ in range(cfg.iterations):
        tr.train_iteration()
    final_return, final_dist = rollout(tr.act_numpy)
    # standing still scores about −24.5 with 0.98 left; a good policy about −6 with ≈ 0.1 left
    assert final_return > 0.55 * zero_return and final_return > 0.55 * init_return, (final_return, zero_return)
    assert final_dist < 0.5 * zero_dist, (final_dist, zero_dist)


def _boom_cfg(algo, **kw):
    base = dict(algo=algo, hidden=[32, 32], batch_size=32, warmup=64, env_steps_per_iter=4, horizon=15,
                eval_horizon=10, eval_episodes=3, final_eval_episodes=3, eval_every=1000, log_every=5, seed=3)
    base.update(kw)
    return TrainConfig(**base)


@pytest.mark.parametrize("algo", ["dsac-t", "td3"])
def test_checkpoint_resume_restores_the_run_exactly(tmp_path, algo):
    # the boom env with domain randomisation and the shaped reward: all their state is saved too
    cfg = _boom_cfg(algo, reward="shaped", domain_randomization=True)
    tr = Trainer(cfg, None)
    for _ in range(25):  # past several episode ends (horizon 15 ≈ every 15 iterations)
        tr.train_iteration()
    ckpt = tr.save_checkpoint(tmp_path / "ckpt.pt")
    obs = tr.obs.copy()

    def go(trainer, n=12):
        out = []
        for _ in range(n):
            info = trainer.train_iteration()
            out.append((sorted(info.items()), trainer.buffer.act[(trainer.buffer.pos - 1) % trainer.buffer.capacity].copy()))
        return out

    first = go(tr)
    resumed = Trainer.from_checkpoint(ckpt)
    np.testing.assert_array_equal(resumed.obs, obs)
    second = go(resumed)
    for (la, aa), (lb, ab) in zip(first, second):
        assert la == lb  # the very same losses, bit for bit
        np.testing.assert_array_equal(aa, ab)  # and the same exploration actions
    probe = np.random.default_rng(0).normal(size=(4, tr.env.obs_dim))
    np.testing.assert_array_equal(tr.act_numpy(probe), resumed.act_numpy(probe))
    # a fresh trainer (not resumed) would have drifted: the comparison can fail
    fresh = Trainer(cfg, None)
    fresh.warmup()
    assert sorted(fresh.train_iteration().items()) != first[0][0]


def test_boomd_train_cli_writes_the_run_and_resumes(tmp_path):
    from boomd.cli import main
    from boomd.policy import load_policy
    from boomd.task import ObservationLayout

    out = tmp_path / "run"
    cfg_file = tmp_path / "tiny.yaml"
    cfg_file.write_text("hidden: [32, 32]\nbatch_size: 32\nwarmup: 64\nhorizon: 15\neval_horizon: 10\n"
                        "eval_episodes: 3\nfinal_eval_episodes: 4\nlog_every: 10\ncheckpoint_every: 20\n")
    argv = ["train", "--algo", "sac", "--repr", "cart-nonpreview", "--seed", "2", "--iterations", "20",
            "--env-steps-per-iter", "4", "--eval-every", "10", "--config", str(cfg_file), "--out", str(out), "--quiet"]
    assert main(argv) == 0
    for name in ("run.json", "policy_layers.npz", "progress.csv", "eval.csv", "learning_curve.png",
                 "checkpoints/iter_0000020.pt", "config.yaml"):
        assert (out / name).exists(), name
    run = json.loads((out / "run.json").read_text())
    assert run["algo"] == "sac" and run["seed"] == 2 and run["iterations"] == 20
    assert run["observation"]["representation"] == "cart-nonpreview" and run["config"]["hidden"] == [32, 32]
    assert run["eval"]["episodes"] == 4 and run["command"] and run["wall_time_s"] > 0
    with np.load(out / "policy_layers.npz") as z:
        assert z["W0"].shape == (32, ObservationLayout("cart-nonpreview").dim) and z["W2"].shape == (8, 32)
    evals = (out / "eval.csv").read_text().strip().splitlines()
    assert [int(r.split(",")[0]) for r in evals[1:]] == [0, 10, 20]
    # resume to 40 iterations: the CSV continues from the checkpoint, the run files are rewritten
    assert main(["train", "--resume", str(out / "checkpoints" / "iter_0000020.pt"), "--iterations", "40", "--quiet"]) == 0
    assert json.loads((out / "run.json").read_text())["iterations"] == 40
    evals = (out / "eval.csv").read_text().strip().splitlines()
    assert [int(r.split(",")[0]) for r in evals[1:]] == [0, 10, 20, 30, 40]
    del load_policy  # the numpy runtime's own tests cover the exported file


def test_config_errors_name_the_key(tmp_path):
    from boomd.errors import ValidationError

    bad = tmp_path / "bad.yaml"
    bad.write_text("batch_sise: 12\n")
    with pytest.raises(ValidationError, match="batch_sise"):
        TrainConfig.from_yaml(bad)
    with pytest.raises(ValidationError, match="config.gamma"):
        TrainConfig(gamma=1.5)
    with pytest.raises(ValidationError, match="config.representation"):
        TrainConfig(representation="polar")
    with pytest.raises(ValidationError, match=r"config.actor_average_candidates: .*repeats a window"):
        TrainConfig(actor_average_iterations=2500, actor_average_candidates=[1000, 2500])
    with pytest.raises(ValidationError, match=r"config.actor_average_candidates\[1\]"):
        TrainConfig(actor_average_candidates=[1000, 0])
    for entry in ("uniform:0", "uniform:x", "mean:10", True, 2.5):
        with pytest.raises(ValidationError, match=r"config.actor_average_candidates\[0\]: expected an iteration count"):
            TrainConfig(actor_average_candidates=[entry])
    with pytest.raises(ValidationError, match=r"candidates\[1\]: 'uniform:60000' averages more iterations than the run"):
        TrainConfig(iterations=50_000, actor_average_candidates=[1000, "uniform:60000"])
    with pytest.raises(ValidationError, match=r"config.actor_average_candidates: .*repeats a window"):
        TrainConfig(actor_average_candidates=["uniform:1000", "uniform:1000"])
    TrainConfig(actor_average_iterations=1000, actor_average_candidates=["uniform:1000"])  # another kind of average
    with pytest.raises(ValidationError, match="config.validation_seed: is eval_seed"):
        TrainConfig(validation_seed=TrainConfig().eval_seed)


def test_train_without_torch_says_so(monkeypatch):
    import sys

    from boomd.commands import train
    from boomd.errors import BoomdError

    monkeypatch.setitem(sys.modules, "torch", None)
    with pytest.raises(BoomdError, match="needs torch"):
        train._require_torch()


def test_defaults_are_the_papers_and_gops():
    cfg = TrainConfig()
    assert (cfg.hidden, cfg.lr, cfg.iterations) == ([256, 256], 1e-3, 50_000)
    assert (cfg.gamma, cfg.tau, cfg.replay_size, cfg.warmup, cfg.batch_size, cfg.env_steps_per_iter,
            cfg.policy_delay) == (0.99, 0.005, 1_000_000, 10_000, 256, 20, 2)


def test_domain_randomization_lags_the_valves_and_adds_encoder_noise():
    from learn.envs import Batched

    nominal = Batched(6, horizon=50, seed=5)
    dr = Batched(6, horizon=50, seed=5, domain_randomization=True)
    nominal.reset()
    dr.reset()
    q0 = nominal.base.q.copy()
    np.testing.assert_array_equal(dr.base.q, q0)  # same starts and targets: only the actuators differ
    ones = np.ones((6, 8))
    nominal.step(ones)
    obs, *_ = dr.step(ones)
    full = np.abs(nominal.base.q - q0)
    moved = np.abs(dr.base.q - q0)
    unclipped = full > 0
    # first-order lag (τ 0.1–0.2 s) after a dead time of up to 40 ms, from rest: well under a full step
    # at a_max (the exact lag gives 8–39 % of it in the first 100 ms)
    assert np.all(moved[unclipped] < 0.5 * full[unclipped]) and np.all(moved[unclipped] > 0.05 * full[unclipped])
    exact = dr.layout.build(dr.model, dr.base.q, dr.base.collar, dr.base.toe)
    assert 0 < np.abs(obs - exact)[:, :8].max() < 1e-3  # one encoder count, on the joints only


def test_shaped_reward_adds_a_log_precision_term():
    from learn.envs import Batched, shaped_reward

    paper = Batched(4, seed=1)
    shaped = Batched(4, seed=1, reward="shaped", shaping_weight=0.02)
    paper.reset()
    shaped.reset()
    a = np.full((4, 8), 0.3)
    _, r_paper, _, _, info = paper.step(a)
    _, r_shaped, _, _, info_s = shaped.step(a)
    np.testing.assert_allclose(info_s["paper_reward"], r_paper)
    np.testing.assert_allclose(r_shaped - r_paper,
                               -0.02 * (np.log1p(info["current_mm"]) + np.log1p(info["preview_mm"])))
    assert shaped_reward(np.zeros(1), np.zeros(1), 0.02)[0] == 0.0


def test_grad_steps_per_iter_runs_that_many_updates_per_env_step():
    cfg = _boom_cfg("dsac-t", grad_steps_per_iter=3)
    tr = Trainer(cfg, None)
    calls = []
    real = tr.agent.update
    tr.agent.update = lambda b, it: (calls.append(it), real(b, it))[1]
    tr.warmup()
    steps0 = tr.env_steps
    for _ in range(2):
        tr.train_iteration()
    assert calls == [1, 2, 3, 4, 5, 6]  # the agent sees gradient steps (its policy delay counts them)
    assert tr.env_steps - steps0 == 2 * cfg.env_steps_per_iter and tr.iteration == 2


def test_an_averaged_actor_is_evaluated_and_exported_and_survives_a_resume(tmp_path):
    from learn.loop import train

    cfg = _boom_cfg("dsac-t", actor_average_iterations=4, iterations=12, checkpoint_every=6)
    tr = Trainer(cfg, None)
    tr.warmup()
    expected = [p.detach().clone() for p in tr.agent.actor.parameters()]
    for _ in range(8):
        tr.train_iteration()
        for e, p in zip(expected, tr.agent.actor.parameters()):  # the moving average over about 4 iterations
            e.mul_(0.75).add_(p.detach(), alpha=0.25)
    for e, p in zip(expected, tr.actor_average.parameters()):
        torch.testing.assert_close(p, e)
    probe = np.random.default_rng(0).normal(size=(4, tr.env.obs_dim))
    online = tr.act_numpy(probe, actor=tr.agent.actor)
    assert np.abs(tr.act_numpy(probe) - online).max() > 1e-6  # evaluations see the average, not the online actor
    resumed = Trainer.from_checkpoint(tr.save_checkpoint(tmp_path / "ckpt.pt"))
    np.testing.assert_array_equal(resumed.act_numpy(probe), tr.act_numpy(probe))

    out = tmp_path / "run"
    train(cfg, out)
    run = json.loads((out / "run.json").read_text())
    assert set(run["eval_online_actor"]) >= {"current_mm", "preview_mm", "episodes"}
    assert run["eval_online_actor"]["current_mm"] != run["eval"]["current_mm"]
    ckpt = Trainer.from_checkpoint(out / "checkpoints" / "iter_0000012.pt")
    with np.load(out / "policy_layers.npz") as z:  # the exported file is the averaged actor's
        np.testing.assert_allclose(z["W0"], ckpt.actor_average.export_layers()[0][0], rtol=1e-6)


def test_candidate_windows_are_averaged_alike_and_compared_on_validation_and_held_out_targets(tmp_path):
    from learn.envs import eval_holes
    from learn.loop import evaluate_policy, train

    cfg = _boom_cfg("dsac-t", actor_average_iterations=4, actor_average_candidates=[2, 8], iterations=12,
                    checkpoint_every=6)
    tr = Trainer(cfg, None)
    tr.warmup()
    expected = {n: [p.detach().clone() for p in tr.agent.actor.parameters()] for n in (2, 8)}
    for _ in range(6):
        tr.train_iteration()
        for n, ps in expected.items():
            for e, p in zip(ps, tr.agent.actor.parameters()):
                e.mul_(1 - 1 / n).add_(p.detach(), alpha=1 / n)
    for n, ps in expected.items():
        for e, p in zip(ps, tr.average_candidates[n].parameters()):
            torch.testing.assert_close(p, e)
    probe = np.random.default_rng(0).normal(size=(4, tr.env.obs_dim))
    resumed = Trainer.from_checkpoint(tr.save_checkpoint(tmp_path / "ckpt.pt"))
    for n in (2, 8):  # a resume keeps every window
        np.testing.assert_array_equal(resumed.act_numpy(probe, resumed.average_candidates[n]),
                                      tr.act_numpy(probe, tr.average_candidates[n]))

    out = tmp_path / "run"
    result = train(cfg, out)
    run = json.loads((out / "run.json").read_text())
    rows = run["eval_average_candidates"]
    assert [r["actor_average_iterations"] for r in rows] == [0, 2, 4, 8] and result["candidates"] == rows
    by_n = {r["actor_average_iterations"]: r for r in rows}
    assert by_n[4]["held_out"] == {k: run["eval"][k] for k in by_n[4]["held_out"]}  # the evaluated actor's figures
    assert by_n[0]["held_out"] == run["eval_online_actor"]
    ckpt = Trainer.from_checkpoint(out / "checkpoints" / "iter_0000012.pt")
    validation = eval_holes(cfg.validation_seed, cfg.final_eval_episodes)
    assert not np.allclose([h.collar_mm for h in validation], [h.collar_mm for h in eval_holes(cfg.eval_seed, 3)])
    again = evaluate_policy(lambda obs: ckpt.act_numpy(obs, ckpt.average_candidates[8]), cfg, ckpt.model,
                            len(validation), validation)
    assert by_n[8]["validation"]["current_mm"] == pytest.approx(again["current_mm"], rel=1e-9)
    assert by_n[8]["validation"]["current_mm"] != by_n[8]["held_out"]["current_mm"]
    with np.load(out / "policy_layers.npz") as z:  # the export is still the evaluated (4-iteration) average
        np.testing.assert_allclose(z["W0"], ckpt.actor_average.export_layers()[0][0], rtol=1e-6)


def test_a_uniform_candidate_is_the_plain_mean_of_the_last_iterations_and_survives_a_resume_inside_them(tmp_path):
    from learn.loop import train

    cfg = _boom_cfg("dsac-t", actor_average_iterations=2, actor_average_candidates=[10, 4, "uniform:4"], iterations=12,
                    checkpoint_every=10)
    tr = Trainer(cfg, None)
    tr.warmup()
    tail = []
    for it in range(1, 13):
        tr.train_iteration()
        if it > 8:  # the last 4 of the run's 12 iterations, weighted alike
            tail.append([p.detach().clone() for p in tr.agent.actor.parameters()])
        if it == 10:
            resumed = Trainer.from_checkpoint(tr.save_checkpoint(tmp_path / "ckpt.pt"))
    assert tr.uniform_counts == {("uniform", 4): 4}
    for i, p in enumerate(tr.averages[("uniform", 4)].parameters()):
        torch.testing.assert_close(p, torch.stack([t[i] for t in tail]).mean(0))
    for _ in range(2):  # continued from inside the tail: the same mean
        resumed.train_iteration()
    probe = np.random.default_rng(0).normal(size=(4, tr.env.obs_dim))
    np.testing.assert_allclose(resumed.act_numpy(probe, resumed.averages[("uniform", 4)]),
                               tr.act_numpy(probe, tr.averages[("uniform", 4)]), rtol=1e-5, atol=1e-6)
    assert np.abs(tr.act_numpy(probe, tr.averages[("uniform", 4)]) - tr.act_numpy(probe, tr.averages[4])).max() > 1e-6

    out = tmp_path / "run"
    rows = train(cfg, out)["candidates"]
    assert [(r["actor_average_iterations"], r.get("average")) for r in rows] == \
        [(0, None), (2, None), (4, None), (10, None), (4, "uniform")]
    assert rows == json.loads((out / "run.json").read_text())["eval_average_candidates"]

    # the compared averages are exported by their labels, numpy only, with their own held-out figures
    from boomd.errors import BoomdError
    from boomd.policy import load_policy
    from learn.export import AVERAGE_LAYERS, export_run

    ckpt = Trainer.from_checkpoint(out / "checkpoints" / "iter_0000012.pt")
    for label, actor, row in (("uniform:4", ckpt.averages[("uniform", 4)], rows[4]), ("0", ckpt.agent.actor, rows[0])):
        export_run(out, tmp_path / f"{label}.npz".replace(":", "-"), ckpt.model, onnx=False, average=label)
        policy = load_policy(tmp_path / f"{label}.npz".replace(":", "-"), ckpt.model)
        assert policy.metadata["actor_average"] == label
        assert policy.metadata["eval"]["training"] == {**row["held_out"], "eval_seed": cfg.eval_seed,
                                                       "eval_start": cfg.eval_start, "eval_horizon": cfg.eval_horizon}
        obs = np.random.default_rng(1).normal(size=(3, tr.env.obs_dim))
        np.testing.assert_allclose(policy.act(obs), ckpt.act_numpy(obs, actor), atol=1e-5)
    for label in ("uniform:8", "mean:4"):
        with pytest.raises(BoomdError, match=f"run.json: no average '{label}'; the run compared 0, 2, 4, 10, uniform:4$"):
            export_run(out, tmp_path / "x.npz", ckpt.model, onnx=False, average=label)
    with np.load(out / AVERAGE_LAYERS) as z:
        written = {k: z[k] for k in z.files}
    (out / AVERAGE_LAYERS).unlink()  # a run finished before the file existed: a resume of it writes it
    train(cfg, resume=out / "checkpoints" / "last.pt")
    with np.load(out / AVERAGE_LAYERS) as z:
        assert set(z.files) == set(written) and all(np.array_equal(z[k], written[k]) for k in z.files)

    ema = tmp_path / "ema"  # from an earlier checkpoint it would be other weights than run.json's figures
    train(cfg.replace(actor_average_candidates=[4], checkpoint_every=6), ema)
    (ema / AVERAGE_LAYERS).unlink()
    with pytest.raises(BoomdError, match="iter_0000006.pt: at iteration 6, but the run finished at 12"):
        train(cfg, resume=ema / "checkpoints" / "iter_0000006.pt", iterations=6)
    assert not (ema / AVERAGE_LAYERS).exists()


def test_a_uniform_mean_refuses_a_continuation_that_would_hold_other_iterations_than_its_last_n(tmp_path):
    from boomd.errors import BoomdError

    cfg = _boom_cfg("dsac-t", actor_average_candidates=["uniform:4"], iterations=12, checkpoint_every=10)
    tr = Trainer(cfg, None)
    tr.warmup()
    for _ in range(10):
        tr.train_iteration()
    inside = tr.save_checkpoint(tmp_path / "at10.pt")  # 2 of the 4 iterations in
    with pytest.raises(BoomdError, match=r"at10.pt: the plain mean uniform:4 cannot continue at iteration 10 of 11: "
                                         r"it would hold 2 of the 3"):
        Trainer.from_checkpoint(inside, iterations=11)
    longer = Trainer.from_checkpoint(inside, iterations=16)  # its tail now begins at 13: it starts afresh there
    assert longer.uniform_counts == {("uniform", 4): 0}
    for _ in range(6):
        longer.train_iteration()
    assert longer.uniform_counts == {("uniform", 4): 4}
