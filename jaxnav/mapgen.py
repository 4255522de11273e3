"""Deterministic maps: the eight maps of docs/paper.md §9, their evaluation pairs, procedural maps.

`python -m jaxnav.mapgen` rewrites `maps/` (map YAML + PGM, and `STEM.pairs.yaml` for the test
and sim-to-sim maps) byte-identically on every run; `--previews` also redraws
`maps/previews/STEM.png`; `--out DIR` writes elsewhere. Every layout is checked as it is built:
the free space is one connected region for both robot radii (0.175 m default, 0.26 m realistic),
and every pair is reachable; a bad layout raises instead of being written. `load_maps` turns
`--maps` entries (map files, bundled map names, `procedural:` specs; files and names with
`:KEY=VALUE` options) into Maps.

Maps are drawn in world metres on a `jaxnav.layout.Layout` (origin (0, 0), 0.05 m cells) from
a few primitives: boxes, walls with door gaps, rooms, U-shaped traps and seeded box clutter;
`load_maps` also reads the held-out suite's `heldout:` specs (`jaxnav.heldout`).
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw
from scipy import ndimage

from jaxnav import artefacts
from jaxnav.config import EnvConfig
from jaxnav.layout import (  # noqa: F401 (re-exported: the names mapgen always had)
    DOOR_M,
    GAP_M,
    INNER_WALL_M,
    MAX_TRIES,
    PROCEDURAL_KINDS,
    RADII,
    RESOLUTION,
    WALL_M,
    Box,
    Layout,
    Point,
    _cells,
    _clearance,
    check_connected,
)
from jaxnav.maps import (
    Map,
    MapError,
    bundled_maps_dir,
    load_map,
    map_from_array,
    save_map,
    save_pairs,
)

MAPS_DIR = bundled_maps_dir()
"""The bundled maps: the repository's `maps/` in a source checkout or an editable install,
`jaxnav/_maps` in an installed wheel (`jaxnav.maps.bundled_maps_dir`)."""
PAIR_RADIUS = max(RADII)  # pairs are valid for both fidelities
PAIR_MARGIN = EnvConfig().spawn_margin  # required clearance beyond the radius
PAIR_CLEARANCE = 0.6  # metres to the nearest obstacle for generated starts and goals
PAIR_COUNT = 15  # pairs per test map (docs/paper.md §8)
PAIR_STEP = 0.5  # pair coordinates are multiples of this (metres)


def _far_apart(a: Box, b: Box, gap: int) -> bool:
    """Whether rectangles `a` and `b` are at least `gap` cells apart along some axis."""
    return a[2] + gap <= b[0] or b[2] + gap <= a[0] or a[3] + gap <= b[1] or b[3] + gap <= a[1]


def _place_box(
    rng: np.random.Generator,
    shape: tuple[int, int],
    boxes: list[Box],
    sizes: tuple[int, int],
    margin: int,
    gap: int,
) -> Box:
    """One random box `margin` cells inside the border and `gap` cells from every other box."""
    h, w = shape
    for _ in range(MAX_TRIES):
        bh, bw = (int(s) for s in rng.integers(sizes[0], sizes[1] + 1, size=2))
        if h - 2 * margin - bh < 0 or w - 2 * margin - bw < 0:
            continue
        i0 = int(rng.integers(margin, h - margin - bh + 1))
        j0 = int(rng.integers(margin, w - margin - bw + 1))
        box = (i0, j0, i0 + bh, j0 + bw)
        if all(_far_apart(box, other, gap) for other in boxes):
            return box
    raise RuntimeError(f"could not place box {len(boxes) + 1} after {MAX_TRIES} tries")


def room_with_boxes(
    width_m: float,
    height_m: float,
    n_boxes: int,
    seed: int,
    resolution: float = 0.05,
    box_size: tuple[float, float] = (0.5, 1.5),
    name: str = "room",
) -> Map:
    """A walled rectangular room with `n_boxes` separated rectangular boxes, origin (0, 0)."""
    shape = (_cells(height_m, resolution), _cells(width_m, resolution))
    wall = max(1, _cells(WALL_M, resolution))
    gap = max(1, _cells(GAP_M, resolution))
    sizes = (max(1, _cells(box_size[0], resolution)), max(1, _cells(box_size[1], resolution)))
    occupied = np.zeros(shape, bool)
    occupied[:wall, :] = occupied[-wall:, :] = True
    occupied[:, :wall] = occupied[:, -wall:] = True
    rng = np.random.default_rng(seed)
    boxes: list[Box] = []
    for _ in range(n_boxes):
        boxes.append(_place_box(rng, shape, boxes, sizes, wall + gap, gap))
    for i0, j0, i1, j1 in boxes:
        occupied[i0:i1, j0:j1] = True
    return map_from_array(occupied, resolution, (0.0, 0.0), name=name)


# --------------------------------------------------------------------------- drawing primitives

# --------------------------------------------------------------------------- checks and pairs


def _cell_of(m: Map, x: float | np.ndarray, y: float | np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(row, column) of the cells containing world points (x, y), scalars or arrays."""
    i = np.floor((np.asarray(y, float) - m.origin[1]) / m.resolution).astype(np.int64)
    j = np.floor((np.asarray(x, float) - m.origin[0]) / m.resolution).astype(np.int64)
    return i, j


def check_pairs(
    m: Map,
    pairs: np.ndarray,
    radius: float = PAIR_RADIUS,
    margin: float = PAIR_MARGIN,
    min_distance: float = EnvConfig().min_goal_distance,
) -> None:
    """Raise ValueError unless every [start, goal] pair of `pairs` [P, 2, 2] suits the robot.

    Both points must clear every obstacle by `radius + margin`, lie in the same free region of
    the map with obstacles dilated by `radius` (a region check equivalent to a BFS), and be at
    least `min_distance` apart.
    """
    sc = _clearance(m)
    labels = ndimage.label(sc > radius)[0]
    # A point lies at most half a cell diagonal from its cell's centre.
    slack = m.resolution * math.sqrt(0.5)
    for k, (start, goal) in enumerate(np.asarray(pairs, float)):
        where = f"{m.name}: pair {k} {start.tolist()} -> {goal.tolist()}"
        if np.hypot(*(goal - start)) < min_distance:
            raise ValueError(f"{where}: goal closer than {min_distance} m")
        cells = [tuple(int(c) for c in _cell_of(m, *p)) for p in (start, goal)]
        for i, j in cells:
            if not (0 <= i < m.shape[0] and 0 <= j < m.shape[1]):
                raise ValueError(f"{where}: outside the map")
            if sc[i, j] - slack < radius + margin:
                raise ValueError(f"{where}: clearance below {radius + margin} m")
        if labels[cells[0]] != labels[cells[1]]:
            raise ValueError(f"{where}: goal not reachable for radius {radius} m")


def choose_pairs(
    m: Map,
    seed: int,
    min_distance: float,
    fixed: Sequence[tuple[Point, Point]] = (),
    count: int = PAIR_COUNT,
    spread: float = 3.0,
) -> np.ndarray:
    """[count, 2, 2] start/goal pairs: `fixed` first, then seeded random ones.

    Random starts and goals are points on a `PAIR_STEP` lattice with `PAIR_CLEARANCE` to every
    obstacle, in one free region, at least `min_distance` apart; each start (goal) keeps
    `spread` metres from every other start (goal) so the pairs cover the map.
    """
    sc = _clearance(m)
    labels = ndimage.label(sc > PAIR_RADIUS)[0]
    width, height = m.size_m
    xs = np.arange(1, int(width / PAIR_STEP)) * PAIR_STEP
    ys = np.arange(1, int(height / PAIR_STEP)) * PAIR_STEP
    gx, gy = (a.ravel() for a in np.meshgrid(xs, ys))
    ii, jj = _cell_of(m, gx, gy)
    ok = sc[ii, jj] - m.resolution * math.sqrt(0.5) >= PAIR_CLEARANCE
    points, region = np.stack([gx[ok], gy[ok]], axis=1), labels[ii[ok], jj[ok]]
    pairs = [np.array(p, float) for p in fixed]
    rng = np.random.default_rng(seed)
    for _ in range(100 * count):
        if len(pairs) >= count:
            break
        a, b = rng.integers(len(points), size=2)
        start, goal = points[a], points[b]
        if region[a] != region[b] or np.hypot(*(goal - start)) < min_distance:
            continue
        if any(min(np.hypot(*(start - p[0])), np.hypot(*(goal - p[1]))) < spread for p in pairs):
            continue
        pairs.append(np.stack([start, goal]))
    if len(pairs) < count:
        raise RuntimeError(f"{m.name}: found only {len(pairs)} of {count} pairs")
    return np.stack(pairs)


# ------------------------------------------------------------- the maps of docs/paper.md §9


def train_small(seed: int = 0) -> Map:
    """12 x 12 m training room at 0.05 m with six boxes (docs/paper.md §9)."""
    return room_with_boxes(12.0, 12.0, 6, seed, name="train_small")


def train_medium(seed: int = 1) -> Map:
    """20 x 20 m training map: five rooms off a 2.5 m east-west corridor, some boxes."""
    lay = Layout(20.0, 20.0)
    lay.hwall(11.0, 0.0, 20.0, doors=(3.5, 10.0, 16.5))  # three north rooms
    lay.hwall(8.5, 0.0, 20.0, doors=(5.0, 15.0))  # two south rooms
    lay.vwall(7.0, 11.0, 20.0, doors=(15.5,))
    lay.vwall(13.0, 11.0, 20.0, doors=(17.5,))
    lay.vwall(10.0, 0.0, 8.5, doors=(4.5,))
    lay.scatter(np.random.default_rng(seed), 8, sizes=(0.5, 1.2))
    return lay.to_map("train_medium")


def train_large(seed: int = 2) -> Map:
    """40 x 40 m cluttered hall: a few partition walls and 60 boxes."""
    lay = Layout(40.0, 40.0)
    lay.vwall(14.0, 8.0, 32.0, doors=(20.0,))
    lay.hwall(26.0, 22.0, 36.0)
    lay.vwall(22.0, 26.0, 34.0)
    lay.hwall(10.0, 24.0, 34.0)
    lay.scatter(np.random.default_rng(seed), 60, sizes=(0.5, 2.0))
    return lay.to_map("train_large")


def map_test_1(seed: int = 3) -> Map:
    """40 x 40 m sparse test map: two short walls and 14 well-separated boxes."""
    lay = Layout(40.0, 40.0)
    lay.hwall(28.0, 8.0, 16.0)
    lay.vwall(30.0, 6.0, 14.0)
    lay.scatter(np.random.default_rng(seed), 14, sizes=(1.0, 3.0), gap=3.0)
    return lay.to_map("test_1")


def map_test_2(seed: int = 4) -> Map:
    """40 x 40 m cluttered test map: two dead-end corridors, three cul-de-sacs, 40 boxes."""
    lay = Layout(40.0, 40.0)
    lay.hwall(20.0, 0.0, 12.0)  # 12 m dead-end corridor off the west wall
    lay.hwall(22.5, 0.0, 12.0)
    lay.vwall(20.0, 0.0, 10.0)  # 10 m dead-end corridor off the south wall
    lay.vwall(22.5, 0.0, 10.0)
    lay.u_trap(7.0, 32.0, 3.0, 4.0, "e")
    lay.u_trap(33.0, 13.0, 3.0, 4.0, "n")
    lay.u_trap(30.0, 31.0, 3.0, 3.0, "w")
    lay.hwall(30.0, 14.0, 22.0)
    lay.scatter(np.random.default_rng(seed), 40, sizes=(0.5, 1.8), gap=1.2)
    return lay.to_map("test_2")


TEST_3_TRAPS = (  # (cx, cy, inner width, inner depth, opening) of test_3's U-traps
    (12.0, 10.0, 5.0, 4.0, "w"),
    (32.0, 10.0, 5.0, 4.0, "e"),
    (8.0, 30.0, 5.0, 4.0, "e"),
    (52.0, 30.0, 5.0, 4.0, "s"),
    (12.0, 52.0, 5.0, 4.0, "s"),
    (30.0, 50.0, 5.0, 4.0, "n"),
    (48.0, 50.0, 5.0, 4.0, "w"),
)


def _test_3_layout() -> tuple[Layout, list[tuple[Point, Point]]]:
    """test_3's fixed walls and traps, and one trap-facing (start, goal) per trap."""
    lay = Layout(60.0, 60.0)
    lay.hwall(20.0, 0.0, 44.0)  # long walls: an S-shaped route from the bottom band to the top
    lay.hwall(40.0, 16.0, 60.0)
    lay.vwall(40.0, 44.0, 60.0)  # a pocket in the top band
    lay.vwall(50.0, 4.0, 16.0)
    lay.hwall(30.0, 20.0, 44.0)  # a 24 m corridor in the middle band
    lay.hwall(32.5, 20.0, 44.0)
    traps = [lay.u_trap(*trap) for trap in TEST_3_TRAPS]
    return lay, traps


def map_test_3(seed: int = 5) -> Map:
    """60 x 60 m hardest test map: two 44 m walls, a corridor, seven U-traps, 30 boxes."""
    lay, traps = _test_3_layout()
    avoid = [p for pair in traps for p in pair]
    lay.scatter(np.random.default_rng(seed), 30, sizes=(0.5, 2.0), gap=1.5, avoid=avoid)
    return lay.to_map("test_3")


def sim2sim_1(seed: int = 6) -> Map:
    """40 x 30 m office: an east-west corridor, a north spur, eight rooms with furniture."""
    lay = Layout(40.0, 30.0)
    lay.hwall(12.5, 0.0, 40.0, doors=(6.0, 18.0, 32.0))  # main corridor y 12.5..15
    lay.hwall(15.0, 0.0, 26.0, doors=(4.5, 13.25, 21.75))
    lay.hwall(15.0, 28.5, 40.0, doors=(34.0,))
    lay.vwall(26.0, 15.0, 30.0, doors=(24.0,))  # north spur x 26..28.5
    lay.vwall(28.5, 15.0, 30.0, doors=(19.0, 26.0))
    lay.hwall(22.5, 28.5, 40.0)
    lay.vwall(9.0, 15.0, 30.0)
    lay.vwall(17.5, 15.0, 30.0)
    lay.vwall(12.0, 0.0, 12.5)
    lay.vwall(24.0, 0.0, 12.5, doors=(6.0,))
    lay.scatter(np.random.default_rng(seed), 24, sizes=(0.6, 1.6))
    return lay.to_map("sim2sim_1")


def sim2sim_2(seed: int = 7) -> Map:
    """40 x 30 m office: a corridor ring around two meeting rooms, ten rooms outside it."""
    lay = Layout(40.0, 30.0)
    lay.hwall(7.0, 0.0, 40.0, doors=(8.5, 15.0, 25.0, 31.5))  # ring: outer side
    lay.hwall(23.0, 0.0, 40.0, doors=(8.5, 15.0, 25.0, 31.5))
    lay.vwall(7.0, 7.0, 23.0, doors=(15.0,))
    lay.vwall(33.0, 7.0, 23.0, doors=(15.0,))
    for x in (10.0, 20.0, 30.0):
        lay.vwall(x, 0.0, 7.0)
        lay.vwall(x, 23.0, 30.0)
    lay.room(9.5, 9.5, 30.5, 20.5, doors={"s": (14.0, 26.0), "n": (14.0,)})  # ring: inner side
    lay.vwall(20.0, 9.5, 20.5, doors=(15.0,))
    lay.box(12.5, 13.5, 17.0, 16.5)  # meeting table
    lay.scatter(np.random.default_rng(seed), 22, sizes=(0.6, 1.6))
    return lay.to_map("sim2sim_2")


GENERATORS: dict[str, Callable[[], Map]] = {
    "train_small": train_small,
    "train_medium": train_medium,
    "train_large": train_large,
    "test_1": map_test_1,
    "test_2": map_test_2,
    "test_3": map_test_3,
    "sim2sim_1": sim2sim_1,
    "sim2sim_2": sim2sim_2,
}
"""Every committed map by file stem, in docs/paper.md §9 order."""

PAIR_SPECS = {  # stem: (seed, minimum start-goal distance in metres)
    "test_1": (13, 10.0),
    "test_2": (14, 10.0),
    "test_3": (15, 20.0),
    "sim2sim_1": (16, 10.0),
    "sim2sim_2": (17, 10.0),
}
"""Maps that get a `STEM.pairs.yaml`, with the seed and distance their random pairs use."""


def make_pairs(stem: str, m: Map) -> np.ndarray:
    """[15, 2, 2] evaluation pairs of a committed test map (test_3: its trap pairs first)."""
    seed, min_distance = PAIR_SPECS[stem]
    fixed = _test_3_layout()[1] if stem == "test_3" else ()
    pairs = choose_pairs(m, seed, min_distance, fixed)
    check_pairs(m, pairs)
    return pairs


# --------------------------------------------------------------------------- procedural maps


def procedural(
    kind: str,
    seed: int,
    width_m: float = 20.0,
    height_m: float | None = None,
    resolution: float = RESOLUTION,
    slam: bool = False,
) -> Map:
    """A random walled map of `kind` (see `PROCEDURAL_KINDS`) for domain randomisation.

    The same arguments give the same map. Its free space is one connected region for both robot
    radii (raises otherwise). `height_m` defaults to `width_m`; the name is `KIND_sSEED`. With
    `slam`, the drawing gets the artefacts of a SLAM map (`jaxnav.artefacts`; as many tables and
    blobs as `artefact_counts` gives for its size) from the same seed, its pockets filled, and
    the name `KIND_slam_sSEED`.
    """
    if kind not in PROCEDURAL_KINDS:
        raise ValueError(
            f"unknown procedural kind {kind!r}; expected one of {list(PROCEDURAL_KINDS)}"
        )
    height_m = width_m if height_m is None else height_m
    lay = Layout(width_m, height_m, resolution)
    rng = np.random.default_rng([seed, list(PROCEDURAL_KINDS).index(kind)])
    PROCEDURAL_KINDS[kind](lay, rng)
    if not slam:
        return lay.to_map(f"{kind}_s{seed}")
    tables, blobs = artefacts.artefact_counts(width_m, height_m)
    return artefacts.slam_map(lay.occ, resolution, rng, tables, blobs, f"{kind}_slam_s{seed}")


def parse_procedural(spec: str) -> list[Map]:
    """Maps from a spec string `procedural:KIND[:KEY=VALUE]...`.

    KIND is one of `PROCEDURAL_KINDS` (boxes, rooms, traps). Keys:
    `seed` (first seed, default 0), `count` (number of maps, seeds seed .. seed+count-1,
    default 1), `size` (metres, `W` or `WxH`, default 20), `res` (metres per cell, default 0.05),
    `slam` (1: with the artefacts of a SLAM map, see `procedural`; default 0).
    Example: `procedural:rooms:seed=3:count=8` gives eight 20 x 20 m room maps, seeds 3..10,
    named rooms_s3 .. rooms_s10; `procedural:traps:size=30x20` one 30 x 20 m trap map;
    `procedural:office:size=30x14:res=0.03:slam=1` a SLAM-like office named office_slam_s0.
    """
    parts = spec.split(":")
    if len(parts) < 2 or parts[0] != "procedural":
        raise ValueError(f"expected 'procedural:KIND[:KEY=VALUE]...', got {spec!r}")
    kind = parts[1]
    options = {"seed": "0", "count": "1", "size": "20", "res": str(RESOLUTION), "slam": "0"}
    for item in parts[2:]:
        key, sep, value = item.partition("=")
        if not sep or key not in options:
            raise ValueError(f"{spec!r}: bad option {item!r}; keys are {list(options)}")
        options[key] = value
    try:
        seed, count = int(options["seed"]), int(options["count"])
        size = [float(v) for v in options["size"].lower().split("x")]
        res = float(options["res"])
        slam = {"0": False, "1": True}[options["slam"]]
    except (KeyError, ValueError):
        raise ValueError(
            f"{spec!r}: option values must be numbers (slam 0 or 1), got {options}"
        ) from None
    if count < 1 or len(size) not in (1, 2) or min(size) <= 0 or res <= 0:
        raise ValueError(f"{spec!r}: need count >= 1, size W or WxH > 0, res > 0")
    return [procedural(kind, s, size[0], size[-1], res, slam) for s in range(seed, seed + count)]


PROCEDURAL_PREFIX = "procedural:"


def is_procedural(spec: str | Path) -> bool:
    """Whether a `--maps` entry is a `procedural:...` spec rather than a map file."""
    return str(spec).startswith(PROCEDURAL_PREFIX)


MAP_OPTIONS: dict[str, tuple[str, ...]] = {"unknown": ("obstacle", "thresholds")}
"""Options a map file spec may end with, as `:KEY=VALUE`, and their values: `unknown=obstacle`
makes every unknown cell an obstacle whatever the thresholds say, `unknown=thresholds` follows
the thresholds even if the YAML says `unknown_as_obstacle: true` (see `jaxnav.maps`)."""


def split_map_spec(spec: str | Path) -> tuple[str, dict[str, str]]:
    """`PATH_OR_NAME[:KEY=VALUE]...` -> (path or bundled name, {KEY: VALUE}) (`MAP_OPTIONS`).

    An existing file is taken whole, colons and all. Raises MapError naming the spec and the
    option at fault.
    """
    text, options = str(spec), {}
    if Path(text).is_file():
        return text, options
    while True:
        head, sep, tail = text.rpartition(":")
        key, eq, value = tail.partition("=")
        if not sep or not eq or "/" in tail or "\\" in tail:
            break
        if key not in MAP_OPTIONS:
            expected = ", ".join(f"{k}={'|'.join(v)}" for k, v in MAP_OPTIONS.items())
            raise MapError(spec, "spec", f"map options {expected}", f"option {key!r}")
        if value not in MAP_OPTIONS[key]:
            raise MapError(spec, key, f"one of {', '.join(MAP_OPTIONS[key])}", repr(value))
        if key in options:
            raise MapError(spec, key, "the option once", "it twice")
        options[key], text = value, head
    return text, options


def load_maps(specs: Sequence[str | Path]) -> list[Map]:
    """Maps from `--maps` entries, in order: map YAML paths, bundled map names (`train_small`,
    see `jaxnav.maps.bundled_map_names`), `procedural:` specs (see `parse_procedural`) and the
    held-out suite's `heldout:all` / `heldout:NAME,...` (see `jaxnav.heldout`).

    A relative path is read from the working directory and nowhere else. A file or name may end
    with options `:KEY=VALUE` (`MAP_OPTIONS`), e.g. `scan.yaml:unknown=obstacle`. Raises MapError
    naming the file or spec at fault, including a missing file (with the working directory and
    the bundled names) and two maps with the same stem (runs and evaluations key their records
    by stem).
    """
    from jaxnav import heldout  # it draws on this module's layouts

    maps: list[Map] = []
    for spec in specs:
        if heldout.is_heldout(spec):
            try:
                maps.extend(heldout.parse_heldout(str(spec)))
            except ValueError as err:
                raise MapError(
                    spec, "spec", "heldout:all or heldout:NAME[,NAME]", str(err)
                ) from None
            continue
        if is_procedural(spec):
            try:
                maps.extend(parse_procedural(str(spec)))
            except ValueError as err:
                raise MapError(spec, "spec", "a valid procedural map spec", str(err)) from None
            continue
        path, options = split_map_spec(spec)
        unknown = options.get("unknown")
        maps.append(load_map(path, None if unknown is None else unknown == "obstacle"))
    stems = [m.name for m in maps]
    dupes = sorted({s for s in stems if stems.count(s) > 1})
    if dupes:
        raise MapError(
            ", ".join(str(s) for s in specs), "maps", "maps with distinct stems", f"{dupes} repeat"
        )
    return maps


# --------------------------------------------------------------------------- files and previews

PREVIEW_PX = 600  # longest side of a preview in pixels (at most)
_PALETTE = [255, 255, 255, 48, 48, 48, 70, 130, 220, 0, 150, 0, 210, 0, 0, 0, 0, 0]


def write_preview(m: Map, pairs: np.ndarray | None, path: str | Path) -> Path:
    """A small palette PNG of `m` (obstacles dark); pairs drawn as start (green) -> goal (red)."""
    f = max(1, math.ceil(max(m.shape) / PREVIEW_PX))  # cells per pixel (any occupied: dark)
    up = max(1, PREVIEW_PX // max(m.shape))  # pixels per cell for small maps
    h, w = m.shape[0] // f, m.shape[1] // f
    occ = m.occupied[: h * f, : w * f].reshape(h, f, w, f).any(axis=(1, 3))[::-1]
    occ = occ.repeat(up, axis=0).repeat(up, axis=1)
    img = Image.frombytes("P", occ.shape[::-1], occ.astype(np.uint8).tobytes())
    img.putpalette(_PALETTE)
    draw = ImageDraw.Draw(img)
    scale, h = up / (m.resolution * f), h * up

    def px(p: np.ndarray) -> tuple[float, float]:
        return ((p[0] - m.origin[0]) * scale, h - (p[1] - m.origin[1]) * scale)

    for k, (start, goal) in enumerate([] if pairs is None else pairs):
        (sx, sy), (gx, gy) = px(start), px(goal)
        draw.line([(sx, sy), (gx, gy)], fill=2)
        draw.ellipse([sx - 3, sy - 3, sx + 3, sy + 3], fill=3)
        draw.rectangle([gx - 3, gy - 3, gx + 3, gy + 3], fill=4)
        draw.text((sx + 4, sy - 12), str(k), fill=5)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path, format="PNG", optimize=True)
    return path


def write_all(out_dir: str | Path = MAPS_DIR, previews: bool = False) -> list[Path]:
    """Write every map of `GENERATORS`, the pairs files and (optionally) the previews.

    Returns the paths written: per map its YAML, then its `STEM.pairs.yaml` if it has one, then
    `previews/STEM.png` when `previews`. The PGM is written beside the YAML.
    """
    out_dir = Path(out_dir)
    written = []
    for stem, make in GENERATORS.items():
        m = make()
        written.append(save_map(m, out_dir / f"{stem}.yaml"))
        pairs = make_pairs(stem, m) if stem in PAIR_SPECS else None
        if pairs is not None:
            written.append(save_pairs(out_dir / f"{stem}.pairs.yaml", pairs))
        if previews:
            written.append(write_preview(m, pairs, out_dir / "previews" / f"{stem}.png"))
    return written


def main(argv: Sequence[str] | None = None) -> None:
    """Regenerate the committed maps and pairs (byte-identical on every run)."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=MAPS_DIR, help="output folder (default: maps/)")
    parser.add_argument(
        "--previews", action="store_true", help="also write the PNG previews to OUT/previews/"
    )
    args = parser.parse_args(argv)
    for path in write_all(args.out, args.previews):
        print(path)


if __name__ == "__main__":
    main()
