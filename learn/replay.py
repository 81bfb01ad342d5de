"""A ring-buffer replay memory in numpy (float32), sampled with its own generator so a run
is reproducible and a checkpoint restores the exact sample sequence.

Its checkpoint state is the filled part, without the copy of `next_obs` that `obs` already
holds: the loop adds one batch of n transitions per env step, so a transition's next
observation is, bit for bit, the observation stored n rows later, except where an episode
ended (the final observation, kept explicitly) and for the newest n rows. At 10⁶ DH
transitions (26 floats per observation) that is 144 MB of arrays instead of 248 MB.
"""

from __future__ import annotations

import numpy as np


class ReplayBuffer:
    def __init__(self, obs_dim: int, act_dim: int, capacity: int, seed: int = 0):
        self.capacity = int(capacity)
        self.obs = np.zeros((self.capacity, obs_dim), np.float32)
        self.act = np.zeros((self.capacity, act_dim), np.float32)
        self.rew = np.zeros(self.capacity, np.float32)
        self.next_obs = np.zeros((self.capacity, obs_dim), np.float32)
        self.done = np.zeros(self.capacity, np.float32)  # terminal (not truncation): no bootstrap
        self.pos = 0
        self.size = 0
        self.stride = None  # transitions per add while every add has the same count, else 0
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return self.size

    def add(self, obs, act, rew, next_obs, done) -> None:
        """Add a batch of transitions (leading dim n)."""
        n = len(obs)
        self.stride = n if self.stride in (None, n) else 0
        idx = (self.pos + np.arange(n)) % self.capacity
        self.obs[idx], self.act[idx], self.rew[idx] = obs, act, rew
        self.next_obs[idx], self.done[idx] = next_obs, done
        self.pos = int((self.pos + n) % self.capacity)
        self.size = int(min(self.size + n, self.capacity))

    def sample(self, batch_size: int) -> dict[str, np.ndarray]:
        idx = self.rng.integers(0, self.size, size=batch_size)
        return {"obs": self.obs[idx], "act": self.act[idx], "rew": self.rew[idx],
                "next_obs": self.next_obs[idx], "done": self.done[idx]}

    def _time_order(self) -> np.ndarray | None:
        """The filled ring rows, oldest first (row i's successor is row i + stride), or None
        without a fixed stride."""
        if not self.stride or self.size <= self.stride:
            return None
        return (self.pos - self.size + np.arange(self.size)) % self.capacity

    def state_dict(self) -> dict:
        """The filled part only (a checkpoint of an early run stays small), `next_obs` only where
        it is not the later row's `obs` (compared as bits: the restore is exact)."""
        n = self.size
        state = {"obs": self.obs[:n].copy(), "act": self.act[:n].copy(), "rew": self.rew[:n].copy(),
                 "done": self.done[:n].copy(), "pos": self.pos, "size": self.size, "capacity": self.capacity,
                 "stride": self.stride, "rng": self.rng.bit_generator.state}
        order = self._time_order()
        if order is None:
            state["next_obs"] = self.next_obs[:n].copy()
            return state
        s = self.stride
        rows, later = order[:-s], order[s:]
        same = np.all(self.next_obs[rows].view(np.uint32) == self.obs[later].view(np.uint32), axis=1)
        explicit = np.concatenate([rows[~same], order[-s:]])  # episode ends and the newest rows
        state["next_obs_rows"], state["next_obs_values"] = explicit, self.next_obs[explicit].copy()
        return state

    def load_state_dict(self, state: dict) -> None:
        if state["capacity"] != self.capacity:
            raise ValueError(f"replay capacity {state['capacity']} in the checkpoint, {self.capacity} configured")
        n = state["size"]
        for key in ("obs", "act", "rew", "done") + (("next_obs",) if "next_obs" in state else ()):
            getattr(self, key)[:n] = state[key]
        self.pos, self.size = int(state["pos"]), int(n)
        self.stride = state.get("stride")
        if "next_obs" not in state:
            order, s = self._time_order(), self.stride
            self.next_obs[order[:-s]] = self.obs[order[s:]]
            self.next_obs[state["next_obs_rows"]] = state["next_obs_values"]
        self.rng.bit_generator.state = state["rng"]
