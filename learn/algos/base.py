"""What the training loop needs from an algorithm; each algorithm file subclasses this.

An agent owns its networks, optimisers and a torch.Generator for all its noise, so
`state_dict()` captures everything needed to continue a run bit for bit.
"""

from __future__ import annotations

import torch


class Agent:
    stochastic_exploration = True  # False: Gaussian noise on the deterministic action (TD3, DDPG)

    def __init__(self, obs_dim: int, act_dim: int, cfg, device: str = "cpu"):
        self.obs_dim, self.act_dim, self.cfg = obs_dim, act_dim, cfg
        self.device = torch.device(device)
        torch.manual_seed(cfg.seed)  # network initialisation
        self.gen = torch.Generator(device=self.device)
        self.gen.manual_seed(cfg.seed + 1)
        self.nets: dict[str, torch.nn.Module] = {}
        self.optims: dict[str, torch.optim.Optimizer] = {}

    # --- acting -------------------------------------------------------------------
    @torch.no_grad()
    def explore(self, obs: torch.Tensor) -> torch.Tensor:
        if self.stochastic_exploration:
            return self.actor.sample(obs, self.gen)[0]
        a = self.actor(obs)
        noise = torch.randn(a.shape, generator=self.gen, device=a.device) * self.cfg.explore_noise
        return (a + noise).clamp(-1.0, 1.0)

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actor.deterministic(obs)

    def update(self, batch: dict[str, torch.Tensor], iteration: int) -> dict[str, float]:
        raise NotImplementedError

    @property
    def activation(self) -> str:
        return self.actor.activation

    # --- checkpoints --------------------------------------------------------------
    def extra_state(self) -> dict:
        return {}

    def load_extra_state(self, state: dict) -> None:
        pass

    def state_dict(self) -> dict:
        return {"nets": {k: m.state_dict() for k, m in self.nets.items()},
                "optims": {k: o.state_dict() for k, o in self.optims.items()},
                "gen": self.gen.get_state(), "extra": self.extra_state()}

    def load_state_dict(self, state: dict) -> None:
        for k, m in self.nets.items():
            m.load_state_dict(state["nets"][k])
        for k, o in self.optims.items():
            o.load_state_dict(state["optims"][k])
        self.gen.set_state(state["gen"])
        self.load_extra_state(state["extra"])


def frozen(*modules):
    """Context: no parameter gradients for these modules (the actor's loss through a critic)."""
    class _Frozen:
        def __enter__(self):
            for m in modules:
                m.requires_grad_(False)

        def __exit__(self, *exc):
            for m in modules:
                m.requires_grad_(True)
    return _Frozen()
