"""Planar LiDAR by ray marching on the map bank: empty-space jumps plus exact cell steps.

Each iteration every unfinished beam either jumps by the clearance bound stored in its cell
(safe: no obstacle is that close) or, where that bound is smaller, steps exactly to the cell's
exit. A beam ends when it enters an occupied cell (range = the exact entry distance) or reaches
the maximum range, so ranges are exact grid traversals. The march is the same function applied
until a beam ends, so how the iterations are scheduled decides the speed, never the ranges.

Most beams end within 8-16 iterations; a few grazing along walls need 40 or more. The schedule
(`EnvConfig.lidar_schedule`) marches every beam for a few iterations, then ever smaller sets of
the beams still unfinished. Under `vmap` the robots' beams are pooled (`jax.custom_batching`):
each phase takes a fraction of the whole batch's beams, not of each robot's, so a phase's size
follows the batch's average, while one robot may have many long beams. The last phase repeats
until every beam has ended (at most `MAX_TAIL_ROUNDS` times), so a crowded phase only delays
a beam. BENCHMARKS.md (`env`, 2026-12-18) has the measurements behind the default schedule.
"""

from __future__ import annotations

import dataclasses
import functools
import math

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.config import EnvConfig
from jaxnav.mapbank import MapBank, as_bank

_NUDGE = 1e-3
"""Cells the marcher looks ahead on each axis to decide which cell a boundary point is in."""

MAX_TAIL_ROUNDS = 64
"""Most repeats of the schedule's last phase; a beam still unfinished then (none seen on the
bundled maps) reads the distance it reached, a lower bound."""

_MIN_PHASE_BEAMS = 32
"""Fewest beams a phase after the first marches (unless fewer exist): small batches then need
few repeats of the last phase."""


_MAX_POOL = 2**31 - 1
"""Most beams one pooled batch may hold (flat indices are int32)."""


def beam_offsets(cfg: EnvConfig) -> np.ndarray:
    """Beam angles relative to the heading, radians, [num_beams], rightmost first."""
    half = np.deg2rad(cfg.fov_deg) / 2.0
    return np.linspace(-half, half, cfg.num_beams).astype(np.float32)


def rotate_beams(rot, cos_off, sin_off) -> tuple[jax.Array, jax.Array]:
    """World directions (ux, uy) of beams at fixed offsets (their cos, sin) from a heading
    given as rot = (cos, sin): one sine and cosine per scan instead of one per beam."""
    return rot[0] * cos_off - rot[1] * sin_off, rot[1] * cos_off + rot[0] * sin_off


BLOCK = 4
"""Adjacent beams of one robot that phases after the first select together: the unfinished
ones are found among R * B / BLOCK blocks rather than R * B beams (that search is the costly
part of a phase), and neighbours tend to finish together."""


def block_size(per_robot: int) -> int:
    """Beams per block: the largest divisor of `per_robot` up to `BLOCK`."""
    return max(g for g in range(1, BLOCK + 1) if per_robot % g == 0)


def phase_sizes(schedule, blocks: int, block: int) -> list[int]:
    """Blocks marched by each phase of `schedule` among `blocks` pooled blocks of `block` beams:
    the fraction of `blocks`, after the first phase at least `_MIN_PHASE_BEAMS` beams' worth,
    rounded up to whole vector registers (8 beams), never more than the phase before."""
    step = 8 // math.gcd(8, block)
    sizes = []
    for i, (_, frac) in enumerate(schedule):
        k = math.ceil(frac * blocks)
        if i:
            k = max(k, math.ceil(_MIN_PHASE_BEAMS / block))
        k = min(blocks, step * math.ceil(k / step), sizes[-1] if sizes else blocks)
        sizes.append(max(1, k))
    return sizes


def cast_rays(
    bank: MapBank,
    map_id: jax.Array,
    start: jax.Array,
    heading: jax.Array,
    offsets: np.ndarray,
    max_range: float,
    schedule: tuple[tuple[int, float], ...],
) -> jax.Array:
    """Distances in metres [B] from `start` [2] along `heading` + `offsets` [B] to the first
    obstacle (or `max_range`). Under `vmap` the robots' beams share each phase of `schedule`
    (module docstring); the ranges do not depend on how the robots are batched."""
    cast = _pooled_caster(np.asarray(offsets, np.float32).tobytes(), max_range, tuple(schedule))
    return cast(
        bank,
        jnp.asarray(map_id, jnp.int32),
        jnp.asarray(start, jnp.float32),
        jnp.asarray(heading, jnp.float32),
    )


@functools.lru_cache(maxsize=64)
def _pooled_caster(offsets_bytes: bytes, max_range: float, schedule):
    """`cast(bank, map_id, start, heading)` for one robot, with a vmap rule that pools beams."""
    offsets = np.frombuffer(offsets_bytes, np.float32)

    def batch(bank, map_id, start, heading):
        return cast_batch(bank, map_id, start, heading, offsets, max_range, schedule)

    def single(bank, map_id, start, heading):
        return batch(bank, map_id[None], start[None], heading[None])[0]

    cast = jax.custom_batching.custom_vmap(single)

    @cast.def_vmap
    def cast_vmapped(axis_size, in_batched, bank, map_id, start, heading):
        bank_batched, *robot_batched = in_batched
        if any(jax.tree_util.tree_leaves(bank_batched)) or axis_size * len(offsets) > _MAX_POOL:
            # A batch of map banks, or more beams than int32 can index: march each robot on
            # its own (plain vmap semantics; the same ranges).
            axes = jax.tree_util.tree_map(lambda b: 0 if b else None, list(in_batched))
            return jax.vmap(single, in_axes=tuple(axes))(bank, map_id, start, heading), True
        map_id, start, heading = (
            x if b else jnp.broadcast_to(x, (axis_size, *jnp.shape(x)))
            for x, b in zip((map_id, start, heading), robot_batched, strict=True)
        )
        return batch(bank, map_id, start, heading), True

    return cast


def cast_batch(
    bank: MapBank,
    map_id: jax.Array,
    start: jax.Array,
    heading: jax.Array,
    offsets: np.ndarray,
    max_range: float,
    schedule: tuple[tuple[int, float], ...],
) -> jax.Array:
    """`cast_rays` for R robots at once: map_id [R], start [R, 2], heading [R] -> [R, B] metres.

    The first phase marches every beam as an [R, B] block. Later phases take the first blocks
    of adjacent beams with a beam unfinished, among the previous phase's blocks; the last one
    repeats, among all blocks, until no beam is unfinished.
    """
    robots, num = heading.shape[0], offsets.shape[0]
    res = bank.resolution[map_id]
    cos_off, sin_off = jnp.asarray(np.cos(offsets)), jnp.asarray(np.sin(offsets))
    rot = (jnp.cos(heading)[:, None], jnp.sin(heading)[:, None])
    ux, uy = rotate_beams(rot, cos_off[None], sin_off[None])
    # Everything is in cells of the padded grid; a robot's values broadcast over its beams.
    fx0 = (start[:, 0] - bank.grid_origin[map_id, 0]) / res
    fy0 = (start[:, 1] - bank.grid_origin[map_id, 1]) / res
    limit = max_range / res
    robot = _Beams(ux, uy, fx0[:, None], fy0[:, None], limit[:, None], map_id[:, None])
    t = jnp.zeros((robots, num), jnp.float32)
    done = jnp.zeros((robots, num), bool)
    t, done = _march(bank, robot, t, done, schedule[0][0])

    # Blocks of `block` adjacent beams: rows of [R * num / block, block]; block j belongs to
    # robot j // (num / block).
    block = block_size(num)
    per_robot = num // block
    blocks = _Beams(
        ux.reshape(-1, block), uy.reshape(-1, block), fx0, fy0, limit, map_id, per_robot
    )
    sizes = phase_sizes(schedule, robots * per_robot, block)
    t, done = t.reshape(-1, block), done.reshape(-1, block)
    t, done = _nested_phases(bank, blocks, t, done, schedule[1:-1], sizes[1:-1])
    t, done = _repeat_last_phase(bank, blocks, t, done, schedule[-1][0], sizes[-1])
    return t.reshape(robots, num) * res[:, None]


@functools.partial(
    jax.tree_util.register_dataclass,
    data_fields=("ux", "uy", "fx0", "fy0", "limit", "map_id"),
    meta_fields=("per_robot",),
)
@dataclasses.dataclass(frozen=True)
class _Beams:
    """Beam geometry in cells of the padded grid. Either every field broadcasts to the beams'
    shape (`per_robot` = 0), or ux, uy are blocks [R * per_robot, block] and the rest per
    robot [R], block j belonging to robot j // per_robot."""

    ux: jax.Array  # direction x component
    uy: jax.Array  # direction y component
    fx0: jax.Array  # start x, cells
    fy0: jax.Array  # start y, cells
    limit: jax.Array  # max range, cells
    map_id: jax.Array  # int32 map of the bank
    per_robot: int = 0

    def take(self, index: jax.Array) -> _Beams:
        """The blocks at rows `index` [K] (in bounds; needs `per_robot` > 0), as blocks
        [K, block] with one robot each."""

        def get(a, i):
            return a.at[i].get(mode="promise_in_bounds")

        robot = index // self.per_robot
        return _Beams(
            get(self.ux, index),
            get(self.uy, index),
            get(self.fx0, robot),
            get(self.fy0, robot),
            get(self.limit, robot),
            get(self.map_id, robot),
            per_robot=1,
        )

    def flat(self) -> _Beams:
        """Geometry of blocks taken by `take`, as flat beams [K * block]."""
        block = self.ux.shape[-1]
        return _Beams(
            *(a.reshape(-1) for a in (self.ux, self.uy)),
            *(jnp.repeat(a, block) for a in (self.fx0, self.fy0, self.limit, self.map_id)),
        )


def _nested_phases(bank, blocks: _Beams, t, done, schedule, sizes):
    """March each phase on the first blocks (t, done [rows, block]) with an unfinished beam,
    among those of the previous phase."""
    if not schedule:
        return t, done
    rows, block = t.shape
    (index,) = jnp.nonzero(~jnp.all(done, axis=1), size=sizes[0], fill_value=rows)
    real = index < rows
    pick = jnp.minimum(index, rows - 1)
    sub = blocks.take(pick)
    t_sub = t.at[pick].get(mode="promise_in_bounds")
    done_sub = done.at[pick].get(mode="promise_in_bounds") | ~real[:, None]
    t_flat, done_flat = _march(
        bank, sub.flat(), t_sub.reshape(-1), done_sub.reshape(-1), schedule[0][0]
    )
    t_sub, done_sub = _nested_phases(
        bank, sub, t_flat.reshape(-1, block), done_flat.reshape(-1, block), schedule[1:], sizes[1:]
    )
    return t.at[index].set(t_sub, mode="drop"), done.at[index].set(done_sub, mode="drop")


def _repeat_last_phase(bank, blocks: _Beams, t, done, iters: int, k: int):
    """March the first `k` blocks with an unfinished beam `iters` iterations, until none is
    left (or `MAX_TAIL_ROUNDS` rounds)."""

    def unfinished(carry):
        t, done, rounds = carry
        return (rounds < MAX_TAIL_ROUNDS) & ~jnp.all(done)

    def one_round(carry):
        t, done, rounds = carry
        t, done = _nested_phases(bank, blocks, t, done, ((iters, 0.0),), (k,))
        return t, done, rounds + 1

    t, done, _ = jax.lax.while_loop(unfinished, one_round, (t, done, jnp.int32(0)))
    return t, done


def _march(bank: MapBank, beams: _Beams, t, done, iters: int):
    """Advance beams (t in cells, done; any shape matching `beams`) by `iters` iterations.

    Each iteration takes the longest of three safe moves: the clearance jump, the exit of the
    current cell, and (along the beam's dominant axis) the end of the run of free cells in the
    current row or column, cut where the beam leaves that row or column.
    """
    hp, wp = bank.grid_shape
    rays = bank.rays.reshape(-1)
    plane = hp * wp
    ux, uy, fx0, fy0 = beams.ux, beams.uy, beams.fx0, beams.fy0
    tiny = 1e-12

    def locate(t):
        """Cell (col, row) of each beam's point at t, and its entry index in `rays`."""
        along_x = jnp.abs(ux) >= jnp.abs(uy)
        direction = jnp.where(along_x, jnp.where(ux > 0, 0, 1), jnp.where(uy > 0, 2, 3))
        # Look a hair ahead on each axis so a point on a cell boundary counts as the next cell.
        col = jnp.clip(jnp.floor(fx0 + t * ux + jnp.sign(ux) * _NUDGE), 0, wp - 1)
        row = jnp.clip(jnp.floor(fy0 + t * uy + jnp.sign(uy) * _NUDGE), 0, hp - 1)
        index = (
            (beams.map_id * 4 + direction) * plane
            + row.astype(jnp.int32) * wp
            + col.astype(jnp.int32)
        )
        return col, row, index

    def body(_, carry):
        # The entry index arrives with the carry (computed at the end of the previous
        # iteration): XLA:CPU would otherwise fuse its whole computation into the gather,
        # which it evaluates one element at a time rather than in vector code.
        t, done, index = carry
        entry = rays.at[index].get(mode="promise_in_bounds").astype(jnp.int32)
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
        t_new = jnp.minimum(jnp.maximum(t + clear - 1.0, run_end), beams.limit)
        hit = clear == 0
        t = jnp.where(done | hit, t, t_new)
        return t, done | hit | (t >= beams.limit), locate(t)[2]

    t, done, _ = jax.lax.fori_loop(0, iters, body, (t, done, locate(t)[2]))
    return t, done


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
