"""Shared test setup: a persistent JAX compilation cache, for this process and the
`train.py`/`eval.py` subprocesses the tests start (they inherit the environment).

The suite compiles with XLA's default optimisation. With
`jaxnav.experiments.runner.FAST_COMPILE_FLAGS` it took 28 min of tests on a slow 2-core host
(2026-12-20; 53 min without them and before that day's `slow` marks), but the seed-batch
training test then produced NaN parameters in the vmapped run: those flags change results, so
the tests do not use them.
"""

import os
from pathlib import Path

import jax

_CACHE = Path(
    os.environ.get("JAXNAV_TEST_CACHE", Path(__file__).resolve().parent.parent / ".jax_cache")
)
jax.config.update("jax_compilation_cache_dir", str(_CACHE))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
for _name, _value in (
    ("JAX_COMPILATION_CACHE_DIR", str(_CACHE)),
    ("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0.5"),
    ("JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES", "0"),
):
    os.environ.setdefault(_name, _value)

# Hypothesis profiles: `ci` (the default: a short run of every fuzz test) and `long` (the hand-run
# profile of at least 1000 cases per fuzz test: `pytest tests/test_fuzz.py tests/test_maps.py
# --hypothesis-profile=long`, or HYPOTHESIS_PROFILE=long).
from hypothesis import HealthCheck, settings  # noqa: E402

_FUZZ_HEALTH = [HealthCheck.too_slow, HealthCheck.data_too_large]
settings.register_profile("ci", max_examples=40, deadline=None, suppress_health_check=_FUZZ_HEALTH)
settings.register_profile(
    "long", max_examples=1000, deadline=None, suppress_health_check=_FUZZ_HEALTH
)
settings.register_profile(  # the soak run of each input kind, recorded in docs/guide.md
    "soak", max_examples=10_000, deadline=None, suppress_health_check=_FUZZ_HEALTH
)
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))
