"""Per-robot grid of known cells and the information gain G of each scan (SPEC §5).

A coarse cell becomes known when a beam crosses it before (or at) its hit. Instead of walking
every beam through the grid, each cell in view asks a few beams that point into it whether they
reach it: the beams nearest to the cell's centre direction and to either side of it. Cells are
tested all at once, so the cost is a fixed number of gathers per cell, with no loops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from jaxnav.config import EnvConfig
from jaxnav.mapbank import MapBank
from jaxnav.sim.kinematics import wrap_angle

SAMPLE_FRACTIONS = (-0.6, 0.0, 0.6)
"""Beams tested per cell, at these fractions of the cell's angular half-width from its centre."""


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
    """Cells of the view block crossed by the scan: (mask [view_shape] bool, block corner (a0, b0))."""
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
    # Cell boxes relative to the sensor.
    x0 = ox + b * kc - x
    y0 = oy + a * kc - y
    x1, y1 = x0 + kc, y0 + kc
    cx, cy = x0 + 0.5 * kc, y0 + 0.5 * kc
    rho = jnp.sqrt(cx * cx + cy * cy)
    phi = wrap_angle(jnp.arctan2(cy, cx) - theta)
    half_width = jnp.arcsin(jnp.minimum(1.0, (kc / math.sqrt(2.0)) / jnp.maximum(rho, 1e-6)))
    half_fov = math.radians(cfg.fov_deg) / 2.0
    spacing = 2.0 * half_fov / (cfg.num_beams - 1)
    world = theta + jnp.asarray(np.linspace(-half_fov, half_fov, cfg.num_beams), jnp.float32)
    beam_ux, beam_uy = jnp.cos(world), jnp.sin(world)
    inside = (x0 <= 0) & (x1 >= 0) & (y0 <= 0) & (y1 >= 0)
    seen = inside
    for frac in SAMPLE_FRACTIONS:
        ang = jnp.clip(phi + frac * half_width, -half_fov, half_fov)
        k = jnp.clip(jnp.round((ang + half_fov) / spacing), 0, cfg.num_beams - 1).astype(jnp.int32)
        ux, uy, r = beam_ux[k], beam_uy[k], ranges[k]
        seen = seen | _ray_reaches_box(ux, uy, r, x0, x1, y0, y1)
    return seen & in_grid, (a0, b0)


def _ray_reaches_box(ux, uy, r, x0, x1, y0, y1) -> jax.Array:
    """True where a ray from the origin along (ux, uy) enters the box within distance r."""
    tiny = 1e-12
    inv_x = 1.0 / jnp.where(jnp.abs(ux) < tiny, tiny, ux)
    inv_y = 1.0 / jnp.where(jnp.abs(uy) < tiny, tiny, uy)
    tx0, tx1 = x0 * inv_x, x1 * inv_x
    ty0, ty1 = y0 * inv_y, y1 * inv_y
    t_in = jnp.maximum(jnp.maximum(jnp.minimum(tx0, tx1), jnp.minimum(ty0, ty1)), 0.0)
    t_out = jnp.minimum(jnp.maximum(tx0, tx1), jnp.maximum(ty0, ty1))
    return (t_in <= t_out) & (t_in <= r)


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
