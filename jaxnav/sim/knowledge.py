"""Per-robot grid of known cells and the information gain G of each scan (docs/paper.md §5).

A coarse cell becomes known when a beam crosses it before (or at) its hit. Instead of walking
every beam through the grid, every cell face in view is tested at once: the bearings of the
face's two corners give the beams aimed at it, the longest of their reaches along the face's
axis is read from a sparse max-table in two gathers, and the face counts as crossed when that
reach gets past the face's plane. A cell is seen when the face it shows the sensor is crossed.
Cells right beside the sensor count as seen unless they lie in the blind sector behind it;
those tests run on the (2 NEAR + 1)^2 block around the sensor's cell, the only cells they can
apply to. Tests bound the error against an exact traversal of every beam.

Speed on a CPU decides the layout: corner bearings come from a polynomial arctan2
(`jaxnav.sim.angles`) and are computed once per lattice corner (in a row loop, so XLA stores
them instead of recomputing them in each consumer), faces are tested once per lattice edge
(each is shared by two cells), and the table gathers run in a two-step loop so XLA computes
their indices in vectorised code rather than inside each gather (BENCHMARKS.md, `env`).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.config import EnvConfig
from jaxnav.mapbank import MapBank
from jaxnav.sim.angles import arctan2, wrap_once
from jaxnav.sim.lidar import beam_offsets, rotate_beams

WIDE_EXTENT = math.radians(45.0)
"""Cells wider than this as seen from the sensor (the few right beside it) skip the beam test."""

NEAR = math.ceil(math.sqrt(2.0) / (2.0 * math.sin(WIDE_EXTENT / 2.0)))
"""Cells each side of the sensor's own cell that can be beside it (2). Two points at least D from
the sensor and an angle t apart are at least 2 D sin(t / 2) apart, so a box of diagonal
kc * sqrt(2) seen wider than WIDE_EXTENT lies nearer than kc * sqrt(2) / (2 sin(WIDE_EXTENT / 2))
(1.85 kc), and a cell k rows or columns from the sensor's own is at least (k - 1) kc away."""


@dataclass(frozen=True)
class KnowledgeGrid:
    """Static geometry of the known-cell grids (the same for every robot and map of a bank)."""

    cell: float  # metres per coarse cell
    rows: int  # coarse rows covering the tallest map of the bank
    cols: int  # coarse columns covering the widest map
    window: int  # side of the robot-centred square of cells tested per step; 0 = whole grid

    @property
    def margin(self) -> int:
        """Cells of padding on each side of the stored grid (window // 2, or 0)."""
        return self.window // 2

    @property
    def shape(self) -> tuple[int, int]:
        """Shape of one robot's stored grid."""
        return (self.rows + 2 * self.margin, self.cols + 2 * self.margin)

    @property
    def view_shape(self) -> tuple[int, int]:
        """Shape of the block of cells tested each step."""
        return (self.window, self.window) if self.window else (self.rows, self.cols)

    def empty(self) -> jax.Array:
        """A grid with nothing known."""
        return jnp.zeros(self.shape, bool)


def make_knowledge_grid(bank: MapBank, cfg: EnvConfig) -> KnowledgeGrid:
    """Grid geometry for a bank: whole-grid tests when that is smaller than a sensor window."""
    size = np.asarray(bank.size_m)
    cols = int(math.ceil(size[:, 0].max() / cfg.knowledge_cell - 1e-6))
    rows = int(math.ceil(size[:, 1].max() / cfg.knowledge_cell - 1e-6))
    reach = int(math.ceil(cfg.max_range / cfg.knowledge_cell)) + 1
    window = 2 * reach + 1
    if rows * cols <= window * window:
        window = 0
    return KnowledgeGrid(cfg.knowledge_cell, rows, cols, window)


def visible_cells(
    grid: KnowledgeGrid,
    bank: MapBank,
    map_id: jax.Array,
    pose: jax.Array,
    ranges: jax.Array,
    cfg: EnvConfig,
) -> tuple[jax.Array, jax.Array]:
    """Cells of the view block the scan crosses: (mask [view_shape] bool, block corner (a0, b0))."""
    kc = grid.cell
    x, y, theta = pose[0], pose[1], pose[2]
    ox, oy = bank.origin[map_id, 0], bank.origin[map_id, 1]
    n_rows = jnp.ceil(bank.size_m[map_id, 1] / kc - 1e-6)
    n_cols = jnp.ceil(bank.size_m[map_id, 0] / kc - 1e-6)
    if grid.window:
        a0 = jnp.floor((y - oy) / kc).astype(jnp.int32) - grid.margin
        b0 = jnp.floor((x - ox) / kc).astype(jnp.int32) - grid.margin
    else:
        a0 = b0 = jnp.zeros((), jnp.int32)
    va, vb = grid.view_shape
    a = (a0 + jnp.arange(va))[:, None].astype(jnp.float32)
    b = (b0 + jnp.arange(vb))[None, :].astype(jnp.float32)
    in_grid = (a >= 0) & (a < n_rows) & (b >= 0) & (b < n_cols)
    # Corner lattice relative to the sensor, one row and column beyond the block's own corners,
    # so that both kinds of edge fit one [2, va + 1, vb + 1] array: axis 0 holds the edges
    # from corner (i, j) to (i + 1, j) (planes x = qx[j]), axis 1 those from (i, j) to (i, j + 1).
    qy = oy + (a0 + jnp.arange(va + 2)).astype(jnp.float32) * kc - y  # [va + 2] metres
    qx = ox + (b0 + jnp.arange(vb + 2)).astype(jnp.float32) * kc - x  # [vb + 2] metres
    # Row by row in a loop, so the bearings are stored once rather than recomputed inside
    # every fused consumer.
    bearing = jax.lax.map(lambda row_y: wrap_once(arctan2(row_y, qx) - theta), qy)  # [va+2, vb+2]
    axis = jnp.arange(2)[:, None, None]
    start = bearing[None, : va + 1, : vb + 1]
    end = jnp.where(axis == 0, bearing[None, 1:, : vb + 1], bearing[None, : va + 1, 1:])
    plane = jnp.where(axis == 0, qx[None, None, : vb + 1], qy[None, : va + 1, None])
    crossed = _edges_crossed(_endpoint_tables(ranges, theta, cfg), axis, plane, start, end, cfg)
    edge_x, edge_y = crossed[0, :va, :], crossed[1, :, :vb]
    # Each cell shows the sensor the face on its near side along each axis (none when level).
    x0, x1 = qx[None, :vb], qx[None, 1 : vb + 1]
    y0, y1 = qy[:va, None], qy[1 : va + 1, None]
    seen_x = jnp.where(x0 > 0, edge_x[:, :-1], (x1 < 0) & edge_x[:, 1:])
    seen_y = jnp.where(y0 > 0, edge_y[:-1, :], (y1 < 0) & edge_y[1:, :])
    seen = seen_x | seen_y
    # The cells beside the sensor all lie within NEAR cells of its own cell: only that block
    # needs the extra tests.
    ia = jnp.floor((y - oy) / kc).astype(jnp.int32) - a0
    ib = jnp.floor((x - ox) / kc).astype(jnp.int32) - b0
    na, nb = min(2 * NEAR + 1, va), min(2 * NEAR + 1, vb)
    ra = jnp.clip(ia - NEAR, 0, va - na)
    rb = jnp.clip(ib - NEAR, 0, vb - nb)
    near = _near_cells(
        jax.lax.dynamic_slice(seen, (ra, rb), (na, nb)),
        jax.lax.dynamic_slice(bearing, (ra, rb), (na + 1, nb + 1)),
        jax.lax.dynamic_slice(qx, (rb,), (nb + 1,)),
        jax.lax.dynamic_slice(qy, (ra,), (na + 1,)),
        theta,
        kc,
        cfg,
    )
    seen = jax.lax.dynamic_update_slice(seen, near, (ra, rb))
    return seen & in_grid, (a0, b0)


def _near_cells(
    seen: jax.Array,
    bearing: jax.Array,
    qx: jax.Array,
    qy: jax.Array,
    theta: jax.Array,
    kc: float,
    cfg: EnvConfig,
) -> jax.Array:
    """`seen` [a, b] of a block of cells around the sensor, corrected for the cells beside it.

    The sensor's own cell is seen; a box within a quarter cell of the sensor, or wider than
    WIDE_EXTENT as seen from it, counts as seen unless it lies in the blind sector behind it
    (its faces are too wide for the beam test). `bearing` [a + 1, b + 1] are the block's corner
    bearings relative to the heading, `qx` [b + 1] and `qy` [a + 1] its corner lines in metres
    relative to the sensor.
    """
    va, vb = seen.shape
    x0, x1 = qx[None, :vb], qx[None, 1 : vb + 1]
    y0, y1 = qy[:va, None], qy[1 : va + 1, None]
    inside = (x0 <= 0) & (x1 >= 0) & (y0 <= 0) & (y1 >= 0)
    b00 = bearing[:va, :vb]
    turns = [wrap_once(bearing[i : i + va, j : j + vb] - b00) for i, j in ((0, 1), (1, 0), (1, 1))]
    extent = _max(*turns, 0.0) - _min(*turns, 0.0)
    dx = jnp.maximum(jnp.maximum(x0, -x1), 0.0)
    dy = jnp.maximum(jnp.maximum(y0, -y1), 0.0)
    beside = (dx * dx + dy * dy < (0.25 * kc) ** 2) | (extent > WIDE_EXTENT)
    phi = wrap_once(arctan2(y0 + 0.5 * kc, x0 + 0.5 * kc) - theta)  # bearing of the centre
    near_seen = jnp.abs(phi) <= math.radians(cfg.fov_deg) / 2.0 + math.pi / 4
    return inside | jnp.where(beside, near_seen, seen)


def _max(*values):
    return functools.reduce(jnp.maximum, values)


def _min(*values):
    return functools.reduce(jnp.minimum, values)


def _endpoint_tables(ranges: jax.Array, theta: jax.Array, cfg: EnvConfig) -> jax.Array:
    """Sparse max-tables [2, levels, n] of how far each beam's end lies along |x| and |y|.

    Every beam aimed at a face travels towards that face's plane, so comparing |end| with
    |plane| on the face's axis tells whether it got past the plane.
    """
    half_fov = math.radians(cfg.fov_deg) / 2.0
    offsets = beam_offsets(cfg)
    spacing = 2.0 * half_fov / (cfg.num_beams - 1)
    # A face within WIDE_EXTENT spans at most this many beams; two windows of 2**levels cover it.
    levels = max(1, math.floor(math.log2(WIDE_EXTENT / spacing + 2)))
    # Beam directions by rotating the fixed offsets (one sine and cosine per scan, not per beam).
    cos_off, sin_off = jnp.asarray(np.cos(offsets)), jnp.asarray(np.sin(offsets))
    ux, uy = rotate_beams((jnp.cos(theta), jnp.sin(theta)), cos_off, sin_off)
    ends = (jnp.abs(ranges * ux), jnp.abs(ranges * uy))  # [n] metres each
    return jnp.concatenate([_max_table(v, levels) for v in ends]).reshape(2, levels + 1, -1)


def _edges_crossed(tables, axis, plane, start, end, cfg: EnvConfig) -> jax.Array:
    """Whether a beam aimed between an edge's corners (bearings `start`, `end`) gets past its
    plane (`plane`, metres along `axis`: 0 = x, 1 = y)."""
    nb = cfg.num_beams
    half_fov = math.radians(cfg.fov_deg) / 2.0
    spacing = 2.0 * half_fov / (nb - 1)
    turn = wrap_once(end - start)
    lo, hi = start + jnp.minimum(turn, 0.0), start + jnp.maximum(turn, 0.0)
    # An extent that crosses +-pi reaches the field of view at one end only; shift it there.
    shift = jnp.where(lo > half_fov, -2 * jnp.pi, jnp.where(hi < -half_fov, 2 * jnp.pi, 0.0))
    first = jnp.ceil((lo + shift + half_fov) / spacing)
    last = jnp.floor((hi + shift + half_fov) / spacing)
    has_beam = (last >= first) & (last >= 0) & (first <= nb - 1)
    first = jnp.clip(first, 0, nb - 1).astype(jnp.int32)
    last = jnp.clip(last, 0, nb - 1).astype(jnp.int32)
    reach = _interval_max(tables, axis, first, last)
    return has_beam & (reach >= jnp.abs(plane))


def _max_table(values: jax.Array, num_levels: int) -> jax.Array:
    """Flat sparse table [(num_levels + 1) * n]: entry l*n + i = max(values[i : i + 2**l])."""
    levels = [values]
    for level in range(1, num_levels + 1):
        prev, shift = levels[-1], 2 ** (level - 1)
        shifted = jnp.pad(prev[shift:], (0, shift), constant_values=-jnp.inf)
        levels.append(jnp.maximum(prev, shifted))
    return jnp.concatenate(levels)


def _interval_max(tables: jax.Array, which, first, last) -> jax.Array:
    """Max of values[first..last] (inclusive int indices) of table `which` of `tables`
    [tables, levels, n]. An empty interval (last < first) reads one entry; callers mask it."""
    _, num_levels, n = tables.shape
    length = jnp.maximum(last - first + 1, 1)
    level = sum((length >= 2**k).astype(jnp.int32) for k in range(1, num_levels))
    row = (which * num_levels + level) * n
    flat = tables.reshape(-1)
    # The two gathers run as a loop over a stacked index array: XLA:CPU would otherwise fuse
    # the whole index computation into each gather, which it evaluates one element at a time.
    indices = jnp.stack([row + first, row + last + 1 - jnp.left_shift(1, level)])
    both = jax.lax.map(lambda i: flat.at[i].get(mode="promise_in_bounds"), indices)
    return jnp.maximum(both[0], both[1])


def update_knowledge(
    grid: KnowledgeGrid,
    known: jax.Array,
    bank: MapBank,
    map_id: jax.Array,
    pose: jax.Array,
    ranges: jax.Array,
    cfg: EnvConfig,
) -> tuple[jax.Array, jax.Array]:
    """Mark the cells a scan crosses; returns (known grid, G = number of newly known cells)."""
    seen, (a0, b0) = visible_cells(grid, bank, map_id, pose, ranges, cfg)
    if grid.window:
        start = (a0 + grid.margin, b0 + grid.margin)
        view = jax.lax.dynamic_slice(known, start, grid.view_shape)
        gain = jnp.sum(seen & ~view)
        known = jax.lax.dynamic_update_slice(known, view | seen, start)
    else:
        gain = jnp.sum(seen & ~known)
        known = known | seen
    return known, gain.astype(jnp.float32)
