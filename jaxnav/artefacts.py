"""SLAM-map artefacts drawn onto a walled occupancy grid, and the pockets they leave filled.

A real robot's map is rougher than a drawing: `slam_artefacts` adds, in this order,

* unknown blobs: ragged patches of 0.3-1.2 m radius inside the walled area (unknown counts as
  occupied in the simulator);
* ragged walls: obstacle edges grow by one cell where a smooth random field is high;
* broken walls: small holes (0.1-0.25 m, narrower than any robot) cut into obstacle edges, through
  the thin walls, so the LiDAR sees through a wall the robot cannot pass;
* thin obstacles: tables as four legs of 3-6 cm, which a coarse sensor model misses;
* an unknown band of 0.2-1 m around the walled area.

`fill_pockets` then fills the free pockets a robot could stand in but never leave. The held-out
suite (`jaxnav.heldout`) draws its maps with these, and so do `procedural:KIND:slam=1` training
maps (`jaxnav.mapgen.procedural`), each from its own seed stream.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from scipy import ndimage

from jaxnav.layout import RADII, _cells, check_connected
from jaxnav.maps import Map, map_from_array, square_clearance

MIN_CLEAR_M = 0.9
"""Metres of free space kept around every placed blob and table (wider than both robots)."""
TABLE_AREA_M2 = 40.0
"""Square metres of map per table in `artefact_counts`."""
BLOB_AREA_M2 = 100.0
"""Square metres of map per unknown blob in `artefact_counts`."""


def artefact_counts(width_m: float, height_m: float) -> tuple[int, int]:
    """(tables, blobs) for a map of that size: one table per `TABLE_AREA_M2`, one blob per
    `BLOB_AREA_M2`, at least one of each."""
    area = width_m * height_m
    return max(1, round(area / TABLE_AREA_M2)), max(1, round(area / BLOB_AREA_M2))


def _smooth_field(rng: np.random.Generator, shape: tuple[int, int], sigma: float) -> np.ndarray:
    """A smooth random field of unit spread (Gaussian-filtered white noise)."""
    field = ndimage.gaussian_filter(rng.standard_normal(shape), sigma, mode="wrap")
    return field / max(float(field.std()), 1e-12)


def _free_clearance(occ: np.ndarray, res: float) -> np.ndarray:
    """Metres from each cell to the nearest obstacle cell (the border counts as one)."""
    padded = np.pad(~occ, 1, constant_values=False)
    return ndimage.distance_transform_edt(padded)[1:-1, 1:-1] * res


def _spot(rng: np.random.Generator, occ: np.ndarray, res: float, clear_m: float):
    """A random free cell at least `clear_m` metres from every obstacle, or None."""
    ii, jj = np.nonzero(_free_clearance(occ, res) >= clear_m)
    if not len(ii):
        return None
    k = int(rng.integers(len(ii)))
    return int(ii[k]), int(jj[k])


def _add_table(rng: np.random.Generator, occ: np.ndarray, res: float) -> None:
    """Four legs (1-2 cells, at least 3 cm) at the corners of a 0.8-1.4 x 0.75-1 m table (the
    robots fit between them)."""
    lw, ld = rng.uniform(0.8, 1.4), rng.uniform(0.75, 1.0)
    spot = _spot(rng, occ, res, math.hypot(lw, ld) / 2 + MIN_CLEAR_M)
    if spot is None:
        return
    i, j = spot
    leg = max(1, _cells(float(rng.uniform(0.03, 0.06)), res))
    hi, hj = _cells(ld / 2, res), _cells(lw / 2, res)
    for di in (-hi, hi - leg):
        for dj in (-hj, hj - leg):
            occ[i + di : i + di + leg, j + dj : j + dj + leg] = True


def _add_blob(rng: np.random.Generator, occ: np.ndarray, res: float) -> None:
    """An unknown blob of 0.3-1.2 m radius with a ragged edge, where it leaves room around it."""
    radius = float(rng.uniform(0.3, 1.2))
    spot = _spot(rng, occ, res, 1.3 * radius + MIN_CLEAR_M)
    if spot is None:
        return
    i, j = spot
    r = _cells(1.3 * radius, res)
    ii, jj = np.mgrid[-r : r + 1, -r : r + 1]
    rough = np.clip(_smooth_field(rng, ii.shape, max(1.0, 0.15 * r)), -1.2, 1.2)
    occ[i - r : i + r + 1, j - r : j + r + 1] |= np.hypot(ii, jj) * res <= radius * (
        1.0 + 0.25 * rough
    )


def slam_artefacts(
    occ: np.ndarray, res: float, rng: np.random.Generator, tables: int, blobs: int
) -> tuple[np.ndarray, int]:
    """The artefacts of the module docstring on a walled layout `occ` [H, W] (True = obstacle):
    (occupied [H + 2 b, W + 2 b], b), b the cells of the unknown band added on each side."""
    occ = occ.copy()
    for _ in range(blobs):
        _add_blob(rng, occ, res)
    # Ragged walls: one-cell bumps on obstacle edges where a smooth field is high.
    rim = ndimage.binary_dilation(occ) & ~occ
    occ |= rim & (_smooth_field(rng, occ.shape, max(1.0, 0.2 / res)) > 0.8)
    # Broken walls: holes of 0.1-0.25 m (below any robot's diameter) through obstacle edges,
    # away from the outer wall.
    edge = occ & ~ndimage.binary_erosion(occ, iterations=max(1, _cells(0.15, res)))
    margin = max(2, _cells(0.3, res))
    edge[:margin] = edge[-margin:] = False
    edge[:, :margin] = edge[:, -margin:] = False
    ii, jj = np.nonzero(edge)
    count = min(len(ii), int(occ.size * res**2 / 60))
    for k in rng.choice(len(ii), size=count, replace=False):
        side = max(1, _cells(float(rng.uniform(0.1, 0.25)), res))
        i0, j0 = ii[k] - side // 2, jj[k] - side // 2
        occ[i0 : i0 + side, j0 : j0 + side] = False
    for _ in range(tables):  # after the bumps and holes, so the legs stay whole and thin
        _add_table(rng, occ, res)
    # An unknown band (occupied in the simulator) around the walled area, 0.2-1 m.
    band = max(1, _cells(float(rng.uniform(0.2, 1.0)), res))
    return np.pad(occ, band, constant_values=True), band


def fill_pockets(occ: np.ndarray, res: float, radii: Sequence[float] = RADII) -> np.ndarray:
    """`occ` with the free pockets filled as obstacles: the places a robot of one of `radii`
    could stand but never leave (every free region for that radius but the largest), as bumps
    and holes can leave them between obstacles."""
    occ = occ.copy()
    for _ in range(4):
        sc = square_clearance(map_from_array(occ, res))
        pockets = np.zeros(occ.shape, bool)
        for radius in radii:
            labels, count = ndimage.label(sc > radius)
            if count > 1:
                largest = 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
                pockets |= (labels > 0) & (labels != largest)
        if not pockets.any():
            break
        occ |= pockets
    return occ


def slam_map(
    occ: np.ndarray, res: float, rng: np.random.Generator, tables: int, blobs: int, name: str
) -> Map:
    """The Map `name` of a walled layout `occ` [H, W] with `slam_artefacts` drawn from `rng`, its
    pockets filled, the origin moved so the walled area keeps its coordinates; raises unless
    its free space is one region for both robot radii."""
    occupied, band = slam_artefacts(occ, res, rng, tables, blobs)
    origin = (round(-band * res, 6),) * 2
    m = map_from_array(fill_pockets(occupied, res), res, origin, name=name)
    check_connected(m)
    return m
