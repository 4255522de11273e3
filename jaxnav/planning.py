"""A global planner for goals beyond doors: shortest paths on the map, waypoints along them.

A reactive (or short-memory) policy heads for its goal; where the goal lies behind a wall or
one or two rooms away it loops and times out (docs/results.md, section 10). Robots deploy such
policies under a global planner, and this module is that planner for jaxnav's maps:

- `path_distance(map_, goal, radius_m)`: the length in metres of the shortest 8-connected path
  from every cell to the goal through cells the robot's disc fits in (inf where none), with
  cells nearer the walls than `radius_m + CLEARANCE_MARGIN_M` made dearer so that paths keep off
  the walls where there is room;
- `WaypointTable`: for every cell, the cell `lookahead_m` of path ahead of it (the goal's own
  cell within that distance), or nearer where the robot could not drive to that one in a
  straight line without cutting a corner, built once per goal by pointer doubling and a
  bisection, so that the waypoint of a pose is one table lookup (in NumPy on a robot, or
  inside a jitted rollout).

The policy then gets the waypoint as its goal (`eval.py --guide-lookahead M`, or
`jaxnav.deploy.Controller.command(..., goal, waypoint=...)` on a robot) while success is
judged at the real goal. NumPy
and SciPy only: it runs where JAX does not.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from jaxnav.maps import Map

CLEARANCE_MARGIN_M = 0.3
"""Clearance beyond the robot's radius (metres) under which a cell's path cost rises."""
WALL_COST = 4.0
"""Extra cost per metre of a cell that only just fits the robot (its metre costs 1 + WALL_COST),
falling linearly to 0 at `CLEARANCE_MARGIN_M` beyond the radius: a path near the walls counts
up to five times its length, so paths keep off the walls where there is room."""

SIGHT_MARGIN_M = 0.05
"""Clearance beyond the robot's radius (metres) that a straight run to a waypoint keeps."""
_SIGHT_BLOCK = 16384
"""Cells whose line of sight is searched together (bounds the memory of the search)."""

_STEPS = ((0, 1, 1.0), (1, 0, 1.0), (1, 1, math.sqrt(2.0)), (1, -1, math.sqrt(2.0)))
"""(row, column, length in cells) of the grid's edges, each taken in both directions."""


def clearance_m(map_: Map) -> np.ndarray:
    """[H, W] float32 metres from each cell's centre to the nearest occupied cell's edge (0 in
    occupied cells); the map's border counts as occupied."""
    free = np.pad(~np.asarray(map_.occupied, bool), 1, constant_values=False)
    edt = ndimage.distance_transform_edt(free)[1:-1, 1:-1]
    return np.maximum(edt - 0.5, 0.0).astype(np.float32) * np.float32(map_.resolution)


def cell_of(map_: Map, xy) -> tuple[np.ndarray, np.ndarray]:
    """(row, column) int arrays of world points `xy` [..., 2] metres, clipped into the grid."""
    xy = np.asarray(xy, np.float64)
    h, w = map_.shape
    col = np.floor((xy[..., 0] - map_.origin[0]) / map_.resolution).astype(np.int64)
    row = np.floor((xy[..., 1] - map_.origin[1]) / map_.resolution).astype(np.int64)
    return np.clip(row, 0, h - 1), np.clip(col, 0, w - 1)


def path_distance(map_: Map, goal, radius_m: float) -> np.ndarray:
    """[H, W] float32: the cost-weighted shortest path length (metres) from each cell to the
    cell of `goal` (x, y) through cells whose clearance exceeds `radius_m`; inf where there is
    no such path. A diagonal step needs both cells beside it passable (no corner cutting). The
    goal's cell counts as passable even where the disc does not fit there."""
    if not radius_m >= 0:
        raise ValueError(f"radius_m must be >= 0, got {radius_m}")
    h, w = map_.shape
    clear = clearance_m(map_)
    passable = clear > radius_m
    goal_row, goal_col = cell_of(map_, goal)
    passable[goal_row, goal_col] = True
    short = np.clip(1.0 - (clear - radius_m) / CLEARANCE_MARGIN_M, 0.0, 1.0)
    cost = 1.0 + WALL_COST * short  # per metre, in each cell
    index = np.arange(h * w).reshape(h, w)
    rows, cols, weights = [], [], []
    for dr, dc, length in _STEPS:
        r0, r1 = max(0, -dr), h - max(0, dr)
        c0, c1 = max(0, -dc), w - max(0, dc)
        a = (slice(r0, r1), slice(c0, c1))
        b = (slice(r0 + dr, r1 + dr), slice(c0 + dc, c1 + dc))
        ok = passable[a] & passable[b]
        if dr and dc:  # both orthogonal neighbours on the way must be passable too
            ok &= passable[r0 + dr : r1 + dr, c0:c1] & passable[r0:r1, c0 + dc : c1 + dc]
        weight = 0.5 * (cost[a] + cost[b]) * length * map_.resolution
        rows.append(index[a][ok])
        cols.append(index[b][ok])
        weights.append(weight[ok])
    graph = sparse.csr_matrix(
        (np.concatenate(weights), (np.concatenate(rows), np.concatenate(cols))), shape=(h * w,) * 2
    )
    dist = csgraph.dijkstra(graph, directed=False, indices=int(index[goal_row, goal_col]))
    return dist.reshape(h, w).astype(np.float32)


@dataclass(frozen=True)
class WaypointTable:
    """Where a robot on each cell of one map should head for one goal.

    `table[r, c]` is the flat index (row * W + column) of the cell `lookahead_m` of path ahead of
    cell (r, c) towards the goal (path length weighted by `path_distance`'s wall cost, so the
    waypoint comes nearer where the path runs close to walls), the goal's own cell when the goal
    is nearer; a cell without a path takes the entry of the nearest cell with one.
    """

    table: np.ndarray  # [H, W] int32 flat cell index
    goal: tuple[float, float]  # (x, y) metres, the real goal
    resolution: float  # metres per cell, the map's
    origin: tuple[float, float]  # world (x, y) metres of cell [0, 0]'s lower-left corner
    lookahead_m: float  # metres of path between a cell and its waypoint

    @classmethod
    def build(
        cls, map_: Map, goal, radius_m: float, lookahead_m: float, in_sight: bool = True
    ) -> WaypointTable:
        """The table of `map_` for `goal` (x, y) metres and a robot of `radius_m` metres. With
        `in_sight`, a waypoint is also no farther along the path than the robot's disc can
        drive to in a straight line (every cell on the segment has clearance over `radius_m`
        plus `SIGHT_MARGIN_M`; one step always counts), so a straight run to it does not cut
        the corner of a door post."""
        if not lookahead_m > 0:
            raise ValueError(f"lookahead_m must be > 0, got {lookahead_m}")
        dist = path_distance(map_, goal, radius_m).ravel()
        h, w = map_.shape
        goal_cell = int(np.ravel_multi_index(cell_of(map_, goal), (h, w)))
        ahead = _next_cells(dist.reshape(h, w), goal_cell)
        # Pointer doubling: jumps[k] = 2**k steps ahead. A step lowers the path distance by at
        # least one cell's length, so 2**K >= lookahead / resolution steps suffice.
        levels = max(1, math.ceil(math.log2(lookahead_m / map_.resolution + 1)) + 1)
        jumps = [ahead]
        for _ in range(levels - 1):
            jumps.append(jumps[-1][jumps[-1]])
        cur = np.arange(h * w)
        steps = np.zeros(h * w, np.int64)
        with np.errstate(invalid="ignore"):  # inf - inf where no path: those cells stay put
            for k in reversed(range(levels)):  # the farthest cell on the path within lookahead_m
                cand = jumps[k][cur]
                ok = dist - dist[cand] <= lookahead_m
                cur = np.where(ok, cand, cur)
                steps += np.where(ok, 2**k, 0)
        reachable = np.isfinite(dist)
        if in_sight:
            open_ = clearance_m(map_).ravel() > radius_m + SIGHT_MARGIN_M
            cells = np.nonzero(reachable & (steps > 1))[0]
            for lo in range(0, len(cells), _SIGHT_BLOCK):
                block = cells[lo : lo + _SIGHT_BLOCK]
                cur[block] = _in_sight(block, steps[block], jumps, open_, (h, w))
        _, (near_row, near_col) = ndimage.distance_transform_edt(
            ~reachable.reshape(h, w), return_indices=True
        )
        table = cur.reshape(h, w)[near_row, near_col].astype(np.int32)
        goal_xy = tuple(float(v) for v in np.asarray(goal, np.float64).reshape(2))
        return cls(table, goal_xy, float(map_.resolution), tuple(map_.origin), float(lookahead_m))

    def waypoint(self, xy) -> np.ndarray:
        """[..., 2] metres: the goal to give the policy at world points `xy` [..., 2]: the centre
        of the waypoint cell, the real goal where that is the goal's cell."""
        xy = np.asarray(xy, np.float64)
        return waypoints_from(self.table, self.origin, self.resolution, self.goal, xy, np)


def waypoints_from(table, origin, resolution, goal, xy, xp, which=None):
    """The lookup of `WaypointTable.waypoint` in the array module `xp` (NumPy, or `jax.numpy`
    inside a jitted rollout): `table` [H, W] and points `xy` [..., 2] metres with their `goal`
    [..., 2]; or tables [U, H, W] with `which` [...] int, each point's table."""
    h, w = table.shape[-2:]
    origin = xp.asarray(origin, xy.dtype)
    cell = xp.floor((xy - origin) / resolution).astype(xp.int32)
    col = xp.clip(cell[..., 0], 0, w - 1)
    row = xp.clip(cell[..., 1], 0, h - 1)
    target = table[row, col] if which is None else table[which, row, col]
    goal = xp.broadcast_to(xp.asarray(goal, xy.dtype), xy.shape)
    centre = origin + (xp.stack([target % w, target // w], axis=-1).astype(xy.dtype) + 0.5) * (
        resolution
    )
    goal_cell = xp.floor((goal - origin) / resolution).astype(xp.int32)
    at_goal = target == goal_cell[..., 1] * w + goal_cell[..., 0]
    return xp.where(at_goal[..., None], goal, centre)


def _in_sight(cells, steps, jumps, open_, shape) -> np.ndarray:
    """For flat `cells` [N] with `steps` [N] (> 1) path steps to their farthest waypoint: the
    farthest cell along each path within those steps whose straight segment from the cell
    crosses only `open_` [H * W] cells, by bisection over the steps (taking the cells in
    sight as a prefix of the path); at least one step."""
    w = shape[1]

    def along(at, n):  # the cells n steps along the paths from `at`
        for k, jump in enumerate(jumps):
            at = np.where((n >> k) & 1, jump[at], at)
        return at

    def seen(at, target):  # whether the segments at -> target cross open cells only
        samples = 2 * int(steps.max()) + 2  # two points per cell or more: the margin covers
        # what lies between them
        t = (np.arange(1, samples + 1) / samples).astype(np.float32)
        r0, c0 = (at // w).astype(np.float32), (at % w).astype(np.float32)
        r1, c1 = (target // w).astype(np.float32), (target % w).astype(np.float32)
        rows = np.rint(r0[:, None] + (r1 - r0)[:, None] * t).astype(np.int64)
        cols = np.rint(c0[:, None] + (c1 - c0)[:, None] * t).astype(np.int64)
        return open_[rows * w + cols].all(axis=1)

    low, high = np.ones_like(steps), steps.copy()
    far = seen(cells, along(cells, high))
    low[far] = high[far]
    high[~far] -= 1
    todo = np.nonzero(low < high)[0]
    while len(todo):  # only the cells still undecided
        mid = (low[todo] + high[todo] + 1) // 2
        ok = seen(cells[todo], along(cells[todo], mid))
        low[todo] = np.where(ok, mid, low[todo])
        high[todo] = np.where(ok, high[todo], mid - 1)
        todo = todo[low[todo] < high[todo]]
    return along(cells, low)


def _next_cells(dist: np.ndarray, goal_cell: int) -> np.ndarray:
    """[H * W] int64: each cell's neighbour (of 8) with the smallest path distance where that is
    smaller than its own, else the cell itself (the goal, and cells without a path)."""
    h, w = dist.shape
    padded = np.pad(dist, 1, constant_values=np.inf)
    best = dist.copy()
    index = np.arange(h * w).reshape(h, w)
    nxt = index.copy()
    for dr in (-1, 0, 1):
        for dc in (-1, 0, 1):
            if dr == 0 and dc == 0:
                continue
            near = padded[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w]
            lower = near < best
            best = np.where(lower, near, best)
            nxt = np.where(lower, index + dr * w + dc, nxt)
    nxt = nxt.ravel()
    nxt[goal_cell] = goal_cell
    return nxt
