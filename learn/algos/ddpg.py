"""DDPG: one critic, a deterministic actor, target copies of both, Gaussian exploration 0.1
(normalised action units); everything updated every iteration (SPEC §4)."""

from __future__ import annotations

import copy

import torch
from torch.nn import functional as F

from learn.algos.base import Agent, frozen
from learn.networks import DeterministicActor, QCritic, adam, polyak


class DDPG(Agent):
    stochastic_exploration = False

    def __init__(self, obs_dim, act_dim, cfg, device="cpu"):
        super().__init__(obs_dim, act_dim, cfg, device)
        h, f = cfg.hidden, cfg.activation
        self.actor = DeterministicActor(obs_dim, act_dim, h, f).to(self.device)
        self.critic = QCritic(obs_dim, act_dim, h, f).to(self.device)
        self.actor_target = copy.deepcopy(self.actor).requires_grad_(False)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.nets = {"actor": self.actor, "critic": self.critic, "actor_target": self.actor_target,
                     "critic_target": self.critic_target}
        self.optims = {"critic": adam(self.critic.parameters(), cfg.lr), "actor": adam(self.actor.parameters(), cfg.lr)}

    def update(self, b, iteration):
        cfg = self.cfg
        with torch.no_grad():
            q_next = self.critic_target(b["next_obs"], self.actor_target(b["next_obs"]))
            y = b["rew"] + cfg.gamma * (1.0 - b["done"]) * q_next
        q = self.critic(b["obs"], b["act"])
        loss_q = F.mse_loss(q, y)
        self.optims["critic"].zero_grad(set_to_none=True)
        loss_q.backward()
        self.optims["critic"].step()
        with frozen(self.critic):
            loss_pi = -self.critic(b["obs"], self.actor(b["obs"])).mean()
        self.optims["actor"].zero_grad(set_to_none=True)
        loss_pi.backward()
        self.optims["actor"].step()
        polyak(self.actor_target, self.actor, cfg.tau)
        polyak(self.critic_target, self.critic, cfg.tau)
        return {"loss_critic": loss_q.item(), "loss_actor": loss_pi.item(), "q_mean": q.detach().mean().item()}


Algo = DDPG
