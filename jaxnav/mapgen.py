"""Deterministic procedural maps and the script that regenerates `maps/`.

Run `python -m jaxnav.mapgen` (optionally `--out DIR`); the output is byte-identical every run.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from jaxnav.maps import Map, map_from_array, save_map

MAPS_DIR = Path(__file__).resolve().parent.parent / "maps"
WALL_M = 0.1  # outer wall thickness in metres (at least one cell)
GAP_M = 1.0  # minimum free gap between two boxes, and between a box and the wall
MAX_TRIES = 1000  # rejection-sampling attempts per box

Box = tuple[int, int, int, int]  # (i0, j0, i1, j1) cell rectangle, half-open


def _cells(metres: float, resolution: float) -> int:
    """Whole number of cells closest to `metres`."""
    return int(round(metres / resolution))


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


def train_small(seed: int = 0) -> Map:
    """12 x 12 m training room at 0.05 m with six boxes (SPEC section 9)."""
    return room_with_boxes(12.0, 12.0, 6, seed, name="train_small")


GENERATORS = {"train_small": train_small}


def write_maps(out_dir: str | Path = MAPS_DIR) -> list[Path]:
    """Write every generated map as YAML + PGM into `out_dir`; returns the YAML paths."""
    out_dir = Path(out_dir)
    return [save_map(make(), out_dir / f"{stem}.yaml") for stem, make in GENERATORS.items()]


def main(argv: Sequence[str] | None = None) -> None:
    """Regenerate the procedural maps (byte-identical on every run)."""
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--out", type=Path, default=MAPS_DIR, help="output folder (default: maps/)")
    args = parser.parse_args(argv)
    for path in write_maps(args.out):
        print(path)


if __name__ == "__main__":
    main()
