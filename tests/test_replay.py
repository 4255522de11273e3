"""Per-robot replay ring: add/sample shapes, wrap-around, quantisation, delayed rewards."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.replay import (
    OBS_MAX_ERROR,
    bytes_per_transition,
    dequantise_obs,
    quantise_obs,
    replay_add,
    replay_add_delayed_reward,
    replay_init,
    replay_sample,
)

D = 5


def step_arrays(t: int, num_envs: int, done=None):
    """Transition t for every robot; reward encodes (robot, t) as 1000 * e + t."""
    e = np.arange(num_envs)
    obs = np.full((num_envs, D), (t % 100) / 100.0, np.float32)
    action = np.stack([np.full(num_envs, 0.25), np.full(num_envs, -0.5)], -1).astype(np.float32)
    reward = (1000.0 * e + t).astype(np.float32)
    done = np.zeros(num_envs, bool) if done is None else np.asarray(done, bool)
    return obs, action, reward, -obs, done, done


def test_bytes_per_transition_budget():
    assert bytes_per_transition(61) == 258
    assert bytes_per_transition(61) <= 300
    s = replay_init(3, 4, 61)
    stored = sum(
        x.dtype.itemsize * x[0, 0].size
        for x in (s.obs, s.action, s.reward, s.next_obs, s.terminated, s.done)
    )
    assert stored == bytes_per_transition(61)
    assert s.capacity == 12 and s.num_envs == 3 and s.capacity_per_env == 4


def test_quantisation_round_trip():
    x = jnp.concatenate([jnp.linspace(-1.0, 1.0, 10_001), jnp.array([-1.0, 0.0, 1.0])])
    err = jnp.abs(dequantise_obs(quantise_obs(x)) - x)
    assert float(err.max()) <= OBS_MAX_ERROR + 1e-7
    assert OBS_MAX_ERROR < 2e-5
    assert quantise_obs(x).dtype == jnp.int16
    np.testing.assert_allclose(dequantise_obs(quantise_obs(jnp.array([3.0, -7.0]))), [1.0, -1.0])


def test_add_sample_shapes_and_filled_only():
    e, c = 3, 8
    s = replay_init(e, c, D)
    add = jax.jit(replay_add)
    for t in range(3):
        s = add(s, *step_arrays(t, e))
    assert int(s.ptr) == 3 and int(s.size) == 3
    b = jax.jit(replay_sample, static_argnums=2)(s, jax.random.PRNGKey(0), 512)
    assert b.obs.shape == (512, D) and b.next_obs.shape == (512, D)
    assert b.action.shape == (512, 2) and b.reward.shape == (512,) and b.terminated.shape == (512,)
    assert b.obs.dtype == jnp.float32 and b.terminated.dtype == jnp.float32
    r = np.asarray(b.reward)
    robot, t = r // 1000, r % 1000
    assert set(t.astype(int)) == {0, 1, 2}  # only filled slots, all of them reached
    assert set(robot.astype(int)) == {0, 1, 2}
    np.testing.assert_allclose(b.obs[:, 0], t / 100.0, atol=OBS_MAX_ERROR)
    np.testing.assert_allclose(b.next_obs, -b.obs, atol=2 * OBS_MAX_ERROR)
    np.testing.assert_allclose(b.action, np.tile([0.25, -0.5], (512, 1)))


def test_wrap_around_keeps_newest():
    e, c = 2, 4
    s = replay_init(e, c, D)
    for t in range(10):
        s = replay_add(s, *step_arrays(t, e))
    assert int(s.ptr) == 10 % c and int(s.size) == c
    # Slot k holds the newest t with t % c == k: t = 8, 9, 6, 7.
    np.testing.assert_array_equal(np.asarray(s.reward[0]), [8, 9, 6, 7])
    np.testing.assert_array_equal(np.asarray(s.reward[1]), [1008, 1009, 1006, 1007])
    b = replay_sample(s, jax.random.PRNGKey(1), 256)
    assert set((np.asarray(b.reward) % 1000).astype(int)) == {6, 7, 8, 9}


def test_add_under_scan_with_donation():
    e, c, n = 2, 5, 7
    xs = [step_arrays(t, e) for t in range(n)]
    stacked = tuple(jnp.asarray(np.stack([x[i] for x in xs])) for i in range(6))

    @jax.jit
    def fill(s, stacked):
        return jax.lax.scan(lambda s, x: (replay_add(s, *x), None), s, stacked)[0]

    fill_donated = jax.jit(fill, donate_argnums=0)
    s = fill_donated(replay_init(e, c, D), stacked)
    np.testing.assert_array_equal(np.asarray(s.reward[0]), [5, 6, 2, 3, 4])


def delayed_reference(reward, done, ptr, size, bonus, horizon):
    """NumPy walk back from the newest slot of each robot."""
    reward = reward.copy()
    e_count, c = reward.shape
    for e in range(e_count):
        if bonus[e] == 0:
            continue
        for i in range(1, horizon + 1):
            if i > size - 1:
                break
            slot = (ptr - 1 - i) % c
            if done[e, slot]:
                break
            reward[e, slot] += bonus[e] / (i + 1)
    return reward


@pytest.mark.parametrize("n_steps", [4, 13, 30])
def test_delayed_reward_matches_reference(n_steps):
    """Across the ring wrap, not crossing episode ends, only robots with a bonus."""
    e, c, horizon = 4, 12, 10
    rng = np.random.default_rng(n_steps)
    s = replay_init(e, c, D)
    for t in range(n_steps - 1):
        s = replay_add(s, *step_arrays(t, e, done=rng.random(e) < 0.15))
    # Robot 1 ended an episode 3 steps before the newest: its walk must stop there.
    if n_steps > 5:
        s = s.replace(done=s.done.at[1, (int(s.ptr) - 3) % c].set(True))
    s = replay_add(s, *step_arrays(n_steps - 1, e, done=[True, True, False, True]))
    bonus = np.array([100.0, -200.0, 0.0, 55.0], np.float32)
    ref = delayed_reference(
        np.asarray(s.reward), np.asarray(s.done), int(s.ptr), int(s.size), bonus, horizon
    )
    out = jax.jit(replay_add_delayed_reward, static_argnums=2)(s, jnp.asarray(bonus), horizon)
    np.testing.assert_allclose(np.asarray(out.reward), ref, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(out.reward[2]), np.asarray(s.reward[2]))
    # Everything else is untouched.
    np.testing.assert_array_equal(np.asarray(out.obs), np.asarray(s.obs))
    np.testing.assert_array_equal(np.asarray(out.done), np.asarray(s.done))


def test_delayed_reward_hand_checked_across_wrap():
    e, c = 2, 6
    s = replay_init(e, c, D)
    # 9 steps: slots hold t = 6, 7, 8, 3, 4, 5; ptr = 3. Robot 0's episode ended at t = 4.
    for t in range(9):
        s = replay_add(s, *step_arrays(t, e, done=[t == 4 or t == 8, t == 8]))
    out = replay_add_delayed_reward(s, jnp.array([22.0, 33.0]), horizon=10)
    d0 = np.asarray(out.reward[0] - s.reward[0])
    d1 = np.asarray(out.reward[1] - s.reward[1])
    # Robot 0: t = 7 (i=1) and 6 (i=2) and 5 (i=3) get 22/2, 22/3, 22/4; t = 4 is the old episode.
    np.testing.assert_allclose(d0, [22 / 3, 22 / 2, 0, 0, 0, 22 / 4], atol=1e-4)
    # Robot 1: i = 1..5 (t = 7..3) all filled and in the episode; t = 8 itself untouched.
    np.testing.assert_allclose(d1, [33 / 3, 33 / 2, 0, 33 / 6, 33 / 5, 33 / 4], atol=1e-4)


def test_delayed_reward_never_touches_unfilled_slots():
    s = replay_init(1, 8, D)
    for t in range(3):
        s = replay_add(s, *step_arrays(t, 1, done=[t == 2]))
    out = replay_add_delayed_reward(s, jnp.array([12.0]), horizon=10)
    np.testing.assert_allclose(np.asarray(out.reward[0]), [4.0, 7.0, 2.0, 0, 0, 0, 0, 0])
