"""`EnvConfig.radius_range`: each training episode draws its robot's radius (domain
randomisation for robots of other sizes); evaluation keeps `radius`; without a range nothing
changes."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxnav.config import ConfigError, EnvConfig
from jaxnav.env import make_env
from jaxnav.maps import Map
from jaxnav.sim.kinematics import collides

RANGE = (0.1, 0.3)


def room(cells: int = 120, res: float = 0.05) -> Map:
    """A 6 x 6 m room with one-cell border walls and a wall along x = 3 m for y < 3 m."""
    occ = np.zeros((cells, cells), bool)
    occ[0] = occ[-1] = occ[:, 0] = occ[:, -1] = True
    occ[: cells // 2, cells // 2] = True  # rows are y from the origin (row 0 at the bottom)
    return Map(occ, res, (0.0, 0.0), name="room")


N = 128
"""Robots per batch: every JAX test below shares one compiled reset and one compiled step."""


@pytest.fixture(scope="module")
def ranged():
    """(env, params, reset(key) -> (obs, state), step(key, state, actions)) with RANGE."""
    env, params = make_env([room()], EnvConfig(radius_range=RANGE, max_steps=40))
    reset = jax.jit(lambda key: env.batch_reset(key, params, N))
    step = jax.jit(lambda key, state, actions: env.batch_step(key, state, actions, params))
    return env, params, reset, step


@pytest.mark.parametrize(
    "bad", [(0.3, 0.1), (0.0, 0.2), (-0.1, 0.2), (0.1, float("nan")), (0.1, 0.2, 0.3)]
)
def test_an_impossible_range_is_refused_by_name(bad) -> None:
    with pytest.raises(ConfigError, match=r"radius_range must be None or \(smallest, largest\)"):
        EnvConfig(radius_range=bad)


def test_a_range_read_back_from_json_is_a_tuple_and_sets_the_largest_radius() -> None:
    cfg = EnvConfig(radius_range=[0.15, 0.3])  # config.json holds lists
    assert cfg.radius_range == (0.15, 0.3) and cfg.largest_radius == 0.3
    assert EnvConfig().largest_radius == EnvConfig().radius
    assert EnvConfig(radius=0.4, radius_range=(0.1, 0.2)).largest_radius == 0.4


def test_without_a_range_states_have_no_radius_leaf() -> None:
    env, params = make_env([room()], EnvConfig(max_steps=40))
    key = jax.random.PRNGKey(0)
    _, state = jax.eval_shape(lambda k: env.batch_reset(k, params, 4), key)  # traced, not run
    assert state.radius is None
    out = jax.eval_shape(lambda k, s: env.batch_step(k, s, jnp.zeros((4, 2)), params), key, state)
    assert out[1].radius is None
    assert env.window == make_env([room()], EnvConfig(radius_range=(0.1, 0.175)))[0].window


def test_resets_draw_radii_in_the_range_and_evaluation_keeps_the_nominal_one(ranged) -> None:
    env, params, reset, _ = ranged
    _, state = reset(jax.random.PRNGKey(0))
    r = np.asarray(state.radius)
    assert r.shape == (N,) and r.min() >= RANGE[0] and r.max() <= RANGE[1]
    assert r.std() > 0.04  # uniform over 0.2 m: std 0.058
    _, again = reset(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(again.radius), r)  # same key, same radii
    # Spawn cells are the largest robot's: every start is clear for a 0.3 m disc.
    hit = jax.vmap(lambda m, p: collides(params.bank, m, p, RANGE[1], env.window))(
        state.map_id, state.pose[:, :2]
    )
    assert not np.asarray(hit).any()
    # reset_to (evaluation trials) keeps the nominal radius; only the radius is computed.
    nominal = jax.jit(
        lambda k: env.reset_to(k, params, 0, jnp.array([1.0, 1.0, 0.0]), jnp.ones(2))[1].radius
    )
    assert float(nominal(jax.random.PRNGKey(2))) == pytest.approx(env.cfg.radius)


def test_a_collision_follows_the_episodes_radius_and_the_auto_reset_redraws_it(ranged) -> None:
    env, _, reset, step = ranged
    _, state = reset(jax.random.PRNGKey(0))
    # Standing still 0.2 m left of the wall at x = 3 m: only robots wider than 0.2 m touch it.
    # Half of them are 0.15 m, half 0.25 m.
    radius = jnp.where(jnp.arange(N) % 2 == 0, 0.15, 0.25).astype(jnp.float32)
    pose = jnp.tile(jnp.array([2.8, 1.5, 0.0], jnp.float32), (N, 1))
    still = state.replace(pose=pose, radius=radius, steps=jnp.zeros(N, jnp.int32))
    _, nxt, _, _, _, info = step(jax.random.PRNGKey(1), still, jnp.zeros((N, 2)))
    np.testing.assert_array_equal(np.asarray(info["collision"]), np.asarray(radius) > 0.2)
    # Every robot that collided restarts with a radius drawn again from the range.
    hit = np.asarray(info["collision"])
    after = np.asarray(nxt.radius)[hit]
    assert after.min() >= RANGE[0] and after.max() <= RANGE[1]
    assert (after != 0.25).all() and after.std() > 0.04
