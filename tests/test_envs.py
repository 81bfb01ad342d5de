import numpy as np
import pytest

gym = pytest.importorskip("gymnasium")
from gymnasium.utils.env_checker import check_env  # noqa: E402

from boomd.plans import load_plan  # noqa: E402
from boomd.task import REPRESENTATIONS  # noqa: E402
from sim_bridge.envs import BatchedHoleSeekingEnv, HoleSeekingEnv  # noqa: E402


@pytest.mark.parametrize("representation", REPRESENTATIONS)
def test_env_passes_gymnasium_checker(representation):
    env = HoleSeekingEnv(representation=representation, start="random")
    check_env(env, skip_render_check=True)
    assert env.observation_space.shape == (env.layout.dim,)


def test_mujoco_backend_passes_checker_and_follows_kinematics():
    env = HoleSeekingEnv(backend="mujoco")
    check_env(env, skip_render_check=True)
    kin = HoleSeekingEnv(backend="kinematic")
    hole = load_plan().holes[0]
    obs_m, _ = env.reset(seed=0, options={"hole": hole})
    obs_k, _ = kin.reset(seed=0, options={"hole": hole})
    np.testing.assert_allclose(obs_m, obs_k, atol=1e-5)
    action = np.full(8, 0.5, dtype=np.float32)
    for _ in range(20):
        obs_m, r_m, *_ = env.step(action)
        obs_k, r_k, *_ = kin.step(action)
    # The servo lags a little behind the ideal transition, but not far.
    assert abs(r_m - r_k) < 0.05 * abs(r_k)
    np.testing.assert_allclose(env.q, kin.q, rtol=0.05, atol=2e-3)


def test_horizon_truncates_and_reward_is_papers():
    env = HoleSeekingEnv(horizon=5)
    env.reset(seed=1)
    for t in range(5):
        _, reward, terminated, truncated, info = env.step(np.zeros(8, dtype=np.float32))
        assert not terminated and truncated == (t == 4)
    assert reward == pytest.approx(-3 * (info["current_mm"] + info["preview_mm"]) / 1000)


def test_batched_env_matches_single_env():
    batched = BatchedHoleSeekingEnv(4, start="random", seed=5, horizon=600)
    obs = batched.reset()
    singles = []
    for i in range(4):
        env = HoleSeekingEnv(start="random")
        from boomd.plans import Hole
        env.reset(options={"hole": Hole("x", batched.collar[i].copy(), batched.toe[i].copy()), "q": batched.q[i].copy()})
        singles.append(env)
    rng = np.random.default_rng(0)
    for _ in range(10):
        action = rng.uniform(-1, 1, (4, 8))
        obs, reward, _, _, _ = batched.step(action)
        for i, env in enumerate(singles):
            o, r, *_ = env.step(action[i].astype(np.float32))
            np.testing.assert_allclose(obs[i], o, rtol=1e-5, atol=1e-5)
            assert reward[i] == pytest.approx(r, rel=1e-5)


def test_batched_env_autoresets_at_horizon():
    env = BatchedHoleSeekingEnv(3, horizon=4, seed=2)
    env.reset()
    for t in range(4):
        obs, reward, terminated, truncated, info = env.step(np.ones((3, 8)))
    assert truncated.all() and "final_obs" in info and info["final_obs"].shape == (3, env.obs_dim)
    assert (env.t == 0).all()
    assert reward.shape == (3,)


def test_near_starts_put_half_the_episodes_just_off_a_reaching_posture():
    """start 'near' (boomd.task.STARTS): half the episodes from home or random postures, half within
    NEAR_TRAVEL_STEPS of a posture that reaches the target, so some start millimetres from the hole."""
    from boomd.kinematics import forward
    from boomd.model import default_model
    from boomd.task import hole_errors
    from sim_bridge.envs import start_postures

    model = default_model()
    env = BatchedHoleSeekingEnv(400, model, "dh-preview", "coarse", "near", 601, seed=5)
    env.reset()
    err = hole_errors(forward(model, env.q), env.collar, env.toe).current_norm_mm
    assert np.all((env.q >= model.q_min) & (env.q <= model.q_max))
    assert 0.05 < np.mean(err < 10.0) < 0.3          # millimetres to centimetres off: a share of the near half
    assert 0.35 < np.mean(err < 1000.0) < 0.75       # the near half and few of the rest
    home = np.all(env.q == 0.0, axis=1).mean()
    assert 0.15 < home < 0.35                        # a quarter from home (the mixed half's home starts)
    with pytest.raises(ValueError, match="needs the targets"):
        start_postures(model, np.random.default_rng(0), 3, "near")
    mixed = BatchedHoleSeekingEnv(400, model, "dh-preview", "coarse", "mixed", 601, seed=5)
    mixed.reset()
    far = hole_errors(forward(model, mixed.q), mixed.collar, mixed.toe).current_norm_mm
    assert np.mean(far < 10.0) == 0.0
    single = HoleSeekingEnv(model, scaling="coarse", start="near")  # the gymnasium env draws its starts the same way
    starts = []
    for seed in range(20):
        single.reset(seed=seed)
        starts.append(float(hole_errors(forward(model, single.q), single.hole.collar_mm, single.hole.toe_mm).current_norm_mm))
    assert min(starts) < 100.0 < max(starts)
