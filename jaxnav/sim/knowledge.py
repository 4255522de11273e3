"""Per-robot grid of known cells and the information gain G of each scan (SPEC §5).

A coarse cell becomes known when a beam crosses it before (or at) its hit. Instead of walking
every beam through the grid, every cell in view is tested at once: the beams whose directions
fall inside the cell's angular extent are found from its corners, the longest of their ranges is
read from a sparse max-table in two gathers, and the cell counts as seen when that range
reaches the cell's entry distance. Cells right beside the sensor count as seen unless they lie
in the blind sector behind it. Tests bound the error against an exact traversal of every beam.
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
from jaxnav.sim.kinematics import wrap_angle
from jaxnav.sim.lidar import beam_offsets

WIDE_EXTENT = math.radians(45.0)
"""Cells wider than this as seen from the sensor (the few right beside it) skip the beam test."""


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
    # Cell boxes relative to the sensor; the faces that look towards it.
    x0, y0 = ox + b * kc - x, oy + a * kc - y
    x1, y1 = x0 + kc, y0 + kc
    x_near = jnp.where(x0 > 0, x0, x1)  # face plane seen along x (if the sensor is not level)
    y_near = jnp.where(y0 > 0, y0, y1)
    x_faces = (x0 > 0) | (x1 < 0)
    y_faces = (y0 > 0) | (y1 < 0)
    inside = ~x_faces & ~y_faces
    # Angles of the corners relative to the direction of the cell's centre.
    cx, cy = x0 + 0.5 * kc, y0 + 0.5 * kc
    rho = jnp.maximum(jnp.sqrt(cx * cx + cy * cy), 1e-6)
    ucx, ucy = cx / rho, cy / rho
    phi = wrap_angle(jnp.arctan2(cy, cx) - theta)

    def rel(qx, qy):
        along = ucx * qx + ucy * qy
        return jnp.arctan((ucx * qy - ucy * qx) / jnp.maximum(along, 1e-3)), along

    (t00, al00), (t10, al10) = rel(x0, y0), rel(x1, y0)
    (t01, al01), (t11, al11) = rel(x0, y1), rel(x1, y1)
    corners = (t00, t10, t01, t11)
    t_xa, t_xb = jnp.where(x0 > 0, t00, t10), jnp.where(x0 > 0, t01, t11)  # the x face's ends
    t_ya, t_yb = jnp.where(y0 > 0, t00, t01), jnp.where(y0 > 0, t10, t11)  # the y face's ends
    # Boxes right beside the sensor (a corner not in front of it, or an angular extent over
    # WIDE_EXTENT) count as seen unless they lie in the blind sector behind it.
    extent = functools.reduce(jnp.maximum, corners) - functools.reduce(jnp.minimum, corners)
    beside = (functools.reduce(jnp.minimum, (al00, al10, al01, al11)) <= 1e-3) | (
        extent > WIDE_EXTENT
    )
    half_fov = math.radians(cfg.fov_deg) / 2.0
    table = _endpoint_tables(ranges, theta, cfg)
    seen_x = _face_reached(table, 0, x_near, phi, t_xa, t_xb, cfg)
    seen_y = _face_reached(table, 1, y_near, phi, t_ya, t_yb, cfg)
    far_seen = (x_faces & seen_x) | (y_faces & seen_y)
    near_seen = jnp.abs(phi) <= half_fov + math.pi / 4
    seen = inside | jnp.where(beside, near_seen, far_seen)
    return seen & in_grid, (a0, b0)


def _endpoint_tables(ranges: jax.Array, theta: jax.Array, cfg: EnvConfig) -> jax.Array:
    """Sparse max-tables [2, levels, n] of how far each beam's end lies along |x| and |y|.

    Every beam aimed at a face travels towards that face's plane, so comparing |end| with
    |plane| on the face's axis tells whether it got past the plane.
    """
    half_fov = math.radians(cfg.fov_deg) / 2.0
    world = theta + jnp.asarray(beam_offsets(cfg))
    spacing = 2.0 * half_fov / (cfg.num_beams - 1)
    # A face within WIDE_EXTENT spans at most this many beams; two windows of 2**levels cover it.
    levels = max(1, math.floor(math.log2(WIDE_EXTENT / spacing + 2)))
    ends = (jnp.abs(ranges * jnp.cos(world)), jnp.abs(ranges * jnp.sin(world)))
    return jnp.concatenate([_max_table(v, levels) for v in ends]).reshape(2, levels + 1, -1)


def _face_reached(table, axis: int, plane, phi, t_a, t_b, cfg: EnvConfig) -> jax.Array:
    """Whether a beam aimed between two corners of a face ends beyond the face's plane."""
    nb = cfg.num_beams
    half_fov = math.radians(cfg.fov_deg) / 2.0
    spacing = 2.0 * half_fov / (nb - 1)
    lo, hi = phi + jnp.minimum(t_a, t_b), phi + jnp.maximum(t_a, t_b)
    # An extent that crosses +-pi reaches the field of view at one end only; shift it there.
    shift = jnp.where(lo > half_fov, -2 * jnp.pi, jnp.where(hi < -half_fov, 2 * jnp.pi, 0.0))
    first = jnp.ceil((lo + shift + half_fov) / spacing)
    last = jnp.floor((hi + shift + half_fov) / spacing)
    has_beam = (last >= first) & (last >= 0) & (first <= nb - 1)
    reach = _interval_max(table, axis, jnp.clip(first, 0, nb - 1), jnp.clip(last, 0, nb - 1))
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
    """Max of values[first..last] (inclusive, float indices) of table `which` of `tables`."""
    _, num_levels, n = tables.shape
    flat = tables.reshape(-1)
    length = jnp.maximum(last - first + 1.0, 1.0)
    level = jnp.minimum(jnp.floor(jnp.log2(length) + 1e-6), num_levels - 1)
    row = (which * num_levels + level) * n
    i1 = (row + first).astype(jnp.int32)
    i2 = (row + last - jnp.exp2(level) + 1.0).astype(jnp.int32)
    return jnp.maximum(flat[i1], flat[i2])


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
