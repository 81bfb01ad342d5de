"""TD3: twin critics, a deterministic actor, target copies of all three; target-policy noise
0.2 clipped to ±0.5, actor and targets every `policy_delay` (2) iterations, exploration
N(0, 0.1) in normalised action units (SPEC §4)."""

from __future__ import annotations

import copy

import torch
from torch.nn import functional as F

from learn.algos.base import Agent, frozen
from learn.networks import DeterministicActor, QCritic, adam, polyak


class TD3(Agent):
    stochastic_exploration = False

    def __init__(self, obs_dim, act_dim, cfg, device="cpu"):
        super().__init__(obs_dim, act_dim, cfg, device)
        h, f = cfg.hidden, cfg.activation
        self.actor = DeterministicActor(obs_dim, act_dim, h, f).to(self.device)
        self.critic1 = QCritic(obs_dim, act_dim, h, f).to(self.device)
        self.critic2 = QCritic(obs_dim, act_dim, h, f).to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic1_target = copy.deepcopy(self.critic1).requires_grad_(False)
        self.critic2_target = copy.deepcopy(self.critic2).requires_grad_(False)
        self.nets = {"actor": self.actor, "critic1": self.critic1, "critic2": self.critic2,
                     "actor_target": self.actor_target, "critic1_target": self.critic1_target,
                     "critic2_target": self.critic2_target}
        self.optims = {"critic": adam(list(self.critic1.parameters()) + list(self.critic2.parameters()), cfg.lr),
                       "actor": adam(self.actor.parameters(), cfg.lr)}

    def update(self, b, iteration):
        cfg = self.cfg
        with torch.no_grad():
            a2 = self.actor_target(b["next_obs"])
            noise = torch.randn(a2.shape, generator=self.gen, device=a2.device) * cfg.target_noise
            a2 = (a2 + noise.clamp(-cfg.target_noise_clip, cfg.target_noise_clip)).clamp(-1.0, 1.0)
            q_next = torch.min(self.critic1_target(b["next_obs"], a2), self.critic2_target(b["next_obs"], a2))
            y = b["rew"] + cfg.gamma * (1.0 - b["done"]) * q_next
        q1, q2 = self.critic1(b["obs"], b["act"]), self.critic2(b["obs"], b["act"])
        loss_q = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        self.optims["critic"].zero_grad(set_to_none=True)
        loss_q.backward()
        self.optims["critic"].step()
        info = {"loss_critic": loss_q.item(), "q_mean": q1.detach().mean().item()}
        if iteration % cfg.policy_delay == 0:
            with frozen(self.critic1):
                loss_pi = -self.critic1(b["obs"], self.actor(b["obs"])).mean()
            self.optims["actor"].zero_grad(set_to_none=True)
            loss_pi.backward()
            self.optims["actor"].step()
            polyak(self.actor_target, self.actor, cfg.tau)
            polyak(self.critic1_target, self.critic1, cfg.tau)
            polyak(self.critic2_target, self.critic2, cfg.tau)
            info["loss_actor"] = loss_pi.item()
        return info


Algo = TD3
