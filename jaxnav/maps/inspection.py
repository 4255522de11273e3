"""What a map file holds and how it was read: `inspect_map` (a `MapReport`), `format_report`
and `write_inspection_preview`; `python -m jaxnav.maps inspect` prints and draws them.

The report gives the size in cells and metres, the resolution and origin, the free area, the
number of connected free regions for a disc robot (the default radius unless told), and how the
pixels were read: mode, negate, thresholds, and how many cells were unknown and what they became
(see `jaxnav.maps` for the rules and the `unknown_as_obstacle` option).
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from PIL import Image

from jaxnav.config import EnvConfig
from jaxnav.mapgen import split_map_spec
from jaxnav.maps import (
    PIXEL_UNKNOWN,
    UNKNOWN_KEY,
    Map,
    MapReading,
    MapWarning,
    free_regions,
    read_map,
)

PREVIEW_PX = 800  # longest side of a preview in pixels (at most)
PREVIEW_CLASSES = (  # (code, RGB, colour, meaning); a preview pixel covering several cells shows
    # the highest code among them, so walls stay visible when a big map is shrunk
    (0, (255, 255, 255), "white", "free, in the largest region the robot fits in"),
    (1, (225, 225, 225), "light grey", "free, too near an obstacle for the robot's centre"),
    (2, (150, 190, 255), "blue", "free, in a smaller region"),
    (3, (255, 160, 40), "orange", "unknown, read as free"),
    (4, (150, 150, 150), "grey", "unknown, read as an obstacle"),
    (5, (40, 40, 40), "black", "obstacle"),
)


@dataclass(frozen=True)
class MapReport:
    """What `inspect_map` found: size, resolution, origin, free space, regions and the reading."""

    path: str
    """The YAML read."""
    name: str
    """The map's name (the file stem)."""
    shape: tuple[int, int]
    """(H, W) in cells."""
    size_m: tuple[float, float]
    """(width, height) in metres."""
    resolution: float
    """Metres per cell."""
    origin: tuple[float, float]
    """World (x, y) in metres of the lower-left corner."""
    free_cells: int
    """Cells read as free."""
    free_area_m2: float
    """Their area in square metres."""
    free_percent: float
    """Free cells as a percentage of all cells."""
    radius: float
    """Robot radius in metres the regions are counted for."""
    regions: int
    """Connected free regions a disc of `radius` fits in (4-connected cells whose centre clears
    every obstacle and the map's edge by more than the radius, as the spawn sampler uses)."""
    region_areas_m2: tuple[float, ...]
    """Area of each region, largest first."""
    reading: MapReading
    """How the pixels were read (mode, negate, thresholds, unknown cells)."""
    labels: np.ndarray | None = field(default=None, repr=False, compare=False)
    """[H, W] int32 region labels 1..regions (0: the robot does not fit), rows as `Map.occupied`."""


def inspect_map(
    spec: str | Path,
    radius: float = EnvConfig().radius,
    unknown_as_obstacle: bool | None = None,
) -> tuple[MapReport, Map]:
    """Read the map `spec` names (a YAML path or a bundled name, optionally with a
    `:unknown=obstacle|thresholds` suffix as `jaxnav.mapgen.load_maps` takes) and report on it.

    `unknown_as_obstacle` overrides the suffix and the YAML key when not None. Returns the report
    and the loaded Map. The `MapWarning` of unknown cells read as free is not raised here: the
    report says it. Raises MapError naming the file and field at fault.
    """
    path, options = split_map_spec(spec)
    if unknown_as_obstacle is None and "unknown" in options:
        unknown_as_obstacle = options["unknown"] == "obstacle"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", MapWarning)
        m, reading = read_map(path, unknown_as_obstacle)
    labels = free_regions(m, radius)
    counts = np.bincount(labels.ravel())[1:]
    cell_area = m.resolution**2
    report = MapReport(
        path=str(m.source),
        name=m.name,
        shape=m.shape,
        size_m=m.size_m,
        resolution=m.resolution,
        origin=m.origin,
        free_cells=reading.free_cells,
        free_area_m2=reading.free_cells * cell_area,
        free_percent=100.0 * reading.free_cells / reading.cells,
        radius=float(radius),
        regions=int(counts.size),
        region_areas_m2=tuple(float(c * cell_area) for c in sorted(counts, reverse=True)),
        reading=reading,
        labels=labels,
    )
    return report, m


def format_report(report: MapReport) -> str:
    """The report as aligned text lines, one topic per line."""
    r = report.reading
    h, w = report.shape
    width, height = report.size_m
    ox, oy = report.origin
    regions = f"{report.regions} connected free region{'s' * (report.regions != 1)}"
    if report.regions > 1:
        shown = ", ".join(f"{a:.1f}" for a in report.region_areas_m2[:5])
        more = ", ..." if report.regions > 5 else ""
        regions += f" ({shown}{more} m^2)"
    regions += f" for a robot of radius {report.radius} m"
    negate = f"negate {int(r.negate)}" + (" (ignored in raw mode)" if r.mode == "raw" else "")
    if r.mode == "raw":
        rule = f"free below {100 * r.free_thresh:g} of 0..100, unknown above 100"
    elif r.mode == "scale":
        rule = f"free below p {r.free_thresh}, occupied above p {r.occupied_thresh} (between: "
        rule += "partly occupied, read as obstacles), unknown where not fully opaque"
    else:
        rule = f"free below p {r.free_thresh}, occupied above p {r.occupied_thresh}"
        rule += ", unknown between"
    origin = {"argument": "asked for", "yaml": f"the YAML's {UNKNOWN_KEY}", "default": "default"}
    option = f"{UNKNOWN_KEY} {'on' if r.unknown_as_obstacle else 'off'}"
    option += f" ({origin[r.unknown_as_obstacle_from]})"
    unknown = f"{r.unknown_cells:,} cells"
    if r.unknown_grey_cells:
        unknown += f" ({r.unknown_grey_cells:,} of the grey {PIXEL_UNKNOWN})"
    if r.unknown_cells:
        unknown += f": {r.unknown_obstacle_cells:,} read as obstacles, "
        unknown += f"{r.unknown_free_cells:,} as free"
    unknown += f"; {option}"
    rows = [
        ("map", f"{report.path} ({report.name})"),
        ("size", f"{w} x {h} cells (W x H), {width:g} x {height:g} m"),
        ("resolution", f"{report.resolution:g} m per cell"),
        ("origin", f"({ox:g}, {oy:g}) m, the lower-left corner"),
        ("free", f"{report.free_area_m2:,.2f} m^2, {report.free_percent:.1f} % of the cells"),
        ("regions", regions),
        ("read as", f"{r.mode} mode, {negate}; {rule} (image {r.image})"),
        ("unknown", unknown),
    ]
    if r.unknown_free_cells:
        rows.append(
            (
                "warning",
                f"free_thresh {r.free_thresh} is above p = {r.unknown_free_p:.4f} of those unknown "
                f"cells, so they read as free; '{report.path}:unknown=obstacle' or "
                f"`{UNKNOWN_KEY}: true` in the YAML reads them as obstacles",
            )
        )
    return "\n".join(f"{k:<11} {v}" for k, v in rows)


def preview_codes(report: MapReport, m: Map) -> np.ndarray:
    """[H, W] uint8 class codes of `PREVIEW_CLASSES`, rows as `Map.occupied` (row 0 = lowest y)."""
    occupied = np.asarray(m.occupied, bool)
    unknown = report.reading.unknown
    unknown = np.zeros_like(occupied) if unknown is None else unknown
    labels = report.labels if report.labels is not None else free_regions(m, report.radius)
    codes = np.where(occupied, 5, 1).astype(np.uint8)
    if labels.max():
        largest = int(np.argmax(np.bincount(labels.ravel())[1:])) + 1
        codes[(labels > 0) & (labels != largest)] = 2
        codes[labels == largest] = 0
    codes[unknown & occupied] = 4
    codes[unknown & ~occupied] = 3
    return codes


def write_inspection_preview(report: MapReport, m: Map, path: str | Path) -> Path:
    """A PNG of the map coloured by `PREVIEW_CLASSES` (top of the image = largest y), at most
    `PREVIEW_PX` pixels on its longer side (small maps are enlarged); returns the path."""
    codes = preview_codes(report, m)[::-1]
    f = max(1, math.ceil(max(codes.shape) / PREVIEW_PX))  # cells per pixel: the highest code
    h, w = codes.shape[0] // f, codes.shape[1] // f
    if f > 1:
        codes = codes[: h * f, : w * f].reshape(h, f, w, f).max(axis=(1, 3))
    up = max(1, PREVIEW_PX // max(codes.shape))
    codes = codes.repeat(up, axis=0).repeat(up, axis=1)
    img = Image.frombytes("P", codes.shape[::-1], np.ascontiguousarray(codes).tobytes())
    img.putpalette([v for _, rgb, _, _ in PREVIEW_CLASSES for v in rgb])
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    img.save(path, format="PNG", optimize=True)
    return path
