"""The held-out suite: generated maps unlike the training maps, with the artefacts of SLAM maps.

A policy that reaches its goals on the maps it trained on may still fail on a real robot's map:
other sizes and resolutions, ragged and broken walls, unknown patches, thin table legs. The suite
is a fixed list of maps (`SUITE`), each a layout of its own kind, size and resolution drawn from
its own seed, then roughened by `jaxnav.artefacts.slam_artefacts` (ragged and broken walls,
unknown blobs and border, tables on thin legs) with its free pockets filled.

Seeds come from their own stream (`[STREAM, index, seed]`), so no suite map repeats a bundled
map or a `procedural:` spec. Training maps of the same generators (`procedural:KIND:slam=1`,
KIND office / rooms / traps / boxes) draw other seeds: a policy trained on them has seen the
kind of map, never the map itself, so the suite then measures transfer within a family of
generated maps, not to another world. Every map is checked like the bundled ones: its free
space is one connected region for both robot radii. Load the suite anywhere maps are read with
the spec `heldout:all` (or `heldout:NAME,NAME`); `python -m jaxnav.experiments generalisation`
evaluates a run on it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from jaxnav.artefacts import fill_pockets, slam_artefacts, slam_map
from jaxnav.layout import PROCEDURAL_KINDS, Layout
from jaxnav.maps import Map

__all__ = ["NAMES", "SUITE", "SuiteMap", "fill_pockets", "slam_artefacts", "suite_maps"]

STREAM = 0x5EED_0FF
"""First entry of every suite map's seed sequence: a stream of its own."""
PREFIX = "heldout:"
"""Spec prefix of suite maps in `--maps` / `--map` lists (`heldout:all`, `heldout:NAME,...`)."""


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


LAYOUTS = {
    "office": PROCEDURAL_KINDS["office"],
    "rooms": PROCEDURAL_KINDS["rooms"],
    "traps": PROCEDURAL_KINDS["traps"],
    "hall": PROCEDURAL_KINDS["boxes"],
}
"""Layouts of the suite's kinds: the procedural offices, rooms, traps and boxes (as a hall)."""


def suite_map(spec: SuiteMap) -> Map:
    """The suite map `spec` (the same every time); raises unless its free space is one region
    for both robot radii."""
    index = NAMES.index(spec.name) if spec.name in NAMES else len(NAMES)
    rng = np.random.default_rng([STREAM, index, spec.seed])
    lay = Layout(spec.size_m[0], spec.size_m[1], spec.resolution)
    LAYOUTS[spec.kind](lay, rng)
    return slam_map(lay.occ, spec.resolution, rng, spec.tables, spec.blobs, spec.name)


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
    """The maps of a `heldout:all` or `heldout:NAME[,NAME]...` spec; a NAME may leave out the
    suite's `heldout_` prefix (`heldout:lab_20m` is `heldout_lab_20m`)."""
    rest = spec[len(PREFIX) :]
    if rest in ("", "all"):
        return suite_maps()
    names = [n.strip() for n in rest.split(",") if n.strip()]
    return suite_maps([f"heldout_{n}" if f"heldout_{n}" in NAMES else n for n in names])
