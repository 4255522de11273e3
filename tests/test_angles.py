"""The vectorisable angle helpers against NumPy's float64 answers."""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

from jaxnav.sim.angles import arctan2, wrap_once


def _ulps(got: np.ndarray, want: np.ndarray) -> np.ndarray:
    return np.abs(got.astype(np.float64) - want) / np.spacing(np.abs(want).astype(np.float32))


def test_arctan2_within_four_ulps_over_all_quadrants_and_scales() -> None:
    rng = np.random.default_rng(0)
    n = 200_000
    scale = rng.choice(np.float32([1e-4, 1.0, 1e4]), n)
    y = (rng.normal(size=n) * scale).astype(np.float32)
    x = rng.normal(size=n).astype(np.float32)
    got = np.asarray(jax.jit(arctan2)(y, x))
    want = np.arctan2(y.astype(np.float64), x.astype(np.float64))
    assert np.all(np.isfinite(got))
    assert np.max(_ulps(got, want)) <= 4.0


@pytest.mark.parametrize(
    ("y", "x", "want"),
    [
        (0.0, 1.0, 0.0),
        (1.0, 0.0, math.pi / 2),
        (-1.0, 0.0, -math.pi / 2),
        (0.0, -1.0, math.pi),
        (1.0, 1.0, math.pi / 4),
        (-1.0, -1.0, -3 * math.pi / 4),
        (0.0, 0.0, 0.0),
        (math.tan(math.pi / 8), 1.0, math.pi / 8),  # the reduction's switch point
    ],
)
def test_arctan2_axes_diagonals_and_origin(y: float, x: float, want: float) -> None:
    got = float(arctan2(np.float32(y), np.float32(x)))
    assert got == pytest.approx(want, abs=4e-7)


def test_wrap_once_maps_one_turn_either_way_into_half_open_interval() -> None:
    a = np.linspace(-3 * math.pi + 1e-4, 3 * math.pi, 10_001).astype(np.float32)
    got = np.asarray(jax.jit(wrap_once)(a))
    assert np.all(got > -math.pi) and np.all(got <= math.pi + 1e-6)
    # Same angle: differs from the input by a whole number of turns.
    turns = (a.astype(np.float64) - got) / (2 * math.pi)
    np.testing.assert_allclose(turns, np.round(turns), atol=1e-6)
    assert float(wrap_once(np.float32(-math.pi))) == pytest.approx(math.pi)
    assert float(wrap_once(np.float32(0.5))) == np.float32(0.5)
