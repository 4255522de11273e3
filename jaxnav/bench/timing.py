"""Timing several implementations under the same load: a `Runner` per implementation, warmed up,
then their timed calls alternating round-robin (`time_round_robin`)."""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import jax
import jax.numpy as jnp

from jaxnav.bench.common import log

Entry = dict[str, Any]
"""One implementation's result at one size, as it appears in the JSON."""


@dataclass
class Runner:
    """One implementation at one size, ready to time: ``carry = call(carry)`` advances `steps`
    steps (or updates) of `n` robots (or samples)."""

    n: int
    steps: int
    call: Callable[[Any], Any]
    carry: Any
    repeats: int
    warmup: int = 1
    report: Callable[[Any], dict] = lambda carry: {}  # extra fields, from the final carry
    extra: dict = field(default_factory=dict)  # fields known before timing
    may_fail: bool = False  # a peer: an exception becomes a null entry with its reason


def time_call(call: Callable[[Any], Any], carry: Any) -> tuple[Any, float]:
    """One ``carry = call(carry)``, blocked on with ``jax.block_until_ready``: (carry, seconds)."""
    t0 = time.perf_counter()
    carry = jax.block_until_ready(call(carry))
    return carry, time.perf_counter() - t0


def time_round_robin(
    runners: dict[str, Runner], size_label: str = "N"
) -> tuple[dict[str, list[float]], dict[str, list[float]], dict[str, str]]:
    """Warm every runner up, then time their calls round-robin, so that all implementations see
    the same machine load. Returns (warm-up times, timed calls, failures) per runner name; a
    runner with `may_fail` that raises is recorded in failures and not called again."""
    warm: dict[str, list[float]] = {name: [] for name in runners}
    timed: dict[str, list[float]] = {name: [] for name in runners}
    failed: dict[str, str] = {}

    def once(name: str, r: Runner, into: list[float]) -> None:
        if name in failed:
            return
        try:
            r.carry, dt = time_call(r.call, r.carry)
        except Exception as e:  # a peer that cannot run here; jaxnav errors propagate
            if not r.may_fail:
                raise
            failed[name] = f"{type(e).__name__}: {e}"
            log(f"{name}: {size_label}={r.n} failed: {failed[name]}")
        else:
            into.append(dt)

    for name, r in runners.items():
        log(f"{name}: {size_label}={r.n}, {r.steps} per call, warm-up x{r.warmup}")
        for _ in range(r.warmup):
            once(name, r, warm[name])
    for i in range(max((r.repeats for r in runners.values()), default=0)):
        for name, r in runners.items():
            if i < r.repeats:
                once(name, r, timed[name])
    return warm, timed, failed


def strong_types(tree):
    """The tree with weak types removed, so a jitted loop's output has its input's types."""
    return jax.tree.map(lambda x: jnp.asarray(x, jnp.asarray(x).dtype), tree)
