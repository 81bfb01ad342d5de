"""MLPs, actors and critics. Actions live in [−1, 1] (the env scales them by a_max).

Every actor can hand its deterministic policy to the exporter as plain (W, b) layers:
h = obs; h = act(W h + b) for all but the last layer; a = tanh(W_last h + b_last).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}
LOG_STD_MIN, LOG_STD_MAX = -20.0, 0.5  # SPEC §4 (DSAC-T's clamp)


def mlp(in_dim: int, hidden, out_dim: int, activation: str = "relu") -> nn.Sequential:
    layers, last = [], in_dim
    for width in hidden:
        layers += [nn.Linear(last, int(width)), ACTIVATIONS[activation]()]
        last = int(width)
    layers.append(nn.Linear(last, out_dim))
    return nn.Sequential(*layers)


def _linear_layers(net: nn.Sequential) -> list[nn.Linear]:
    return [m for m in net if isinstance(m, nn.Linear)]


class SquashedGaussianActor(nn.Module):
    """π(a|s) = tanh(N(μ(s), σ(s))); deterministic action tanh(μ(s)). One MLP emits [μ, log σ]."""

    def __init__(self, obs_dim, act_dim, hidden=(256, 256), activation="relu"):
        super().__init__()
        self.act_dim, self.activation = act_dim, activation
        self.net = mlp(obs_dim, hidden, 2 * act_dim, activation)

    def dist_params(self, obs):
        out = self.net(obs)
        mean, log_std = out[..., :self.act_dim], out[..., self.act_dim:]
        return mean, log_std.clamp(LOG_STD_MIN, LOG_STD_MAX)

    def sample(self, obs, generator: torch.Generator | None = None):
        """Reparameterised sample and its log-probability (tanh change of variables)."""
        mean, log_std = self.dist_params(obs)
        std = log_std.exp()
        eps = torch.randn(mean.shape, generator=generator, dtype=mean.dtype, device=mean.device)
        u = mean + std * eps
        log_prob = (-0.5 * eps.pow(2) - log_std - 0.5 * math.log(2 * math.pi)).sum(-1)
        # log(1 − tanh(u)²) = 2(log 2 − u − softplus(−2u)), stable for large |u|
        log_prob = log_prob - (2.0 * (math.log(2.0) - u - F.softplus(-2.0 * u))).sum(-1)
        return torch.tanh(u), log_prob

    def deterministic(self, obs):
        return torch.tanh(self.dist_params(obs)[0])

    def export_layers(self) -> list[tuple[np.ndarray, np.ndarray]]:
        layers = _layers_numpy(self.net)
        w, b = layers[-1]
        layers[-1] = (w[:self.act_dim].copy(), b[:self.act_dim].copy())  # the mean rows only
        return layers


class DeterministicActor(nn.Module):
    """a = tanh(μ(s)) (TD3, DDPG)."""

    def __init__(self, obs_dim, act_dim, hidden=(256, 256), activation="relu"):
        super().__init__()
        self.act_dim, self.activation = act_dim, activation
        self.net = mlp(obs_dim, hidden, act_dim, activation)

    def forward(self, obs):
        return torch.tanh(self.net(obs))

    deterministic = forward

    def export_layers(self):
        return _layers_numpy(self.net)


def _layers_numpy(net: nn.Sequential) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(m.weight.detach().cpu().double().numpy().copy(), m.bias.detach().cpu().double().numpy().copy())
            for m in _linear_layers(net)]


class QCritic(nn.Module):
    """Q(s, a) → scalar."""

    def __init__(self, obs_dim, act_dim, hidden=(256, 256), activation="relu"):
        super().__init__()
        self.net = mlp(obs_dim + act_dim, hidden, 1, activation)

    def forward(self, obs, act):
        return self.net(torch.cat([obs, act], -1)).squeeze(-1)


class DistributionalCritic(nn.Module):
    """DSAC-T's critic: a Gaussian return Z(s, a) ~ N(Q, σ²) with σ = softplus(raw)."""

    def __init__(self, obs_dim, act_dim, hidden=(256, 256), activation="relu"):
        super().__init__()
        self.net = mlp(obs_dim + act_dim, hidden, 2, activation)

    def forward(self, obs, act):
        out = self.net(torch.cat([obs, act], -1))
        return out[..., 0], F.softplus(out[..., 1])


def polyak(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target ← (1 − τ) target + τ source."""
    with torch.no_grad():
        for t, s in zip(target.parameters(), source.parameters()):
            t.mul_(1.0 - tau).add_(s, alpha=tau)


def adam(params, lr: float) -> torch.optim.Adam:
    """Adam, fused where this torch offers it on CPU (about 10 % faster here, SPEC §12)."""
    params = list(params)
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError, ValueError):
        return torch.optim.Adam(params, lr=lr)
