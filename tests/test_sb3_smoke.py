"""The gymnasium env works unchanged with a third-party library: stable-baselines3's SAC
trains on it for a few hundred steps and its policy acts in the env."""

import numpy as np
import pytest

sb3 = pytest.importorskip("stable_baselines3")


def test_sb3_sac_trains_on_the_gymnasium_env():
    from stable_baselines3.common.env_checker import check_env

    from sim_bridge.envs import HoleSeekingEnv

    env = HoleSeekingEnv(horizon=50)
    check_env(env, warn=False)
    model = sb3.SAC("MlpPolicy", env, learning_starts=100, batch_size=32, train_freq=1, gradient_steps=1,
                    policy_kwargs={"net_arch": [32, 32]}, seed=0, device="cpu", verbose=0)
    before = [p.detach().clone() for p in model.policy.actor.parameters()]
    model.learn(total_timesteps=300)
    assert model.num_timesteps == 300
    assert any(not np.array_equal(a.numpy(), b.detach().numpy()) for a, b in zip(before, model.policy.actor.parameters()))
    obs, _ = env.reset(seed=1)
    action, _ = model.predict(obs, deterministic=True)
    assert action.shape == (8,) and np.all(np.abs(action) <= 1.0)
    obs, reward, terminated, truncated, info = env.step(action)
    assert np.isfinite(reward) and "current_mm" in info
