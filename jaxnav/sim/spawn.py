"""Start and goal sampling in one connected free region of a map (docs/paper.md §4)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxnav.mapbank import MapBank

GOAL_TRIES = 16
"""Goal candidates drawn per reset; the first far enough from the start is taken."""


def sample_start_goal(
    key: jax.Array, bank: MapBank, map_id: jax.Array, min_goal_distance: float
) -> tuple[jax.Array, jax.Array]:
    """(pose [3], goal [2]) in world metres/radians: both in the start's free region.

    The start is a uniformly drawn spawn cell with uniform jitter inside it and a uniform heading;
    the goal is the first of GOAL_TRIES cells of the same region at least `min_goal_distance`
    away (the farthest of them in the rare case none is).
    """
    k_start, k_jit, k_head, k_goal, k_gjit = jax.random.split(key, 5)
    res = bank.resolution[map_id]
    count = bank.spawn_count[map_id]
    i = jax.random.randint(k_start, (), 0, count)
    start = (
        bank.spawn_xy[map_id, i] + jax.random.uniform(k_jit, (2,), minval=-0.5, maxval=0.5) * res
    )
    first = bank.spawn_region_start[map_id, i]
    size = bank.spawn_region_size[map_id, i]
    tries = first + jax.random.randint(k_goal, (GOAL_TRIES,), 0, size)
    jitter = jax.random.uniform(k_gjit, (GOAL_TRIES, 2), minval=-0.5, maxval=0.5) * res
    goals = bank.spawn_xy[map_id, tries] + jitter
    dist = jnp.linalg.norm(goals - start, axis=-1)
    far = dist >= min_goal_distance
    pick = jnp.where(jnp.any(far), jnp.argmax(far), jnp.argmax(dist))
    heading = jax.random.uniform(k_head, (), minval=-jnp.pi, maxval=jnp.pi)
    return jnp.concatenate([start, heading[None]]), goals[pick]
