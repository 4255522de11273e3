"""Running the sweep: train (or resume, or skip) and evaluate each combination through the
Python APIs (`jaxnav.run.loop.start`, `jaxnav.run.evaluate.evaluate_run`), resumably."""

from __future__ import annotations

import contextlib
import io
import json
import os
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from jaxnav.experiments.protocol import (
    ALGOS,
    REWARDS,
    SCALES,
    SIM2SIM_MAPS,
    TEST_MAPS,
    VARIANTS,
    Combo,
    Scale,
    combos,
    train_configs,
)
from jaxnav.experiments.tables import report

FAST_COMPILE_FLAGS = (
    "--xla_backend_optimization_level=0",
    "--xla_cpu_use_fusion_emitters=false",
    "--xla_llvm_disable_expensive_passes=true",
)
"""XLA flags `python -m jaxnav.experiments paper --scale tiny` runs with (the command line only):
a tiny run spends its time compiling, and these cut XLA's CPU compile time about 3x (measured
on the tiny training program; 2.4x on the seed-batch test of `tests/test_training.py`). They
change float rounding: that test's vmapped seed drifted 2e-4 from the seed alone after 20
updates under them (2026-12-21; < 1e-4 without, and a NaN seen once on 2026-12-20 did not
recur), so tiny-scale numbers are smoke checks, never results. The tests' subprocesses compile
with them (tests/conftest.py)."""


def with_fast_compile_flags(xla_flags: str) -> str:
    """An $XLA_FLAGS value: `xla_flags` with the FAST_COMPILE_FLAGS it lacks appended."""
    have = xla_flags.split()
    return " ".join([*have, *(f for f in FAST_COMPILE_FLAGS if f not in have)])


def use_fast_compile() -> bool:
    """Add FAST_COMPILE_FLAGS to $XLA_FLAGS unless a JAX backend has already started (then the
    flags could no longer apply); returns whether they are in effect."""
    have = os.environ.get("XLA_FLAGS", "")
    if with_fast_compile_flags(have) == " ".join(have.split()):
        return True
    try:
        from jax._src import xla_bridge

        started = xla_bridge.backends_are_initialized()
    except (ImportError, AttributeError):
        started = True  # cannot tell: leave XLA alone
    if started:
        return False
    os.environ["XLA_FLAGS"] = with_fast_compile_flags(have)
    return True


@dataclass
class ComboLog:
    """What the sweep did for one combination (kept in results.json)."""

    train: str = "pending"  # trained | resumed | skipped | failed (exit N)
    test_eval: str = "pending"  # evaluated | skipped | failed (exit N) | not run
    sim2sim_eval: str = "pending"
    train_s: float = 0.0
    eval_s: float = 0.0
    errors: list[str] = field(default_factory=list)


# --------------------------------------------------------------------------- running


def has_checkpoint(run_dir: Path) -> bool:
    """Whether train.py left at least one checkpoint step folder in `run_dir`."""
    ckpt = run_dir / "checkpoints"
    return ckpt.is_dir() and any(p.is_dir() and p.name.isdigit() for p in ckpt.iterdir())


def eval_done(path: Path, stems: Sequence[str], trials: int) -> bool:
    """Whether `path` is an eval.py output with every map of `stems` at `trials` trials."""
    try:
        maps = json.loads(path.read_text())["maps"]
        return all(int(maps[s]["trials"]) == trials for s in stems)
    except (OSError, ValueError, KeyError, TypeError):
        return False


def train_state(combo: Combo) -> str:
    """`done` (summary.json present), `resume` (a checkpoint, no summary) or `new`."""
    if (combo.run_dir / "summary.json").is_file():
        return "done"
    return "resume" if has_checkpoint(combo.run_dir) else "new"


class Interrupted(Exception):
    """Training stopped by a signal (exit 130/143): the sweep stops too (it is resumable)."""

    def __init__(self, code: int):
        super().__init__(f"stopped by a signal (exit {code})")
        self.code = code


def _quietly(call: Callable[[], int], quiet: bool) -> int:
    """`call()`'s exit status; its stdout and stderr go to a string when quiet, shown if it
    fails."""
    if not quiet:
        return call()
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
        code = call()
    if code:
        sys.stderr.write(sink.getvalue()[-4000:])
    return code


def train_combo(combo: Combo, scale: Scale, resume: bool) -> int:
    """Train a combination into its run folder, or continue it from its config.json; returns
    the exit status of `jaxnav.run.loop.start`."""
    from jaxnav.run.folder import read_config
    from jaxnav.run.loop import start

    if resume:
        saved = read_config(combo.run_dir)
        return start(saved.train, saved.run.replace(out=None), resume=combo.run_dir)
    cfg, run = train_configs(combo, scale)
    return start(cfg, run, preset=scale.preset)


def evaluate_combo(combo: Combo, scale: Scale, which: str) -> int:
    """Evaluate a trained combination on the test maps (`which` = "test", default fidelity) or
    the sim-to-sim maps (realistic fidelity); writes its eval JSON and returns 0, or 2 with a
    message when the run cannot be evaluated."""
    from jaxnav.config import ConfigError
    from jaxnav.run.evaluate import evaluate_run

    stems, trials, fidelity, out = (
        (TEST_MAPS, scale.test_trials, "default", combo.test_json)
        if which == "test"
        else (SIM2SIM_MAPS, scale.sim2sim_trials, "realistic", combo.sim2sim_json)
    )
    try:
        evaluate_run(
            combo.run_dir,
            list(stems),
            trials=trials,
            max_steps=scale.eval_max_steps,
            fidelity=fidelity,
            seed=0,
            out=out,
        )
    except ConfigError as err:
        print(f"experiments: cannot evaluate {combo.run_dir}: {err}", file=sys.stderr)
        return 2
    return 0


def run_combo(combo: Combo, scale: Scale, quiet: bool = False) -> ComboLog:
    """Train (or resume, or skip) and evaluate one combination; returns what was done."""
    log = ComboLog()
    combo.run_dir.parent.mkdir(parents=True, exist_ok=True)
    state = train_state(combo)
    if state == "done":
        log.train = "skipped"
    else:
        t0 = time.time()
        print(f"experiments: training {combo.name} ({'resume' if state == 'resume' else 'new'})")
        code = _quietly(lambda: train_combo(combo, scale, state == "resume"), quiet)
        log.train_s = round(time.time() - t0, 2)
        if code in (130, 143):
            raise Interrupted(code)
        if code or not (combo.run_dir / "summary.json").is_file():
            log.train = f"failed (exit {code})"
            log.test_eval = log.sim2sim_eval = "not run"
            log.errors.append(f"training exited {code}")
            return log
        log.train = "resumed" if state == "resume" else "trained"
    t0 = time.time()
    for which, path, stems, trials in (
        ("test", combo.test_json, TEST_MAPS, scale.test_trials),
        ("sim2sim", combo.sim2sim_json, SIM2SIM_MAPS, scale.sim2sim_trials),
    ):
        attr = f"{which}_eval"
        if eval_done(path, stems, trials):
            setattr(log, attr, "skipped")
            continue
        print(f"experiments: evaluating {combo.name} on {', '.join(stems)}")
        code = _quietly(lambda which=which: evaluate_combo(combo, scale, which), quiet)
        if code or not eval_done(path, stems, trials):
            setattr(log, attr, f"failed (exit {code})")
            log.errors.append(f"evaluation ({which}) exited {code}")
        else:
            setattr(log, attr, "evaluated")
    log.eval_s = round(time.time() - t0, 2)
    if log.train != "skipped" or "evaluated" in (log.test_eval, log.sim2sim_eval):
        _free_compiled()
    return log


def _free_compiled() -> None:
    """Drop JAX's compiled programs between combinations (each one's shapes differ)."""
    import gc

    import jax

    jax.clear_caches()
    gc.collect()


def sweep(
    scale_name: str,
    out: Path,
    algos: Sequence[str] = ALGOS,
    rewards: Sequence[str] = REWARDS,
    seeds: Sequence[int] = (0, 1, 2),
    quiet: bool = False,
    variants: Sequence[str] = VARIANTS,
) -> tuple[dict, int]:
    """Run (or continue) the sweep and write the report; returns (results doc, exit status)."""
    scale = SCALES[scale_name]
    todo = combos(out, algos, rewards, seeds, variants)
    logs: dict[str, ComboLog] = {}
    status = 0
    start = time.time()
    for i, c in enumerate(todo, 1):
        print(f"experiments: [{i}/{len(todo)}] {c.name} -> {c.run_dir}")
        try:
            logs[c.name] = run_combo(c, scale, quiet=quiet)
        except Interrupted as err:
            print(f"experiments: {c.name} {err}; run the same command again to continue")
            status = err.code
            break
        if logs[c.name].errors:
            status = 1
        log = logs[c.name]
        print(
            f"experiments: {c.name}: train {log.train} ({log.train_s:.0f} s), test "
            f"{log.test_eval}, sim2sim {log.sim2sim_eval} ({log.eval_s:.0f} s)"
        )
    doc = report(out, scale_name, algos, rewards, seeds, logs, variants)
    print(f"experiments: {len(todo)} combinations in {time.time() - start:.0f} s; wrote")
    for name in ("tables.md", "records.csv", "results.json", "reward_curves.png"):
        print(f"  {out / name}")
    return doc, status
