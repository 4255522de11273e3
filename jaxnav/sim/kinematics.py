"""Unicycle motion in sub-steps, each checked for collision (first) and for the goal.

`move` integrates an ideal actuator (velocity = command for the whole step); `actuate` turns a
command into per-sub-step velocities under actuation latency and acceleration limits (the
realistic fidelity, docs/paper.md §9) and `move_profile` integrates such a profile.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from jaxnav.config import EnvConfig
from jaxnav.mapbank import MapBank


def wrap_angle(a: jax.Array) -> jax.Array:
    """Angle wrapped to (-pi, pi]."""
    return jnp.pi - jnp.mod(jnp.pi - a, 2.0 * jnp.pi)


def collides(
    bank: MapBank, map_id: jax.Array, xy: jax.Array, radius: float | jax.Array, window: int
) -> jax.Array:
    """True if a disc of `radius` metres (a float or a traced [] array) at `xy` [2] overlaps an
    occupied closed cell or the map's outside; `window` must cover the largest radius."""
    hp, wp = bank.grid_shape
    res = bank.resolution[map_id]
    rel = (xy - bank.grid_origin[map_id]) / res  # position in cells of the padded grid
    lo = jnp.floor(rel - radius / res).astype(jnp.int32)  # first cell (col, row) the disc reaches
    offs = jnp.arange(window, dtype=jnp.int32)
    cols = jnp.clip(lo[0] + offs, 0, wp - 1)
    rows = jnp.clip(lo[1] + offs, 0, hp - 1)
    occ = bank.code[map_id, rows[:, None], cols[None, :]] == 0  # [window, window]
    # Distance from the centre to each closed cell square, per axis, in cells.
    dx = jnp.maximum(jnp.maximum(cols - rel[0], rel[0] - (cols + 1)), 0.0)
    dy = jnp.maximum(jnp.maximum(rows - rel[1], rel[1] - (rows + 1)), 0.0)
    d2 = dy[:, None] ** 2 + dx[None, :] ** 2
    return jnp.any(occ & (d2 <= (radius / res) ** 2))


def move(
    bank: MapBank,
    map_id: jax.Array,
    pose: jax.Array,
    action: jax.Array,
    goal: jax.Array,
    goal_radius: jax.Array,
    cfg: EnvConfig,
    window: int,
    radius: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Integrate one control step; returns (pose [3], collided [], reached []).

    Explicit Euler sub-steps of control_dt / num_substeps; the robot stops at the first
    sub-step that collides or ends within `goal_radius` of the goal (collision checked first).
    `radius`: the robot's radius in metres ([], traced), or None for `cfg.radius`.
    """
    radius = cfg.radius if radius is None else radius
    n = cfg.num_substeps
    h = cfg.control_dt / n
    v, w = action[0], action[1]

    def sub(carry, _):
        p, collided, reached = carry
        moving = ~(collided | reached)
        nxt = jnp.stack(
            [p[0] + v * jnp.cos(p[2]) * h, p[1] + v * jnp.sin(p[2]) * h, wrap_angle(p[2] + w * h)]
        )
        hit = collides(bank, map_id, nxt[:2], radius, window)
        arrived = jnp.linalg.norm(nxt[:2] - goal) <= goal_radius
        p = jnp.where(moving, nxt, p)
        collided = collided | (moving & hit)
        reached = reached | (moving & ~hit & arrived)
        return (p, collided, reached), None

    init = (pose, jnp.zeros((), bool), jnp.zeros((), bool))
    (pose, collided, reached), _ = jax.lax.scan(sub, init, None, length=n, unroll=True)
    return pose, collided, reached


def actuate(
    velocity: jax.Array, previous: jax.Array | None, command: jax.Array, cfg: EnvConfig
) -> jax.Array:
    """Actual (v, omega) [num_substeps, 2] in each sub-step of one control step.

    Starts from the measured `velocity` [2]; the first `cfg.latency_substeps` sub-steps still
    track the `previous` command [2] (None only without latency), the rest track `command` [2].
    In each sub-step the velocity moves towards the tracked command by at most
    `max_accel * h` (h = the sub-step length; no limit where the bound is None).
    """
    n = cfg.num_substeps
    h = cfg.control_dt / n
    limits = [cfg.max_accel_v, cfg.max_accel_w]
    vel = jnp.asarray(velocity, jnp.float32)
    out = []
    for k in range(n):
        target = previous if k < cfg.latency_substeps else command
        parts = []
        for i, limit in enumerate(limits):
            if limit is None:
                parts.append(target[i])
            else:
                step = limit * h
                parts.append(vel[i] + jnp.clip(target[i] - vel[i], -step, step))
        vel = jnp.stack(parts).astype(jnp.float32)
        out.append(vel)
    return jnp.stack(out)


def move_profile(
    bank: MapBank,
    map_id: jax.Array,
    pose: jax.Array,
    velocities: jax.Array,
    goal: jax.Array,
    goal_radius: jax.Array,
    cfg: EnvConfig,
    window: int,
    radius: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array, jax.Array, jax.Array]:
    """Integrate one control step at per-sub-step (v, omega) `velocities` [num_substeps, 2].

    Returns (pose [3], velocity [2] of the last sub-step driven, collided [], reached []); as in
    `move`, the robot stops at the first sub-step that collides or reaches the goal (`radius`
    as in `move`).
    """
    radius = cfg.radius if radius is None else radius
    n = cfg.num_substeps
    h = cfg.control_dt / n

    def sub(carry, vw):
        p, vel, collided, reached = carry
        moving = ~(collided | reached)
        v, w = vw[0], vw[1]
        nxt = jnp.stack(
            [p[0] + v * jnp.cos(p[2]) * h, p[1] + v * jnp.sin(p[2]) * h, wrap_angle(p[2] + w * h)]
        )
        hit = collides(bank, map_id, nxt[:2], radius, window)
        arrived = jnp.linalg.norm(nxt[:2] - goal) <= goal_radius
        p = jnp.where(moving, nxt, p)
        vel = jnp.where(moving, vw, vel)
        collided = collided | (moving & hit)
        reached = reached | (moving & ~hit & arrived)
        return (p, vel, collided, reached), None

    init = (pose, velocities[0], jnp.zeros((), bool), jnp.zeros((), bool))
    (pose, vel, collided, reached), _ = jax.lax.scan(sub, init, velocities, length=n, unroll=True)
    return pose, vel, collided, reached
