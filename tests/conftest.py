"""Shared test setup: a persistent JAX compilation cache, for this process and the
`train.py`/`eval.py` subprocesses the tests start (they inherit the environment), and XLA's
quick-compile flags for those subprocesses only.

In-process tests compile with XLA's default optimisation, as users run: the simulator's, the
learners' and the evaluation's numbers are checked there. Subprocesses (`train.py`, `eval.py`, the
experiment and bench CLIs, the notebooks, an installed wheel) get
`jaxnav.experiments.runner.FAST_COMPILE_FLAGS` in $XLA_FLAGS: those tests check files, flags,
resume, signals and provenance, and spend their time compiling, which the flags cut about 2.4x
(measured on the seed-batch training test, 2026-12-21). A resumed run and its reference compile
with the same flags, so bit-exact resume still holds; the numbers themselves change by float
rounding (a vmapped seed batch drifted 2e-4 from the seed alone after 20 updates under them,
against < 1e-4 without), which is why in-process tests keep the defaults.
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
    """Start this process's XLA backend with default flags, then put FAST_COMPILE_FLAGS in the
    environment its subprocesses inherit (not in an xdist controller: its workers inherit its
    environment before their own backend starts, and set the flags themselves)."""
    controller = not hasattr(config, "workerinput") and config.option.dist != "no"
    if controller or os.environ.get("JAXNAV_TEST_SUBPROCESS_FLAGS") == "default":
        return
    from jaxnav.experiments.runner import with_fast_compile_flags

    jax.devices()  # the backend reads $XLA_FLAGS once, here: in-process tests keep the defaults
    os.environ["XLA_FLAGS"] = with_fast_compile_flags(os.environ.get("XLA_FLAGS", ""))
