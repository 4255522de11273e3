"""The committed maps of docs/paper.md §9, their evaluation pairs, and the procedural generator.

Reachability is checked independently of `jaxnav.mapgen`: a BFS over the cells whose centre is
far enough from every occupied cell that a disc of the robot's radius can move continuously
between neighbouring centres (a conservative dilation), and an exact point-to-square clearance.
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np
import pytest
from scipy import ndimage, sparse
from scipy.sparse import csgraph

from jaxnav import evaluation, mapgen
from jaxnav.config import FIDELITIES, EnvConfig
from jaxnav.maps import free_regions, load_map, load_pairs, map_from_array

REPO = Path(__file__).resolve().parent.parent
MAPS = REPO / "maps"
PAPER_SIZES = {  # docs/paper.md §9: (width, height) in metres
    "train_small": (12.0, 12.0),
    "train_medium": (20.0, 20.0),
    "train_large": (40.0, 40.0),
    "test_1": (40.0, 40.0),
    "test_2": (40.0, 40.0),
    "test_3": (60.0, 60.0),
    "sim2sim_1": (40.0, 30.0),
    "sim2sim_2": (40.0, 30.0),
}
PAIR_MAPS = ("test_1", "test_2", "test_3", "sim2sim_1", "sim2sim_2")
RADII = (EnvConfig().radius, FIDELITIES["realistic"]["radius"])  # default, realistic (§2, §9)
MARGIN = EnvConfig().spawn_margin
TRAIN_SMALL_SHA256 = {  # the bytes train_small had before the other maps were added
    "train_small.pgm": "c178368f43ac47cbcc9e7621fd7fddd47b1eafd38332a967a640279758d83328",
    "train_small.yaml": "551526585e6868134b440e8c84360d30cabe928999401036d4f02f2244b90334",
}


# --------------------------------------------------------------------------- independent checks


def robot_cells(occupied: np.ndarray, res: float, radius: float) -> np.ndarray:
    """[H, W] bool: cells whose centre, and the way to each neighbouring centre, a disc clears.

    Centre-to-centre distance minus half a cell diagonal bounds the distance to an occupied
    square; moving half a cell towards a neighbour loses at most another half cell.
    """
    free = np.pad(~occupied, 1, constant_values=False)  # outside the image is occupied
    dist = ndimage.distance_transform_edt(free, sampling=res)[1:-1, 1:-1]
    return dist - res * math.sqrt(0.5) - res / 2 > radius


def bfs_reached(ok: np.ndarray, start: tuple[int, int]) -> np.ndarray:
    """[H, W] bool: cells reached by a 4-connected breadth-first search from `start` in `ok`."""
    h, w = ok.shape
    idx = np.arange(h * w).reshape(h, w)
    right = ok[:, :-1] & ok[:, 1:]
    up = ok[:-1, :] & ok[1:, :]
    rows = np.concatenate([idx[:, :-1][right], idx[:-1, :][up]])
    cols = np.concatenate([idx[:, 1:][right], idx[1:, :][up]])
    graph = sparse.coo_matrix((np.ones(len(rows), np.int8), (rows, cols)), shape=(h * w,) * 2)
    order = csgraph.breadth_first_order(
        graph.tocsr(), idx[start], directed=False, return_predecessors=False
    )
    reached = np.zeros(h * w, bool)
    reached[order] = True
    return reached.reshape(h, w)


def point_clearance(occupied: np.ndarray, res: float, xy: np.ndarray, reach: float = 2.0) -> float:
    """Exact metres from `xy` to the nearest occupied closed cell square (up to `reach`)."""
    h, w = occupied.shape
    i0, i1 = max(0, int((xy[1] - reach) / res)), min(h, int((xy[1] + reach) / res) + 1)
    j0, j1 = max(0, int((xy[0] - reach) / res)), min(w, int((xy[0] + reach) / res) + 1)
    ii, jj = np.nonzero(occupied[i0:i1, j0:j1])
    if not len(ii):
        return reach
    x0, y0 = (jj + j0) * res, (ii + i0) * res
    dx = np.maximum.reduce([x0 - xy[0], np.zeros_like(x0), xy[0] - (x0 + res)])
    dy = np.maximum.reduce([y0 - xy[1], np.zeros_like(y0), xy[1] - (y0 + res)])
    return float(min(reach, np.hypot(dx, dy).min()))


def cell(xy: np.ndarray, res: float) -> tuple[int, int]:
    """(row, column) of the cell containing world point `xy` (origin (0, 0))."""
    return int(xy[1] // res), int(xy[0] // res)


def first_hit(occupied: np.ndarray, res: float, a: np.ndarray, b: np.ndarray) -> float | None:
    """Distance along the segment a -> b to its first occupied cell (None if it stays free)."""
    length = float(np.hypot(*(b - a)))
    s = np.arange(0.0, length, res / 4)
    pts = a + (b - a) * (s / length)[:, None]
    hit = occupied[(pts[:, 1] // res).astype(int), (pts[:, 0] // res).astype(int)]
    return float(s[np.argmax(hit)]) if hit.any() else None


def is_u_trap_ahead(occupied: np.ndarray, res: float, a: np.ndarray, b: np.ndarray) -> bool:
    """Whether the line a -> b runs into a pocket open towards `a`: just before the first hit,
    obstacles close in on both sides (within 4 m) as well as ahead."""
    s = first_hit(occupied, res, a, b)
    if s is None or s < 1.0:
        return False
    d = (b - a) / np.hypot(*(b - a))
    q = a + d * (s - 0.5)
    side = np.array([-d[1], d[0]])
    return all(first_hit(occupied, res, q, q + sgn * 4.0 * side) is not None for sgn in (1, -1))


def test_independent_checks_on_a_tiny_grid() -> None:
    occ = np.zeros((20, 30), bool)
    occ[:, 14:16] = True  # a wall splitting the grid
    ok = robot_cells(occ, 0.1, 0.2)
    assert not ok[:, 12:18].any() and ok[10, 5] and ok[10, 25]
    reached = bfs_reached(ok, (10, 5))
    assert reached[10, 5] and not reached[:, 15:].any()
    occ[8:12, 14:16] = False  # a 0.4 m gap: too narrow for a 0.2 m disc with the bound's slack
    assert not bfs_reached(robot_cells(occ, 0.1, 0.2), (10, 5))[10, 25]
    occ[4:16, 14:16] = False  # 1.2 m
    assert bfs_reached(robot_cells(occ, 0.1, 0.2), (10, 5))[10, 25]
    assert point_clearance(occ, 0.1, np.array([1.35, 0.25])) == pytest.approx(0.05)
    assert first_hit(occ, 0.1, np.array([0.5, 0.25]), np.array([2.5, 0.25])) == pytest.approx(
        0.9, abs=0.03
    )


# --------------------------------------------------------------------------- committed files


def test_fresh_generation_is_deterministic_and_matches_committed(tmp_path: Path) -> None:
    mapgen.main(["--out", str(tmp_path / "a"), "--previews"])
    mapgen.write_all(tmp_path / "b")
    names = sorted(p.name for p in (tmp_path / "a").iterdir() if p.is_file())
    expected = [f"{s}.{ext}" for s in PAPER_SIZES for ext in ("pgm", "yaml")]
    expected += [f"{s}.pairs.yaml" for s in PAIR_MAPS]
    assert names == sorted(expected)
    for name in names:
        fresh = (tmp_path / "a" / name).read_bytes()
        assert fresh == (tmp_path / "b" / name).read_bytes(), name
        assert fresh == (MAPS / name).read_bytes(), f"maps/{name} differs from a fresh generation"
    for name, digest in TRAIN_SMALL_SHA256.items():
        assert hashlib.sha256((MAPS / name).read_bytes()).hexdigest() == digest, name
    for stem in PAPER_SIZES:
        for folder in (tmp_path / "a" / "previews", MAPS / "previews"):
            png = folder / f"{stem}.png"
            assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and png.stat().st_size <= 100_000


@pytest.mark.parametrize("stem", list(PAPER_SIZES))
def test_map_size_resolution_and_one_free_region(stem: str) -> None:
    m = load_map(MAPS / f"{stem}.yaml")
    assert m.name == stem and m.resolution == 0.05 and m.origin == (0.0, 0.0)
    assert m.size_m == pytest.approx(PAPER_SIZES[stem])
    assert m.occupied[0].all() and m.occupied[-1].all()
    assert m.occupied[:, 0].all() and m.occupied[:, -1].all()
    ok = robot_cells(m.occupied, m.resolution, max(RADII))
    seed = np.unravel_index(np.argmax(ndimage.distance_transform_edt(ok)), ok.shape)
    reached = bfs_reached(ok, seed)
    assert reached.sum() == ok.sum()  # one free region
    assert ok.mean() > 0.5


@pytest.mark.parametrize("stem", PAIR_MAPS)
def test_committed_pairs_are_reachable(stem: str) -> None:
    m = load_map(MAPS / f"{stem}.yaml")
    pairs = load_pairs(MAPS / f"{stem}.pairs.yaml")
    assert pairs.shape == (15, 2, 2)
    res, occ = m.resolution, m.occupied
    for start, goal in pairs:
        assert np.hypot(*(goal - start)) >= 10.0  # long pairs (docs/paper.md §8 asks >= 1 m)
        for p in (start, goal):
            assert point_clearance(occ, res, p) >= max(RADII) + MARGIN, (stem, p)
    for radius in RADII:
        ok = robot_cells(occ, res, radius)
        reached = bfs_reached(ok, cell(pairs[0, 0], res))
        for start, goal in pairs:
            assert reached[cell(start, res)] and reached[cell(goal, res)], (stem, radius, start)
    assert len({tuple(p.ravel()) for p in pairs}) == 15


def test_test_3_has_u_trap_pairs() -> None:
    m = load_map(MAPS / "test_3.yaml")
    pairs = load_pairs(MAPS / "test_3.pairs.yaml")
    blocked = [first_hit(m.occupied, m.resolution, a, b) is not None for a, b in pairs]
    traps = [is_u_trap_ahead(m.occupied, m.resolution, a, b) for a, b in pairs]
    assert sum(traps) >= 5 and sum(blocked) >= sum(traps)
    # In an open field the same line would be free: it is the trap that blocks it.
    assert not is_u_trap_ahead(np.zeros_like(m.occupied), m.resolution, *pairs[0])


def test_default_pairs_loader_uses_committed_files() -> None:
    for stem in PAIR_MAPS:
        path = MAPS / f"{stem}.yaml"
        assert evaluation.pairs_path(path) == MAPS / f"{stem}.pairs.yaml"
        expected = load_pairs(MAPS / f"{stem}.pairs.yaml")
        # With a pairs file present, pairs_for never draws (so needs no env).
        for source in (path, str(path), load_map(path)):
            np.testing.assert_array_equal(evaluation.pairs_for(source, None, None, 0), expected)


# --------------------------------------------------------------------------- primitives and checks


def test_layout_primitives() -> None:
    lay = mapgen.Layout(10.0, 8.0)
    assert lay.occ.shape == (160, 200) and lay.occ[:2].all() and not lay.occ[2:-2, 2:-2].any()
    lay.hwall(4.0, 0.0, 10.0, doors=(5.0,))
    row = lay.occ[80]  # y = 4.0..4.05 lies inside the wall
    assert row[:88].all() and not row[88:112].any() and row[112:].all()  # 1.2 m door at x 5
    start, goal = lay.u_trap(5.0, 6.0, 3.0, 1.0, "s", standoff=0.5)
    assert start == (5.0, 5.0) and goal == pytest.approx((5.0, 7.2))
    assert first_hit(lay.occ, lay.res, np.array(start), np.array(goal)) is not None
    assert lay.to_map("ok").shape == (160, 200)  # the door joins both halves
    lay.box(4.0, 3.8, 6.0, 4.2)  # close the door
    with pytest.raises(ValueError, match="2 free regions"):
        lay.to_map("closed")


def test_check_pairs_rejects_bad_pairs() -> None:
    m = mapgen.Layout(12.0, 12.0).to_map("room")
    good = np.array([[[2.0, 2.0], [9.0, 9.0]]])
    mapgen.check_pairs(m, good)
    for bad, why in (
        ([[[0.3, 2.0], [9.0, 9.0]]], "clearance"),
        ([[[2.0, 2.0], [2.5, 2.0]]], "closer"),
        ([[[2.0, 2.0], [13.0, 9.0]]], "outside"),
    ):
        with pytest.raises(ValueError, match=why):
            mapgen.check_pairs(m, np.array(bad))
    lay = mapgen.Layout(12.0, 12.0)
    lay.vwall(6.0, 0.0, 12.0)
    split = map_from_array(lay.occ, lay.res, name="split")  # skips the check of `to_map`
    with pytest.raises(ValueError, match="not reachable"):
        mapgen.check_pairs(split, good)


# --------------------------------------------------------------------------- procedural maps


@pytest.mark.parametrize("kind", list(mapgen.PROCEDURAL_KINDS))
def test_procedural_is_deterministic_and_connected(kind: str) -> None:
    a, b = mapgen.procedural(kind, 4, 16.0, 12.0), mapgen.procedural(kind, 4, 16.0, 12.0)
    np.testing.assert_array_equal(a.occupied, b.occupied)
    assert a.name == f"{kind}_s4" and a.size_m == pytest.approx((16.0, 12.0))
    assert not np.array_equal(a.occupied, mapgen.procedural(kind, 5, 16.0, 12.0).occupied)
    inner = a.occupied[2:-2, 2:-2]
    assert 0.02 < inner.mean() < 0.4
    for radius in RADII:
        assert free_regions(a, radius).max() == 1


def test_parse_procedural() -> None:
    maps = mapgen.parse_procedural("procedural:rooms:seed=3:count=3:size=12")
    assert [m.name for m in maps] == ["rooms_s3", "rooms_s4", "rooms_s5"]
    assert all(m.size_m == pytest.approx((12.0, 12.0)) for m in maps)
    np.testing.assert_array_equal(maps[1].occupied, mapgen.procedural("rooms", 4, 12.0).occupied)
    (m,) = mapgen.parse_procedural("procedural:boxes:size=10x6:res=0.1")
    assert m.shape == (60, 100) and m.resolution == 0.1 and m.name == "boxes_s0"
    for bad in (
        "rooms",
        "procedural:caves",
        "procedural:rooms:seed",
        "procedural:rooms:colour=red",
        "procedural:rooms:count=two",
        "procedural:rooms:count=0",
        "procedural:rooms:size=1x2x3",
        "procedural:rooms:slam=yes",
    ):
        with pytest.raises(ValueError):
            mapgen.parse_procedural(bad)


@pytest.mark.parametrize("kind", list(mapgen.PROCEDURAL_KINDS))
def test_procedural_slam_maps_add_the_artefacts_to_the_same_drawing(kind: str) -> None:
    """`slam=1` roughens the plain drawing of that seed: an unknown band around it, more
    obstacle cells inside (blobs, bumps and legs outweigh the holes), still one free region."""
    plain = mapgen.procedural(kind, 4, 16.0, 12.0, 0.05)
    (rough,) = mapgen.parse_procedural("procedural:" + kind + ":seed=4:size=16x12:slam=1")
    again = mapgen.procedural(kind, 4, 16.0, 12.0, 0.05, slam=True)
    np.testing.assert_array_equal(rough.occupied, again.occupied)
    assert rough.name == f"{kind}_slam_s4" and rough.origin[0] < 0 and rough.origin[1] < 0
    band = round(-rough.origin[0] / 0.05)
    inner = rough.occupied[band:-band, band:-band]
    assert inner.shape == plain.occupied.shape and inner.sum() > plain.occupied.sum()
    assert rough.occupied[:band].all() and rough.occupied[:, -band:].all()
    for radius in RADII:
        assert free_regions(rough, radius).max() == 1
