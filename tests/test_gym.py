"""The Gymnasium front ends: the single-robot env against Gymnasium's checker, registration,
timeouts and rendering; the vector env's two autoreset modes and Gymnasium's vector wrappers."""

import importlib.metadata

import numpy as np
import pytest

gymnasium = pytest.importorskip("gymnasium")

from gymnasium.utils.env_checker import check_env  # noqa: E402
from gymnasium.vector import AutoresetMode  # noqa: E402
from gymnasium.wrappers import vector as vector_wrappers  # noqa: E402

from jaxnav.config import EnvConfig  # noqa: E402
from jaxnav.gym import ENV_ID, NavGymEnv, NavVectorEnv, register_envs, robots  # noqa: E402

MAP = "maps/train_small.yaml"
N = 8  # robots of the vector env tests (one compiled program for all of them)


def rollout(envs: NavVectorEnv, steps: int, seed: int):
    """Random-action same-step rollout; returns (observations, rewards, done flags) stacked."""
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


def same_step(**kwargs) -> NavVectorEnv:
    return NavVectorEnv(MAP, num_envs=N, autoreset_mode=AutoresetMode.SAME_STEP, **kwargs)


def test_same_step_random_actions_stay_within_spaces_and_finish_episodes():
    envs = same_step(seed=0)
    assert envs.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    obs, rewards, dones = rollout(envs, steps=60, seed=1)
    assert obs.shape == (61, N, envs.env.obs_dim) and obs.dtype == np.float32
    assert all(envs.observation_space.contains(o) for o in obs)
    assert rewards.dtype == np.float32 and np.all(np.isfinite(rewards))
    assert dones.sum() > 0, "random driving in a small room must end some episodes"


def test_same_seed_same_rollout_and_bad_actions_rejected():
    a = rollout(same_step(), steps=20, seed=3)
    b = rollout(same_step(), steps=20, seed=3)
    c = rollout(same_step(), steps=20, seed=4)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[0], c[0])
    envs = NavVectorEnv(MAP, num_envs=N)
    with pytest.raises(RuntimeError, match="reset"):
        envs.step(np.zeros((N, 2)))
    envs.reset(seed=0)
    with pytest.raises(ValueError, match=rf"shape \({N}, 2\)"):
        envs.step(np.zeros((N - 1, 2)))
    with pytest.raises(ValueError, match="NEXT_STEP or SAME_STEP"):
        NavVectorEnv(MAP, num_envs=N, autoreset_mode=AutoresetMode.DISABLED)


def test_next_step_autoreset_follows_gymnasium_definition():
    """After a terminal step the next step returns the reset observation, reward 0 and no flags,
    whatever the action; the terminal step itself returns the observation the robot ended on.
    A same-step env on the same key stream gives both observations in one step to compare."""
    nxt, nxt_other = NavVectorEnv(MAP, num_envs=N), NavVectorEnv(MAP, num_envs=N)
    assert nxt.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    ref = same_step()
    for envs in (nxt, nxt_other, ref):
        envs.reset(seed=5)
    rng = np.random.default_rng(0)
    sample = lambda: rng.uniform([0.0, -1.0], [0.5, 1.0], (N, 2)).astype(np.float32)
    for _ in range(300):
        actions = sample()
        obs, reward, terminated, truncated, info = nxt.step(actions)
        ref_obs, ref_reward, ref_term, ref_trunc, ref_info = ref.step(actions)
        done = terminated | truncated
        np.testing.assert_array_equal(done, ref_term | ref_trunc)
        np.testing.assert_array_equal(reward, ref_reward)
        np.testing.assert_array_equal(obs, np.where(done[:, None], ref_info["final_obs"], ref_obs))
        assert "final_obs" not in info
        nxt_other.step(actions)
        if done.any():
            break
    assert done.any(), "random driving in a small room must end an episode within 300 steps"

    actions = sample()
    wild = actions.copy()
    wild[done] = [0.5, -1.0]  # a different action for the finished robots only
    obs, reward, terminated, truncated, info = nxt.step(actions)
    other = nxt_other.step(wild)
    for x, y in zip((obs, reward, terminated, truncated), other[:4], strict=True):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(obs[done], ref_obs[done])  # the new episodes' first observations
    assert np.all(reward[done] == 0) and not (terminated | truncated)[done].any()
    assert not (info["success"] | info["collision"] | info["timeout"])[done].any()
    # The other robots step on exactly as in the same-step env.
    ref_obs, ref_reward, ref_term, ref_trunc, ref_info = ref.step(actions)
    ref_done = ref_term | ref_trunc
    go_on = ~done
    np.testing.assert_array_equal(reward[go_on], ref_reward[go_on])
    np.testing.assert_array_equal(
        obs[go_on], np.where(ref_done[:, None], ref_info["final_obs"], ref_obs)[go_on]
    )


@pytest.mark.parametrize(
    "wrap",
    [
        vector_wrappers.NormalizeObservation,
        lambda envs: vector_wrappers.TransformObservation(envs, lambda obs: 2.0 * obs - 1.0),
        vector_wrappers.FlattenObservation,
    ],
    ids=["NormalizeObservation", "TransformObservation", "FlattenObservation"],
)
def test_standard_vector_wrappers_run_across_episode_ends(wrap):
    envs = wrap(NavVectorEnv(MAP, num_envs=N, seed=0))
    envs.action_space.seed(0)
    obs, _ = envs.reset(seed=2)
    episodes = 0
    for _ in range(300):
        obs, reward, terminated, truncated, _ = envs.step(envs.action_space.sample())
        assert obs.shape == (N, 61) and np.all(np.isfinite(obs)) and np.all(np.isfinite(reward))
        episodes += int(np.sum(terminated | truncated))
    assert episodes >= N, "300 random steps of 8 robots end many episodes"
    if isinstance(envs, vector_wrappers.NormalizeObservation):
        assert envs.obs_rms.count > 300 * N
        assert np.all(np.abs(obs) < 20)
    if isinstance(envs, vector_wrappers.TransformObservation):
        assert np.all((obs >= -3.0) & (obs <= 1.0))


@pytest.mark.filterwarnings("ignore:.*different from the unwrapped version")
def test_single_env_passes_gymnasium_check_env_unwrapped_and_through_make():
    env = gymnasium.make(ENV_ID, map=MAP, reward="ours", render_mode="rgb_array")
    assert isinstance(env.unwrapped, NavGymEnv)
    check_env(env.unwrapped)
    check_env(env)
    env.close()


def test_registration_entry_point_and_make_vec():
    register_envs()  # idempotent
    assert gymnasium.spec(ENV_ID).entry_point == "jaxnav.gym:NavGymEnv"
    (entry,) = importlib.metadata.entry_points(group="gymnasium.envs", name="jaxnav")
    assert entry.load() is register_envs
    env = gymnasium.make(f"jaxnav.gym:{ENV_ID}", map=MAP)  # imports the module, then makes
    assert isinstance(env.unwrapped, NavGymEnv)
    envs = gymnasium.make_vec(ENV_ID, num_envs=N, map=MAP)
    assert isinstance(envs, NavVectorEnv) and envs.num_envs == N


def test_single_env_seeding_spaces_and_one_compilation():
    def episode(seed: int):
        env = gymnasium.make(ENV_ID, map=MAP)
        env.action_space.seed(seed)
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for _ in range(40):
            obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
            assert env.observation_space.contains(obs)
            assert isinstance(reward, float) and isinstance(terminated, bool)
            assert set(info) == {"success", "collision", "timeout", "gain", "distance",
                                 "episode_length", "map_id"}  # fmt: skip
            out.append(obs)
            if terminated or truncated:
                out.append(env.reset()[0])
        return np.stack(out), env

    a, env = episode(7)
    b, _ = episode(7)
    c, _ = episode(8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a[0], c[0])
    assert env.observation_space.shape == (61,) and env.observation_space.dtype == np.float32
    np.testing.assert_array_equal(env.action_space.low, [0.0, -1.0])
    np.testing.assert_array_equal(env.action_space.high, [0.5, 1.0])
    assert env.unwrapped.robots._step._cache_size() == 1, "step must compile once"
    with pytest.raises(ValueError, match=r"shape \(2,\)"):
        env.unwrapped.step(np.zeros(3))


@pytest.mark.parametrize("reward, terminal", [("ours", True), ("hu", False)])
def test_simulator_timeout_is_termination_or_truncation_by_reward(reward, terminal):
    env = gymnasium.make(ENV_ID, map=MAP, reward=reward)
    assert env.unwrapped.robots.env.reward_fn.timeout_is_terminal is terminal
    env.reset(seed=0)
    steps = EnvConfig().max_steps
    for _ in range(steps):
        _, _, terminated, truncated, info = env.step(np.zeros(2, np.float32))  # stand still
        if terminated or truncated:
            break
    assert info["timeout"] and info["episode_length"] == steps
    assert (terminated, truncated) == (terminal, not terminal)
    # Gymnasium's own limit on top: a TimeLimit truncation, the simulator's episode unfinished.
    env = gymnasium.make(ENV_ID, map=MAP, reward=reward, max_episode_steps=10)
    assert env.spec.max_episode_steps == 10
    env.reset(seed=0)
    flags = [env.step(np.zeros(2, np.float32))[2:4] for _ in range(10)]
    assert flags == [(False, False)] * 9 + [(False, True)]


def test_render_shows_map_robot_beams_and_goal():
    env = gymnasium.make(ENV_ID, map=MAP, render_mode="rgb_array")
    env.reset(seed=1)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape == (600, 600, 3)

    def pixels(rgb, tol=30):
        return int(np.sum(np.all(np.abs(frame.astype(int) - rgb) < tol, axis=-1)))

    # Robot disc (tab:blue), goal star (tab:green), obstacles (#303030), beams (tab:cyan).
    robot = pixels((31, 119, 180))
    assert 40 < robot < 400, "a 0.175 m disc on a 12 m map covers about 150 pixels"
    assert pixels((44, 160, 44)) > 20
    assert pixels((48, 48, 48)) > 1000
    assert pixels((23, 190, 207), tol=60) + pixels((200, 240, 245), tol=40) > 100
    first = frame
    for _ in range(5):
        env.step(np.array([0.5, 0.0], np.float32))
    assert not np.array_equal(env.render(), first)
    plain = gymnasium.make(ENV_ID, map=MAP)
    plain.reset(seed=1)
    assert plain.render() is None


def test_maps_are_specs_and_robots_are_shared():
    cfg = EnvConfig()
    assert robots(MAP, cfg, N) is robots([MAP], cfg, N)
    spec = NavGymEnv.__init__.__defaults__[0]
    assert spec == MAP
    from jaxnav.gym import _as_maps

    (rooms,) = _as_maps("procedural:rooms:seed=3")
    assert rooms.name == "rooms_s3"
    assert [m.name for m in _as_maps([MAP, rooms])] == ["train_small", "rooms_s3"]
