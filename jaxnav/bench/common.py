"""What every benchmark shares: progress lines on stderr, provenance (machine, commit, source
digest), its command-line parser, its JSON document on stdout, and the uniform random actions the
simulator benchmarks drive robots with."""

from __future__ import annotations

import argparse
import contextlib
import datetime
import hashlib
import importlib.metadata
import json
import os
import platform
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any, TextIO

import jax
import jax.numpy as jnp

from jaxnav.config import EnvConfig
from jaxnav.mapgen import MAPS_DIR  # the bundled maps/ folder

PACKAGE_DIR = Path(__file__).resolve().parent.parent
"""The `jaxnav` package folder (its .py files are what `source_digest` hashes)."""
REPO_ROOT = PACKAGE_DIR.parent
DEFAULT_MAP = MAPS_DIR / "train_small.yaml"
"""The map of the env and scaling benchmarks unless --map says otherwise."""

_T0 = time.perf_counter()


def log(msg: str) -> None:
    """Progress line on stderr, with seconds since import."""
    print(f"[bench {time.perf_counter() - _T0:6.1f}s] {msg}", file=sys.stderr, flush=True)


def now_utc() -> str:
    """The current time, ISO 8601 in UTC to the second."""
    return datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds")


def loadavg() -> list[float] | None:
    """The 1, 5 and 15 minute load averages, or None where the platform has none."""
    return list(os.getloadavg()) if hasattr(os, "getloadavg") else None


def machine_info() -> dict:
    """Platform, CPUs, load and JAX versions/devices."""
    try:
        usable = len(os.sched_getaffinity(0))
    except AttributeError:
        usable = os.cpu_count()
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "python": platform.python_version(),
        "cpu_count": os.cpu_count(),
        "cpus_usable": usable,
        "loadavg_start": loadavg(),
        "jax": jax.__version__,
        "jaxlib": importlib.metadata.version("jaxlib"),
        "backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
    }


def git_commit() -> str | None:
    """HEAD of the repository the package lives in, or None."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=REPO_ROOT, capture_output=True, text=True, timeout=10
        )
    except (OSError, subprocess.SubprocessError):
        return None
    if out.returncode != 0:
        return None
    return out.stdout.strip() or None


def source_digest() -> str:
    """SHA-256 over the package's .py files (path and bytes): the code measured, edits included."""
    h = hashlib.sha256()
    for f in sorted(PACKAGE_DIR.rglob("*.py")):
        h.update(str(f.relative_to(PACKAGE_DIR)).encode() + b"\0" + f.read_bytes())
    return h.hexdigest()


def provenance() -> dict:
    """`machine`, `commit` and `source_sha256` of a benchmark document."""
    return {"machine": machine_info(), "commit": git_commit(), "source_sha256": source_digest()}


def parser(name: str, doc: str) -> argparse.ArgumentParser:
    """The flag parser of benchmark `name`, described by the first paragraph of `doc`."""
    return argparse.ArgumentParser(
        prog=f"python -m jaxnav.bench {name}", description=doc.split("\n\n")[0]
    )


@contextlib.contextmanager
def stdout_to_stderr() -> Iterator[TextIO]:
    """Send all output meant for stdout to stderr, at the file-descriptor level (jaxmarl prints
    on import and resets `sys.stdout` to `sys.__stdout__`); yields a stream on the real stdout."""
    sys.stdout.flush()
    saved = os.dup(1)
    os.dup2(2, 1)
    try:
        with os.fdopen(os.dup(saved), "w") as real, contextlib.redirect_stdout(sys.stderr):
            yield real
    finally:
        sys.stdout.flush()
        sys.__stdout__.flush()
        os.dup2(saved, 1)
        os.close(saved)


def print_document(run: Callable[[], dict[str, Any]], indent: int | None = None) -> dict:
    """Call `run()` with stdout sent to stderr, then write its document as JSON on the real
    stdout: one line (the last one), or `indent`ed; returns the document."""
    with stdout_to_stderr() as real_stdout:
        doc = run()
        real_stdout.write(json.dumps(doc, indent=indent) + "\n")
    return doc


def uniform_actions(key: jax.Array, num: int, cfg: EnvConfig) -> jax.Array:
    """Physical actions [num, 2] drawn uniformly from [0, v_max] x [-w_max, w_max] of `cfg`."""
    low = jnp.array([0.0, -cfg.w_max], jnp.float32)
    high = jnp.array([cfg.v_max, cfg.w_max], jnp.float32)
    return jax.random.uniform(key, (num, 2), jnp.float32, low, high)
