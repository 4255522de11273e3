"""NavEnv: the functional API, auto-reset, schedules, and agreement with the NumPy robot."""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav import EnvConfig, make_env, reward_constants
from jaxnav.config import ConfigError
from jaxnav.mapgen import room_with_boxes
from jaxnav.maps import Map
from jaxnav.reference import RefRobot
from jaxnav.rewards import get_reward

CFG = EnvConfig(max_steps=40)


@pytest.fixture(scope="module")
def room() -> Map:
    return room_with_boxes(6.0, 6.0, n_boxes=3, seed=1)


@pytest.fixture(scope="module")
def env_params(room):
    return make_env([room], CFG)


def rollout(env, params, key, n_steps: int, num_envs: int = 4):
    """Random-action rollout with batch_step; returns stacked per-step outputs."""
    k_reset, k_run = jax.random.split(key)
    obs, state = env.batch_reset(k_reset, params, num_envs)

    def body(carry, k):
        state = carry
        k_act, k_step = jax.random.split(k)
        act = jax.random.uniform(k_act, (num_envs, 2), minval=jnp.array([0.0, -1.0]), maxval=1.0)
        obs, state, reward, term, trunc, info = env.batch_step(k_step, state, act, params)
        return state, (obs, state.pose, reward, term, trunc, info)

    return jax.lax.scan(body, state, jax.random.split(k_run, n_steps))


def test_reset_and_step_shapes_and_ranges(env_params) -> None:
    env, params = env_params
    # Jitted: eagerly, every operation of reset and step would compile on its own.
    obs, state = jax.jit(env.reset)(jax.random.PRNGKey(0), params)
    assert obs.shape == (61,) and obs.dtype == jnp.float32
    assert 0 <= float(obs[0]) <= 1 and -1 <= float(obs[1]) <= 1
    assert float(obs[2]) == 0 and float(obs[3]) == 0  # at rest after a reset
    out = jax.jit(env.step)(jax.random.PRNGKey(1), state, jnp.array([9.0, -9.0]), params)
    obs2, state2, reward, term, trunc, info = out
    np.testing.assert_allclose(state2.velocity, [0.5, -1.0])  # commands are clipped
    assert set(info) >= {"success", "collision", "timeout", "gain", "distance", "final_obs"}
    assert reward.shape == () and term.dtype == jnp.bool_


def test_same_key_same_trajectory_and_different_keys_differ(env_params) -> None:
    env, params = env_params
    run = jax.jit(lambda k: rollout(env, params, k, 30))
    a, b, c = run(jax.random.PRNGKey(3)), run(jax.random.PRNGKey(3)), run(jax.random.PRNGKey(4))
    for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.allclose(a[1][1], c[1][1])


def test_vmap_over_robots_equals_a_python_loop(env_params) -> None:
    env, params = env_params
    keys = jax.random.split(jax.random.PRNGKey(5), 8)
    obs, states = jax.jit(jax.vmap(env.reset, in_axes=(0, None)))(keys, params)
    acts = jnp.stack([jnp.linspace(0, 0.5, 8), jnp.linspace(-1, 1, 8)], axis=1)
    step_keys = jax.random.split(jax.random.PRNGKey(6), 8)
    batched = jax.jit(jax.vmap(env.step, in_axes=(0, 0, 0, None)))(step_keys, states, acts, params)
    single = jax.jit(env.step)
    for i in range(8):
        state_i = jax.tree_util.tree_map(lambda x, i=i: x[i], states)
        one = single(step_keys[i], state_i, acts[i], params)
        for x, y in zip(
            jax.tree_util.tree_leaves(one), jax.tree_util.tree_leaves(batched), strict=True
        ):
            np.testing.assert_allclose(x, y[i], atol=1e-5)


def test_steps_match_the_numpy_robot(room) -> None:
    cfg = CFG.replace(exact_final_obs=True)
    env, params = make_env([room], cfg)
    params = params.replace(range_noise=jnp.float32(0.0))
    obs, state = jax.jit(env.reset)(jax.random.PRNGKey(7), params)
    robot = RefRobot(room, cfg)
    ref_obs = robot.reset(
        tuple(np.asarray(state.pose, float)), tuple(np.asarray(state.goal, float))
    )
    np.testing.assert_allclose(obs, ref_obs, atol=2e-4)
    step = jax.jit(env.step)
    rng = np.random.default_rng(0)
    for t in range(15):
        action = np.array([rng.uniform(0.2, 0.5), rng.uniform(-1, 1)], np.float32)
        obs, state, reward, term, trunc, info = step(
            jax.random.PRNGKey(t), state, jnp.asarray(action), params
        )
        r_obs, r_rew, r_col, r_reach, r_to, r_gain = robot.step(action)
        assert bool(info["collision"]) == r_col and bool(info["success"]) == r_reach
        np.testing.assert_allclose(info["final_obs"], r_obs, atol=2e-4)
        assert float(reward) == pytest.approx(r_rew, abs=2e-3 + 0.05 * abs(r_gain))
        if r_col or r_reach:
            break


def test_auto_reset_hands_back_the_pre_reset_observation(room) -> None:
    cfg = CFG.replace(exact_final_obs=True)
    env, params = make_env([room], cfg)
    params = params.replace(range_noise=jnp.float32(0.0))
    # Put the robot just short of its goal, driving at it: it must succeed this step.
    _, state = jax.jit(env.reset)(jax.random.PRNGKey(1), params)
    x, y, th = (float(v) for v in state.pose)
    goal = jnp.array([x + 0.6 * math.cos(th), y + 0.6 * math.sin(th)])
    _, state = jax.jit(env.reset_to)(jax.random.PRNGKey(2), params, 0, state.pose, goal)
    obs, nxt, reward, term, trunc, info = jax.jit(env.step)(
        jax.random.PRNGKey(3), state, jnp.array([0.5, 0.0]), params
    )
    assert bool(info["success"]) and bool(term) and not bool(trunc)
    assert float(reward) == 100.0
    # The returned observation belongs to a fresh episode...
    assert int(nxt.steps) == 0 and not np.allclose(nxt.goal, goal)
    np.testing.assert_allclose(obs[2:4], 0.0)
    # ...and final_obs is what the robot saw at its terminal pose.
    robot = RefRobot(room, cfg)
    robot.reset(tuple(np.asarray(state.pose, float)), tuple(np.asarray(goal, float)))
    r_obs, *_ = robot.step(np.array([0.5, 0.0], np.float32))
    np.testing.assert_allclose(info["final_obs"], r_obs, atol=2e-4)
    assert float(info["final_obs"][0]) * cfg.max_range <= cfg.goal_radius + 1e-5


def test_timeout_is_terminal_for_ours_and_truncation_for_others(room) -> None:
    # The env reads the strategy's flag; ours and one of the others go through a real timeout.
    assert [get_reward(r).timeout_is_terminal for r in ("ours", "cimurs", "hu", "grando")] == [
        True,
        False,
        False,
        False,
    ]
    for reward, terminal in (("ours", True), ("cimurs", False)):
        env, params = make_env([room], CFG.replace(max_steps=3, reward=reward))
        _, state = jax.jit(env.reset)(jax.random.PRNGKey(0), params)
        step = jax.jit(env.step)
        for t in range(3):  # spinning never collides nor arrives
            _, state, r, term, trunc, info = step(
                jax.random.PRNGKey(t), state, jnp.array([0.0, 1.0]), params
            )
        assert bool(info["timeout"]) and int(state.steps) == 0
        assert bool(term) is terminal and bool(trunc) is (not terminal)
        if reward == "ours":
            assert float(r) == -200.0


def test_reward_constants_reach_the_strategy(room) -> None:
    cfg = CFG.replace(max_steps=1, reward="ours", reward_constants=reward_constants(r_timeout=-7))
    env, params = make_env([room], cfg)
    _, state = jax.jit(env.reset)(jax.random.PRNGKey(0), params)
    out = jax.jit(env.step)(jax.random.PRNGKey(1), state, jnp.array([0.0, 0.3]), params)
    assert float(out[2]) == -7.0


def test_per_robot_schedule_redraws_after_k_episodes() -> None:
    maps = [room_with_boxes(6.0, 6.0, 2, seed=s) for s in range(4)]
    env, params = make_env(maps, CFG.replace(max_steps=1, map_switch_episodes=3))
    _, state = jax.jit(env.reset)(jax.random.PRNGKey(0), params, 2)
    step = jax.jit(env.step)
    ids = []
    for t in range(12):  # every step times out, so every step ends an episode
        _, state, *_ = step(jax.random.PRNGKey(t), state, jnp.array([0.0, 0.0]), params)
        ids.append(int(state.map_id))
    assert ids[:2] == [2, 2]  # episodes 2 and 3 on the first map, then a redraw
    blocks = [ids[i : i + 3] for i in range(2, 11, 3)]
    assert all(len(set(b)) == 1 for b in blocks)
    assert len(set(ids)) > 1


def test_global_schedule_switches_every_robot_together() -> None:
    maps = [room_with_boxes(6.0, 6.0, 2, seed=s) for s in range(4)]
    cfg = CFG.replace(max_steps=1, map_switch_episodes=8, map_schedule="global")
    env, params = make_env(maps, cfg)
    # (Jitted: an eager vmapped reset runs op by op, about a minute here.)
    _, state = jax.jit(env.batch_reset, static_argnums=2)(jax.random.PRNGKey(0), params, 4)
    assert len(set(np.asarray(state.map_id).tolist())) == 1
    step = jax.jit(env.batch_step)
    seen = []
    for t in range(12):  # 4 episodes per step: the count passes a multiple of 8 every 2 steps
        _, state, *_ = step(jax.random.PRNGKey(t), state, jnp.zeros((4, 2)), params)
        ids = np.asarray(state.map_id)
        assert len(set(ids.tolist())) == 1
        seen.append(int(ids[0]))
    assert int(state.total_episodes[0]) == 48
    assert len(set(seen)) > 1


def test_blocks_counted_in_transitions_change_the_map_while_episodes_go_on() -> None:
    """With `map_switch_steps`, the batch's map changes after that many robot-steps even when
    no episode ends (a block of timeouts no longer holds the batch for its whole length), and
    a robot that resets then starts on the new block's map."""
    maps = [room_with_boxes(6.0, 6.0, 2, seed=s) for s in range(4)]
    cfg = CFG.replace(max_steps=6, map_schedule="cycle", map_switch_steps=8)
    env, params = make_env(maps, cfg)
    _, state = jax.jit(env.batch_reset, static_argnums=2)(jax.random.PRNGKey(0), params, 4)
    first = int(state.map_id[0])
    step = jax.jit(env.batch_step)
    nexts, counts, ended = [], [], []
    for t in range(6):  # standing still: no episode ends before the timeout at step 6
        _, state, _, _, _, info = step(jax.random.PRNGKey(t), state, jnp.zeros((4, 2)), params)
        nexts.append(int(state.next_map_id[0]))
        counts.append(int(state.block_steps[0]))
        ended.append(bool(np.asarray(info["timeout"]).any()))
        assert len(set(np.asarray(state.next_map_id).tolist())) == 1
    assert ended == [False] * 5 + [True]
    assert counts == [4, 0, 4, 0, 4, 0]  # 4 transitions a step, blocks of 8
    assert nexts == [(first + b) % 4 for b in (0, 1, 1, 2, 2, 3)]
    # The timed-out robots restart on the map their step began with as the next one.
    assert np.asarray(state.map_id).tolist() == [(first + 2) % 4] * 4
    with pytest.raises(ConfigError, match="map_switch_steps"):
        CFG.replace(map_switch_steps=8)  # the per-robot schedule has no shared block


def test_rollout_stays_finite_and_inside_the_map(env_params, room) -> None:
    env, params = env_params
    _, (obs, poses, reward, term, trunc, info) = jax.jit(
        lambda k: rollout(env, params, k, 60, num_envs=16)
    )(jax.random.PRNGKey(9))
    assert np.isfinite(np.asarray(obs)).all() and np.isfinite(np.asarray(reward)).all()
    w, h = room.size_m
    assert (np.asarray(poses[..., 0]) > 0).all() and (np.asarray(poses[..., 0]) < w).all()
    assert (np.asarray(poses[..., 1]) > 0).all() and (np.asarray(poses[..., 1]) < h).all()
    ended = np.asarray(info["success"] | info["collision"] | info["timeout"])
    assert ended.sum() > 0  # episodes end and restart


def test_jit_and_no_jit_agree_on_one_step(env_params) -> None:
    env, params = env_params
    # (A jitted reset: its eager run would compile each of its operations, about 16 s here.)
    obs, state = jax.jit(env.reset)(jax.random.PRNGKey(11), params)
    act = jnp.array([0.4, 0.2])
    fast = jax.jit(env.step)(jax.random.PRNGKey(12), state, act, params)
    with jax.disable_jit():
        slow = env.step(jax.random.PRNGKey(12), state, act, params)
    for x, y in zip(jax.tree_util.tree_leaves(fast), jax.tree_util.tree_leaves(slow), strict=True):
        np.testing.assert_allclose(x, y, atol=1e-4)
