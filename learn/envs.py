"""The training environments: sim_bridge's batched kinematic env (fast), optionally wrapped
with domain randomisation and reward shaping, or n MuJoCo gymnasium envs behind the same
batched interface. Everything here can be saved and restored for an exact resume.
"""

from __future__ import annotations

import numpy as np

from boomd import actuator
from boomd.model import BoomModel, default_model
from boomd.plans import sample_holes
from boomd.task import CONTROL_HZ

class DomainRandomized:
    """The joint nodes' actuator model (`boomd.actuator`, the one the sim bridge runs) on top of the
    kinematic transition, drawn per env and per episode from `ValveRanges`, and encoder counts with
    noise on the observed joints. The joints move by the valve's displacement over each control step.
    """

    def __init__(self, env, ranges: actuator.ValveRanges | None = None, encoder: actuator.EncoderParams | None = None,
                 seed=0):
        self.env, self.model = env, env.model
        self.ranges = ranges or actuator.ValveRanges()
        self.encoder = encoder or actuator.EncoderParams()
        self.rng = np.random.default_rng(seed)
        n, j = env.n, self.model.n_joints
        self.valves = actuator.draw_randomized(self.ranges, self.model.a_max, self.rng, n)
        self.flow = np.zeros((n, j))      # the valve's flow, joint units per s
        self.prev_cmd = np.zeros((n, j))  # the set-point of the previous step, joint units per s
        self.count = self.encoder.resolution(self.model.prismatic)

    def __getattr__(self, name):
        return getattr(self.env, name)

    def _draw(self, idx):
        fresh = actuator.draw_randomized(self.ranges, self.model.a_max, self.rng, len(idx))
        for name in ("gain", "deadband", "limit", "lag_s", "dead_time_s"):
            getattr(self.valves, name)[idx] = getattr(fresh, name)
        self.flow[idx] = 0.0
        self.prev_cmd[idx] = 0.0

    def _noisy(self, obs):
        counts = actuator.encoder_counts(self.env.q, self.count, self.encoder.noise_counts, self.rng)
        q = self.model.clip(counts * self.count)
        return self.env.layout.build(self.model, q, self.env.collar, self.env.toe).astype(obs.dtype)

    def reset(self):
        obs = self.env.reset()
        self._draw(np.arange(self.env.n))
        return self._noisy(obs)

    def step(self, action):
        cmd = np.clip(np.asarray(action, float), -1.0, 1.0) * self.model.a_max
        moved, self.flow = actuator.control_step(cmd, self.prev_cmd, self.flow, self.valves, self.env.dt)
        self.prev_cmd = cmd
        # The kinematic env moves q by action · a_max · dt: hand it the period's mean flow.
        obs, rew, term, trunc, info = self.env.step(moved / (self.env.dt * self.model.a_max))
        done = np.flatnonzero(trunc)
        if done.size:
            # final_obs was built from exact joints; keep it (the critic bootstraps from it)
            self._draw(done)
        return self._noisy(obs), rew, term, trunc, info

    def get_state(self):
        return {"rng": self.rng.bit_generator.state, "flow": self.flow.copy(), "prev_cmd": self.prev_cmd.copy(),
                "valves": {k: getattr(self.valves, k).copy() for k in ("gain", "deadband", "limit", "lag_s", "dead_time_s")},
                "env": self.env.get_state()}

    def set_state(self, s):
        self.rng.bit_generator.state = s["rng"]
        self.flow, self.prev_cmd = s["flow"].copy(), s["prev_cmd"].copy()
        for k, val in s["valves"].items():
            setattr(self.valves, k, val.copy())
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
        self.dt = 1.0 / CONTROL_HZ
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
