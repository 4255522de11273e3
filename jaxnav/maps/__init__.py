"""Occupancy-grid maps on the host: the `Map` type, ROS map_server files, clearance and regions.

Loading follows ROS 2 nav2 `map_server` (`map_io.cpp`) pixel semantics, reduced to one bit per cell
because the simulator only asks "can the robot be here": a cell is free when it would be FREE for
map_server and occupied otherwise (OCCUPIED and UNKNOWN alike). Hence `occupied_thresh` is
validated but never changes which cells are free (it only tells UNKNOWN from OCCUPIED, which the
`inspect` report counts).

- shade = mean of the colour channels / maxval (grey images have one channel). In `trinary` mode an
  image with alpha averages the alpha in as a fourth channel, as nav2 does: (R + G + B + A) / 4.
- trinary / scale: p = 1 - shade (p = shade when `negate`); free iff p < free_thresh. In `scale`
  mode a pixel whose alpha is not fully opaque is unknown.
- raw: v = round(255 * shade) is the cell value itself (0..100 = occupancy percent, anything else
  unknown); free iff v < 100 * free_thresh. As in nav2, `negate` does not apply in raw mode.

Unknown cells: map_server's UNKNOWN (trinary: free_thresh <= p <= occupied_thresh; scale: alpha
not fully opaque; raw: values above 100), and any pixel of the grey `PIXEL_UNKNOWN` (205) that
map_saver (ROS 1 and nav2) writes for unknown cells (trinary and scale modes). Only that grey can
read as free: when free_thresh is above its p (1 - 205/255 = 0.196 without alpha; nav2's
map_saver writes free_thresh 0.25, so its own unknown cells load as free in nav2). Loading then
warns once (`MapWarning`) naming the file and the numbers. The option `unknown_as_obstacle` (the
YAML key `unknown_as_obstacle: true`, the argument of `load_map`, or the map spec suffix
`:unknown=obstacle` of `jaxnav.mapgen.load_maps`) makes every unknown cell an obstacle whatever
the thresholds say.

YAML: `image`, `resolution`, `origin`, `negate`, `occupied_thresh` and `free_thresh` are required
(as in nav2), `mode` defaults to trinary, `unknown_as_obstacle` (0, 1, true or false) is ours and
optional, other keys are ignored. Numbers may also be numeric strings (yaml-cpp reads `1e-3` as a
number, PyYAML as a string). PGM P5/P2 headers are parsed here (comments anywhere between tokens);
every other format goes through Pillow.

Where a map file is: `load_map` takes a path (relative paths are read from the working directory,
never from anywhere else) or the name of a bundled map (`bundled_map_names()`, e.g. `train_small`):
the maps of the repository's top-level `maps/` folder, which a wheel carries as `jaxnav/_maps`
(see `bundled_maps_dir`).
"""

from __future__ import annotations

import io
import math
import re
import warnings
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from PIL import Image
from scipy import ndimage

MODES = ("trinary", "scale", "raw")
REQUIRED_FIELDS = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
SAVE_OCCUPIED_THRESH = 0.65
SAVE_FREE_THRESH = 0.196
PIXEL_FREE = 254
PIXEL_OCCUPIED = 0
PIXEL_UNKNOWN = 205  # the grey ROS 1 and nav2 map_saver write for unknown cells
UNKNOWN_KEY = "unknown_as_obstacle"  # optional YAML key: every unknown cell is an obstacle
TOUCH_EPS = 1e-9  # metres: a disc whose distance equals its radius touches, so it does not fit


@dataclass(frozen=True, eq=False)
class Map:
    """One occupancy grid in world metres.

    `occupied[i, j]` covers x in [origin_x + j*res, origin_x + (j+1)*res] and
    y in [origin_y + i*res, origin_y + (i+1)*res]: row 0 is the *bottom* of the map (smallest y),
    i.e. the image flipped vertically. Unknown cells are stored as occupied.
    """

    occupied: np.ndarray  # [H, W] bool, True = obstacle or unknown; row 0 = lowest y
    resolution: float  # metres per cell
    origin: tuple[float, float]  # world (x, y) in metres of the lower-left corner of cell [0, 0]
    name: str = "map"  # file stem or a user-given name
    source: str | None = None  # path of the YAML it was loaded from, if any

    @property
    def shape(self) -> tuple[int, int]:
        """(H, W) in cells."""
        return tuple(self.occupied.shape)

    @property
    def size_m(self) -> tuple[float, float]:
        """(width, height) in metres."""
        h, w = self.occupied.shape
        return (w * self.resolution, h * self.resolution)


class MapWarning(UserWarning):
    """A map that loads but probably not as meant (e.g. unknown cells that read as free)."""


class MapError(ValueError):
    """Bad map or pairs input: names the file, the field and what was expected."""

    def __init__(self, path: Any, field: str, expected: str, got: Any = None) -> None:
        self.path = str(path)
        self.field = field
        self.expected = expected
        self.got = got
        message = f"{self.path}: field '{field}': expected {expected}"
        if got is not None:
            message += f", got {got}"
        super().__init__(message)

    def __reduce__(self):
        return (type(self), (self.path, self.field, self.expected, self.got))


# --------------------------------------------------------------------------- bundled maps

_PACKAGE_DIR = Path(__file__).resolve().parent.parent  # the `jaxnav` folder
_NAME = re.compile(r"[A-Za-z0-9_\-]+")  # a bundled map's name: a file stem, no folder or suffix


def bundled_maps_dir() -> Path:
    """The folder of the bundled maps (`bundled_map_names`).

    In an installed wheel it is the package's data folder `jaxnav/_maps` (setup.py maps the
    repository's `maps/` onto it); in a source checkout or an editable install it is the
    repository's `maps/` itself. Where neither exists (a broken install) this is the path
    `jaxnav/_maps` would have, and no names are bundled.
    """
    installed = _PACKAGE_DIR / "_maps"
    if installed.is_dir():
        return installed
    checkout = _PACKAGE_DIR.parent
    if (checkout / "maps").is_dir() and (checkout / "pyproject.toml").is_file():
        return checkout / "maps"
    return installed


def bundled_map_names() -> tuple[str, ...]:
    """Sorted stems of the bundled map YAMLs (`train_small`, ..., `test_3`, `sim2sim_1`, ...)."""
    folder = bundled_maps_dir()
    if not folder.is_dir():
        return ()
    stems = (p.name[: -len(".yaml")] for p in folder.glob("*.yaml"))
    return tuple(sorted(s for s in stems if not s.endswith(".pairs")))


def resolve_map_path(spec: str | Path) -> Path:
    """The map YAML that `spec` names: an existing file (a relative path is read from the
    working directory, nowhere else), else a bundled map's name (`train_small`: no folder, no
    suffix) as `bundled_maps_dir() / NAME.yaml`.

    Raises MapError on field 'file' naming the path, the working directory and the bundled names.
    """
    path = Path(spec)
    if path.is_file():
        return path
    text = str(spec)
    names = bundled_map_names()
    if _NAME.fullmatch(text) and text in names:
        return bundled_maps_dir() / f"{text}.yaml"
    if path.exists():
        raise MapError(spec, "file", "a map YAML file", "a folder")
    where = "" if path.is_absolute() else f" (relative to the working directory {Path.cwd()})"
    bundled = ", ".join(names) if names else "none found in " + str(bundled_maps_dir())
    raise MapError(
        spec,
        "file",
        f"an existing map YAML file{where} or the name of a bundled map ({bundled})",
        "no such file",
    )


# --------------------------------------------------------------------------- YAML field helpers


def _show(value: Any, limit: int = 60) -> str:
    """Short printable form of a YAML value for error messages."""
    text = repr(value)
    if len(text) > limit:
        text = text[: limit - 3] + "..."
    return text


def _read_yaml(path: Path) -> Any:
    """Parse a YAML file, turning every failure into a MapError on field 'file'."""
    try:
        data = path.read_bytes()
    except (OSError, ValueError) as e:
        reason = getattr(e, "strerror", None) or str(e)
        raise MapError(path, "file", "a readable YAML file", f"{type(e).__name__}: {reason}") from e
    try:
        return yaml.safe_load(data)
    except Exception as e:  # noqa: BLE001 - any parser failure is a bad file
        first_line = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise MapError(path, "file", "valid YAML", _show(first_line, 120)) from e


def _require_mapping(doc: Any, path: Path, what: str) -> dict:
    """Return `doc` if it is a YAML mapping."""
    if not isinstance(doc, dict):
        raise MapError(path, "file", f"a YAML mapping of {what}", f"a {type(doc).__name__}")
    return doc


def _get(doc: dict, key: str, path: Path) -> Any:
    """Value of a required key."""
    if key not in doc:
        raise MapError(path, key, "a value (required field is missing)")
    return doc[key]


def _as_float(value: Any, path: Path, field: str) -> float:
    """A finite float from a YAML number (or numeric string, as yaml-cpp reads them)."""
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise MapError(path, field, "a number", _show(value))
    try:
        number = float(value.strip()) if isinstance(value, str) else float(value)
    except (ValueError, OverflowError):
        raise MapError(path, field, "a finite number", _show(value)) from None
    if not math.isfinite(number):
        raise MapError(path, field, "a finite number", _show(value))
    return number


def _as_bool01(value: Any, path: Path, field: str) -> bool:
    """0, 1, true or false."""
    if isinstance(value, bool):
        return value
    if isinstance(value, int) and value in (0, 1):
        return bool(value)
    raise MapError(path, field, "0, 1, true or false", _show(value))


def _format_float(x: float) -> str:
    """Shortest exact float text that PyYAML (YAML 1.1) and yaml-cpp both read back as a float."""
    text = repr(float(x))
    if "e" in text and "." not in text:
        mantissa, exponent = text.split("e")
        text = f"{mantissa}.0e{exponent}"
    return text


# --------------------------------------------------------------------------- map YAML


@dataclass(frozen=True)
class _MapMeta:
    """The validated fields of a map_server YAML."""

    image: Path
    resolution: float
    origin: tuple[float, float]
    negate: bool
    occupied_thresh: float
    free_thresh: float
    mode: str
    unknown_as_obstacle: bool | None  # the YAML's `unknown_as_obstacle` (None: not given)


def _parse_threshold(doc: dict, key: str, path: Path) -> float:
    """A threshold in [0, 1]."""
    value = _as_float(_get(doc, key, path), path, key)
    if not 0.0 <= value <= 1.0:
        raise MapError(path, key, "a number in [0, 1]", _show(value))
    return value


def _parse_origin(doc: dict, path: Path) -> tuple[float, float]:
    """[x, y, yaw] with yaw 0 -> (x, y)."""
    raw = _get(doc, "origin", path)
    if not isinstance(raw, (list, tuple)) or len(raw) != 3:
        raise MapError(path, "origin", "a list of 3 numbers [x, y, yaw]", _show(raw))
    x, y, yaw = (_as_float(v, path, "origin") for v in raw)
    if abs(yaw) > 1e-9:
        raise MapError(path, "origin", "yaw 0 (a rotated map is not supported)", _show(yaw))
    return (x, y)


def _parse_image_path(doc: dict, path: Path) -> Path:
    """The image path, relative to the YAML's folder unless absolute."""
    image = _get(doc, "image", path)
    if not isinstance(image, str) or not image.strip():
        raise MapError(path, "image", "a non-empty file name", _show(image))
    image_path = Path(image)
    return image_path if image_path.is_absolute() else path.parent / image_path


def _parse_map_yaml(path: Path) -> _MapMeta:
    """Read and validate every field of a map_server YAML."""
    doc = _require_mapping(_read_yaml(path), path, "map_server fields")
    for key in REQUIRED_FIELDS:
        _get(doc, key, path)
    image = _parse_image_path(doc, path)
    resolution = _as_float(doc["resolution"], path, "resolution")
    if resolution <= 0.0:
        raise MapError(path, "resolution", "a positive number", _show(doc["resolution"]))
    origin = _parse_origin(doc, path)
    negate = _as_bool01(doc["negate"], path, "negate")
    occupied_thresh = _parse_threshold(doc, "occupied_thresh", path)
    free_thresh = _parse_threshold(doc, "free_thresh", path)
    if free_thresh >= occupied_thresh:
        raise MapError(
            path, "free_thresh", f"a value below occupied_thresh ({occupied_thresh})", free_thresh
        )
    mode = doc.get("mode", "trinary")
    if mode not in MODES:
        raise MapError(path, "mode", "one of 'trinary', 'scale', 'raw'", _show(mode))
    unknown = _as_bool01(doc[UNKNOWN_KEY], path, UNKNOWN_KEY) if UNKNOWN_KEY in doc else None
    return _MapMeta(image, resolution, origin, negate, occupied_thresh, free_thresh, mode, unknown)


# --------------------------------------------------------------------------- image decoding


class _BadImage(Exception):
    """Internal: the image bytes could not be decoded (message says why)."""


@dataclass(frozen=True)
class _Pixels:
    """Decoded image in file order (row 0 = top)."""

    color: np.ndarray  # [H, W, C] float64, C = 1 (grey) or 3 (RGB), in 0..maxval
    alpha: np.ndarray | None  # [H, W] float64 in 0..maxval, None when the image has no alpha
    maxval: float  # full-scale value of colour and alpha


def _pgm_tokens(data: bytes, count: int) -> tuple[list[int], int]:
    """Read `count` header integers after the magic, skipping whitespace and # comments."""
    pos, tokens, n = 2, [], len(data)
    while len(tokens) < count:
        if pos >= n:
            raise _BadImage("truncated PGM header")
        c = data[pos : pos + 1]
        if c.isspace():
            pos += 1
        elif c == b"#":
            while pos < n and data[pos : pos + 1] not in (b"\n", b"\r"):
                pos += 1
        elif c.isdigit():
            start = pos
            while pos < n and data[pos : pos + 1].isdigit():
                pos += 1
            if pos - start > 9:
                raise _BadImage("PGM header number too large")
            tokens.append(int(data[start:pos]))
        else:
            raise _BadImage(f"unexpected byte {c!r} in PGM header")
    return tokens, pos


def _pgm_raster_start(data: bytes, pos: int) -> int:
    """Offset of the raster: after one whitespace byte (or a comment line) following maxval."""
    if data[pos : pos + 1] == b"#":
        while pos < len(data) and data[pos : pos + 1] not in (b"\n", b"\r"):
            pos += 1
    if not data[pos : pos + 1].isspace():
        raise _BadImage("PGM maxval not followed by whitespace")
    return pos + 1


def _decode_pgm(data: bytes) -> _Pixels:
    """Decode a P5 (binary, 8/16-bit) or P2 (ASCII) PGM, comments allowed between header tokens."""
    if len(data) > 2 and not (data[2:3].isspace() or data[2:3] == b"#"):
        raise _BadImage("bad PGM magic")
    (width, height, maxval), pos = _pgm_tokens(data, 3)
    if width == 0 or height == 0:
        raise _BadImage(f"PGM has no pixels ({width}x{height})")
    if not 1 <= maxval <= 65535:
        raise _BadImage(f"PGM maxval {maxval} outside 1..65535")
    start = _pgm_raster_start(data, pos)
    count = width * height
    if data[:2] == b"P5":
        itemsize = 1 if maxval < 256 else 2
        if len(data) - start < count * itemsize:
            raise _BadImage(f"PGM raster truncated: needs {count * itemsize} bytes")
        dtype = np.uint8 if itemsize == 1 else np.dtype(">u2")
        values = np.frombuffer(data, dtype=dtype, count=count, offset=start)
    else:
        if len(data) - start < count:  # every ASCII sample takes at least one byte
            raise _BadImage("PGM raster truncated")
        words = data[start:].split()
        if len(words) < count or not all(w.isdigit() for w in words[:count]):
            raise _BadImage("PGM ASCII raster truncated or not integers")
        values = np.array([int(w) for w in words[:count]], dtype=np.int64)
    if int(values.max()) > maxval:
        raise _BadImage(f"PGM pixel values above maxval {maxval}")
    color = values.reshape(height, width, 1).astype(np.float64)
    return _Pixels(color, None, float(maxval))


def _pillow_pixels(img: Image.Image) -> _Pixels:
    """Colour channels, alpha and full scale of a Pillow image (grey, RGB, RGBA, palette, ...)."""
    if img.mode.startswith("I"):  # 16/32-bit greyscale
        values = np.asarray(img).astype(np.int64)
        if values.min() < 0 or values.max() > 65535:
            raise _BadImage("integer image values outside 0..65535")
        return _Pixels(values[..., None].astype(np.float64), None, 65535.0)
    if img.mode == "F":
        raise _BadImage("floating-point images are not supported")
    if "transparency" in img.info and img.mode in ("1", "L", "P", "RGB"):
        img = img.convert("RGBA")
    elif img.mode == "1":
        img = img.convert("L")
    elif img.mode not in ("L", "LA", "RGB", "RGBA"):
        has_alpha = "A" in img.getbands() or "a" in img.getbands()
        img = img.convert("RGBA" if has_alpha else "RGB")
    arr = np.asarray(img).astype(np.float64)
    if arr.ndim == 2:
        arr = arr[..., None]
    if img.mode in ("LA", "RGBA"):
        return _Pixels(arr[..., :-1], arr[..., -1], 255.0)
    return _Pixels(arr, None, 255.0)


def _decode_pillow(data: bytes) -> _Pixels:
    """Decode PNG (or any other Pillow format) bytes."""
    try:
        with Image.open(io.BytesIO(data)) as img:
            img.load()
            return _pillow_pixels(img)
    except _BadImage:
        raise
    except Exception as e:  # noqa: BLE001 - Pillow raises many types on bad bytes
        raise _BadImage(f"not a decodable image ({type(e).__name__}: {_show(str(e), 80)})") from e


def _read_pixels(image_path: Path, yaml_path: Path) -> _Pixels:
    """Read and decode the map image; every failure is a MapError on field 'image'."""
    try:
        data = image_path.read_bytes()
    except (OSError, ValueError) as e:
        reason = getattr(e, "strerror", None) or str(e)
        raise MapError(
            yaml_path, "image", "a readable PGM/PNG file", f"{image_path} ({reason})"
        ) from e
    try:
        pixels = _decode_pgm(data) if data[:2] in (b"P5", b"P2") else _decode_pillow(data)
    except _BadImage as e:
        raise MapError(
            yaml_path, "image", "a decodable PGM/PNG image", f"{image_path} ({e})"
        ) from e
    if pixels.color.size == 0:
        raise MapError(yaml_path, "image", "an image with at least one pixel", f"{image_path}")
    return pixels


@dataclass(frozen=True)
class _Cells:
    """Per-pixel reading in file order (row 0 = top)."""

    free: np.ndarray  # [H, W] bool: FREE for map_server
    unknown: np.ndarray  # [H, W] bool: UNKNOWN for map_server, or the unknown grey
    grey: np.ndarray  # [H, W] bool: the unknown grey PIXEL_UNKNOWN (trinary and scale)
    p: np.ndarray  # [H, W] float64: occupancy p (raw mode: the value / 100)


def _classify(px: _Pixels, meta: _MapMeta) -> _Cells:
    """Which pixels map_server reads as FREE, and which cells are unknown (module docstring)."""
    mean_color = px.color.mean(axis=2)
    if meta.mode == "raw":
        value = np.round(mean_color / px.maxval * 255.0)
        free = value < 100.0 * meta.free_thresh
        unknown = value > 100.0
        return _Cells(free, unknown, np.zeros_like(free), value / 100.0)
    if meta.mode == "trinary" and px.alpha is not None:
        shade = (3.0 * mean_color + px.alpha) / (4.0 * px.maxval)
    else:
        shade = mean_color / px.maxval
    p = shade if meta.negate else 1.0 - shade
    free = p < meta.free_thresh
    grey = np.round(mean_color / px.maxval * 255.0) == PIXEL_UNKNOWN
    if meta.mode == "scale":
        unknown = grey.copy()
        if px.alpha is not None:
            opaque = px.alpha == px.maxval
            free &= opaque
            unknown |= ~opaque
    else:
        unknown = grey | ((p >= meta.free_thresh) & (p <= meta.occupied_thresh))
    return _Cells(free, unknown, grey, p)


@dataclass(frozen=True)
class MapReading:
    """How `read_map` turned a map file's pixels into free and occupied cells."""

    image: str
    """The image file read."""
    mode: str
    """trinary, scale or raw."""
    negate: bool
    """Whether the YAML's `negate` was set (p = shade instead of 1 - shade; not in raw mode)."""
    free_thresh: float
    """p below this is free."""
    occupied_thresh: float
    """p above this is occupied (between the thresholds: unknown in trinary mode)."""
    unknown_as_obstacle: bool
    """Whether every unknown cell was made an obstacle whatever the thresholds say."""
    unknown_as_obstacle_from: str
    """Where that came from: 'argument' (`load_map` / a `:unknown=` map spec), 'yaml' (the
    file's `unknown_as_obstacle`) or 'default' (off)."""
    cells: int
    """H * W."""
    free_cells: int
    """Cells read as free."""
    unknown_cells: int
    """Unknown cells (map_server's UNKNOWN, or the unknown grey 205)."""
    unknown_grey_cells: int
    """Cells of the unknown grey 205 (trinary and scale modes; part of `unknown_cells`)."""
    unknown_free_cells: int
    """Unknown cells read as free (only the grey, when free_thresh is above its p)."""
    unknown_free_p: float | None
    """The largest p among the unknown cells read as free (None when there are none)."""
    unknown: np.ndarray | None = field(default=None, repr=False, compare=False)
    """[H, W] bool, True on the unknown cells; rows as `Map.occupied` (row 0 = lowest y)."""

    @property
    def unknown_obstacle_cells(self) -> int:
        """Unknown cells read as obstacles."""
        return self.unknown_cells - self.unknown_free_cells


def _warn_unknown_free(path: Path, reading: MapReading) -> None:
    """One MapWarning (Python shows each message once) when unknown cells read as free."""
    n, ft, p = reading.unknown_free_cells, reading.free_thresh, reading.unknown_free_p
    warnings.warn(
        f"{path}: {n} of {reading.unknown_cells} unknown cells (the grey {PIXEL_UNKNOWN} map_saver "
        f"writes for unknown space) read as free: free_thresh {ft} is above their occupancy "
        f"p = {p:.4f} ({reading.mode} mode, negate {int(reading.negate)}); to read them as "
        f"obstacles add `{UNKNOWN_KEY}: true` to the YAML or load it as '{path}:unknown=obstacle'",
        MapWarning,
        stacklevel=3,
    )


# --------------------------------------------------------------------------- public I/O


def read_map(path: str | Path, unknown_as_obstacle: bool | None = None) -> tuple[Map, MapReading]:
    """Load a map like `load_map` and say how its pixels were read (a `MapReading`)."""
    path = resolve_map_path(path)
    meta = _parse_map_yaml(path)
    pixels = _read_pixels(meta.image, path)
    cells = _classify(pixels, meta)
    if unknown_as_obstacle is not None:
        forced, origin = bool(unknown_as_obstacle), "argument"
    elif meta.unknown_as_obstacle is not None:
        forced, origin = meta.unknown_as_obstacle, "yaml"
    else:
        forced, origin = False, "default"
    free = cells.free & ~cells.unknown if forced else cells.free
    unknown_free = cells.unknown & free
    reading = MapReading(
        image=str(meta.image),
        mode=meta.mode,
        negate=meta.negate,
        free_thresh=meta.free_thresh,
        occupied_thresh=meta.occupied_thresh,
        unknown_as_obstacle=forced,
        unknown_as_obstacle_from=origin,
        cells=int(free.size),
        free_cells=int(free.sum()),
        unknown_cells=int(cells.unknown.sum()),
        unknown_grey_cells=int(cells.grey.sum()),
        unknown_free_cells=int(unknown_free.sum()),
        unknown_free_p=float(cells.p[unknown_free].max()) if unknown_free.any() else None,
        unknown=np.ascontiguousarray(cells.unknown[::-1]),
    )
    if not free.any():
        raise MapError(
            path, "image", "at least one free cell", f"{meta.image} (all occupied or unknown)"
        )
    if reading.unknown_free_cells:
        _warn_unknown_free(path, reading)
    occupied = np.ascontiguousarray(~free[::-1])
    return Map(occupied, meta.resolution, meta.origin, name=path.stem, source=str(path)), reading


def load_map(path: str | Path, unknown_as_obstacle: bool | None = None) -> Map:
    """Load a ROS map_server YAML and its PGM/PNG image as a Map (unknown cells occupied).

    `path`: a YAML file (relative to the working directory) or a bundled map's name
    (`bundled_map_names()`, e.g. `train_small`). `unknown_as_obstacle`: True makes every unknown
    cell an obstacle whatever the thresholds say, False follows the thresholds, None (default)
    takes the YAML's `unknown_as_obstacle` key (absent: False). Warns (`MapWarning`) when
    unknown cells read as free; raises MapError naming the file and field at fault.
    """
    return read_map(path, unknown_as_obstacle)[0]


def save_map(m: Map, yaml_path: str | Path, image_format: str = "pgm") -> Path:
    """Write `m` as a map_server YAML plus a PGM or PNG beside it; returns the YAML path."""
    yaml_path = Path(yaml_path)
    fmt = image_format.lower()
    if fmt not in ("pgm", "png"):
        raise MapError(yaml_path, "image_format", "'pgm' or 'png'", _show(image_format))
    image_path = yaml_path.with_suffix("." + fmt)
    pixels = np.where(np.asarray(m.occupied, bool)[::-1], PIXEL_OCCUPIED, PIXEL_FREE)
    pixels = np.ascontiguousarray(pixels, dtype=np.uint8)
    yaml_path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "pgm":
        h, w = pixels.shape
        image_path.write_bytes(f"P5\n{w} {h}\n255\n".encode("ascii") + pixels.tobytes())
    else:
        buffer = io.BytesIO()
        Image.fromarray(pixels).save(buffer, format="PNG", optimize=False)
        image_path.write_bytes(buffer.getvalue())
    ox, oy = m.origin
    text = (
        f"image: {image_path.name}\n"
        "mode: trinary\n"
        f"resolution: {_format_float(m.resolution)}\n"
        f"origin: [{_format_float(ox)}, {_format_float(oy)}, 0.0]\n"
        "negate: 0\n"
        f"occupied_thresh: {_format_float(SAVE_OCCUPIED_THRESH)}\n"
        f"free_thresh: {_format_float(SAVE_FREE_THRESH)}\n"
    )
    yaml_path.write_text(text, encoding="utf-8")
    return yaml_path


def map_from_array(
    occupied: Any,
    resolution: float,
    origin: Sequence[float] = (0.0, 0.0),
    name: str = "map",
) -> Map:
    """Validated Map from a 2-D array (non-zero / True = occupied, row 0 = lowest y)."""
    where = f"<{name}>"
    arr = np.asarray(occupied)
    if arr.ndim != 2 or arr.size == 0 or arr.dtype.kind not in "biuf":
        raise MapError(
            where, "occupied", "a non-empty 2-D boolean array", f"shape {arr.shape} {arr.dtype}"
        )
    if arr.dtype.kind == "f" and not np.isfinite(arr).all():
        raise MapError(where, "occupied", "finite values", "NaN or inf")
    res = _as_float(resolution, Path(where), "resolution")
    if res <= 0.0:
        raise MapError(where, "resolution", "a positive number", _show(resolution))
    if len(origin) != 2:
        raise MapError(where, "origin", "(x, y)", _show(origin))
    ox, oy = (_as_float(v, Path(where), "origin") for v in origin)
    return Map(np.ascontiguousarray(arr != 0), res, (ox, oy), name=name)


# --------------------------------------------------------------------------- geometry


def clearance(m: Map) -> np.ndarray:
    """[H, W] float32 metres from each cell centre to the nearest occupied/outside cell centre."""
    free = np.pad(~np.asarray(m.occupied, bool), 1, constant_values=False)
    dist = ndimage.distance_transform_edt(free, sampling=m.resolution)
    return dist[1:-1, 1:-1].astype(np.float32)


def square_clearance(m: Map) -> np.ndarray:
    """[H, W] float64 exact metres from each cell centre to the nearest occupied closed square.

    The outside of the image counts as occupied. The nearest point of a grid-aligned square to a
    cell centre is one of its corners or edge midpoints, so an EDT on a half-cell lattice holding
    those points of every occupied square is exact.
    """
    padded = np.pad(np.asarray(m.occupied, bool), 1, constant_values=True)
    h, w = padded.shape
    points = np.zeros((2 * h + 1, 2 * w + 1), bool)
    for di in range(3):
        for dj in range(3):
            points[di : di + 2 * h : 2, dj : dj + 2 * w : 2] |= padded
    dist = ndimage.distance_transform_edt(~points, sampling=m.resolution / 2.0)
    return dist[3:-3:2, 3:-3:2]


def free_regions(m: Map, radius: float) -> np.ndarray:
    """[H, W] int32 4-connected labels 1..K of cells where a disc of `radius` fits; 0 elsewhere.

    A cell qualifies when its centre is farther than `radius` from every occupied closed cell
    square and from the outside of the image (exact distance, see `square_clearance`; touching
    counts as overlap).
    """
    if not math.isfinite(radius) or radius < 0.0:
        raise ValueError(f"radius must be a finite non-negative number, got {radius!r}")
    fits = square_clearance(m) > radius + TOUCH_EPS
    labels, _ = ndimage.label(fits)
    return labels.astype(np.int32)


# --------------------------------------------------------------------------- pairs files


def _parse_point(entry: dict, key: str, path: Path, where: str) -> list[float]:
    """[x, y] of one pair entry."""
    field = f"{where}.{key}"
    if key not in entry:
        raise MapError(path, field, "[x, y] (required field is missing)")
    value = entry[key]
    if not isinstance(value, (list, tuple)) or len(value) != 2:
        raise MapError(path, field, "a list of 2 numbers [x, y]", _show(value))
    return [_as_float(v, path, field) for v in value]


def load_pairs(path: str | Path) -> np.ndarray:
    """[P, 2, 2] float64 (start xy, goal xy) world metres from a `pairs:` YAML file."""
    path = Path(path)
    doc = _require_mapping(_read_yaml(path), path, "{pairs: [...]}")
    entries = _get(doc, "pairs", path)
    if not isinstance(entries, list) or not entries:
        expected = "a non-empty list of {start: [x, y], goal: [x, y]}"
        raise MapError(path, "pairs", expected, _show(entries))
    out = np.empty((len(entries), 2, 2), np.float64)
    for k, entry in enumerate(entries):
        where = f"pairs[{k}]"
        if not isinstance(entry, dict):
            raise MapError(path, where, "a mapping {start: [x, y], goal: [x, y]}", _show(entry))
        out[k, 0] = _parse_point(entry, "start", path, where)
        out[k, 1] = _parse_point(entry, "goal", path, where)
    return out


def save_pairs(path: str | Path, pairs: Any) -> Path:
    """Write [P, 2, 2] (start xy, goal xy) pairs as a `pairs:` YAML file; returns the path."""
    path = Path(path)
    arr = np.asarray(pairs, dtype=np.float64)
    if arr.ndim != 3 or arr.shape[1:] != (2, 2) or arr.shape[0] == 0:
        raise MapError(path, "pairs", "a non-empty [P, 2, 2] array", f"shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise MapError(path, "pairs", "finite numbers", "NaN or inf")
    lines = ["pairs:"]
    for (sx, sy), (gx, gy) in arr:
        lines.append(f"- start: [{_format_float(sx)}, {_format_float(sy)}]")
        lines.append(f"  goal: [{_format_float(gx)}, {_format_float(gy)}]")
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return path
