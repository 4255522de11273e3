"""Stable-Baselines3 trains on jaxnav: SAC on the batched SB3 VecEnv and on the Gymnasium env."""

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")  # the `sb3` extra; CI installs it
torch = pytest.importorskip("torch")

import gymnasium  # noqa: E402
from stable_baselines3.common.env_checker import check_env  # noqa: E402

from jaxnav.gym import ENV_ID  # noqa: E402

MAP = "maps/train_small.yaml"


@pytest.fixture(autouse=True)
def one_torch_thread():
    """One torch thread: beside JAX's threads on 2 shared cores, more make SAC's updates ~20x
    slower."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_sac_learns_on_the_batched_vec_env():
    from stable_baselines3 import SAC

    from jaxnav.gym import NavSB3VecEnv

    env = NavSB3VecEnv("maps/train_small.yaml", num_envs=8, seed=0)  # 8 robots, one jitted step
    model = SAC("MlpPolicy", env, policy_kwargs=dict(net_arch=[32, 32]), learning_starts=256)
    model.learn(total_timesteps=4000)
    actions, _ = model.predict(env.reset(), deterministic=True)  # [8, 2]: v m/s, omega rad/s

    assert model.num_timesteps >= 4000
    assert model.replay_buffer.size() * env.num_envs == model.num_timesteps
    assert np.any(model.replay_buffer.dones), "4000 transitions hold finished episodes"
    low, high = env.action_space.low, env.action_space.high
    assert actions.shape == (8, 2) and np.all((actions >= low) & (actions <= high))


def test_vec_env_follows_sb3_conventions():
    from jaxnav.gym import NavSB3VecEnv

    env = NavSB3VecEnv(MAP, num_envs=8)
    env.seed(3)
    first = env.reset()
    env.seed(3)
    np.testing.assert_array_equal(env.reset(), first)
    assert first.shape == (8, 61) and first.dtype == np.float32
    rng = np.random.default_rng(0)
    finished = 0
    for _ in range(100):
        actions = rng.uniform(env.action_space.low, env.action_space.high, (8, 2))
        obs, rewards, dones, infos = env.step(actions)
        assert obs.shape == (8, 61) and rewards.shape == (8,) and dones.dtype == bool
        assert len(infos) == 8
        for done, info in zip(dones, infos, strict=True):
            assert ("terminal_observation" in info) == done
            if done:
                assert info["terminal_observation"].shape == (61,)
                # `ours` ends on success, collision or a terminal timeout: never a truncation.
                assert info["TimeLimit.truncated"] is False
                assert info["success"] or info["collision"] or info["timeout"]
        finished += int(dones.sum())
    assert finished > 0
    assert env.get_attr("render_mode") == [None] * 8
    assert env.env_is_wrapped(gymnasium.Wrapper) == [False] * 8


def test_sac_learns_on_the_gymnasium_env():
    from stable_baselines3 import SAC

    env = gymnasium.make(ENV_ID, map=MAP)
    check_env(env.unwrapped, warn=False)
    model = SAC("MlpPolicy", env, policy_kwargs=dict(net_arch=[32, 32]), learning_starts=100)
    model.learn(total_timesteps=400)
    assert model.num_timesteps >= 400 and model.replay_buffer.size() >= 400
    obs, _ = env.reset(seed=0)
    action, _ = model.predict(obs, deterministic=True)
    assert env.action_space.contains(action)
