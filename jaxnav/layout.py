"""Drawing maps in world metres: the `Layout` canvas, its primitives, the procedural layouts.

A `Layout` is an occupancy grid (origin (0, 0), walled border) drawn from boxes, walls with
door gaps, rooms, U-shaped traps and seeded box clutter; `PROCEDURAL_KINDS` fill a Layout with
one kind of random map. Random clutter keeps at least `GAP_M` (> twice the larger radius) from
every other obstacle, so it can never cut the free space in two; `check_connected` is the check
every generated map passes. `jaxnav.mapgen` builds the bundled maps from these, and
`jaxnav.heldout` the held-out suite.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Iterable, Sequence

import numpy as np
from scipy import ndimage

from jaxnav.config import FIDELITIES, EnvConfig
from jaxnav.maps import Map, map_from_array, square_clearance

RESOLUTION = 0.05  # metres per cell of every generated map
WALL_M = 0.1  # outer wall thickness in metres (at least one cell)
INNER_WALL_M = 0.2  # interior walls, rooms and traps
DOOR_M = 1.2  # door gap width (>= 1.0 m so the 0.26 m robot passes comfortably)
GAP_M = 1.0  # minimum free gap between two boxes, and between a box and the wall
MAX_TRIES = 1000  # rejection-sampling attempts per box

RADII = (EnvConfig().radius, FIDELITIES["realistic"]["radius"])  # default, realistic (§9)

Box = tuple[int, int, int, int]  # (i0, j0, i1, j1) cell rectangle, half-open
Point = tuple[float, float]  # world (x, y) in metres


def _cells(metres: float, resolution: float) -> int:
    """Whole number of cells closest to `metres`."""
    return int(round(metres / resolution))


_DIRECTIONS = {"n": (0.0, 1.0), "s": (0.0, -1.0), "e": (1.0, 0.0), "w": (-1.0, 0.0)}


class Layout:
    """An occupancy grid drawn in world metres: origin (0, 0), row 0 = lowest y, walled border."""

    def __init__(self, width_m: float, height_m: float, resolution: float = RESOLUTION):
        self.res = resolution
        self.occ = np.zeros((_cells(height_m, resolution), _cells(width_m, resolution)), bool)
        wall = max(1, _cells(WALL_M, resolution))
        self.occ[:wall] = self.occ[-wall:] = True
        self.occ[:, :wall] = self.occ[:, -wall:] = True

    def _index(self, x0: float, y0: float, x1: float, y1: float) -> tuple[slice, slice]:
        """Cell slices covering the rectangle with corners (x0, y0), (x1, y1), clipped."""
        h, w = self.occ.shape
        (j0, j1), (i0, i1) = sorted((x0, x1)), sorted((y0, y1))
        rows = slice(max(0, _cells(i0, self.res)), min(h, _cells(i1, self.res)))
        cols = slice(max(0, _cells(j0, self.res)), min(w, _cells(j1, self.res)))
        return rows, cols

    def box(self, x0: float, y0: float, x1: float, y1: float, value: bool = True) -> None:
        """Fill (or with `value` False, clear) the rectangle with corners (x0, y0), (x1, y1)."""
        self.occ[self._index(x0, y0, x1, y1)] = value

    def hwall(self, y: float, x0: float, x1: float, doors: Iterable[float] = ()) -> None:
        """Horizontal wall centred on `y` from `x0` to `x1`, with a door gap centred on each x."""
        t = INNER_WALL_M / 2
        self.box(x0, y - t, x1, y + t)
        for x in doors:
            self.box(x - DOOR_M / 2, y - t, x + DOOR_M / 2, y + t, value=False)

    def vwall(self, x: float, y0: float, y1: float, doors: Iterable[float] = ()) -> None:
        """Vertical wall centred on `x` from `y0` to `y1`, with a door gap centred on each y."""
        t = INNER_WALL_M / 2
        self.box(x - t, y0, x + t, y1)
        for y in doors:
            self.box(x - t, y - DOOR_M / 2, x + t, y + DOOR_M / 2, value=False)

    def room(
        self, x0: float, y0: float, x1: float, y1: float, doors: dict[str, Sequence[float]]
    ) -> None:
        """Four walls on the rectangle's edges; `doors` maps a side (n/s/e/w) to door centres."""
        t = INNER_WALL_M / 2
        self.hwall(y0, x0 - t, x1 + t, doors.get("s", ()))
        self.hwall(y1, x0 - t, x1 + t, doors.get("n", ()))
        self.vwall(x0, y0 - t, y1 + t, doors.get("w", ()))
        self.vwall(x1, y0 - t, y1 + t, doors.get("e", ()))

    def u_trap(
        self,
        cx: float,
        cy: float,
        width: float,
        depth: float,
        opening: str,
        standoff: float = 4.0,
    ) -> tuple[Point, Point]:
        """A U-shaped trap around the inner area centred on (cx, cy), open towards `opening`.

        The inner area is `width` across the opening and `depth` deep. Returns a start
        `standoff` metres in front of the opening and a goal `standoff` behind the back wall:
        their straight line runs into the trap (a local minimum for a greedy robot).
        """
        dx, dy = _DIRECTIONS[opening]
        t, hw, hd = INNER_WALL_M, width / 2, depth / 2

        def part(a0: float, a1: float, b0: float, b1: float) -> None:
            """Rectangle spanning [a0, a1] along the opening direction and [b0, b1] across."""
            if dx:
                self.box(cx + dx * a0, cy + b0, cx + dx * a1, cy + b1)
            else:
                self.box(cx + b0, cy + dy * a0, cx + b1, cy + dy * a1)

        part(-hd - t, -hd, -hw - t, hw + t)  # back wall
        part(-hd - t, hd, -hw - t, -hw)  # the two arms
        part(-hd - t, hd, hw, hw + t)
        out, back = hd + standoff, hd + t + standoff
        start = (round(cx + dx * out, 6), round(cy + dy * out, 6))
        goal = (round(cx - dx * back, 6), round(cy - dy * back, 6))
        return start, goal

    def scatter(
        self,
        rng: np.random.Generator,
        n: int,
        sizes: tuple[float, float] = (0.5, 1.5),
        gap: float = GAP_M,
        avoid: Iterable[Point] = (),
    ) -> None:
        """`n` random boxes (sides in `sizes` metres), each `gap` from every obstacle and point.

        `avoid` lists points (e.g. fixed starts and goals) that must stay `gap` clear as well.
        """
        h, w = self.occ.shape
        g = _cells(gap, self.res)
        lo, hi = _cells(sizes[0], self.res), _cells(sizes[1], self.res)
        keep = [(_cells(y, self.res), _cells(x, self.res)) for x, y in avoid]
        for k in range(n):
            for _ in range(MAX_TRIES):
                bh, bw = (int(s) for s in rng.integers(lo, hi + 1, size=2))
                i0 = int(rng.integers(g, h - g - bh + 1))
                j0 = int(rng.integers(g, w - g - bw + 1))
                i1, j1 = i0 + bh, j0 + bw
                if self.occ[i0 - g : i1 + g, j0 - g : j1 + g].any():
                    continue
                if any(i0 - g <= i < i1 + g and j0 - g <= j < j1 + g for i, j in keep):
                    continue
                self.occ[i0:i1, j0:j1] = True
                break
            else:
                raise RuntimeError(f"could not place box {k + 1} of {n} after {MAX_TRIES} tries")

    def to_map(self, name: str) -> Map:
        """The finished drawing as a Map; raises unless it passes `check_connected`."""
        m = map_from_array(self.occ.copy(), self.res, (0.0, 0.0), name=name)
        check_connected(m)
        return m


@functools.lru_cache(maxsize=2)
def _clearance(m: Map) -> np.ndarray:
    """`square_clearance` of a map, remembered for the last few maps (they are immutable)."""
    return square_clearance(m)


def check_connected(m: Map, radii: Sequence[float] = RADII) -> None:
    """Raise ValueError unless the free space is one connected region for each disc radius."""
    sc = _clearance(m)
    for radius in radii:
        count = ndimage.label(sc > radius)[1]
        if count != 1:
            raise ValueError(f"{m.name}: {count} free regions for radius {radius} m, expected 1")


def _boxes(lay: Layout, rng: np.random.Generator) -> None:
    """Clutter: one box per 16 m^2."""
    h, w = lay.occ.shape
    lay.scatter(rng, int(h * w * lay.res**2 / 16), sizes=(0.5, 2.0))


def _rooms(lay: Layout, rng: np.random.Generator) -> None:
    """A grid of about 6 m rooms joined by doors along a random spanning tree (plus extras)."""
    height, width = (s * lay.res for s in lay.occ.shape)
    nx, ny = max(1, round(width / 6)), max(1, round(height / 6))
    xs, ys = np.linspace(0, width, nx + 1), np.linspace(0, height, ny + 1)
    # Walls between neighbouring rooms: (room a, room b); rooms are numbered r * nx + c.
    walls = [(r * nx + c, r * nx + c + 1) for r in range(ny) for c in range(nx - 1)]
    walls += [(r * nx + c, (r + 1) * nx + c) for r in range(ny - 1) for c in range(nx)]
    order = rng.permutation(len(walls))
    parent = list(range(nx * ny))

    def root(a: int) -> int:
        while parent[a] != a:
            a = parent[a]
        return a

    for k in order:  # random Kruskal: every room reachable, plus a few loops
        a, b = walls[k]
        joined = root(a) != root(b)
        if joined:
            parent[root(a)] = root(b)
        door = joined or rng.random() < 0.3
        r, c = divmod(a, nx)
        t = INNER_WALL_M / 2
        if b == a + 1:  # vertical wall at xs[c + 1]
            y0, y1 = ys[r], ys[r + 1]
            pos = [round(float(rng.uniform(y0 + 1.0, y1 - 1.0)), 2)] if door else []
            lay.vwall(float(xs[c + 1]), float(y0 - t), float(y1 + t), doors=pos)
        else:  # horizontal wall at ys[r + 1]
            x0, x1 = xs[c], xs[c + 1]
            pos = [round(float(rng.uniform(x0 + 1.0, x1 - 1.0)), 2)] if door else []
            lay.hwall(float(ys[r + 1]), float(x0 - t), float(x1 + t), doors=pos)
    h, w = lay.occ.shape
    lay.scatter(rng, int(h * w * lay.res**2 / 30), sizes=(0.4, 1.2))


def _traps(lay: Layout, rng: np.random.Generator) -> None:
    """U-traps (one per 80 m^2, random size and opening), then light clutter."""
    h, w = lay.occ.shape
    area = h * w * lay.res**2
    g = _cells(1.5, lay.res)
    for _ in range(int(area / 80)):
        for _ in range(MAX_TRIES):
            width, depth = (round(float(v), 1) for v in rng.uniform(2.0, 4.5, size=2))
            opening = "nsew"[int(rng.integers(4))]
            cx = round(float(rng.uniform(0, w * lay.res)), 1)
            cy = round(float(rng.uniform(0, h * lay.res)), 1)
            across, along = width / 2 + INNER_WALL_M, depth / 2 + INNER_WALL_M
            hx, hy = (along, across) if opening in "ew" else (across, along)
            i0, i1 = _cells(cy - hy, lay.res) - g, _cells(cy + hy, lay.res) + g
            j0, j1 = _cells(cx - hx, lay.res) - g, _cells(cx + hx, lay.res) + g
            if i0 >= 0 and j0 >= 0 and i1 <= h and j1 <= w and not lay.occ[i0:i1, j0:j1].any():
                lay.u_trap(cx, cy, width, depth, opening)
                break
        else:
            raise RuntimeError(f"could not place a trap after {MAX_TRIES} tries")
    lay.scatter(rng, int(area / 40), sizes=(0.5, 1.5))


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


PROCEDURAL_KINDS: dict[str, Callable[[Layout, np.random.Generator], None]] = {
    "boxes": _boxes,
    "rooms": _rooms,
    "traps": _traps,
    "office": _office,
}
"""Kinds of `procedural` map: cluttered hall, rooms and doors, U-traps with clutter, offices on a
corridor spine (the order fixes each kind's seed stream: new kinds go last)."""
