"""The one actuator model (boomd.actuator): its behaviour, and that the sim bridge, the numpy
training env and the torch trainer all run it (same flow for the same inputs and draw)."""

import numpy as np
import pytest

from boomd import actuator
from boomd.actuator import EncoderParams, ValveDraw, ValveParams
from boomd.model import default_model

torch = pytest.importorskip("torch")
pytest.importorskip("mujoco")

from learn.envs import DomainRandomized  # noqa: E402
from sim_bridge.config import load_bridge_config  # noqa: E402
from sim_bridge.envs import BatchedHoleSeekingEnv  # noqa: E402
from sim_bridge.valves import ValveBank  # noqa: E402

DT = 0.1
PHYSICS_DT = 0.002


def _draw(gain=1.0, deadband=0.0, lag=0.15, dead=0.02, a_max=1.0, xp=torch):
    t = (lambda x: torch.as_tensor(x, dtype=torch.float64)) if xp is torch else (lambda x: np.asarray(x, float))
    return ValveDraw(gain=t(gain), deadband=t(deadband), limit=t(a_max), lag_s=t(lag), dead_time_s=t(dead))


def _step(u, prev_u=None, flow=None, **kw):
    u = torch.as_tensor(u, dtype=torch.float64)
    zero = torch.zeros_like(u)
    return actuator.control_step(u, zero if prev_u is None else torch.as_tensor(prev_u, dtype=torch.float64),
                                 zero if flow is None else flow, _draw(**kw), DT, xp=torch)


def test_lag_dead_time_gain_deadband_saturation():
    moved, _ = _step([0.5, -0.3], lag=0.0, dead=0.0)  # no lag, no dead time: q += u·dt
    np.testing.assert_allclose(moved.numpy(), [0.05, -0.03], rtol=1e-9)
    first, flow = _step([0.5], gain=1.04)  # lag and dead time: the first step moves less ...
    assert 0.0 < float(first) < 0.5 * 0.1 * 0.6
    for _ in range(30):
        moved, flow = _step([0.5], prev_u=[0.5], flow=flow, gain=1.04)
    assert float(moved) == pytest.approx(0.5 * 1.04 * 0.1, rel=1e-6)  # ... the steady state reaches gain·u·dt
    with_dead, _ = _step([0.5], dead=0.04)
    without, _ = _step([0.5], dead=0.0)
    assert float(with_dead) < float(without)
    still, _ = _step([0.01], deadband=0.02, lag=0.0, dead=0.0)  # below the residual deadband: nothing
    assert float(still) == 0.0
    sat, _ = _step([1.0], gain=1.05, lag=0.0, dead=0.0)  # saturated at a_max
    assert float(sat) == pytest.approx(0.1)


def test_differentiable_in_the_command_and_straight_through_deadband():
    u = torch.tensor([0.3, -0.2], dtype=torch.float64, requires_grad=True)
    moved, _ = actuator.control_step(u, torch.zeros(2, dtype=torch.float64), torch.zeros(2, dtype=torch.float64),
                                     _draw(), DT, xp=torch)
    moved.sum().backward()
    assert torch.all(u.grad > 0) and torch.all(u.grad < 0.1)
    grads = {}
    for st in (False, True):
        u = torch.tensor([0.01], dtype=torch.float64, requires_grad=True)  # below a 0.02 deadband
        moved, _ = actuator.control_step(u, torch.zeros(1, dtype=torch.float64), torch.zeros(1, dtype=torch.float64),
                                         _draw(deadband=0.02), DT, xp=torch, straight_through=st)
        assert float(moved.detach()) == 0.0  # the forward model is exact either way
        moved.sum().backward()
        grads[st] = float(u.grad)
    assert grads[False] == 0.0 and grads[True] > 0.0


def _commands(model, periods=30, seed=4):
    """Set-points per period within ±a_max (what the limit layer sends): large, small (inside the
    deadband), at a_max (saturating where the gain is over 1), reversing."""
    rng = np.random.default_rng(seed)
    u = np.clip(rng.uniform(-1.2, 1.2, (periods, model.n_joints)), -1.0, 1.0) * model.a_max
    u[::3] *= 0.015  # every third period inside the 2 % deadband (± its spread)
    return u


def test_bridge_numpy_env_and_torch_trainer_give_the_same_flow():
    model = default_model()
    params = ValveParams()  # the nominal model, deadband spread included
    bank = ValveBank(model.a_max, params, PHYSICS_DT, np.random.default_rng(11))
    drawn = bank.draw  # one realisation, drawn by the bridge from its seed
    t_draw = ValveDraw(**{k: torch.as_tensor(getattr(drawn, k), dtype=torch.float64)
                          for k in ("gain", "deadband", "limit", "lag_s", "dead_time_s")})
    env = DomainRandomized(BatchedHoleSeekingEnv(1, model, horizon=10_000, seed=0), seed=0)
    env.reset()
    for k in ("gain", "deadband", "limit", "lag_s", "dead_time_s"):
        getattr(env.valves, k)[:] = getattr(drawn, k)
    env.encoder = EncoderParams(noise_counts=0)
    flow_np = np.zeros(model.n_joints)
    flow_t = torch.zeros(model.n_joints, dtype=torch.float64)
    prev = np.zeros(model.n_joints)
    substeps = int(round(DT / PHYSICS_DT))
    compared = 0
    for k, u in enumerate(_commands(model)):
        bank.command_all(u, k * DT)
        for n in range(1, substeps + 1):
            bank.step(k * DT + n * PHYSICS_DT)
        moved_np, flow_np = actuator.control_step(u, prev, flow_np, drawn, DT)
        moved_t, flow_t = actuator.control_step(torch.as_tensor(u), torch.as_tensor(prev), flow_t, t_draw, DT, xp=torch)
        q_before = env.env.q.copy()
        env.step((u / model.a_max)[None, :])
        prev = u
        np.testing.assert_allclose(bank.flow, flow_np, rtol=0, atol=1e-9)
        np.testing.assert_allclose(flow_t.numpy(), flow_np, rtol=0, atol=1e-9)
        np.testing.assert_allclose(env.flow[0], flow_np, rtol=0, atol=1e-9)
        inside = (q_before[0] + moved_np > model.q_min) & (q_before[0] + moved_np < model.q_max)
        np.testing.assert_allclose((env.env.q[0] - q_before[0])[inside], moved_np[inside], rtol=0, atol=1e-9)
        compared += 1
    assert compared == 30
    assert np.any(bank.flow != 0.0)


def test_the_packaged_bridge_config_is_the_nominal_model():
    cfg = load_bridge_config(None)
    assert cfg.valve == ValveParams() and cfg.encoder == EncoderParams()


def test_bridge_deadband_is_drawn_per_joint_within_its_spread():
    model = default_model()
    draws = [actuator.draw_valves(ValveParams(), model.a_max, np.random.default_rng(s)) for s in range(20)]
    ratio = np.array([d.deadband / (0.02 * model.a_max) for d in draws])
    assert ratio.min() >= 0.75 and ratio.max() <= 1.25 and ratio.std() > 0.05
    gain = np.array([d.gain for d in draws])
    assert gain.min() >= 0.95 and gain.max() <= 1.05


def test_fingerprint_changes_with_the_model():
    assert actuator.fingerprint(ValveParams(), EncoderParams()) == actuator.fingerprint(ValveParams(), EncoderParams())
    assert actuator.fingerprint(ValveParams(lag_s=0.2), EncoderParams()) != actuator.fingerprint(ValveParams(), EncoderParams())
