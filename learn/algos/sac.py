"""SAC: twin critics with target copies, a tanh-squashed Gaussian actor, no target policy;
critics, actor, temperature and targets all updated every iteration (SPEC §4)."""

from __future__ import annotations

import copy

import torch
from torch.nn import functional as F

from learn.algos.base import Agent, frozen
from learn.networks import QCritic, SquashedGaussianActor, adam, polyak


class SAC(Agent):
    def __init__(self, obs_dim, act_dim, cfg, device="cpu"):
        super().__init__(obs_dim, act_dim, cfg, device)
        h, f = cfg.hidden, cfg.activation
        self.actor = SquashedGaussianActor(obs_dim, act_dim, h, f).to(self.device)
        self.critic1 = QCritic(obs_dim, act_dim, h, f).to(self.device)
        self.critic2 = QCritic(obs_dim, act_dim, h, f).to(self.device)
        self.critic1_target = copy.deepcopy(self.critic1).requires_grad_(False)
        self.critic2_target = copy.deepcopy(self.critic2).requires_grad_(False)
        self.log_alpha = torch.tensor(float(cfg.log_alpha_init), device=self.device, requires_grad=True)
        self.target_entropy = -float(act_dim) if cfg.target_entropy is None else float(cfg.target_entropy)
        self.nets = {"actor": self.actor, "critic1": self.critic1, "critic2": self.critic2,
                     "critic1_target": self.critic1_target, "critic2_target": self.critic2_target}
        self.optims = {"critic": adam(list(self.critic1.parameters()) + list(self.critic2.parameters()), cfg.lr),
                       "actor": adam(self.actor.parameters(), cfg.lr),
                       "alpha": adam([self.log_alpha], cfg.lr)}

    def update(self, b, iteration):
        cfg = self.cfg
        alpha = self.log_alpha.exp().detach()
        with torch.no_grad():
            a2, logp2 = self.actor.sample(b["next_obs"], self.gen)
            q_next = torch.min(self.critic1_target(b["next_obs"], a2), self.critic2_target(b["next_obs"], a2))
            y = b["rew"] + cfg.gamma * (1.0 - b["done"]) * (q_next - alpha * logp2)
        q1, q2 = self.critic1(b["obs"], b["act"]), self.critic2(b["obs"], b["act"])
        loss_q = F.mse_loss(q1, y) + F.mse_loss(q2, y)
        self.optims["critic"].zero_grad(set_to_none=True)
        loss_q.backward()
        self.optims["critic"].step()

        a_new, logp = self.actor.sample(b["obs"], self.gen)
        with frozen(self.critic1, self.critic2):
            q_new = torch.min(self.critic1(b["obs"], a_new), self.critic2(b["obs"], a_new))
        loss_pi = (alpha * logp - q_new).mean()
        self.optims["actor"].zero_grad(set_to_none=True)
        loss_pi.backward()
        self.optims["actor"].step()
        loss_alpha = -(self.log_alpha * (logp.detach() + self.target_entropy)).mean()
        self.optims["alpha"].zero_grad(set_to_none=True)
        loss_alpha.backward()
        self.optims["alpha"].step()
        polyak(self.critic1_target, self.critic1, cfg.tau)
        polyak(self.critic2_target, self.critic2, cfg.tau)
        return {"loss_critic": loss_q.item(), "loss_actor": loss_pi.item(), "q_mean": q1.detach().mean().item(),
                "alpha": alpha.item(), "entropy": -logp.detach().mean().item()}

    def extra_state(self):
        return {"log_alpha": self.log_alpha.detach().clone()}

    def load_extra_state(self, state):
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])


Algo = SAC
