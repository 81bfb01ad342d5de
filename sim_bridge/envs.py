"""Hole-seeking environments: a gymnasium one (kinematic or MuJoCo backend) and a batched
kinematic one that steps many boom copies as one array operation for fast training.

Both use boomd.task for observations, reward and the transition, and boomd.plans for targets.
"""

from __future__ import annotations

import gymnasium as gym
import numpy as np

from boomd import ik
from boomd.kinematics import forward
from boomd.model import BoomModel, default_model
from boomd.plans import Hole, Plan, sample_holes
from boomd.task import CONTROL_HZ, HORIZON, STARTS, ObservationLayout, hole_errors, paper_reward

# "near" starts: each joint off the reaching posture by N(0, 1) times a scale drawn log-uniformly per
# episode within this many steps of travel (a_max / CONTROL_HZ): from a few millimetres to about a metre.
NEAR_TRAVEL_STEPS = (0.05, 20.0)


def random_postures(model: BoomModel, rng: np.random.Generator, n: int) -> np.ndarray:
    return rng.uniform(model.q_min, model.q_max, (n, model.n_joints))


def start_postures(model: BoomModel, rng: np.random.Generator, n: int, start: str, collar_mm=None,
                   toe_mm=None) -> np.ndarray:
    """Home, uniformly random within the ranges, half of each ("mixed"), or "near" (boomd.task.STARTS),
    which needs the targets (collar_mm, toe_mm: (n, 3))."""
    q = np.zeros((n, model.n_joints))
    if start == "random":
        q[:] = random_postures(model, rng, n)
    elif start == "mixed":
        pick = rng.random(n) < 0.5
        q[pick] = random_postures(model, rng, int(pick.sum()))
    elif start == "near":
        if collar_mm is None or toe_mm is None:
            raise ValueError("start 'near' needs the targets (collar_mm, toe_mm)")
        q[:] = start_postures(model, rng, n, "mixed")
        near = np.flatnonzero(rng.random(n) < 0.5)
        q[near] = near_postures(model, rng, np.asarray(collar_mm)[near], np.asarray(toe_mm)[near], q[near])
    elif start != "home":
        raise ValueError(f"unknown start {start!r}; choose from {', '.join(STARTS)}")
    return q


def near_postures(model: BoomModel, rng: np.random.Generator, collar_mm, toe_mm, fallback) -> np.ndarray:
    """Postures just off one that reaches each target (IK nearest home); `fallback` rows where IK fails."""
    n = len(collar_mm)
    scale = np.exp(rng.uniform(*np.log(NEAR_TRAVEL_STEPS), (n, 1))) * ik.step_size(model)
    offset = scale * rng.standard_normal((n, model.n_joints))
    q = np.array(fallback, float)
    for i in range(n):
        reach = ik.solve(model, collar_mm[i], toe_mm[i])
        if reach.reached:
            q[i] = model.clip(reach.q + offset[i])
    return q


class HoleSeekingEnv(gym.Env):
    """One boom, one target hole per episode, 600 steps, actions in [−1, 1] scaled by a_max."""

    metadata = {"render_modes": []}

    def __init__(self, model: BoomModel | None = None, representation: str = "dh-preview", scaling: str = "precision",
                 backend: str = "kinematic", start: str = "home", horizon: int = HORIZON, plan: Plan | None = None):
        from boomd.evaluate import make_backend

        self.model = model or default_model()
        self.layout = ObservationLayout(representation, scaling)
        self.backend_name = backend
        self.sim = make_backend(backend, self.model)
        self.start = start
        self.horizon = horizon
        self.plan = plan
        self.observation_space = gym.spaces.Box(-np.inf, np.inf, (self.layout.dim,), np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (self.model.n_joints,), np.float32)
        self.hole: Hole | None = None
        self.q = self.model.home
        self.t = 0

    def _obs(self):
        return self.layout.build(self.model, self.q, self.hole.collar_mm, self.hole.toe_mm).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        options = options or {}
        if "hole" in options:
            self.hole = options["hole"]
        elif self.plan is not None:
            self.hole = self.plan.holes[int(self.np_random.integers(len(self.plan)))]
        else:
            self.hole = sample_holes(self.np_random, 1)[0]
        q = options.get("q")
        if q is None:
            q = start_postures(self.model, self.np_random, 1, self.start, self.hole.collar_mm[None],
                               self.hole.toe_mm[None])[0]
        self.q = self.sim.reset(q)
        self.t = 0
        return self._obs(), {"hole_id": self.hole.id}

    def step(self, action):
        rates = np.clip(np.asarray(action, dtype=float), -1.0, 1.0) * self.model.a_max
        self.q = self.sim.step(rates)
        self.t += 1
        err = hole_errors(forward(self.model, self.q), self.hole.collar_mm, self.hole.toe_mm)
        reward = float(paper_reward(err.current_mm, err.preview_mm, rates))
        info = {"current_mm": float(err.current_norm_mm), "preview_mm": float(err.preview_norm_mm)}
        return self._obs(), reward, False, self.t >= self.horizon, info


class BatchedHoleSeekingEnv:
    """n kinematic booms stepped together; episodes that reach the horizon restart by themselves.

    `step` returns the observation after the reset for finished envs, and their last
    observation in info["final_obs"], as gymnasium's vector envs do.
    """

    def __init__(self, n: int, model: BoomModel | None = None, representation: str = "dh-preview",
                 scaling: str = "precision", start: str = "mixed", horizon: int = HORIZON, seed: int = 0,
                 target_pool: int = 20000, plan: Plan | None = None):
        self.model = model or default_model()
        self.layout = ObservationLayout(representation, scaling)
        self.n, self.start, self.horizon = n, start, horizon
        self.rng = np.random.default_rng(seed)
        holes = list(plan.holes) if plan is not None else sample_holes(self.rng, target_pool)
        self.pool_collar = np.array([h.collar_mm for h in holes])
        self.pool_toe = np.array([h.toe_mm for h in holes])
        self.q = np.zeros((n, self.model.n_joints))
        self.collar = np.zeros((n, 3))
        self.toe = np.zeros((n, 3))
        self.t = np.zeros(n, dtype=int)
        self.dt = 1.0 / CONTROL_HZ

    @property
    def obs_dim(self) -> int:
        return self.layout.dim

    @property
    def act_dim(self) -> int:
        return self.model.n_joints

    def _reset_envs(self, idx: np.ndarray) -> None:
        k = len(idx)
        if k == 0:
            return
        pick = self.rng.integers(len(self.pool_collar), size=k)
        self.collar[idx], self.toe[idx] = self.pool_collar[pick], self.pool_toe[pick]
        self.q[idx] = start_postures(self.model, self.rng, k, self.start, self.collar[idx], self.toe[idx])
        self.t[idx] = 0

    def observe(self, pose=None) -> np.ndarray:
        return self.layout.build(self.model, self.q, self.collar, self.toe, pose=pose)

    def reset(self) -> np.ndarray:
        self._reset_envs(np.arange(self.n))
        return self.observe()

    def step(self, action):
        rates = np.clip(np.asarray(action, dtype=float), -1.0, 1.0) * self.model.a_max
        self.q = self.model.clip(self.q + rates * self.dt)
        self.t += 1
        pose = forward(self.model, self.q)
        err = hole_errors(pose, self.collar, self.toe)
        reward = paper_reward(err.current_mm, err.preview_mm, rates)
        truncated = self.t >= self.horizon
        obs = self.observe(pose)
        info = {"current_mm": err.current_norm_mm, "preview_mm": err.preview_norm_mm}
        done = np.flatnonzero(truncated)
        if done.size:
            info["final_obs"] = obs[done].copy()
            self._reset_envs(done)
            obs[done] = self.observe()[done]
        return obs, reward, np.zeros(self.n, dtype=bool), truncated, info
