"""The held-out suite: generated maps unlike the training maps, with the artefacts of SLAM maps.

A policy that reaches its goals on the maps it trained on may still fail on a real robot's map:
other sizes and resolutions, ragged and broken walls, unknown patches, thin table legs. The suite
is a fixed list of maps (`SUITE`), each a layout of its own kind, size and resolution drawn from
its own seed, then roughened by `slam_artefacts`:

* ragged walls: obstacle edges grow by one cell where a smooth random field is high;
* broken walls: small holes (narrower than any robot) cut into obstacle edges, through the thin
  walls, so the LiDAR sees through a wall the robot cannot pass;
* unknown regions: a band of unknown cells around the walled area, and ragged unknown blobs
  inside it (unknown counts as occupied in the simulator);
* thin obstacles: tables as four legs of one to two cells (3-10 cm), which a coarse sensor
  model misses;
* clutter: boxes, as in the procedural maps.

Free pockets that holes and bumps may leave (room to stand, no way out) are filled
(`fill_pockets`). Seeds come from their own stream (`[STREAM, index, seed]`), so no suite map
repeats a training map, a bundled map or a `procedural:` spec. Every map is checked like the
bundled ones: its free space is one connected region for both robot radii. Load the suite
anywhere maps are read with the spec `heldout:all` (or `heldout:NAME,NAME`);
`python -m jaxnav.experiments generalisation` evaluates a run on it.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from jaxnav.layout import (
    DOOR_M,
    INNER_WALL_M,
    PROCEDURAL_KINDS,
    RADII,
    Layout,
    _cells,
    check_connected,
)
from jaxnav.maps import Map, map_from_array, square_clearance

STREAM = 0x5EED_0FF
"""First entry of every suite map's seed sequence: a stream of its own."""
PREFIX = "heldout:"
"""Spec prefix of suite maps in `--maps` / `--map` lists (`heldout:all`, `heldout:NAME,...`)."""
MIN_CLEAR_M = 0.9
"""Metres of free space kept around every placed blob and table (wider than both robots)."""


@dataclass(frozen=True)
class SuiteMap:
    """One map of the suite: what it is and how it is drawn."""

    name: str  # the map's name (stem) in records and tables
    kind: str  # layout: office, rooms, hall, traps
    size_m: tuple[float, float]  # (width, height) of the walled area, metres
    resolution: float  # metres per cell
    seed: int  # layout and artefact seed (its own stream, see STREAM)
    tables: int  # tables with thin legs
    blobs: int  # unknown blobs inside the walled area


SUITE: tuple[SuiteMap, ...] = (
    SuiteMap("heldout_office_15m", "office", (15.0, 12.0), 0.03, 1, tables=6, blobs=2),
    SuiteMap("heldout_lab_20m", "rooms", (20.0, 20.0), 0.03, 2, tables=8, blobs=3),
    SuiteMap("heldout_rooms_25m", "rooms", (25.0, 20.0), 0.05, 3, tables=6, blobs=4),
    SuiteMap("heldout_corridor_50m", "office", (50.0, 14.0), 0.05, 4, tables=8, blobs=4),
    SuiteMap("heldout_traps_30m", "traps", (30.0, 30.0), 0.05, 5, tables=4, blobs=4),
    SuiteMap("heldout_hall_40m", "hall", (40.0, 40.0), 0.1, 6, tables=12, blobs=8),
    SuiteMap("heldout_office_60m", "office", (60.0, 40.0), 0.1, 7, tables=16, blobs=8),
)
"""The suite: 15-60 m across, 0.03 / 0.05 / 0.1 m cells, four kinds of layout."""

NAMES = tuple(s.name for s in SUITE)


def _office(lay: Layout, rng: np.random.Generator) -> None:
    """A 2 m corridor along the map's long axis, rooms of 4-7 m on both sides, each with a door
    on the corridor and some with a door to the next room; light clutter in the rooms."""
    height, width = (s * lay.res for s in lay.occ.shape)
    along_x = width >= height
    length, depth = (width, height) if along_x else (height, width)
    mid, half = depth / 2, 1.0
    t = INNER_WALL_M / 2

    def wall_across(a: float, b0: float, b1: float, doors=()) -> None:  # at a along the length
        (lay.vwall if along_x else lay.hwall)(a, b0, b1, doors=doors)

    def wall_along(b: float, a0: float, a1: float, doors=()) -> None:  # at b across the length
        (lay.hwall if along_x else lay.vwall)(b, a0, a1, doors=doors)

    edges = [0.0]
    while length - edges[-1] > 9.0:
        edges.append(edges[-1] + round(float(rng.uniform(4.0, 7.0)), 1))
    edges.append(length)
    for side in (mid - half, mid + half):
        doors = [
            round(float(rng.uniform(a + 1.0, b - 1.0)), 2)
            for a, b in zip(edges[:-1], edges[1:], strict=True)
        ]
        wall_along(side, -t, length + t, doors)
    for a in edges[1:-1]:
        for b0, b1 in ((0.0, mid - half), (mid + half, depth)):
            door = [round(float(rng.uniform(b0 + 1.0, b1 - 1.0)), 2)] if rng.random() < 0.4 else []
            if b1 - b0 < 2.0 + DOOR_M:
                door = []
            wall_across(a, b0 - t, b1 + t, door)
    h, w = lay.occ.shape
    lay.scatter(rng, int(h * w * lay.res**2 / 40), sizes=(0.4, 1.0))


LAYOUTS = {
    "office": _office,
    "rooms": PROCEDURAL_KINDS["rooms"],
    "traps": PROCEDURAL_KINDS["traps"],
    "hall": PROCEDURAL_KINDS["boxes"],
}
"""Layouts of the suite's kinds: offices of this module, the procedural rooms, traps and boxes."""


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


def suite_map(spec: SuiteMap) -> Map:
    """The suite map `spec` (the same every time); raises unless its free space is one region
    for both robot radii."""
    index = NAMES.index(spec.name) if spec.name in NAMES else len(NAMES)
    rng = np.random.default_rng([STREAM, index, spec.seed])
    lay = Layout(spec.size_m[0], spec.size_m[1], spec.resolution)
    LAYOUTS[spec.kind](lay, rng)
    occupied, band = slam_artefacts(lay.occ, spec.resolution, rng, spec.tables, spec.blobs)
    occupied = fill_pockets(occupied, spec.resolution)
    origin = (round(-band * spec.resolution, 6),) * 2
    m = map_from_array(occupied, spec.resolution, origin, name=spec.name)
    check_connected(m)
    return m


def suite_maps(names: Sequence[str] | None = None) -> list[Map]:
    """The suite maps by name (all of them for None), in suite order."""
    wanted = NAMES if names is None else tuple(names)
    unknown = [n for n in wanted if n not in NAMES]
    if unknown:
        raise ValueError(f"unknown held-out map(s) {unknown}; the suite has {list(NAMES)}")
    return [suite_map(s) for s in SUITE if s.name in wanted]


def is_heldout(spec: object) -> bool:
    """Whether a `--maps` entry names suite maps (`heldout:all`, `heldout:NAME,...`)."""
    return str(spec).startswith(PREFIX)


def parse_heldout(spec: str) -> list[Map]:
    """The maps of a `heldout:all` or `heldout:NAME[,NAME]...` spec."""
    rest = spec[len(PREFIX) :]
    if rest in ("", "all"):
        return suite_maps()
    return suite_maps([n.strip() for n in rest.split(",") if n.strip()])
