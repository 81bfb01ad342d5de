"""The model-based trainer (learn/bptt.py): it learns, its actuator model behaves, it resumes exactly."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from learn.bptt import BpttConfig, Trainer, actuator_step  # noqa: E402
from learn.export import RUN_JSON, RUN_LAYERS  # noqa: E402


def tiny(**kw):
    base = dict(rollouts=32, window=10, horizon=100, eval_targets=16, hidden=[64, 64], lr=2e-3, target_pool=200,
                eval_every=10_000, checkpoint_every=10_000)
    base.update(kw)
    return BpttConfig(**base)


def test_learns_to_move_toward_the_targets_in_a_short_run(model, tmp_path):
    torch.set_num_threads(1)
    trainer = Trainer(tiny(iterations=100), model, tmp_path)
    before = trainer.evaluate()
    for _ in range(100):
        row = trainer.train_step()
        assert np.isfinite(row["loss"]) and np.isfinite(row["grad_norm"])
    after = trainer.evaluate()
    # From home, 100 steps: the untrained (near-zero) actor barely moves; the trained one closes most of the gap.
    assert after["eval_current_mm"] < 0.6 * before["eval_current_mm"]
    assert after["eval_preview_mm"] < 0.6 * before["eval_preview_mm"]


def _actuator(u, prev_u=None, flow=None, gain=1.0, deadband=0.0, lag=0.15, dead=0.02, a_max=1.0, dt=0.1):
    t = lambda x: torch.as_tensor(x, dtype=torch.float64)  # noqa: E731
    u = t(u)
    return actuator_step(u, t(0.0 * u if prev_u is None else prev_u), t(0.0 * u if flow is None else flow), t(gain),
                         t(deadband), t(lag), t(dead), t(a_max), dt)


def test_actuator_model_lag_dead_time_gain_deadband_saturation():
    # No lag, no dead time: the ideal transition q += u·dt.
    moved, flow = _actuator([0.5, -0.3], lag=1e-9, dead=0.0)
    np.testing.assert_allclose(moved.numpy(), [0.05, -0.03], rtol=1e-6)
    # Lag and dead time: the first step moves less, steady state reaches gain·u·dt.
    first, flow = _actuator([0.5], gain=1.04)
    assert 0.0 < float(first) < 0.5 * 0.1 * 0.6
    for _ in range(30):
        moved, flow = _actuator([0.5], prev_u=[0.5], flow=flow, gain=1.04)
    assert float(moved) == pytest.approx(0.5 * 1.04 * 0.1, rel=1e-6)
    # Dead time: the previous command still acts at the start of the step.
    with_dead, _ = _actuator([0.5], prev_u=[0.0], dead=0.04)
    without, _ = _actuator([0.5], prev_u=[0.0], dead=0.0)
    assert float(with_dead) < float(without)
    # Residual deadband: a command below it moves nothing; saturation at a_max.
    still, _ = _actuator([0.01], deadband=0.02, lag=1e-9, dead=0.0)
    assert float(still) == 0.0
    sat, _ = _actuator([1.0], gain=1.05, lag=1e-9, dead=0.0)
    assert float(sat) == pytest.approx(0.1)


def test_actuator_model_is_differentiable_in_the_command():
    u = torch.tensor([0.3, -0.2], dtype=torch.float64, requires_grad=True)
    z = lambda x: torch.as_tensor(x, dtype=torch.float64)  # noqa: E731
    moved, _ = actuator_step(u, z([0.0, 0.0]), z([0.0, 0.0]), z(1.0), z(0.0), z(0.15), z(0.02), z(1.0), 0.1)
    moved.sum().backward()
    assert torch.all(u.grad > 0) and torch.all(u.grad < 0.1)


def test_resume_continues_exactly(model, tmp_path):
    cfg = tiny(iterations=6, domain_randomization=True)
    straight = Trainer(cfg, model, tmp_path / "a")
    for _ in range(6):
        straight.train_step()
    first = Trainer(cfg, model, tmp_path / "b")
    (tmp_path / "b").mkdir()
    for _ in range(3):
        first.train_step()
    first.save_checkpoint()
    resumed = Trainer(cfg, model, tmp_path / "c")
    resumed.load_checkpoint(tmp_path / "b" / "checkpoint.pt")
    for _ in range(3):
        resumed.train_step()
    for (w1, b1), (w2, b2) in zip(straight.actor.export_layers(), resumed.actor.export_layers()):
        np.testing.assert_array_equal(w1, w2)
        np.testing.assert_array_equal(b1, b2)


def test_boomd_train_algo_bptt_writes_a_run(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "boomd", "train", "--algo", "bptt", "--seed", "5", "--iterations", "3",
                           "--eval-every", "2", "--horizon", "40", "--domain-randomization", "--quiet", "--out", str(out)],
                          capture_output=True, text=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
    assert proc.returncode == 0, proc.stderr
    run = json.loads((out / RUN_JSON).read_text())
    assert run["algo"] == "bptt" and run["seed"] == 5 and run["iterations"] == 3
    assert run["config"]["domain_randomization"] is True
    assert "boomd train --algo bptt" in run["command"]
    for name in (RUN_LAYERS, "log.csv", "learning_curve.png", "checkpoint.pt"):
        assert (out / name).exists(), name
    rows = (out / "log.csv").read_text().splitlines()
    assert rows[0].startswith("iteration,") and len(rows) >= 2


def test_deadband_gradient_exact_is_zero_straight_through_is_not():
    z = lambda x: torch.as_tensor(x, dtype=torch.float64)  # noqa: E731
    grads = {}
    for st in (False, True):
        u = torch.tensor([0.01], dtype=torch.float64, requires_grad=True)  # below a 0.02 deadband
        moved, _ = actuator_step(u, z([0.0]), z([0.0]), z(1.0), z(0.02), z(0.15), z(0.02), z(1.0), 0.1, straight_through=st)
        assert float(moved.detach()) == 0.0  # the forward model is exact either way
        moved.sum().backward()
        grads[st] = float(u.grad)
    assert grads[False] == 0.0 and grads[True] > 0.0


def test_domain_randomisation_covers_the_asked_fraction_of_rollouts(model, tmp_path):
    for fraction in (0.5, 0.75, 1.0):
        roll = Trainer(tiny(domain_randomization=True, dr_fraction=fraction), model, tmp_path).roll
        assert float(roll.dr.double().mean()) == fraction
        # both kinds of start get the actuator model
        assert roll.dr[roll.home_start].any() and roll.dr[~roll.home_start].any()
