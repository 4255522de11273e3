"""The Gymnasium adapter: spaces, same-step autoreset bookkeeping, seeding."""

import numpy as np
import pytest

pytest.importorskip("gymnasium")

from jaxnav.gym import NavVectorEnv  # noqa: E402

MAP = "maps/train_small.yaml"


def rollout(envs: NavVectorEnv, steps: int, seed: int):
    """Random-action rollout; returns (observations, rewards, done flags) stacked over steps."""
    envs.action_space.seed(seed)
    obs, _ = envs.reset(seed=seed)
    history = [obs]
    rewards, dones = [], []
    for _ in range(steps):
        obs, reward, terminated, truncated, info = envs.step(envs.action_space.sample())
        done = terminated | truncated
        np.testing.assert_array_equal(info["_final_obs"], done)
        assert info["final_obs"].shape == obs.shape
        # Robots that did not finish continue from the observation they ended on.
        np.testing.assert_array_equal(info["final_obs"][~done], obs[~done])
        assert np.all(info["success"] | info["collision"] | info["timeout"] == done)
        history.append(obs)
        rewards.append(reward)
        dones.append(done)
    return np.stack(history), np.stack(rewards), np.stack(dones)


def test_random_actions_step_within_spaces_and_finish_episodes():
    envs = NavVectorEnv([MAP], num_envs=4, seed=0)
    obs, rewards, dones = rollout(envs, steps=60, seed=1)
    assert obs.shape == (61, 4, envs.env.obs_dim) and obs.dtype == np.float32
    assert all(envs.observation_space.contains(o) for o in obs)
    assert rewards.dtype == np.float32 and np.all(np.isfinite(rewards))
    assert dones.sum() > 0, "random driving in a small room must end some episodes"


def test_same_seed_same_rollout_and_bad_actions_rejected():
    a = rollout(NavVectorEnv([MAP], num_envs=4), steps=20, seed=3)
    b = rollout(NavVectorEnv([MAP], num_envs=4), steps=20, seed=3)
    c = rollout(NavVectorEnv([MAP], num_envs=4), steps=20, seed=4)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])
    envs = NavVectorEnv([MAP], num_envs=4)
    with pytest.raises(RuntimeError, match="reset"):
        envs.step(np.zeros((4, 2)))
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=r"shape \(4, 2\)"):
        envs.step(np.zeros((3, 2)))
