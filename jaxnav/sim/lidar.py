"""Planar LiDAR by ray marching on the map bank: empty-space jumps plus exact cell steps.

Each iteration every unfinished beam either jumps by the clearance bound stored in its cell
(safe: no obstacle is that close) or, where that bound is smaller, steps exactly to the cell's
exit. A beam ends when it enters an occupied cell (range = the exact entry distance) or reaches
the maximum range, so ranges are exact grid traversals unless the iteration cap cuts a beam
short (it then reads the distance it reached, a lower bound).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.config import EnvConfig
from jaxnav.mapbank import MapBank, as_bank

_NUDGE = 1e-3
"""Cells the marcher looks ahead on each axis to decide which cell a boundary point is in."""


def beam_offsets(cfg: EnvConfig) -> np.ndarray:
    """Beam angles relative to the heading, radians, [num_beams], rightmost first."""
    half = np.deg2rad(cfg.fov_deg) / 2.0
    return np.linspace(-half, half, cfg.num_beams).astype(np.float32)


def rotate_beams(rot, cos_off, sin_off) -> tuple[jax.Array, jax.Array]:
    """World directions (ux, uy) of beams at fixed offsets (their cos, sin) from a heading
    given as rot = (cos, sin): one sine and cosine per scan instead of one per beam."""
    return rot[0] * cos_off - rot[1] * sin_off, rot[1] * cos_off + rot[0] * sin_off


def cast_rays(
    bank: MapBank,
    map_id: jax.Array,
    start: jax.Array,
    heading: jax.Array,
    offsets: np.ndarray,
    max_range: float,
    schedule: tuple[tuple[int, float], ...],
) -> jax.Array:
    """Distances in metres from `start` [2] along `heading` + `offsets` [B] to the first obstacle.

    `schedule` lists (iterations, fraction of beams): each phase marches that many iterations on
    at most that fraction of the beams, picked among those still unfinished, so the few beams
    grazing along walls get many iterations without every beam paying for them.
    """
    num = offsets.shape[0]
    cos_off, sin_off = jnp.asarray(np.cos(offsets)), jnp.asarray(np.sin(offsets))
    rot = (jnp.cos(heading), jnp.sin(heading))
    t = jnp.zeros(num, jnp.float32)
    done = jnp.zeros(num, bool)
    for iters, frac in schedule:
        k = min(num, max(1, int(round(frac * num))))
        if k == num:
            t, done = _march(bank, map_id, start, rot, cos_off, sin_off, t, done, max_range, iters)
            continue
        (idx,) = jnp.nonzero(~done, size=k, fill_value=num)
        valid = idx < num
        sel = jnp.minimum(idx, num - 1)
        t_sub, done_sub = _march(
            bank,
            map_id,
            start,
            rot,
            cos_off[sel],
            sin_off[sel],
            t[sel],
            done[sel] | ~valid,
            max_range,
            iters,
        )
        t = t.at[idx].set(t_sub, mode="drop")
        done = done.at[idx].set(done_sub, mode="drop")
    return t


def _march(bank, map_id, start, rot, cos_off, sin_off, t, done, max_range: float, iters: int):
    """Advance beams (t [B] metres, done [B]) by `iters` jump-or-cell-step iterations.

    Each iteration takes the longest of three safe moves: the clearance jump, the exit of the
    current cell, and (along the beam's dominant axis) the end of the run of free cells in the
    current row or column, cut where the beam leaves that row or column. Beam directions are
    rebuilt inside the loop from the heading and the shared beam offsets, so each iteration
    only streams the beams' distances through memory.
    """
    hp, wp = bank.grid_shape
    res = bank.resolution[map_id]
    gx0, gy0 = bank.grid_origin[map_id, 0], bank.grid_origin[map_id, 1]
    rays = bank.rays.reshape(-1)
    plane = hp * wp
    # Work in cells of the padded grid: start (fx0, fy0), distances in cells.
    fx0 = (start[0] - gx0) / res
    fy0 = (start[1] - gy0) / res
    limit = max_range / res
    tiny = 1e-12

    def directions():
        return rotate_beams(rot, cos_off, sin_off)

    def locate(t):
        """Cell (col, row) of each beam's point at t, and its entry index in `rays`."""
        ux, uy = directions()
        along_x = jnp.abs(ux) >= jnp.abs(uy)
        direction = jnp.where(along_x, jnp.where(ux > 0, 0, 1), jnp.where(uy > 0, 2, 3))
        # Look a hair ahead on each axis so a point on a cell boundary counts as the next cell.
        col = jnp.clip(jnp.floor(fx0 + t * ux + jnp.sign(ux) * _NUDGE), 0, wp - 1)
        row = jnp.clip(jnp.floor(fy0 + t * uy + jnp.sign(uy) * _NUDGE), 0, hp - 1)
        index = (
            (map_id * 4 + direction) * plane + row.astype(jnp.int32) * wp + col.astype(jnp.int32)
        )
        return col, row, index

    def body(_, carry):
        # The entry index arrives with the carry (computed at the end of the previous
        # iteration): XLA:CPU would otherwise fuse its whole computation into the gather,
        # which it evaluates one element at a time rather than in vector code.
        t, done, index = carry
        entry = rays[index].astype(jnp.int32)
        ux, uy = directions()
        along_x = jnp.abs(ux) >= jnp.abs(uy)
        col, row, _ = locate(t)
        clear = (entry & 0xFF).astype(jnp.float32)
        run = (entry >> 8).astype(jnp.float32)
        inv_x = 1.0 / jnp.where(jnp.abs(ux) < tiny, tiny, ux)
        inv_y = 1.0 / jnp.where(jnp.abs(uy) < tiny, tiny, uy)
        exit_x = (col + (ux > 0) - fx0) * inv_x
        exit_y = (row + (uy > 0) - fy0) * inv_y
        run_x = jnp.minimum(exit_x + (run - 1.0) * jnp.abs(inv_x), exit_y)
        run_y = jnp.minimum(exit_y + (run - 1.0) * jnp.abs(inv_y), exit_x)
        run_end = jnp.where(along_x, run_x, run_y)
        t_new = jnp.minimum(jnp.maximum(t + clear - 1.0, run_end), limit)
        hit = clear == 0
        t = jnp.where(done | hit, t, t_new)
        return t, done | hit | (t >= limit), locate(t)[2]

    t0 = t / res
    t, done, _ = jax.lax.fori_loop(0, iters, body, (t0, done, locate(t0)[2]))
    return t * res, done


def scan_bank(
    bank: MapBank,
    map_id: jax.Array,
    pose: jax.Array,
    cfg: EnvConfig,
    key: jax.Array | None = None,
    noise: jax.Array | float = None,
) -> jax.Array:
    """Ranges [num_beams] in metres from `pose` (x, y, theta) on map `map_id` of the bank.

    With a key: uniform noise of half-width `noise` (default `cfg.range_noise`), plus Gaussian
    noise of std `cfg.range_noise_std`, clipped to [0, max_range]; then each beam is dropped
    (reads max_range) with probability `cfg.beam_dropout`. Without a key: the exact ranges.
    """
    return scan_bank_with_returns(bank, map_id, pose, cfg, key, noise)[0]


def scan_bank_with_returns(
    bank: MapBank,
    map_id: jax.Array,
    pose: jax.Array,
    cfg: EnvConfig,
    key: jax.Array | None = None,
    noise: jax.Array | float = None,
) -> tuple[jax.Array, jax.Array]:
    """`scan_bank`'s ranges [num_beams] and which beams returned [num_beams] bool (False: dropped,
    the reading is max_range but nothing was observed along it)."""
    ranges = cast_rays(
        bank, map_id, pose[:2], pose[2], beam_offsets(cfg), cfg.max_range, cfg.lidar_schedule
    )
    returned = jnp.ones(ranges.shape, bool)
    if key is not None:
        realistic = cfg.range_noise_std > 0 or cfg.beam_dropout > 0
        # The default sensor keeps using `key` itself, so its noise is unchanged.
        k_uniform, k_gauss, k_drop = jax.random.split(key, 3) if realistic else (key, None, None)
        half = cfg.range_noise if noise is None else noise
        ranges = ranges + jax.random.uniform(k_uniform, ranges.shape, minval=-half, maxval=half)
        if cfg.range_noise_std > 0:
            ranges = ranges + cfg.range_noise_std * jax.random.normal(k_gauss, ranges.shape)
        ranges = jnp.clip(ranges, 0.0, cfg.max_range)
        if cfg.beam_dropout > 0:
            returned = ~jax.random.bernoulli(k_drop, cfg.beam_dropout, ranges.shape)
            ranges = jnp.where(returned, ranges, jnp.float32(cfg.max_range))
    return ranges, returned


def lidar_scan(map_, pose, cfg: EnvConfig | None = None, key=None, map_id=0) -> jax.Array:
    """Ranges [num_beams] in metres for a `Map`, YAML path or `MapBank` at pose (x, y, theta).

    Jittable and vmappable in `pose`, `key` and `map_id` when given a MapBank; noise-free
    without a key.
    """
    cfg = cfg or EnvConfig()
    bank = as_bank(map_, radius=cfg.radius) if not isinstance(map_, MapBank) else map_
    return scan_bank(bank, jnp.asarray(map_id, jnp.int32), jnp.asarray(pose, jnp.float32), cfg, key)


def decimate(ranges: jax.Array, cfg: EnvConfig) -> jax.Array:
    """Normalised group minima [..., num_groups] of ranges [..., num_beams] (metres)."""
    groups = ranges.reshape(*ranges.shape[:-1], cfg.num_groups, cfg.beam_group)
    return groups.min(axis=-1) / cfg.max_range
