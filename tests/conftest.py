"""Shared test setup: a persistent JAX compilation cache, for this process and the
`train.py`/`eval.py` subprocesses the tests start (they inherit the environment), and XLA's
quick-compile flags for both.

Every test process compiles with `jaxnav.experiments.runner.FAST_COMPILE_FLAGS` (in $XLA_FLAGS
before its backend starts; subprocesses inherit them): the suite spends most of its time
compiling, which the flags cut about 2.4x for the subprocess tests and 2.7x for the training
and env tests (measured 2026-12-21/22; CI stays within its 25 minutes on 2 cores). What the
tests check (equalities of jit and eager, vmap and loops, NumPy and JAX, resumed and whole
runs, seed batches and seeds alone) holds at any optimisation level, within the float
tolerances the tests state: the numbers change by float rounding only (a vmapped seed batch
drifts up to 2e-4 from the seed alone after 20 updates under the flags, < 1e-4 without).
The one test bound by execution rather than compilation, the end-to-end learning check of
`test_learning.py`, runs its training in a subprocess without the flags (they made it 3x
slower). `JAXNAV_TEST_XLA=default python -m pytest` runs the whole suite with XLA's default
optimisation instead, as users run (about twice as long).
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


def pytest_configure(config) -> None:
    """Put FAST_COMPILE_FLAGS in $XLA_FLAGS before this process's XLA backend starts (it reads
    them once), so this process and the subprocesses it starts compile fast; not in an xdist
    controller, whose workers inherit its environment before their own backend starts and set
    the flags themselves; not at all with JAXNAV_TEST_XLA=default."""
    controller = not hasattr(config, "workerinput") and config.option.dist != "no"
    if controller or os.environ.get("JAXNAV_TEST_XLA") == "default":
        return
    from jaxnav.experiments.runner import with_fast_compile_flags

    os.environ["XLA_FLAGS"] = with_fast_compile_flags(os.environ.get("XLA_FLAGS", ""))
    jax.devices()  # the backend starts here, with the flags
