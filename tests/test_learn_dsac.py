"""DSAC-T as SPEC §4 describes it: the critic loss's gradients, the target construction, ω."""

import math

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from learn.algos import dsac_t  # noqa: E402
from learn.config import TrainConfig  # noqa: E402


def _batch(n=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    q = torch.randn(n, generator=g, dtype=torch.float64) * 3
    sigma = torch.rand(n, generator=g, dtype=torch.float64) * 2 + 0.05
    y_q = q + torch.randn(n, generator=g, dtype=torch.float64) * 2
    y_z = q + torch.randn(n, generator=g, dtype=torch.float64) * 4  # some beyond ±3ω, so the clip matters
    return q, sigma, y_q, y_z


def test_critic_loss_gradients_are_the_spec_formulas():
    q, sigma, y_q, y_z = _batch()
    omega = torch.tensor(0.7, dtype=torch.float64)
    q.requires_grad_(True)
    sigma.requires_grad_(True)
    loss = dsac_t.critic_loss(q, sigma, y_q, y_z, omega)
    gq, gs = torch.autograd.grad(loss, (q, sigma))
    n = len(q)
    qd, sd = q.detach(), sigma.detach()
    y_hat = qd + torch.clamp(y_z - qd, -3 * omega, 3 * omega)
    assert (torch.abs(y_z - qd) > 3 * omega).any()  # the clipped branch is exercised
    want_q = -(omega**2 + 0.1) * (y_q - qd) / (sd**2 + 0.1)
    want_s = -(omega**2 + 0.1) * ((qd - y_hat) ** 2 - sd**2) / (sd**3 + 0.1)
    # the loss is a batch mean: per-sample gradients are the formulas divided by N
    torch.testing.assert_close(gq * n, want_q, rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(gs * n, want_s, rtol=1e-12, atol=1e-12)
    # unclipped ŷ would give a different σ-gradient: the clip is really in the loss
    unclipped = -(omega**2 + 0.1) * ((qd - y_z) ** 2 - sd**2) / (sd**3 + 0.1)
    assert not torch.allclose(gs * n, unclipped)


def test_targets_use_min_mean_critic_mean_and_its_clipped_sample():
    q1 = torch.tensor([1.0, 5.0, -2.0, 0.0])
    s1 = torch.tensor([0.5, 1.0, 2.0, 1.0])
    q2 = torch.tensor([2.0, 4.0, -2.5, 0.0])
    s2 = torch.tensor([3.0, 0.1, 1.0, 7.0])
    eps1 = torch.tensor([10.0, 0.5, -0.2, 1.0])   # 10 → clipped to 3
    eps2 = torch.tensor([0.3, -9.0, 1.0, 2.0])    # −9 → clipped to −3
    logp = torch.tensor([0.1, -0.2, 0.3, 0.0])
    r = torch.tensor([-1.0, -0.5, 0.0, 1.0])
    d = torch.tensor([0.0, 0.0, 1.0, 0.0])
    alpha, gamma = 0.2, 0.9
    y_q, y_z = dsac_t.targets(q1, s1, q2, s2, logp, r, d, alpha, gamma, eps1, eps2)
    # per sample: critic 1 (1 < 2), critic 2 (4 < 5), critic 2 (−2.5 < −2), tie → critic 1
    q_sel = torch.tensor([1.0, 4.0, -2.5, 0.0])
    z_sel = torch.tensor([1.0 + 3 * 0.5, 4.0 - 3 * 0.1, -2.5 + 1.0 * 1.0, 0.0 + 1.0 * 1.0])
    torch.testing.assert_close(y_q, r + gamma * (1 - d) * (q_sel - alpha * logp))
    torch.testing.assert_close(y_z, r + gamma * (1 - d) * (z_sel - alpha * logp))
    assert y_q[2] == r[2] and y_z[2] == r[2]  # terminal: no bootstrap


def test_omega_is_a_moving_average_started_at_the_first_batch():
    s_a = torch.tensor([1.0, 3.0], requires_grad=True)
    w = dsac_t.update_omega(None, s_a, 0.005)
    assert w.item() == pytest.approx(2.0) and not w.requires_grad
    w = dsac_t.update_omega(w, torch.tensor([10.0, 10.0]), 0.005)
    assert w.item() == pytest.approx(0.995 * 2.0 + 0.005 * 10.0)


def _agent(**kw):
    cfg = TrainConfig(hidden=[32, 32], batch_size=16, warmup=16, **kw)
    return dsac_t.DSACT(6, 3, cfg), cfg


def _random_batch(n=16, seed=0):
    g = torch.Generator().manual_seed(seed)
    return {"obs": torch.randn(n, 6, generator=g), "act": torch.rand(n, 3, generator=g) * 2 - 1,
            "rew": torch.randn(n, generator=g), "next_obs": torch.randn(n, 6, generator=g), "done": torch.zeros(n)}


def test_update_schedule_targets_and_omega_in_the_agent():
    agent, cfg = _agent()
    assert agent.log_alpha.item() == pytest.approx(1.0) and agent.target_entropy == -3.0
    actor_t0 = [p.clone() for p in agent.actor_target.parameters()]
    critic_t0 = [p.clone() for p in agent.critic1_target.parameters()]
    actor0 = [p.clone() for p in agent.actor.parameters()]
    b = _random_batch()
    _, s1 = agent.critic1(b["obs"], b["act"])
    first_sigma = s1.mean().item()
    info = agent.update(b, iteration=1)  # odd: critics only
    assert agent.omega1.item() == pytest.approx(first_sigma, rel=1e-6)  # started at the first batch, not 0 or 1
    assert "loss_actor" not in info
    assert all(torch.equal(a, p) for a, p in zip(actor0, agent.actor.parameters()))
    assert all(torch.equal(a, p) for a, p in zip(actor_t0, agent.actor_target.parameters()))
    assert all(torch.equal(a, p) for a, p in zip(critic_t0, agent.critic1_target.parameters()))
    alpha0 = agent.log_alpha.item()
    info = agent.update(_random_batch(seed=1), iteration=2)  # every policy_delay: actor, α, all targets
    assert "loss_actor" in info and agent.log_alpha.item() != alpha0
    assert not all(torch.equal(a, p) for a, p in zip(actor0, agent.actor.parameters()))
    for t0, t, s in zip(actor_t0, agent.actor_target.parameters(), agent.actor.parameters()):
        torch.testing.assert_close(t, (1 - cfg.tau) * t0 + cfg.tau * s)
    # the target uses the target policy: changing the online actor does not change y_q
    with torch.no_grad():
        for p in agent.actor.parameters():
            p.add_(1.0)
    state = agent.gen.get_state()
    y1 = agent.critic_targets(b)[0]
    agent.gen.set_state(state)
    with torch.no_grad():
        for p in agent.actor.parameters():
            p.sub_(5.0)
    torch.testing.assert_close(agent.critic_targets(b)[0], y1)


def test_squashed_gaussian_log_prob_and_clamp():
    from learn.networks import LOG_STD_MAX, LOG_STD_MIN, SquashedGaussianActor

    assert (LOG_STD_MIN, LOG_STD_MAX) == (-20.0, 0.5)
    actor = SquashedGaussianActor(4, 2, [16])
    obs = torch.randn(5, 4)
    g = torch.Generator().manual_seed(3)
    a, logp = actor.sample(obs, g)
    mean, log_std = actor.dist_params(obs)
    u = torch.atanh(a.clamp(-1 + 1e-6, 1 - 1e-6))
    base = torch.distributions.Normal(mean, log_std.exp())
    want = (base.log_prob(u) - torch.log(1 - a.pow(2) + 1e-12)).sum(-1)
    torch.testing.assert_close(logp, want, rtol=1e-3, atol=1e-3)
    # the exported deterministic policy is tanh of the mean rows
    layers = actor.export_layers()
    h = obs.double().numpy()
    for w, bias in layers[:-1]:
        h = np.maximum(w @ h.T + bias[:, None], 0).T
    det = np.tanh(h @ layers[-1][0].T + layers[-1][1])
    np.testing.assert_allclose(det, actor.deterministic(obs).detach().numpy(), atol=1e-6)
    assert layers[-1][0].shape == (2, 16)
    assert math.isfinite(logp.sum().item())


def test_dsac_clip_and_bias_options_change_the_critic_gradient():
    q, sigma, y_q, y_z = _batch()
    omega = torch.tensor(0.7, dtype=torch.float64)
    n = len(q)

    def grads(**kw):
        qq, ss = q.clone().requires_grad_(True), sigma.clone().requires_grad_(True)
        return [g * n for g in torch.autograd.grad(dsac_t.critic_loss(qq, ss, y_q, y_z, omega, **kw), (qq, ss))]

    gq, gs = grads()
    gq_off, gs_off = grads(clip=None)
    torch.testing.assert_close(gq_off, gq)  # the clip acts on σ's target only
    unclipped = -(omega**2 + 0.1) * ((q - y_z) ** 2 - sigma**2) / (sigma**3 + 0.1)
    torch.testing.assert_close(gs_off, unclipped)
    gq_b, gs_b = grads(bias=1.0)
    torch.testing.assert_close(gq_b, -(omega**2 + 1.0) * (y_q - q) / (sigma**2 + 1.0))
    assert not torch.allclose(gs_b, gs)


def test_reward_scale_scales_the_critic_targets_reward():
    agent, _ = _agent()
    scaled, _ = _agent(reward_scale=10.0)
    b = _random_batch()
    yq, yz = agent.critic_targets(b)
    yq10, yz10 = scaled.critic_targets(b)  # same seed: same networks and noise
    torch.testing.assert_close(yq10 - yq, 9.0 * b["rew"])
    torch.testing.assert_close(yz10 - yz, 9.0 * b["rew"])


def test_dsac_only_options_are_refused_for_other_algorithms():
    from boomd.errors import ValidationError

    for key, val in (("reward_scale", 10.0), ("dsac_clip", None), ("dsac_bias", 1.0)):
        with pytest.raises(ValidationError, match=f"{key}.*dsac-t only"):
            TrainConfig(algo="sac", **{key: val})
    assert TrainConfig(dsac_clip=None).dsac_clip is None
