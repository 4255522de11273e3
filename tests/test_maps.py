"""Map files (ROS map_server YAML + PGM/PNG), clearance, free regions, pairs and procedural maps."""

from __future__ import annotations

import io
import math
import tempfile
import warnings
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st
from PIL import Image
from scipy import ndimage

from jaxnav import mapgen
from jaxnav.maps import (
    Map,
    MapError,
    MapWarning,
    bundled_map_names,
    bundled_maps_dir,
    clearance,
    free_regions,
    load_map,
    load_pairs,
    map_from_array,
    read_map,
    resolve_map_path,
    save_map,
    save_pairs,
    square_clearance,
)

REPO = Path(__file__).resolve().parent.parent
FREE, OCC, UNKNOWN = 254, 0, 205
BASE_FIELDS = {
    "image": "m.pgm",
    "resolution": 0.05,
    "origin": [0.0, 0.0, 0.0],
    "negate": 0,
    "occupied_thresh": 0.65,
    "free_thresh": 0.196,
}


# --------------------------------------------------------------------------- helpers


def pgm_bytes(img: np.ndarray, maxval: int = 255, comment: str | None = None) -> bytes:
    """P5 bytes of a [H, W] image in file order (row 0 = top)."""
    h, w = img.shape
    header = "P5\n" + (f"# {comment}\n" if comment else "") + f"{w} {h}\n{maxval}\n"
    dtype = np.uint8 if maxval < 256 else np.dtype(">u2")
    return header.encode() + np.asarray(img, dtype=dtype).tobytes()


def png_bytes(img: np.ndarray) -> bytes:
    """PNG bytes of a uint8 array ([H, W], [H, W, 3] or [H, W, 4])."""
    buffer = io.BytesIO()
    Image.fromarray(np.asarray(img, np.uint8)).save(buffer, format="PNG")
    return buffer.getvalue()


def write_map(
    folder: Path,
    image: bytes | None,
    image_name: str = "m.pgm",
    stem: str = "m",
    drop: tuple[str, ...] = (),
    **fields,
) -> Path:
    """Write `<stem>.yaml` (BASE_FIELDS with overrides) and the image; return the YAML path."""
    doc = {**BASE_FIELDS, "image": image_name, **fields}
    for key in drop:
        doc.pop(key)
    if image is not None:
        (folder / image_name).write_bytes(image)
    path = folder / f"{stem}.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def brute_square_distance(occ: np.ndarray) -> np.ndarray:
    """Cells: distance from each centre to the nearest occupied/outside closed square (O(N^2))."""
    padded = np.pad(occ, 1, constant_values=True)
    oi, oj = np.nonzero(padded)
    h, w = occ.shape
    out = np.empty((h, w))
    for i in range(h):
        for j in range(w):
            di = np.maximum(np.abs(oi - (i + 1)) - 0.5, 0.0)
            dj = np.maximum(np.abs(oj - (j + 1)) - 0.5, 0.0)
            out[i, j] = np.sqrt(di**2 + dj**2).min() if not occ[i, j] else 0.0
    return out


# ------------------------------------------------------------------- round trip, orientation


@pytest.mark.parametrize("fmt", ["pgm", "png"])
def test_save_load_round_trip(tmp_path: Path, fmt: str) -> None:
    rng = np.random.default_rng(1)
    occ = rng.random((13, 21)) < 0.3
    m = map_from_array(occ, 0.05, (-3.25, 1.5e-7), name="x")
    path = save_map(m, tmp_path / "sub" / "rt.yaml", image_format=fmt)
    loaded = load_map(path)
    np.testing.assert_array_equal(loaded.occupied, occ)
    assert loaded.occupied.dtype == bool
    assert loaded.resolution == m.resolution and loaded.origin == m.origin
    assert loaded.name == "rt" and loaded.source == str(path)
    first = (path.read_bytes(), path.with_suffix("." + fmt).read_bytes())
    save_map(m, path, image_format=fmt)
    assert (path.read_bytes(), path.with_suffix("." + fmt).read_bytes()) == first


def test_first_image_row_is_top_of_map(tmp_path: Path) -> None:
    img = np.full((3, 4), FREE, np.uint8)
    img[0, 2] = OCC
    m = load_map(write_map(tmp_path, pgm_bytes(img)))
    expected = np.zeros((3, 4), bool)
    expected[2, 2] = True
    np.testing.assert_array_equal(m.occupied, expected)
    assert m.shape == (3, 4) and m.size_m == pytest.approx((0.2, 0.15))


def test_image_path_relative_to_yaml_or_absolute(tmp_path: Path) -> None:
    (tmp_path / "img").mkdir()
    img = np.full((2, 2), FREE, np.uint8)
    assert load_map(write_map(tmp_path, pgm_bytes(img), image_name="img/a.pgm")).shape == (2, 2)
    absolute = str(tmp_path / "img" / "a.pgm")
    (tmp_path / "other").mkdir()
    assert load_map(write_map(tmp_path / "other", None, image_name=absolute)).shape == (2, 2)


# --------------------------------------------------------------------------- pixel semantics

ROW = [0, 100, 205, 206, 254, 255]  # p = 1, .61, .196, .192, .004, 0


@pytest.mark.parametrize(
    ("fields", "expected"),
    [
        ({}, [1, 1, 1, 0, 0, 0]),
        ({"negate": 1}, [0, 1, 1, 1, 1, 1]),
        ({"negate": True, "free_thresh": 0.5}, [0, 0, 1, 1, 1, 1]),
        ({"free_thresh": 0.7, "occupied_thresh": 0.9}, [1, 0, 0, 0, 0, 0]),
        ({"mode": "scale"}, [1, 1, 1, 0, 0, 0]),
        ({"mode": "trinary", "occupied_thresh": 0.2}, [1, 1, 1, 0, 0, 0]),
    ],
)
def test_thresholds_and_negate(tmp_path: Path, fields: dict, expected: list[int]) -> None:
    img = np.array([ROW, ROW], np.uint8)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        m = load_map(write_map(tmp_path, pgm_bytes(img), **fields))
    np.testing.assert_array_equal(m.occupied, np.array([expected, expected], bool))
    # Only free_thresh 0.7 lets the unknown grey 205 (p = 0.196) read as free: one warning.
    grey_free = fields.get("free_thresh", 0.196) > 1 - UNKNOWN / 255 and not fields.get("negate")
    assert [w.category for w in caught] == ([MapWarning] if grey_free else [])


def test_raw_mode_values_are_percent(tmp_path: Path) -> None:
    img = np.array([[0, 19, 20, 100, 150, 255]], np.uint8)
    expected = np.array([[0, 0, 1, 1, 1, 1]], bool)
    for negate in (0, 1):  # as in nav2, negate does not apply in raw mode
        m = load_map(write_map(tmp_path, pgm_bytes(img), mode="raw", negate=negate))
        np.testing.assert_array_equal(m.occupied, expected)


def test_sixteen_bit_pgm(tmp_path: Path) -> None:
    img = np.array([[65535, 0, UNKNOWN * 257, 254 * 257]], np.uint16)
    m = load_map(write_map(tmp_path, pgm_bytes(img, maxval=65535)))
    np.testing.assert_array_equal(m.occupied, [[False, True, True, False]])


def test_ascii_pgm_and_comments_everywhere(tmp_path: Path) -> None:
    data = b"P2 # a\n# b\n3 # c\n1\n# d\n255\n254 0 254\n"
    m = load_map(write_map(tmp_path, data))
    np.testing.assert_array_equal(m.occupied, [[False, True, False]])
    raw = np.array([[254, 0, 254]], np.uint8).tobytes()
    m = load_map(write_map(tmp_path, b"P5\n#x\n3#y\n 1\n#z\n255\n" + raw))
    np.testing.assert_array_equal(m.occupied, [[False, True, False]])


def test_png_rgb_rgba_trinary_and_scale(tmp_path: Path) -> None:
    rgba = np.array(
        [
            [
                [254, 254, 254, 255],  # opaque white: free
                [254, 254, 254, 0],  # transparent white: trinary shade .75 -> unknown
                [254, 254, 254, 254],  # almost opaque: free in trinary, unknown in scale
                [200, 200, 200, 255],  # scale p = .216: unknown; trinary (3*200 + 255)/4: p = .162
                [0, 254, 254, 255],  # mean 169.3 -> p = .336 (trinary averages alpha in: .25)
            ]
        ],
        np.uint8,
    )
    trinary = load_map(write_map(tmp_path, png_bytes(rgba), image_name="m.png"))
    np.testing.assert_array_equal(trinary.occupied, [[0, 1, 0, 0, 1]])
    scale = load_map(write_map(tmp_path, png_bytes(rgba), image_name="m.png", mode="scale"))
    np.testing.assert_array_equal(scale.occupied, [[0, 1, 1, 1, 1]])
    rgb = load_map(write_map(tmp_path, png_bytes(rgba[..., :3]), image_name="m.png"))
    np.testing.assert_array_equal(rgb.occupied, [[0, 0, 0, 1, 1]])
    grey = np.array([[254, 0], [205, 254]], np.uint8)
    m = load_map(write_map(tmp_path, png_bytes(grey), image_name="m.png"))
    np.testing.assert_array_equal(m.occupied, [[True, False], [False, True]])


def test_slam_style_map_loads_unknown_as_occupied(tmp_path: Path) -> None:
    rng = np.random.default_rng(3)
    img = rng.choice(np.array([FREE, OCC, UNKNOWN], np.uint8), size=(5, 7), p=[0.6, 0.2, 0.2])
    img[0, 0] = FREE
    data = pgm_bytes(img, comment="CREATOR: GIMP PNM Filter Version 1.1")
    fields = {"resolution": 0.03, "origin": [-12.4, -7.35, 0.0]}
    m = load_map(write_map(tmp_path, data, stem="warehouse", **fields))
    assert m.shape == (5, 7) and m.resolution == 0.03 and m.origin == (-12.4, -7.35)
    assert m.name == "warehouse"
    np.testing.assert_array_equal(m.occupied, img[::-1] != FREE)


# --------------------------------------------------------------------------- errors

GOOD = pgm_bytes(np.array([[FREE, OCC], [FREE, FREE]], np.uint8))

ERROR_CASES = {
    "missing_yaml": ("file", None),
    "bad_yaml_syntax": ("file", "image: [unclosed\n"),
    "yaml_not_mapping": ("file", "- 1\n- 2\n"),
    "missing_image_field": ("image", {"drop": ("image",)}),
    "missing_resolution": ("resolution", {"drop": ("resolution",)}),
    "missing_origin": ("origin", {"drop": ("origin",)}),
    "missing_negate": ("negate", {"drop": ("negate",)}),
    "missing_occupied_thresh": ("occupied_thresh", {"drop": ("occupied_thresh",)}),
    "missing_free_thresh": ("free_thresh", {"drop": ("free_thresh",)}),
    "resolution_string": ("resolution", {"resolution": "fine"}),
    "resolution_list": ("resolution", {"resolution": [0.05]}),
    "resolution_bool": ("resolution", {"resolution": True}),
    "resolution_negative": ("resolution", {"resolution": -1}),
    "resolution_zero": ("resolution", {"resolution": 0}),
    "resolution_nan": ("resolution", {"resolution": float("nan")}),
    "resolution_inf": ("resolution", {"resolution": float("inf")}),
    "image_not_string": ("image", {"image_name": 5, "image": None}),
    "image_empty_name": ("image", {"image_name": "", "image": None}),
    "image_missing_file": ("image", {"image_name": "nope.pgm", "image": None}),
    "image_is_folder": ("image", {"image_name": ".", "image": None}),
    "image_garbage": ("image", {"image": b"\x89PNG\r\n\x1a\nnot really"}),
    "image_random_text": ("image", {"image": b"hello world"}),
    "image_empty_pgm": ("image", {"image": b"P5\n0 0\n255\n"}),
    "image_empty_file": ("image", {"image": b""}),
    "image_truncated_pgm": ("image", {"image": GOOD[:-1]}),
    "image_bad_maxval": ("image", {"image": b"P5 1 1 0\n\x00"}),
    "image_above_maxval": ("image", {"image": b"P5 1 1 100\n\xff"}),
    "image_huge_header_number": ("image", {"image": b"P5 " + b"9" * 5000 + b" 1 255\n"}),
    "occupied_thresh_above_1": ("occupied_thresh", {"occupied_thresh": 1.5}),
    "free_thresh_negative": ("free_thresh", {"free_thresh": -0.1}),
    "free_not_below_occupied": ("free_thresh", {"free_thresh": 0.65}),
    "threshold_string": ("occupied_thresh", {"occupied_thresh": "high"}),
    "origin_two_numbers": ("origin", {"origin": [0.0, 0.0]}),
    "origin_four_numbers": ("origin", {"origin": [0.0, 0.0, 0.0, 0.0]}),
    "origin_not_list": ("origin", {"origin": 3.0}),
    "origin_string_item": ("origin", {"origin": [0.0, "x", 0.0]}),
    "origin_nan": ("origin", {"origin": [float("nan"), 0.0, 0.0]}),
    "origin_yaw": ("origin", {"origin": [0.0, 0.0, 0.5]}),
    "mode_unknown": ("mode", {"mode": "ternary"}),
    "mode_not_string": ("mode", {"mode": 3}),
    "negate_two": ("negate", {"negate": 2}),
    "negate_float": ("negate", {"negate": 0.5}),
    "negate_string": ("negate", {"negate": "no way"}),
    "no_free_cell": ("image", {"image": pgm_bytes(np.full((2, 3), UNKNOWN, np.uint8))}),
}


@pytest.mark.parametrize("case", sorted(ERROR_CASES))
def test_bad_input_raises_map_error(tmp_path: Path, case: str) -> None:
    field, spec = ERROR_CASES[case]
    path = tmp_path / "m.yaml"
    if isinstance(spec, str):
        path.write_text(spec)
    elif isinstance(spec, dict):
        spec = dict(spec)
        image = spec.pop("image", GOOD)
        kwargs = {"image_name": spec.pop("image_name", "m.pgm"), "drop": spec.pop("drop", ())}
        path = write_map(tmp_path, image if image is not None else None, **kwargs, **spec)
    with pytest.raises(MapError) as info:
        load_map(path)
    err = info.value
    assert isinstance(err, ValueError)
    assert err.path == str(path) and err.field == field and err.expected
    assert str(path) in str(err) and f"field '{field}'" in str(err)
    if case == "origin_yaw":
        assert "not supported" in str(err)


def test_map_error_message_format() -> None:
    err = MapError("maps/x.yaml", "resolution", "a positive number", -1)
    assert str(err) == "maps/x.yaml: field 'resolution': expected a positive number, got -1"
    assert str(MapError("a.yaml", "image", "a file")) == "a.yaml: field 'image': expected a file"


def test_numeric_strings_and_bool_negate_accepted(tmp_path: Path) -> None:
    # PyYAML (YAML 1.1) reads `1e-2` as a string; yaml-cpp (map_server) reads it as a number.
    path = tmp_path / "m.yaml"
    (tmp_path / "m.pgm").write_bytes(GOOD)
    path.write_text(
        "image: m.pgm\nresolution: 5e-2\norigin: [1, -2, 0]\nnegate: false\n"
        "occupied_thresh: 0.65\nfree_thresh: 0.196\nmode: trinary\n"
    )
    m = load_map(path)
    assert m.resolution == 0.05 and m.origin == (1.0, -2.0)


def test_map_from_array_validation() -> None:
    m = map_from_array([[0, 1], [0, 0]], 0.1, origin=(1, 2), name="a")
    assert m.occupied.dtype == bool and m.occupied[0, 1] and m.origin == (1.0, 2.0)
    for bad in ([], [1, 0], np.zeros((2, 0)), [["a", "b"]], [[np.nan, 0.0]]):
        with pytest.raises(MapError, match="occupied"):
            map_from_array(bad, 0.1)
    for res in (0, -0.1, float("nan"), "x"):
        with pytest.raises(MapError, match="resolution"):
            map_from_array([[0]], res)
    with pytest.raises(MapError, match="origin"):
        map_from_array([[0]], 0.1, origin=(0.0,))


# --------------------------------------------------------------------------- clearance, regions


def test_clearance_hand_computed() -> None:
    occ = np.zeros((7, 7), bool)
    occ[3, 3] = True
    c = clearance(map_from_array(occ, 0.1))
    assert c.dtype == np.float32 and c.shape == (7, 7)
    expected = {
        (3, 3): 0.0,  # occupied
        (0, 0): 0.1,  # border cell: outside is one cell away
        (3, 0): 0.1,
        (1, 1): 0.2,  # outside 2 cells, obstacle sqrt(8)
        (2, 2): math.sqrt(2) * 0.1,  # obstacle diagonal
        (1, 3): 0.2,  # obstacle 2 cells, outside 2 cells
        (2, 3): 0.1,
        (3, 5): 0.2,
    }
    for cell, value in expected.items():
        assert c[cell] == pytest.approx(value, abs=1e-6), cell


def test_clearance_matches_brute_force() -> None:
    rng = np.random.default_rng(5)
    occ = rng.random((9, 12)) < 0.15
    res = 0.07
    c = clearance(map_from_array(occ, res))
    padded = np.pad(occ, 1, constant_values=True)
    oi, oj = np.nonzero(padded)
    for i, j in np.ndindex(occ.shape):
        ref = 0.0 if occ[i, j] else np.hypot(oi - i - 1, oj - j - 1).min() * res
        assert c[i, j] == pytest.approx(ref, abs=1e-6)


def test_square_clearance_is_exact() -> None:
    rng = np.random.default_rng(6)
    occ = rng.random((11, 14)) < 0.12
    res = 0.05
    got = square_clearance(map_from_array(occ, res))
    np.testing.assert_allclose(got, brute_square_distance(occ) * res, atol=1e-9)
    # the nearest centre is not the nearest square: offsets (7, 0) and (5, 5) from cell (15, 15)
    occ = np.zeros((40, 40), bool)
    occ[22, 15] = occ[20, 20] = True  # centre 7 vs 7.07; square 6.5 vs hypot(4.5, 4.5) = 6.36
    d = square_clearance(map_from_array(occ, 1.0))
    assert d[15, 15] == pytest.approx(math.hypot(4.5, 4.5))


def test_free_regions_two_rooms_and_narrow_gap() -> None:
    res, radius = 0.05, 0.175
    occ = np.zeros((40, 81), bool)
    occ[:, 40] = True  # a one-cell wall splits two rooms
    labels = free_regions(map_from_array(occ, res), radius)
    assert labels.dtype == np.int32 and labels.max() == 2
    assert labels[20, 10] != labels[20, 70] and labels[20, 10] > 0 and labels[20, 70] > 0
    assert (labels[occ] == 0).all()
    narrow = occ.copy()
    narrow[18:25, 40] = False  # 0.35 m gap: a 0.35 m disc would touch both jambs -> closed
    assert free_regions(map_from_array(narrow, res), radius).max() == 2
    wide = occ.copy()
    wide[17:26, 40] = False  # 0.45 m gap: passable
    labels = free_regions(map_from_array(wide, res), radius)
    assert labels.max() == 1 and labels[21, 40] == 1  # only the middle row of the gap


def test_free_regions_match_exact_distance() -> None:
    rng = np.random.default_rng(7)
    occ = rng.random((16, 16)) < 0.08
    res, radius = 0.05, 0.137
    labels = free_regions(map_from_array(occ, res), radius)
    np.testing.assert_array_equal(labels > 0, brute_square_distance(occ) * res > radius)
    with pytest.raises(ValueError):
        free_regions(map_from_array(occ, res), -1.0)


# --------------------------------------------------------------------------- pairs


def test_pairs_round_trip_and_errors(tmp_path: Path) -> None:
    pairs = np.array([[[0.5, 1.25], [3.0, -2.0]], [[1e-5, 2.0], [1e20, 0.1]]])
    path = save_pairs(tmp_path / "p.yaml", pairs)
    got = load_pairs(path)
    assert got.dtype == np.float64 and got.shape == (2, 2, 2)
    np.testing.assert_array_equal(got, pairs)
    bad_texts = {
        "pairs: []\n": "pairs",
        "- 1\n": "file",
        "other: 1\n": "pairs",
        "pairs: 3\n": "pairs",
        "pairs:\n- 3\n": "pairs[0]",
        "pairs:\n- {start: [0, 0]}\n": "pairs[0].goal",
        "pairs:\n- {start: [0, 0, 1], goal: [1, 1]}\n": "pairs[0].start",
        "pairs:\n- {start: [0, .nan], goal: [1, 1]}\n": "pairs[0].start",
        "pairs:\n- {start: [0, 0], goal: [x, 1]}\n": "pairs[0].goal",
        "pairs: [\n": "file",
    }
    for text, field in bad_texts.items():
        path.write_text(text)
        with pytest.raises(MapError) as info:
            load_pairs(path)
        assert info.value.field == field and str(path) in str(info.value), text
    with pytest.raises(MapError):
        load_pairs(tmp_path / "missing.yaml")
    for bad in (np.zeros((0, 2, 2)), np.zeros((2, 2)), np.full((1, 2, 2), np.inf)):
        with pytest.raises(MapError):
            save_pairs(tmp_path / "q.yaml", bad)


# --------------------------------------------------------------------------- fuzz

VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**30), 10**30),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.lists(st.one_of(st.floats(), st.integers(-5, 5), st.text(max_size=3)), max_size=5),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


def _mutate(data: bytes, flips: list[tuple[int, int]], cut: int | None) -> bytes:
    """Overwrite some bytes and maybe truncate."""
    buf = bytearray(data)
    for pos, value in flips:
        if buf:
            buf[pos % len(buf)] = value
    return bytes(buf[:cut] if cut is not None else buf)


@st.composite
def image_bytes(draw) -> bytes:
    """Random, valid, or mutated PGM / PNG bytes."""
    h, w = draw(st.integers(1, 6)), draw(st.integers(1, 6))
    img = draw(st.lists(st.integers(0, 255), min_size=h * w, max_size=h * w))
    arr = np.array(img, np.uint8).reshape(h, w)
    kind = draw(st.sampled_from(["pgm", "pgm16", "png", "rgba", "random", "header"]))
    if kind == "random":
        return draw(st.binary(max_size=64))
    if kind == "header":
        tokens = draw(st.lists(st.sampled_from(["P5", "P2", "#c\n", "0", "3", "65536", "x", " "])))
        return "".join(tokens).encode() + draw(st.binary(max_size=16))
    if kind == "pgm":
        data = pgm_bytes(arr, comment=draw(st.sampled_from([None, "CREATOR: GIMP"])))
    elif kind == "pgm16":
        data = pgm_bytes(arr.astype(np.uint16) * 257, maxval=65535)
    elif kind == "png":
        data = png_bytes(arr)
    else:
        data = png_bytes(np.stack([arr, arr, arr, arr[::-1, ::-1]], axis=-1))
    flips = draw(st.lists(st.tuples(st.integers(0, 10**6), st.integers(0, 255)), max_size=3))
    cut = draw(st.one_of(st.none(), st.integers(0, len(data))))
    return _mutate(data, flips, cut)


@st.composite
def yaml_text(draw) -> str:
    """Random text, or the valid fields with some values replaced or removed."""
    if draw(st.integers(0, 4)) == 0:
        return draw(st.text(max_size=80))
    doc: dict = {**BASE_FIELDS, "mode": draw(st.sampled_from(["trinary", "scale", "raw"]))}
    for key in draw(st.lists(st.sampled_from(sorted(doc)), max_size=3)):
        if draw(st.booleans()):
            doc.pop(key, None)
        else:
            doc[key] = draw(VALUES)
    text = yaml.safe_dump(doc)
    if draw(st.integers(0, 5)) == 0:
        pos = draw(st.integers(0, len(text)))
        text = (
            text[:pos]
            + draw(st.sampled_from(["[", "{", ":", "\t", "!!python/name:os.system", "&a *a"]))
            + text[pos:]
        )
    return text


@given(text=yaml_text(), image=image_bytes())  # examples: the hypothesis profile (conftest.py)
def test_fuzz_load_map_returns_map_or_map_error(text: str, image: bytes) -> None:
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "m.yaml"
        path.write_text(text, encoding="utf-8", errors="surrogatepass")
        (Path(folder) / "m.pgm").write_bytes(image)
        try:
            m = load_map(path)
        except MapError as e:
            assert e.path == str(path) and f"field '{e.field}'" in str(e)
        else:
            assert isinstance(m, Map) and m.occupied.dtype == bool and not m.occupied.all()
            assert m.resolution > 0 and all(math.isfinite(v) for v in m.origin)


# --------------------------------------------------------------------------- procedural maps


def test_train_small_is_deterministic_and_connected() -> None:
    a, b = mapgen.train_small(), mapgen.train_small()
    np.testing.assert_array_equal(a.occupied, b.occupied)
    assert a.shape == (240, 240) and a.resolution == 0.05 and a.name == "train_small"
    assert a.occupied[0].all() and a.occupied[-1].all()
    assert a.occupied[:, 0].all() and a.occupied[:, -1].all()
    assert not np.array_equal(a.occupied, mapgen.train_small(seed=1).occupied)
    for radius in (0.175, 0.26):
        labels = free_regions(a, radius)
        assert labels.max() == 1
        assert (labels > 0).mean() > 0.6  # plenty of room
    inner = a.occupied[2:-2, 2:-2]  # inside the 0.1 m wall: exactly six boxes
    assert ndimage.label(inner)[1] == 6


def test_room_with_boxes_helper() -> None:
    m = mapgen.room_with_boxes(5.0, 4.0, 2, seed=3, resolution=0.1, box_size=(0.3, 0.6))
    assert m.shape == (40, 50) and m.resolution == 0.1
    with pytest.raises(RuntimeError):
        mapgen.room_with_boxes(3.0, 3.0, 10, seed=0)


# --------------------------------------------------------------------------- where maps are found


def test_bundled_maps_are_the_repository_maps_in_a_checkout() -> None:
    assert bundled_maps_dir() == REPO / "maps" == mapgen.MAPS_DIR
    assert bundled_map_names() == tuple(sorted(mapgen.GENERATORS))
    m = load_map("test_3")
    assert m.name == "test_3" and Path(m.source) == REPO / "maps" / "test_3.yaml"
    assert resolve_map_path("train_small") == REPO / "maps" / "train_small.yaml"


def test_relative_paths_resolve_against_the_working_directory_only(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    # No fallback to the clone's maps/: the error names the path, the folder and the names.
    for loader in (load_map, lambda spec: mapgen.load_maps([spec])):
        with pytest.raises(MapError) as info:
            loader("maps/train_small.yaml")
        err = info.value
        assert err.path == "maps/train_small.yaml" and err.field == "file"
        assert f"relative to the working directory {tmp_path})" in str(err)
        assert "bundled map (sim2sim_1, sim2sim_2, test_1, test_2, test_3, train_large" in str(err)
    with pytest.raises(MapError, match="expected a map YAML file, got a folder"):
        load_map(".")
    for spec in ("train_small.yaml", "./train_small", "nowhere"):  # bare stems only
        with pytest.raises(MapError, match="no such file"):
            load_map(spec)
    # A file of the working directory wins over the bundled map of the same name.
    (tmp_path / "maps").mkdir()
    save_map(map_from_array(np.zeros((4, 6), bool), 0.5), tmp_path / "maps" / "train_small.yaml")
    mine = mapgen.load_maps(["maps/train_small.yaml"])[0]
    assert mine.shape == (4, 6) and mine.source == "maps/train_small.yaml"
    assert mapgen.load_maps(["train_small"])[0].shape == (240, 240)  # the bundled one


@pytest.mark.parametrize("folder", ["repository", "empty"])
def test_every_preset_finds_its_maps_from_any_folder(
    folder: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from jaxnav.config import PRESETS

    monkeypatch.chdir(REPO if folder == "repository" else tmp_path)
    for name, preset in PRESETS.items():
        files = [s for s in preset.train.maps if not mapgen.is_procedural(s)]  # generated: no file
        maps = mapgen.load_maps(files)
        assert [m.name for m in maps] == [Path(s).stem for s in files], name
        assert all(Path(m.source).parent == bundled_maps_dir() for m in maps)
    if folder == "repository":  # the older path form keeps working where the file is
        assert mapgen.load_maps(["maps/test_1.yaml"])[0].name == "test_1"


# --------------------------------------------------------------------------- unknown cells


def nav2_map(folder: Path, **fields) -> Path:
    """A map as nav2's map_saver writes it: free 254, occupied 0, unknown 205, free_thresh 0.25."""
    img = np.full((4, 6), FREE, np.uint8)
    img[0, :] = OCC
    img[2:, 4:] = UNKNOWN  # 4 unknown cells
    folder.mkdir(parents=True, exist_ok=True)
    return write_map(folder, pgm_bytes(img), stem="nav2", **{"free_thresh": 0.25, **fields})


def test_unknown_grey_read_as_free_warns_once_naming_file_and_numbers(tmp_path: Path) -> None:
    path = nav2_map(tmp_path)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("default")  # Python's own: each message once
        for _ in range(3):
            m, reading = read_map(path)
    assert len(caught) == 1 and caught[0].category is MapWarning
    text = str(caught[0].message)
    assert str(path) in text and "free_thresh 0.25" in text and "p = 0.1961" in text
    assert "4 of 4 unknown cells" in text and ":unknown=obstacle" in text
    assert not m.occupied[:2, 4:].any()  # rows flipped: the unknown corner is at the bottom
    counts = (reading.unknown_cells, reading.unknown_free_cells, reading.unknown_grey_cells)
    assert counts == (4, 4, 4)
    assert reading.unknown_obstacle_cells == 0 and reading.unknown_as_obstacle_from == "default"
    assert reading.free_cells == 18 and reading.cells == 24
    unknown = np.zeros((4, 6), bool)
    unknown[:2, 4:] = True  # image rows 2..3 are map rows 0..1
    np.testing.assert_array_equal(reading.unknown, unknown)


def test_unknown_as_obstacle_from_yaml_argument_or_spec(tmp_path: Path) -> None:
    plain, keyed = nav2_map(tmp_path), nav2_map(tmp_path / "k", unknown_as_obstacle=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error", MapWarning)  # no warning once unknown cells are obstacles
        by_arg, reading = read_map(plain, unknown_as_obstacle=True)
        (by_spec,) = mapgen.load_maps([f"{plain}:unknown=obstacle"])
        by_yaml, yaml_reading = read_map(keyed)
    for m in (by_arg, by_spec, by_yaml):
        assert m.occupied[:2, 4:].all() and m.occupied.sum() == 6 + 4 and m.name == "nav2"
    assert reading.unknown_as_obstacle and reading.unknown_as_obstacle_from == "argument"
    assert yaml_reading.unknown_as_obstacle_from == "yaml"
    assert reading.unknown_obstacle_cells == 4 and reading.free_cells == 14
    with pytest.warns(MapWarning):  # `:unknown=thresholds` overrides the YAML key
        (thresholds,) = mapgen.load_maps([f"{keyed}:unknown=thresholds"])
    assert not thresholds.occupied[:2, 4:].any()


def test_unknown_cells_by_mode(tmp_path: Path) -> None:
    img = np.array([[FREE, OCC, 100, UNKNOWN, 230]], np.uint8)  # p: 0, 1, .61, .196, .098
    _, trinary = read_map(write_map(tmp_path, pgm_bytes(img)))
    assert (trinary.unknown_cells, trinary.unknown_free_cells) == (2, 0)  # 100 (band) and 205
    _, scale = read_map(write_map(tmp_path, pgm_bytes(img), mode="scale"))
    assert (scale.unknown_cells, scale.unknown_grey_cells) == (1, 1)  # the band is partial
    raw = np.array([[0, 50, 100, 101, 255]], np.uint8)
    m, reading = read_map(write_map(tmp_path, pgm_bytes(raw), mode="raw", free_thresh=0.6))
    np.testing.assert_array_equal(m.occupied, [[0, 0, 1, 1, 1]])
    assert (reading.unknown_cells, reading.unknown_free_cells) == (2, 0)  # above 100


def test_bad_map_options_name_spec_and_option(tmp_path: Path) -> None:
    path = nav2_map(tmp_path)
    cases = {
        f"{path}:unknown=maybe": ("unknown", "one of obstacle, thresholds"),
        f"{path}:colour=red": ("spec", "map options unknown=obstacle|thresholds"),
        f"{path}:unknown=obstacle:unknown=obstacle": ("unknown", "the option once"),
    }
    for spec, (field, expected) in cases.items():
        with pytest.raises(MapError) as info:
            mapgen.load_maps([spec])
        assert info.value.path == spec and info.value.field == field
        assert expected in info.value.expected
    with pytest.raises(MapError) as info:
        load_map(nav2_map(tmp_path, unknown_as_obstacle="sometimes"))
    assert info.value.field == "unknown_as_obstacle" and "0, 1, true or false" in str(info.value)
    assert mapgen.split_map_spec("C:\\maps\\a.yaml") == ("C:\\maps\\a.yaml", {})
    assert mapgen.split_map_spec("test_1:unknown=obstacle") == ("test_1", {"unknown": "obstacle"})
    # Options work on bundled names too.
    assert mapgen.load_maps(["test_1:unknown=obstacle"])[0].name == "test_1"


# --------------------------------------------------------------------------- inspect


def test_inspect_report_and_preview(tmp_path: Path) -> None:
    from jaxnav.maps.inspection import format_report, inspect_map, write_inspection_preview

    report, m = inspect_map(nav2_map(tmp_path), radius=0.1)
    assert (
        report.shape == (4, 6)
        and report.size_m == pytest.approx((0.3, 0.2))
        and report.resolution == 0.05
    )
    assert report.free_cells == 18 and report.free_area_m2 == pytest.approx(18 * 0.05**2)
    assert report.free_percent == pytest.approx(75.0)
    text = format_report(report)
    for expected in (
        "6 x 4 cells (W x H), 0.3 x 0.2 m",
        "trinary mode, negate 0; free below p 0.25, occupied above p 0.65",
        "4 cells (4 of the grey 205): 0 read as obstacles, 4 as free; unknown_as_obstacle off",
        "warning     free_thresh 0.25 is above p = 0.1961",
    ):
        assert expected in text, text
    forced, _ = inspect_map(f"{nav2_map(tmp_path)}:unknown=obstacle", radius=0.1)
    assert "4 read as obstacles, 0 as free; unknown_as_obstacle on (asked for)" in format_report(
        forced
    )
    out = write_inspection_preview(report, m, tmp_path / "p" / "nav2.png")
    with Image.open(out) as img:
        assert img.size[0] / img.size[1] == pytest.approx(6 / 4) and max(img.size) <= 800
        codes = np.asarray(img)
    assert set(np.unique(codes)) <= {0, 1, 2, 3, 5} and 3 in codes and 5 in codes


def test_inspect_command_on_a_bundled_map(tmp_path: Path, capsys) -> None:
    from jaxnav.maps.__main__ import main

    out = tmp_path / "test_1.png"
    assert main(["inspect", "maps/test_1.yaml", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "800 x 800 cells (W x H), 40 x 40 m" in text and "0.05 m per cell" in text
    assert "1 connected free region for a robot of radius 0.175 m" in text
    assert "unknown     0 cells; unknown_as_obstacle off (default)" in text
    assert out.is_file() and f"preview     {out}" in text
    assert main(["inspect", "nowhere.yaml"]) == 2
    assert "nowhere.yaml: field 'file'" in capsys.readouterr().err
