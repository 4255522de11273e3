"""Several maps stacked onto the device: padded grids, clearance codes and spawn candidates.

Every map is padded with an occupied border (so rays stop at the map's edge and the collision
window never reads outside) and then to the bank's common shape with more occupied cells.
Each cell holds one uint8 *code*: 0 = occupied; otherwise ``1 + k`` where ``k`` whole cells is a
guaranteed lower bound on the distance from any point of that cell to the nearest obstacle,
which the ray marcher uses to jump through empty space.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from flax import struct

from jaxnav.config import EnvConfig
from jaxnav.maps import Map, MapError, clearance, free_regions, load_map, square_clearance

_ENV = EnvConfig()
"""Where the robot and spawn defaults of a bank come from (the env config's defaults)."""

MAX_SPAWN_CANDIDATES = 16384
"""At most this many spawn cells are kept per map (a fixed-seed subset of the valid ones)."""

_SQRT2 = math.sqrt(2.0)


@struct.dataclass
class MapBank:
    """Device arrays for M maps; index them with a per-robot `map_id`."""

    code: jnp.ndarray  # [M, Hp, Wp] uint8: 0 occupied, else 1 + free-space jump bound in cells
    rays: jnp.ndarray  # [M, 4, Hp, Wp] uint16: code | free run (cells) toward +x, -x, +y, -y << 8
    resolution: jnp.ndarray  # [M] float32 metres per cell
    grid_origin: (
        jnp.ndarray
    )  # [M, 2] float32 world (x, y) of padded cell [0, 0]'s lower-left corner
    origin: jnp.ndarray  # [M, 2] float32 world (x, y) of the map's own lower-left corner
    size_m: jnp.ndarray  # [M, 2] float32 map (width, height) in metres
    spawn_xy: jnp.ndarray  # [M, C, 2] float32 world centres of valid spawn cells, grouped by region
    spawn_region_start: jnp.ndarray  # [M, C] int32 first candidate index of that cell's region
    spawn_region_size: jnp.ndarray  # [M, C] int32 number of candidates in that cell's region
    spawn_count: jnp.ndarray  # [M] int32 valid candidates per map (the rest is padding)
    names: tuple[str, ...] = struct.field(pytree_node=False, default=())  # map names, host only
    pad: int = struct.field(pytree_node=False, default=0)  # occupied border width in cells

    @property
    def num_maps(self) -> int:
        """Number of maps M."""
        return int(self.code.shape[0])

    @property
    def grid_shape(self) -> tuple[int, int]:
        """Padded (Hp, Wp) in cells."""
        return int(self.code.shape[1]), int(self.code.shape[2])

    @classmethod
    def from_maps(
        cls,
        maps: Sequence[Map | str | Path],
        radius: float = _ENV.radius,
        spawn_margin: float = _ENV.spawn_margin,
        min_goal_distance: float = _ENV.min_goal_distance,
        pad: int | None = None,
        seed: int = 0,
    ) -> MapBank:
        """Stack maps (or YAML paths) for a disc robot of `radius` metres."""
        loaded = [m if isinstance(m, Map) else load_map(m) for m in maps]
        if not loaded:
            raise ValueError("MapBank.from_maps needs at least one map")
        if pad is None:
            pad = collision_window(radius, min(m.resolution for m in loaded)) + 1
        hp = max(m.shape[0] for m in loaded) + 2 * pad
        wp = max(m.shape[1] for m in loaded) + 2 * pad
        codes, spawns = [], []
        for m in loaded:
            codes.append(_padded_code(m, pad, hp, wp))
        rays = np.stack([_ray_table(c) for c in codes])
        for m in loaded:
            spawns.append(_spawn_candidates(m, radius, spawn_margin, min_goal_distance, seed))
        c = max(len(s[0]) for s in spawns)
        spawn_xy = np.zeros((len(loaded), c, 2), np.float32)
        start = np.zeros((len(loaded), c), np.int32)
        size = np.ones((len(loaded), c), np.int32)
        for k, (xy, st, sz) in enumerate(spawns):
            spawn_xy[k, : len(xy)], start[k, : len(xy)], size[k, : len(xy)] = xy, st, sz
        res = np.array([m.resolution for m in loaded], np.float32)
        origin = np.array([m.origin for m in loaded], np.float32)
        return cls(
            code=jnp.asarray(np.stack(codes)),
            rays=jnp.asarray(rays),
            resolution=jnp.asarray(res),
            grid_origin=jnp.asarray(origin - pad * res[:, None]),
            origin=jnp.asarray(origin),
            size_m=jnp.asarray(np.array([m.size_m for m in loaded], np.float32)),
            spawn_xy=jnp.asarray(spawn_xy),
            spawn_region_start=jnp.asarray(start),
            spawn_region_size=jnp.asarray(size),
            spawn_count=jnp.asarray(np.array([len(s[0]) for s in spawns], np.int32)),
            names=tuple(m.name for m in loaded),
            pad=pad,
        )

    def nbytes(self) -> int:
        """Device bytes held by the bank."""
        return sum(x.size * x.dtype.itemsize for x in jax.tree_util.tree_leaves(self))


def collision_window(radius: float, resolution: float) -> int:
    """Side in cells of the square of cells a disc of `radius` can overlap wherever it stands."""
    return int(math.floor(2.0 * radius / resolution + 1e-6)) + 2


def _padded_code(m: Map, pad: int, hp: int, wp: int) -> np.ndarray:
    """Clearance codes of `m` with an occupied border, padded to (hp, wp) with occupied cells."""
    h, w = m.shape
    occ = np.ones((hp, wp), bool)
    occ[pad : pad + h, pad : pad + w] = m.occupied
    padded = Map(occupied=occ, resolution=m.resolution, origin=(0.0, 0.0))
    # Exact centre-to-obstacle-square distance; a point of the cell is at most half a diagonal
    # (1/sqrt(2) cells) from the centre, so subtracting that gives a safe bound for the cell.
    dist_cells = square_clearance(padded) / m.resolution
    bound = np.floor(np.maximum(dist_cells - _SQRT2 / 2 - 1e-6, 0.0))
    code = 1 + np.minimum(bound, 254).astype(np.int64)
    code[occ] = 0
    return code.astype(np.uint8)


def _free_runs(free: np.ndarray) -> np.ndarray:
    """Free cells from each cell towards +column (itself included; 0 if occupied), capped 255."""
    run = np.zeros(free.shape, np.int32)
    nxt = np.zeros(free.shape[0], np.int32)
    for j in range(free.shape[1] - 1, -1, -1):
        nxt = np.where(free[:, j], np.minimum(nxt + 1, 255), 0)
        run[:, j] = nxt
    return run


def _ray_table(code: np.ndarray) -> np.ndarray:
    """[4, Hp, Wp] uint16 marcher table: clearance code plus the free run towards +x, -x, +y, -y."""
    free = code > 0
    runs = [
        _free_runs(free),
        _free_runs(free[:, ::-1])[:, ::-1],
        _free_runs(free.T).T,
        _free_runs(free[::-1].T).T[::-1],
    ]
    return np.stack([code.astype(np.uint16) | (r.astype(np.uint16) << 8) for r in runs])


def _spawn_candidates(
    m: Map, radius: float, margin: float, min_goal_distance: float, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Spawn cell centres sorted by free region, with each cell's region offset and size."""
    res = m.resolution
    # Centre clearance minus the half-diagonal of an obstacle square bounds the distance to it;
    # one more half-diagonal leaves room for the uniform jitter inside the spawn cell.
    ok = clearance(m) >= radius + margin + _SQRT2 * res
    labels = free_regions(m, radius)
    ok &= labels > 0
    ii, jj = np.nonzero(ok)
    lab = labels[ii, jj]
    xs = m.origin[0] + (jj + 0.5) * res
    ys = m.origin[1] + (ii + 0.5) * res
    keep = np.zeros(len(lab), bool)
    for r in np.unique(lab):
        sel = lab == r
        # A region whose extent is at least twice the goal distance has, for every start, a goal
        # at least min_goal_distance away (triangle inequality).
        extent = max(np.ptp(xs[sel]), np.ptp(ys[sel]))
        keep[sel] = extent >= 2.0 * min_goal_distance
    if not keep.any():
        raise MapError(
            m.source or m.name,
            "occupied",
            f"a free region for a robot of radius {radius} m spanning at least "
            f"{2 * min_goal_distance} m",
            "none",
        )
    idx = np.nonzero(keep)[0]
    if len(idx) > MAX_SPAWN_CANDIDATES:
        idx = np.sort(np.random.default_rng(seed).choice(idx, MAX_SPAWN_CANDIDATES, replace=False))
    order = idx[np.argsort(lab[idx], kind="stable")]
    lab_sorted = lab[order]
    _, first, counts = np.unique(lab_sorted, return_index=True, return_counts=True)
    region = np.searchsorted(np.unique(lab_sorted), lab_sorted)
    xy = np.stack([xs[order], ys[order]], axis=1).astype(np.float32)
    return xy, first[region].astype(np.int32), counts[region].astype(np.int32)


def as_bank(maps, radius: float = _ENV.radius, **kwargs) -> MapBank:
    """A MapBank from a MapBank, one Map/path, or a sequence of them."""
    if isinstance(maps, MapBank):
        return maps
    if isinstance(maps, (Map, str, Path)):
        maps = [maps]
    return MapBank.from_maps(list(maps), radius=radius, **kwargs)
