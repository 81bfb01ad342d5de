"""DSAC-T (distributional soft actor-critic with three refinements, "DSAC v2"), as SPEC §4
describes GOPS's implementation:

- twin Gaussian critics Z_i(s, a) ~ N(Q_i, σ_i²), their target copies, and a target policy;
- target: a' ~ target policy at s' with log-prob ℓ'; per target critic its mean and one sample
  z = mean + clip(ε, −3, 3)·σ; per sample the target critic with the smaller mean gives both;
- expected-value substitution: Q_i learns from y_q = r + γ(1−d)(q' − αℓ'), σ_i from
  y_z = r + γ(1−d)(z' − αℓ');
- ω_i: a moving average (rate τ) of the batch-mean σ_i, started at the first batch;
- clipped target ŷ_i = Q_i + clip(y_z − Q_i, −3ω_i, 3ω_i);
- a loss whose gradients are ∂/∂Q_i = −(ω_i²+0.1)(y_q−Q_i)/(σ_i²+0.1) and
  ∂/∂σ_i = −(ω_i²+0.1)((Q_i−ŷ_i)²−σ_i²)/(σ_i³+0.1) per sample (the batch mean divides by N);
- actor: mean(α·log π(ã|s) − min(Q1, Q2)(s, ã)); α auto-tuned towards entropy −dim(A);
- critics every iteration; actor, α and all targets every `policy_delay` iterations.
"""

from __future__ import annotations

import copy

import torch

from learn.algos.base import Agent, frozen
from learn.networks import DistributionalCritic, SquashedGaussianActor, adam, polyak

BIAS = 0.1        # the +0.1 in both gradient coefficients (config.dsac_bias's default)
EPS_CLIP = 3.0    # clip of the sampling noise ε
TARGET_CLIP = 3.0  # ŷ within ±3ω of Q (config.dsac_clip's default)


def targets(q1_next, s1_next, q2_next, s2_next, logp_next, rew, done, alpha, gamma, eps1, eps2):
    """y_q and y_z from the two target critics (min-mean critic's mean and its sample)."""
    z1 = q1_next + eps1.clamp(-EPS_CLIP, EPS_CLIP) * s1_next
    z2 = q2_next + eps2.clamp(-EPS_CLIP, EPS_CLIP) * s2_next
    first = q1_next <= q2_next
    q_next = torch.where(first, q1_next, q2_next)
    z_next = torch.where(first, z1, z2)
    not_done = 1.0 - done
    y_q = rew + gamma * not_done * (q_next - alpha * logp_next)
    y_z = rew + gamma * not_done * (z_next - alpha * logp_next)
    return y_q, y_z


def update_omega(omega, sigma, tau):
    """Moving average of the batch-mean σ, detached; the first batch starts it."""
    batch_mean = sigma.detach().mean()
    return batch_mean if omega is None else (1.0 - tau) * omega + tau * batch_mean


def critic_loss(q, sigma, y_q, y_z, omega, clip=TARGET_CLIP, bias=BIAS):
    """One critic's loss: detached coefficients times Q and σ, so the gradients are SPEC §4's
    (`clip` None: ŷ = y_z unclipped)."""
    q_d, s_d = q.detach(), sigma.detach()
    y_hat = y_z if clip is None else q_d + (y_z - q_d).clamp(-clip * omega, clip * omega)
    scale = omega.pow(2) + bias
    coef_q = -(y_q - q_d) / (s_d.pow(2) + bias)
    coef_s = -((q_d - y_hat).pow(2) - s_d.pow(2)) / (s_d.pow(3) + bias)
    return (scale * (coef_q * q + coef_s * sigma)).mean()


class DSACT(Agent):
    def __init__(self, obs_dim, act_dim, cfg, device="cpu"):
        super().__init__(obs_dim, act_dim, cfg, device)
        h, f = cfg.hidden, cfg.activation
        self.actor = SquashedGaussianActor(obs_dim, act_dim, h, f).to(self.device)
        self.critic1 = DistributionalCritic(obs_dim, act_dim, h, f).to(self.device)
        self.critic2 = DistributionalCritic(obs_dim, act_dim, h, f).to(self.device)
        self.actor_target = copy.deepcopy(self.actor)
        self.critic1_target = copy.deepcopy(self.critic1)
        self.critic2_target = copy.deepcopy(self.critic2)
        for m in (self.actor_target, self.critic1_target, self.critic2_target):
            m.requires_grad_(False)
        self.log_alpha = torch.tensor(float(cfg.log_alpha_init), device=self.device, requires_grad=True)
        self.target_entropy = -float(act_dim) if cfg.target_entropy is None else float(cfg.target_entropy)
        self.omega1 = self.omega2 = None
        self.nets = {"actor": self.actor, "critic1": self.critic1, "critic2": self.critic2,
                     "actor_target": self.actor_target, "critic1_target": self.critic1_target,
                     "critic2_target": self.critic2_target}
        self.optims = {"critic": adam(list(self.critic1.parameters()) + list(self.critic2.parameters()), cfg.lr),
                       "actor": adam(self.actor.parameters(), cfg.lr),
                       "alpha": adam([self.log_alpha], cfg.lr)}

    def critic_targets(self, b):
        """y_q, y_z for a batch (the noise comes from the agent's generator)."""
        with torch.no_grad():
            a2, logp2 = self.actor_target.sample(b["next_obs"], self.gen)
            q1n, s1n = self.critic1_target(b["next_obs"], a2)
            q2n, s2n = self.critic2_target(b["next_obs"], a2)
            eps = torch.randn((2,) + q1n.shape, generator=self.gen, device=q1n.device)
            return targets(q1n, s1n, q2n, s2n, logp2, b["rew"] * self.cfg.reward_scale, b["done"], self.log_alpha.exp(),
                           self.cfg.gamma, eps[0], eps[1])

    def update(self, b, iteration):
        cfg = self.cfg
        y_q, y_z = self.critic_targets(b)
        q1, s1 = self.critic1(b["obs"], b["act"])
        q2, s2 = self.critic2(b["obs"], b["act"])
        self.omega1 = update_omega(self.omega1, s1, cfg.tau)
        self.omega2 = update_omega(self.omega2, s2, cfg.tau)
        kw = {"clip": cfg.dsac_clip, "bias": cfg.dsac_bias}
        loss_q = critic_loss(q1, s1, y_q, y_z, self.omega1, **kw) + critic_loss(q2, s2, y_q, y_z, self.omega2, **kw)
        opt = self.optims["critic"]
        opt.zero_grad(set_to_none=True)
        loss_q.backward()
        opt.step()
        info = {"loss_critic": loss_q.item(), "q_mean": q1.detach().mean().item(), "sigma_mean": s1.detach().mean().item(),
                "omega1": self.omega1.item()}
        if iteration % cfg.policy_delay == 0:
            alpha = self.log_alpha.exp().detach()
            a_new, logp = self.actor.sample(b["obs"], self.gen)
            with frozen(self.critic1, self.critic2):
                q_new = torch.min(self.critic1(b["obs"], a_new)[0], self.critic2(b["obs"], a_new)[0])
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
            polyak(self.actor_target, self.actor, cfg.tau)
            info.update(loss_actor=loss_pi.item(), alpha=alpha.item(), entropy=-logp.detach().mean().item())
        return info

    def extra_state(self):
        return {"log_alpha": self.log_alpha.detach().clone(), "omega1": self.omega1, "omega2": self.omega2}

    def load_extra_state(self, state):
        with torch.no_grad():
            self.log_alpha.copy_(state["log_alpha"])
        self.omega1, self.omega2 = state["omega1"], state["omega2"]


Algo = DSACT
