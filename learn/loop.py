"""The one off-policy training loop every algorithm in learn/algos runs in.

warm-up (uniform random actions) → per iteration: one batched env step (env_steps_per_iter
transitions) and one gradient step of the agent; every `eval_every` iterations a
deterministic evaluation on fixed held-out targets; CSV + TensorBoard logs, checkpoints
that restore the run exactly, and at the end the run files (learn.export's contract) and a
learning-curve PNG.

A run started again in its output directory with the same configuration continues from its
newest checkpoint (learn.rundir decides; another configuration there is refused), so an
interrupted run loses only the iterations since that checkpoint.
"""

from __future__ import annotations

import copy
import csv
import json
import time
from collections import deque
from pathlib import Path

import numpy as np
import torch

from boomd.errors import BoomdError
from boomd.model import default_model
from boomd.plans import Hole
from learn.algos import make_agent
from learn.config import TrainConfig, average_key, average_label, average_order, compared_row
from learn.envs import Batched, eval_holes, shaped_reward
from learn.networks import polyak
from learn.replay import ReplayBuffer
from learn.rundir import CHECKPOINT_DIR, RESULT_NEUTRAL_KEYS, RunMismatch, checkpoint_files, checkpoint_name, \
    check_run_dir, config_differences, finished_result

CHECKPOINT_FORMAT = "boomd-train-checkpoint-1"
EVAL_FIELDS = ["iteration", "env_steps", "wall_s", "return", "return_shaped", "current_mm", "preview_mm",
               "current_mm_median", "preview_mm_median", "within_10mm"]


def evaluation_env(cfg: TrainConfig, model, holes: list[Hole], start: str | None = None):
    """One batched env on fixed targets, each from cfg.eval_start (or `start`) drawn from the eval seed."""
    from sim_bridge.envs import BatchedHoleSeekingEnv, start_postures

    start = start or cfg.eval_start
    n = len(holes)
    env = BatchedHoleSeekingEnv(n, model, cfg.representation, cfg.scaling, start,
                                cfg.eval_horizon + 1, seed=cfg.eval_seed, target_pool=1)
    env.collar = np.array([h.collar_mm for h in holes])
    env.toe = np.array([h.toe_mm for h in holes])
    env.q = start_postures(model, np.random.default_rng(cfg.eval_seed + 1), n, start, env.collar, env.toe)
    env.t[:] = 0
    return env


def evaluate_policy(act, cfg: TrainConfig, model, episodes: int, holes: list[Hole] | None = None) -> dict:
    """Run the deterministic policy `act(obs ndarray) -> ndarray in [−1, 1]` once on each of
    `episodes` fixed targets (the eval seed), from cfg.eval_start, for cfg.eval_horizon steps.
    Returns the mean paper return (and the shaped one), and the final-step errors."""
    holes = holes or eval_holes(cfg.eval_seed, episodes)
    n = len(holes)
    env = evaluation_env(cfg, model, holes)
    obs = env.observe()
    ret, ret_shaped = np.zeros(n), np.zeros(n)
    for _ in range(cfg.eval_horizon):
        obs, r, _, _, info = env.step(act(obs))
        ret += r
        ret_shaped += r + shaped_reward(info["current_mm"], info["preview_mm"], cfg.shaping_weight)
    cur, prev = info["current_mm"], info["preview_mm"]
    return {"return": float(ret.mean()), "return_std": float(ret.std()), "return_shaped": float(ret_shaped.mean()),
            "current_mm": float(cur.mean()), "preview_mm": float(prev.mean()),
            "current_mm_median": float(np.median(cur)), "preview_mm_median": float(np.median(prev)),
            "within_10mm": float(((cur <= 10.0) & (prev <= 10.0)).mean()), "episodes": n}


class Trainer:
    """Holds everything a run is: env, agent, replay, counters, RNGs, logs."""

    def __init__(self, cfg: TrainConfig, out_dir: str | Path | None = None, tensorboard: bool = True, env=None,
                 keep_checkpoints: int | None = None):
        self.cfg = cfg
        self.keep_checkpoints = keep_checkpoints  # None: keep every checkpoint; n: only the newest n
        torch.set_num_threads(cfg.threads)
        self.model = default_model()
        # `env`: any batched env with this interface (tests use a tiny reach task)
        self.env = env or Batched(cfg.num_envs, self.model, cfg.representation, cfg.scaling, cfg.start, cfg.horizon,
                           seed=cfg.seed, reward=cfg.reward, shaping_weight=cfg.shaping_weight,
                           domain_randomization=cfg.domain_randomization, backend=cfg.backend)
        self.agent = make_agent(cfg.algo, self.env.obs_dim, self.env.act_dim, cfg, cfg.device)
        self.device = self.agent.device
        # The evaluated and exported actor where cfg.actor_average_iterations asks for a weight average (why:
        # results/factors/README.md, "Averaged actor"); it never acts in training.
        # Every weight average by its window: the evaluated one and cfg.actor_average_candidates (compared at the
        # end, compare_averages), all updated alike.
        # Keys: N (exponential) or ("uniform", N) (learn.config.average_key).
        keys = ([int(cfg.actor_average_iterations)] if cfg.actor_average_iterations else []) \
            + [average_key(e) for e in cfg.actor_average_candidates]
        self.averages = {k: copy.deepcopy(self.agent.actor).requires_grad_(False) for k in keys}
        self.uniform_counts = {k: 0 for k in keys if isinstance(k, tuple)}  # iterations in each plain mean so far
        self.online_final = None  # the online actor's final evaluation, where the averaged one is evaluated
        self.candidates_final = None
        self.buffer = ReplayBuffer(self.env.obs_dim, self.env.act_dim, cfg.replay_size, seed=cfg.seed + 2)
        self.warm_rng = np.random.default_rng(cfg.seed + 3)
        self.iteration = 0
        self.env_steps = 0
        self.wall_s = 0.0
        self.obs = self.env.reset()
        self.ep_return = np.zeros(self.env.n)
        self.finished = deque(maxlen=100)  # (paper return, final current mm, final preview mm) of training episodes
        self.evals: list[dict] = []
        self._loss_sums: dict[str, float] = {}
        self._loss_counts: dict[str, int] = {}
        self.out_dir = Path(out_dir) if out_dir else None
        self._tb = None
        self._want_tb = tensorboard
        self.command = None
        self.resumed_at: list[int] = []  # the iterations this run was continued from
        self.last_errors_mm = (float("nan"), float("nan"))

    # --- sampling -----------------------------------------------------------------
    def _collect(self, random: bool) -> None:
        n = self.env.n
        if random:
            action = self.warm_rng.uniform(-1.0, 1.0, (n, self.env.act_dim))
        else:
            obs_t = torch.as_tensor(self.obs, dtype=torch.float32, device=self.device)
            action = self.agent.explore(obs_t).cpu().numpy().astype(np.float64)
        next_obs, rew, term, trunc, info = self.env.step(action)
        stored_next = next_obs
        done_idx = np.flatnonzero(trunc)
        if done_idx.size:
            stored_next = next_obs.copy()
            stored_next[done_idx] = info["final_obs"]
        self.buffer.add(self.obs, action, rew, stored_next, term)
        self.ep_return += info["paper_reward"]
        for i in done_idx:
            self.finished.append((self.ep_return[i], info["current_mm"][i], info["preview_mm"][i]))
            self.ep_return[i] = 0.0
        self.obs = next_obs
        self.env_steps += n
        self.last_errors_mm = (float(info["current_mm"].mean()), float(info["preview_mm"].mean()))

    def warmup(self) -> None:
        while len(self.buffer) < self.cfg.warmup:
            self._collect(random=True)

    def _batch(self) -> dict[str, torch.Tensor]:
        b = self.buffer.sample(self.cfg.batch_size)
        return {k: torch.as_tensor(v, device=self.device) for k, v in b.items()}

    def train_iteration(self) -> dict[str, float]:
        """One iteration: one batched env step, then grad_steps_per_iter gradient steps. Returns the last losses."""
        if len(self.buffer) < self.cfg.warmup:
            self.warmup()
        self._collect(random=False)
        self.iteration += 1
        g = self.cfg.grad_steps_per_iter
        for k in range(g):  # the agent counts gradient steps (its policy delay)
            info = self.agent.update(self._batch(), (self.iteration - 1) * g + k + 1)
            for key, val in info.items():
                self._loss_sums[key] = self._loss_sums.get(key, 0.0) + val
                self._loss_counts[key] = self._loss_counts.get(key, 0) + 1
        for key, average in self.averages.items():
            if isinstance(key, int):
                polyak(average, self.agent.actor, 1.0 / key)
            elif self.iteration > self.cfg.iterations - key[1]:  # inside the plain mean's tail of the run
                self.uniform_counts[key] += 1
                polyak(average, self.agent.actor, 1.0 / self.uniform_counts[key])
        return info

    @property
    def actor_average(self):
        """The evaluated and exported average (cfg.actor_average_iterations), or None."""
        return self.averages.get(self.cfg.actor_average_iterations)

    @property
    def average_candidates(self) -> dict:
        """The averages kept only to be compared (cfg.actor_average_candidates)."""
        return {n: a for n, a in self.averages.items() if n != self.cfg.actor_average_iterations}

    @property
    def compared_actors(self) -> dict:
        """The online actor (0) and every weight average, by key: what compare_averages measures."""
        return {0: self.agent.actor, **self.averages}

    @property
    def evaluated_actor(self):
        """The actor that evaluations measure and the export writes."""
        return self.agent.actor if self.actor_average is None else self.actor_average

    def act_numpy(self, obs: np.ndarray, actor=None) -> np.ndarray:
        with torch.no_grad():
            a = (self.evaluated_actor if actor is None else actor).deterministic(torch.as_tensor(obs, dtype=torch.float32, device=self.device))
        return a.cpu().numpy().astype(np.float64)

    def evaluate(self, episodes: int | None = None, actor=None) -> dict:
        row = evaluate_policy(lambda obs: self.act_numpy(obs, actor), self.cfg, self.model,
                              episodes or self.cfg.eval_episodes)
        row.update(iteration=self.iteration, env_steps=self.env_steps, wall_s=self.wall_s)
        return row

    def compare_averages(self, final: dict) -> list[dict]:
        """The online actor, the evaluated one and every candidate average, each on the held-out targets and on
        the validation targets: a window is chosen on the latter and reported on the former. `final`: the
        evaluated actor's held-out figures, already measured."""
        cfg = self.cfg
        actors = self.compared_actors
        validation = eval_holes(cfg.validation_seed, cfg.final_eval_episodes)
        rows = []
        for n, actor in sorted(actors.items(), key=lambda kv: average_order(kv[0])):
            if actor is self.evaluated_actor:
                held_out = final
            elif n == 0 and self.online_final:
                held_out = self.online_final
            else:
                held_out = self.evaluate(cfg.final_eval_episodes, actor=actor)
            on_validation = evaluate_policy(lambda obs, a=actor: self.act_numpy(obs, a), cfg, self.model,
                                            len(validation), validation)
            rows.append({**compared_row(n), "held_out": _figures(held_out), "validation": _figures(on_validation)})
        return rows

    # --- the run ------------------------------------------------------------------
    def run(self, iterations: int | None = None, progress=None) -> dict:
        """Train up to `iterations` (default cfg.iterations) total, evaluating, logging and
        checkpointing on the way; returns the final evaluation. `progress(trainer, note)` is
        called every log_every iterations."""
        cfg = self.cfg
        total = iterations or cfg.iterations
        if self.out_dir:
            self.out_dir.mkdir(parents=True, exist_ok=True)
            (self.out_dir / "config.yaml").write_text(_yaml(cfg.to_dict()))
        t_last = time.perf_counter()
        it_last = self.iteration
        self._wall_at_log = self.wall_s
        rate = 0.0
        if not self.evals:
            self._record_eval(self.evaluate())
            t_last = time.perf_counter()
        while self.iteration < total:
            self.train_iteration()
            now = time.perf_counter()
            self.wall_s += now - t_last
            t_last = now
            it = self.iteration
            if it % cfg.log_every == 0 or it == total:
                rate = (it - it_last) / max(self.wall_s - getattr(self, "_wall_at_log", 0.0), 1e-9)
                self._wall_at_log, it_last = self.wall_s, it
                self._log_train(rate)
            if it % cfg.eval_every == 0 or it == total:
                self._record_eval(self.evaluate(cfg.final_eval_episodes if it == total else None))
                t_last = time.perf_counter()  # evaluation time is not training time
            if self.out_dir and (it % cfg.checkpoint_every == 0 or it == total):
                self.save_checkpoint(self.out_dir / CHECKPOINT_DIR / checkpoint_name(it))
                t_last = time.perf_counter()
            if progress and (it % cfg.log_every == 0 or it == total):
                progress(self, rate)
        final = self.evals[-1]
        if self.actor_average is not None:  # the online actor beside the averaged one, on the same targets
            self.online_final = self.evaluate(cfg.final_eval_episodes, actor=self.agent.actor)
        if cfg.actor_average_candidates:
            self.candidates_final = self.compare_averages(final)
        if self.out_dir:
            self.write_run_files(final)
            plot_learning_curve(self.evals, self.out_dir / "learning_curve.png", f"{cfg.algo} {cfg.representation} seed {cfg.seed}")
        if self._tb:
            self._tb.flush()
        return final

    # --- logs ---------------------------------------------------------------------
    def train_stats(self) -> dict:
        if not self.finished:  # no episode finished yet: the running envs' errors now
            cur, prev = self.last_errors_mm
            return {"train_return": float("nan"), "train_current_mm": cur, "train_preview_mm": prev}
        arr = np.array(self.finished)
        return {"train_return": float(arr[:, 0].mean()), "train_current_mm": float(arr[:, 1].mean()),
                "train_preview_mm": float(arr[:, 2].mean())}

    def _writer(self):
        if self._tb is None and self._want_tb and self.out_dir:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:  # tensorboard is in the learn extra; the CSVs are written regardless
                self._want_tb = False
                return None
            self._tb = SummaryWriter(str(self.out_dir / "tb"), purge_step=self.iteration + 1)
        return self._tb

    def _append_csv(self, name: str, row: dict, fields: list[str]) -> None:
        if not self.out_dir:
            return
        path = self.out_dir / name
        new = not path.exists()
        with path.open("a", newline="") as fh:
            w = csv.DictWriter(fh, fieldnames=fields, extrasaction="ignore")
            if new:
                w.writeheader()
            w.writerow(row)

    def _log_train(self, rate: float) -> None:
        losses = {k: self._loss_sums[k] / self._loss_counts[k] for k in self._loss_sums}
        self._loss_sums, self._loss_counts = {}, {}
        row = {"iteration": self.iteration, "env_steps": self.env_steps, "wall_s": round(self.wall_s, 3),
               "iters_per_s": round(rate, 2), **self.train_stats(), **losses}
        self.last_train_row = row
        fields = ["iteration", "env_steps", "wall_s", "iters_per_s", "train_return", "train_current_mm",
                  "train_preview_mm", "loss_critic", "loss_actor", "q_mean", "sigma_mean", "omega1", "alpha", "entropy"]
        self._append_csv("progress.csv", row, fields)
        tb = self._writer()
        if tb:
            for k, val in row.items():
                if k != "iteration" and isinstance(val, (int, float)) and np.isfinite(val):
                    tb.add_scalar(f"train/{k}", val, self.iteration)

    def _record_eval(self, row: dict) -> None:
        self.evals.append(row)
        self._append_csv("eval.csv", row, EVAL_FIELDS)
        tb = self._writer()
        if tb:
            for k in ("return", "return_shaped", "current_mm", "preview_mm", "within_10mm"):
                tb.add_scalar(f"eval/{k}", row[k], self.iteration)

    # --- checkpoints --------------------------------------------------------------
    def state(self) -> dict:
        return {"format": CHECKPOINT_FORMAT, "config": self.cfg.to_dict(), "iteration": self.iteration,
                "env_steps": self.env_steps, "wall_s": self.wall_s, "agent": self.agent.state_dict(),
                "buffer": self.buffer.state_dict(), "env": self.env.get_state(), "obs": self.obs.copy(),
                "warm_rng": self.warm_rng.bit_generator.state, "ep_return": self.ep_return.copy(),
                "finished": list(self.finished), "evals": list(self.evals), "torch_rng": torch.get_rng_state(),
                "loss_sums": dict(self._loss_sums), "loss_counts": dict(self._loss_counts),
                "last_errors_mm": self.last_errors_mm, "resumed_at": list(self.resumed_at),
                "actor_average": None if self.actor_average is None else self.actor_average.state_dict(),
                "actor_average_candidates": {n: a.state_dict() for n, a in self.average_candidates.items()},
                "uniform_counts": dict(self.uniform_counts)}

    def save_checkpoint(self, path: str | Path) -> Path:
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = path.with_name(path.name + ".tmp")
        torch.save(self.state(), tmp, pickle_protocol=4)  # protocol 2 stores numpy bytes ~1.5x larger
        tmp.replace(path)
        last = path.parent / "last.pt"
        if last != path:
            last.unlink(missing_ok=True)
            try:
                last.symlink_to(path.name)
            except OSError:
                pass
        if self.keep_checkpoints:  # the older ones go only once the new one is complete
            for _, old in checkpoint_files(path.parent)[:-self.keep_checkpoints]:
                if old != path:
                    old.unlink(missing_ok=True)
        return path

    @classmethod
    def from_checkpoint(cls, path: str | Path, out_dir: str | Path | None = None, keep_checkpoints: int | None = None,
                        **overrides) -> "Trainer":
        """A trainer in exactly the state the checkpoint recorded (overrides: e.g. iterations)."""
        from boomd.errors import BoomdError

        path = Path(path)
        try:
            state = torch.load(path, map_location="cpu", weights_only=False)  # our own file, written above
        except (OSError, RuntimeError, EOFError) as exc:
            raise BoomdError(f"{path}: cannot read the checkpoint: {exc}") from None
        if not isinstance(state, dict) or state.get("format") != CHECKPOINT_FORMAT:
            raise BoomdError(f"{path}: not a boomd training checkpoint")
        cfg = TrainConfig.from_dict(state["config"]).replace(**overrides)
        if out_dir is None:
            out_dir = path.resolve().parent.parent if path.resolve().parent.name == "checkpoints" else None
        tr = cls(cfg, out_dir, keep_checkpoints=keep_checkpoints)
        tr.agent.load_state_dict(state["agent"])
        tr.buffer.load_state_dict(state["buffer"])
        tr.env.set_state(state["env"])
        tr.obs = state["obs"].copy()
        tr.warm_rng.bit_generator.state = state["warm_rng"]
        tr.ep_return = state["ep_return"].copy()
        tr.finished = deque(state["finished"], maxlen=100)
        tr.evals = list(state["evals"])
        tr.iteration, tr.env_steps, tr.wall_s = state["iteration"], state["env_steps"], state["wall_s"]
        torch.set_rng_state(state["torch_rng"])
        # losses summed since the last progress row, the running errors (older checkpoints lack them)
        tr._loss_sums, tr._loss_counts = dict(state.get("loss_sums", {})), dict(state.get("loss_counts", {}))
        tr.last_errors_mm = tuple(state.get("last_errors_mm", tr.last_errors_mm))
        tr.resumed_at = list(state.get("resumed_at", [])) + [tr.iteration]
        saved = {**state.get("actor_average_candidates", {}), tr.cfg.actor_average_iterations: state.get("actor_average")}
        for n, average in tr.averages.items():  # one the checkpoint lacks (switched on for a continuation) starts here
            average.load_state_dict(saved.get(n) or tr.agent.actor.state_dict())
        counts = state.get("uniform_counts", {})
        for key in tr.uniform_counts:  # a plain mean must hold the run's last N iterations, no more, no fewer
            expected = min(max(tr.iteration - (tr.cfg.iterations - key[1]), 0), key[1])
            if expected and (key not in saved or counts.get(key) != expected):
                raise BoomdError(f"{path}: the plain mean {average_label(key)} cannot continue at iteration {tr.iteration} "
                                 f"of {tr.cfg.iterations}: it would hold {counts.get(key, 0) if key in saved else 0} of the "
                                 f"{expected} iterations it needs (the run's length or its candidates changed)")
            tr.uniform_counts[key] = expected  # 0: its tail has not begun (the first tail iteration resets it)
        if tr.out_dir:
            for name in ("progress.csv", "eval.csv"):
                _truncate_csv(tr.out_dir / name, tr.iteration)
        return tr

    # --- outputs ------------------------------------------------------------------
    def write_run_files(self, final: dict) -> None:
        from learn.export import cpu_name, source_revision, write_run_policy

        cfg = self.cfg
        meta = {"algo": cfg.algo, "seed": cfg.seed, "iterations": self.iteration, "env_steps": self.env_steps,
                "wall_time_s": round(self.wall_s, 2), "cpu": cpu_name(), "torch_threads": torch.get_num_threads(),
                "config": cfg.to_dict(), "source_revision": source_revision(),
                "eval": _figures(final)
                | {"eval_seed": cfg.eval_seed, "eval_start": cfg.eval_start, "eval_horizon": cfg.eval_horizon}}
        if self.command:
            meta["command"] = self.command
        if self.resumed_at:  # wall_time_s counts the work kept, not the iterations redone after a stop
            meta["resumed_at_iterations"] = self.resumed_at
        if self.online_final:
            meta["eval_online_actor"] = _figures(self.online_final)
        if self.candidates_final:
            meta["eval_average_candidates"] = self.candidates_final
        write_run_policy(self.out_dir, self.evaluated_actor.export_layers(), self.agent.activation, self.env.layout,
                         self.model, meta)
        if cfg.actor_average_candidates:
            self.write_average_layers()

    def write_average_layers(self) -> None:
        """Every compared actor's layers beside the run files (learn.export.AVERAGE_LAYERS), by the labels
        eval_average_candidates gives them, so the one a validation rule chose can be exported."""
        from learn.export import write_average_layers

        write_average_layers(self.out_dir, {average_label(k): a.export_layers()
                                            for k, a in self.compared_actors.items()})


def _figures(row: dict) -> dict:
    """An evaluation's figures as run.json keeps them."""
    return {k: row[k] for k in ("return", "return_shaped", "current_mm", "preview_mm", "current_mm_median",
                                "preview_mm_median", "within_10mm", "episodes")}


def _truncate_csv(path: Path, iteration: int) -> None:
    """Drop rows logged after the checkpoint (a resumed run writes them again)."""
    if not path.exists():
        return
    with path.open(newline="") as fh:
        rows = list(csv.reader(fh))
    if not rows:
        return
    # (a row cut short by a kill mid-write has fewer fields: dropped too)
    keep = [rows[0]] + [r for r in rows[1:] if len(r) == len(rows[0]) and int(float(r[0])) <= iteration]
    if len(keep) == len(rows):
        return
    with path.open("w", newline="") as fh:
        csv.writer(fh).writerows(keep)


def _yaml(d: dict) -> str:
    import yaml

    return yaml.safe_dump(d, sort_keys=False)


def plot_learning_curve(evals: list[dict], path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = [e["iteration"] for e in evals]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.6))
    ax[0].plot(it, [e["return"] for e in evals], marker=".")
    ax[0].set(xlabel="iteration", ylabel="eval return (paper reward)", title=title)
    ax[1].plot(it, [e["current_mm"] for e in evals], marker=".", label="ε_current")
    ax[1].plot(it, [e["preview_mm"] for e in evals], marker=".", label="ε_preview")
    ax[1].set(xlabel="iteration", ylabel="final error [mm]", yscale="log")
    ax[1].legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def train(cfg: TrainConfig, out_dir=None, resume=None, progress=None, command=None, iterations=None,
          keep_checkpoints: int | None = None, log=None) -> dict:
    """Entry point for `boomd train` (and the sweep's workers). Returns the final evaluation
    plus the run directory.

    `resume`: a checkpoint to continue exactly, with its own configuration (and `iterations`).
    Otherwise a run of `cfg` already in `out_dir` continues from its newest checkpoint, and a
    finished one is returned as it is; a run of another configuration there is refused
    (learn.rundir.RunMismatch, naming the keys), and so is a directory another process is
    training in (learn.rundir.RunBusy)."""
    import contextlib

    from learn.rundir import locked

    target = out_dir
    if target is None and resume:  # from_checkpoint's default: the run the checkpoint is in
        r = Path(resume).resolve()
        target = r.parent.parent if r.parent.name == CHECKPOINT_DIR else None
    with locked(target) if target else contextlib.nullcontext():
        return _train(cfg, out_dir, resume, progress, command, iterations, keep_checkpoints, log)


def _train(cfg, out_dir, resume, progress, command, iterations, keep_checkpoints, log) -> dict:
    from learn.export import RUN_JSON

    if resume:
        tr = Trainer.from_checkpoint(resume, out_dir, keep_checkpoints,
                                     **({"iterations": iterations} if iterations else {}))
    else:
        ckpt = check_run_dir(out_dir, cfg) if out_dir else None
        # finished, its checkpoints gone (a committed run keeps only its run files): read back
        done = finished_result(out_dir, cfg.iterations) if out_dir and ckpt is None else None
        if done:
            return done
        if ckpt is None:
            tr = Trainer(cfg, out_dir, keep_checkpoints=keep_checkpoints)
            for name in ("progress.csv", "eval.csv"):  # rows of a sitting stopped before its first checkpoint
                if out_dir:
                    (Path(out_dir) / name).unlink(missing_ok=True)
        else:
            tr = Trainer.from_checkpoint(ckpt, out_dir, keep_checkpoints,
                                         **{k: getattr(cfg, k) for k in RESULT_NEUTRAL_KEYS})
            diffs = config_differences(tr.cfg.to_dict(), cfg.to_dict())
            if diffs:  # config.yaml agreed; the checkpoint itself must too
                raise RunMismatch(f"{ckpt} was written by another configuration than {out_dir}/config.yaml "
                                  f"says ({', '.join(diffs)}); remove the run directory to train it again")
            if log:
                log(f"{out_dir}: continuing from {ckpt.name} (iteration {tr.iteration} of {cfg.iterations})")
    tr.command = command
    if tr.out_dir and tr.iteration >= tr.cfg.iterations and (tr.out_dir / RUN_JSON).exists():
        final = tr.evals[-1]  # finished before: its run files stand as they were written
        tr.resumed_at.pop()  # loading it continued nothing
        from learn.export import AVERAGE_LAYERS
        if tr.cfg.actor_average_candidates and not (tr.out_dir / AVERAGE_LAYERS).exists():
            finished_at = json.loads((tr.out_dir / RUN_JSON).read_text()).get("iterations")
            if tr.iteration != finished_at:  # run.json's figures are of another iteration's weights
                raise BoomdError(f"{resume or tr.out_dir}: at iteration {tr.iteration}, but the run finished at "
                                 f"{finished_at}; {AVERAGE_LAYERS} is written from the last checkpoint only")
            tr.write_average_layers()  # a run finished before the file existed: from its last checkpoint
    else:
        final = tr.run(progress=progress)
    online, candidates = tr.online_final, tr.candidates_final
    if online is None and candidates is None and tr.out_dir and (tr.out_dir / RUN_JSON).exists():
        run = json.loads((tr.out_dir / RUN_JSON).read_text())
        online, candidates = run.get("eval_online_actor"), run.get("eval_average_candidates")
    return {**final, "online": online, "candidates": candidates, "run_dir": str(tr.out_dir) if tr.out_dir else None, "wall_time_s": tr.wall_s,
            "iterations": tr.iteration, "resumed_at": list(tr.resumed_at),
            "curve": [{k: e[k] for k in EVAL_FIELDS if k in e} for e in tr.evals]}
