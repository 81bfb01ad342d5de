"""The training environments: sim_bridge's batched kinematic env (fast), optionally wrapped
with domain randomisation and reward shaping, or n MuJoCo gymnasium envs behind the same
batched interface. Everything here can be saved and restored for an exact resume.
"""

from __future__ import annotations

import numpy as np

from boomd.model import BoomModel, default_model
from boomd.plans import sample_holes

REVOLUTE_COUNT_RAD = 2.0 * np.pi / 2**18  # SPEC §6 encoder resolutions
LINEAR_COUNT_MM = 0.05


class DomainRandomized:
    """The bridge's joint-node model (SPEC §9) on top of the kinematic transition, per env and
    per episode: gain error (±5 %), first-order valve lag (τ ≈ 0.15 s), dead time (≈ 20 ms,
    a blend with the previous command at 10 Hz), residual deadband (2 % of a_max),
    saturation at a_max, and one-count encoder noise on the observed joints.
    """

    def __init__(self, env, gain_error=0.05, lag_s=(0.10, 0.20), dead_time_s=(0.0, 0.04), deadband=0.02,
                 encoder_counts=1, seed=0):
        self.env, self.model = env, env.model
        self.gain_error, self.lag_s, self.dead_time_s = gain_error, lag_s, dead_time_s
        self.deadband, self.encoder_counts = deadband, encoder_counts
        self.rng = np.random.default_rng(seed)
        n, j = env.n, self.model.n_joints
        self.gain = np.ones((n, j))
        self.alpha = np.ones((n, 1))
        self.delay = np.zeros((n, 1))
        self.rate = np.zeros((n, j))      # the valve's actual output, normalised
        self.prev_cmd = np.zeros((n, j))
        self.count = np.where(self.model.prismatic, LINEAR_COUNT_MM, REVOLUTE_COUNT_RAD)

    def __getattr__(self, name):
        return getattr(self.env, name)

    def _draw(self, idx):
        k, j = len(idx), self.model.n_joints
        self.gain[idx] = 1.0 + self.rng.uniform(-self.gain_error, self.gain_error, (k, j))
        tau = self.rng.uniform(*self.lag_s, (k, 1))
        self.alpha[idx] = 1.0 - np.exp(-self.env.dt / tau)
        self.delay[idx] = self.rng.uniform(*self.dead_time_s, (k, 1)) / self.env.dt
        self.rate[idx] = 0.0
        self.prev_cmd[idx] = 0.0

    def _noisy(self, obs):
        noise = self.rng.integers(-self.encoder_counts, self.encoder_counts + 1, self.env.q.shape) * self.count
        q = self.model.clip(self.env.q + noise)
        return self.env.layout.build(self.model, q, self.env.collar, self.env.toe).astype(obs.dtype)

    def reset(self):
        obs = self.env.reset()
        self._draw(np.arange(self.env.n))
        return self._noisy(obs)

    def step(self, action):
        cmd = np.clip(np.asarray(action, float), -1.0, 1.0)
        cmd = np.where(np.abs(cmd) < self.deadband, 0.0, cmd)
        delayed = (1.0 - self.delay) * cmd + self.delay * self.prev_cmd
        self.prev_cmd = cmd
        self.rate += self.alpha * (self.gain * delayed - self.rate)
        obs, rew, term, trunc, info = self.env.step(np.clip(self.rate, -1.0, 1.0))
        done = np.flatnonzero(trunc)
        if done.size:
            # final_obs was built from exact joints; keep it (the critic bootstraps from it)
            self._draw(done)
        return self._noisy(obs), rew, term, trunc, info

    def get_state(self):
        return {"rng": self.rng.bit_generator.state, "gain": self.gain.copy(), "alpha": self.alpha.copy(),
                "delay": self.delay.copy(), "rate": self.rate.copy(), "prev_cmd": self.prev_cmd.copy(),
                "env": self.env.get_state()}

    def set_state(self, s):
        self.rng.bit_generator.state = s["rng"]
        for k in ("gain", "alpha", "delay", "rate", "prev_cmd"):
            setattr(self, k, s[k].copy())
        self.env.set_state(s["env"])


def shaped_reward(current_norm_mm, preview_norm_mm, weight):
    """A log precision term: keeps a learning signal at millimetres, where the paper's linear
    reward (3 per metre) has almost none. Zero at perfect alignment."""
    return -weight * (np.log1p(current_norm_mm) + np.log1p(preview_norm_mm))


class Batched:
    """sim_bridge.envs.BatchedHoleSeekingEnv plus what training needs: reward shaping,
    per-env episode bookkeeping, get/set state for checkpoints."""

    def __init__(self, n, model: BoomModel | None = None, representation="dh-preview", scaling="precision",
                 start="mixed", horizon=600, seed=0, reward="paper", shaping_weight=0.02,
                 domain_randomization=False, backend="kinematic", holes=None):
        from sim_bridge.envs import BatchedHoleSeekingEnv

        model = model or default_model()
        if backend == "mujoco" and domain_randomization:
            from boomd.errors import ValidationError

            raise ValidationError("config.domain_randomization", "applies to the kinematic backend (the MuJoCo "
                                  "plant gets its valve and encoder models from the sim bridge)")
        if backend == "mujoco":
            base = MujocoBatch(n, model, representation, scaling, start, horizon, seed)
        else:
            base = BatchedHoleSeekingEnv(n, model, representation, scaling, start, horizon, seed,
                                         target_pool=20000 if holes is None else 1)
            if holes is not None:
                base.pool_collar = np.array([h.collar_mm for h in holes])
                base.pool_toe = np.array([h.toe_mm for h in holes])
            base.get_state = lambda b=base: _batched_state(b)
            base.set_state = lambda s, b=base: _set_batched_state(b, s)
        self.env = DomainRandomized(base, seed=seed + 7) if domain_randomization else base
        self.base = base
        self.model, self.n, self.layout = model, n, base.layout
        self.reward_kind, self.shaping_weight = reward, shaping_weight
        self.obs_dim, self.act_dim = base.layout.dim, model.n_joints

    def reset(self):
        return self.env.reset()

    def step(self, action):
        obs, rew, term, trunc, info = self.env.step(action)
        info["paper_reward"] = rew
        if self.reward_kind == "shaped":
            rew = rew + shaped_reward(info["current_mm"], info["preview_mm"], self.shaping_weight)
        return obs, rew, term, trunc, info

    def get_state(self):
        return self.env.get_state()

    def set_state(self, s):
        self.env.set_state(s)


def _batched_state(b):
    return {"rng": b.rng.bit_generator.state, "q": b.q.copy(), "collar": b.collar.copy(), "toe": b.toe.copy(),
            "t": b.t.copy()}


def _set_batched_state(b, s):
    b.rng.bit_generator.state = s["rng"]
    b.q, b.collar, b.toe, b.t = s["q"].copy(), s["collar"].copy(), s["toe"].copy(), s["t"].copy()


class MujocoBatch:
    """n gymnasium HoleSeekingEnv(backend="mujoco") stepped in a loop, with the batched
    env's interface (auto-reset, final_obs). Slow; for checking a policy trained on the
    kinematic env against physics, or fine-tuning."""

    def __init__(self, n, model, representation, scaling, start, horizon, seed):
        from sim_bridge.envs import HoleSeekingEnv

        self.n, self.model, self.seed = n, model, seed
        self.envs = [HoleSeekingEnv(model, representation, scaling, "mujoco", start, horizon) for _ in range(n)]
        self.layout = self.envs[0].layout
        self.dt = 0.1
        self.t = np.zeros(n, dtype=int)
        self._episode = 0

    @property
    def q(self):
        return np.stack([e.q for e in self.envs])

    def _reset_one(self, i):
        self._episode += 1
        return self.envs[i].reset(seed=self.seed * 1_000_003 + self._episode)[0]

    def reset(self):
        return np.stack([self._reset_one(i) for i in range(self.n)]).astype(np.float64)

    def step(self, action):
        obs, rew = np.zeros((self.n, self.layout.dim)), np.zeros(self.n)
        trunc = np.zeros(self.n, dtype=bool)
        cur, prev = np.zeros(self.n), np.zeros(self.n)
        finals = []
        for i, e in enumerate(self.envs):
            o, r, _, tr, inf = e.step(action[i])
            obs[i], rew[i], trunc[i] = o, r, tr
            cur[i], prev[i] = inf["current_mm"], inf["preview_mm"]
            if tr:
                finals.append(o.copy())
                obs[i] = self._reset_one(i)
        info = {"current_mm": cur, "preview_mm": prev}
        if finals:
            info["final_obs"] = np.stack(finals)
        return obs, rew, np.zeros(self.n, dtype=bool), trunc, info

    def get_state(self):
        raise NotImplementedError("checkpoint resume is exact on the kinematic backend only")

    def set_state(self, s):
        raise NotImplementedError("checkpoint resume is exact on the kinematic backend only")


def eval_holes(seed: int, n: int):
    """The fixed evaluation targets: drawn from the training distribution with their own seed."""
    return sample_holes(np.random.default_rng(seed), n)
