"""Angle arithmetic written in plain multiply-add-select form, so that XLA vectorises it.

XLA:CPU evaluates `jnp.arctan2` and `jnp.arctan` one element at a time (about 15 ns and 7 ns an
element on the project's 2-core CPU, against under 1 ns for the polynomial below), and
`jnp.mod` costs a division and fix-ups. The known-cell update needs a bearing for every cell
corner of an 80 x 80 grid per robot per step, so these two replacements carry most of its speed
(BENCHMARKS.md, `env`).
"""

from __future__ import annotations

import math

import jax
import jax.numpy as jnp

_TAN_PI_8 = math.tan(math.pi / 8)


def _arctan_unit(r: jax.Array) -> jax.Array:
    """arctan(r) for r in [0, 1]: Cephes' float32 reduction about pi/4 and its polynomial."""
    reduced = r > _TAN_PI_8
    x = jnp.where(reduced, (r - 1.0) / (r + 1.0), r)
    z = x * x
    p = ((8.05374449538e-2 * z - 1.38776856032e-1) * z + 1.99777106478e-1) * z - 3.33329491539e-1
    p = p * z * x + x
    return jnp.where(reduced, p + math.pi / 4, p)


def arctan2(y: jax.Array, x: jax.Array) -> jax.Array:
    """Four-quadrant arctan(y / x) in [-pi, pi], within 4 float32 ulps of the exact value.

    arctan2(0, 0) is 0 (and pi for x < 0); signed zeros are not distinguished.
    """
    ax, ay = jnp.abs(x), jnp.abs(y)
    big, small = jnp.maximum(ax, ay), jnp.minimum(ax, ay)
    a = _arctan_unit(small / jnp.where(big > 0, big, 1.0))
    a = jnp.where(ay > ax, math.pi / 2 - a, a)
    a = jnp.where(x < 0, math.pi - a, a)
    return jnp.where(y < 0, -a, a)


def wrap_once(a: jax.Array) -> jax.Array:
    """Angle wrapped to (-pi, pi], for inputs in (-3 pi, 3 pi] (one turn off at most)."""
    a = jnp.where(a > math.pi, a - 2.0 * math.pi, a)
    return jnp.where(a <= -math.pi, a + 2.0 * math.pi, a)
