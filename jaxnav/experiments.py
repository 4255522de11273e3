"""`python -m jaxnav.experiments paper`: the paper's reward x algorithm sweep, Tables 3-5, Fig. 5.

Trains every combination of {SAC, TD3} x {ours, cimurs, hu, grando} x seeds with `train.py`
(`jaxnav.cli_train.main`, in-process) on the three training maps, one run folder per combination
(`DIR/<algo>-<reward>-seed<k>`), evaluates each run with `eval.py` (`jaxnav.cli_eval.main`) on
the test maps (default fidelity) and the sim-to-sim maps (realistic fidelity), and writes

* `DIR/tables.md`: the analogues of the paper's Tables 3 (TD3 on test maps 1-3), 4 (SAC, the
  same; numbered as in the paper, whose TD3 table comes first) and 5 (sim-to-sim: TD3-hu,
  SAC-hu, SAC-ours, plus every evaluated combination), each cell the success rate with its 95 %
  Clopper-Pearson interval, the paper's numbers beside them, and per row whether ours' interval
  overlaps the next best column's;
* `DIR/results.json`: every EvalRecord, the pooled rates and intervals, the significance marks;
* `DIR/reward_curves.png`: moving average of the episode return against episodes from each
  run's `metrics.csv`, one panel per reward, TD3 red and SAC blue (the paper's reward figure).

Seeds run sequentially (one after another, like every combination); with several seeds a
column pools the trials of all seeds (the interval then ignores the spread between seeds, which
`results.json` lists per seed).

Every step is resumable and skipped when done: a run folder with `summary.json` is trained, one
with a checkpoint but no summary is continued with `--resume`, and an evaluation whose JSON
exists (with the expected maps and trial count) is not repeated. An interrupted sweep therefore
continues where it stopped when the same command runs again.

Scales (`SCALES`): `tiny` (seconds per combination; tests, CI, notebooks), `quick` (the whole
8-combination sweep on a 2-core CPU within 2 hours, about 75 min estimated), `full` (the
paper's protocol for an accelerator: the `paper` preset, 500 / 200 trials, the global map
schedule).
"""

from __future__ import annotations

import argparse
import contextlib
import datetime as _dt
import io
import json
import math
import os
import sys
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent
MAPS_DIR = REPO_ROOT / "maps"
TRAIN_MAPS = ("train_small", "train_medium", "train_large")
"""Training maps (SPEC §9), as stems under maps/."""
TEST_MAPS = ("test_1", "test_2", "test_3")
"""Test maps of Tables 3 and 4 (default fidelity)."""
SIM2SIM_MAPS = ("sim2sim_1", "sim2sim_2")
"""Second-fidelity maps of Table 5 (evaluated with `--fidelity realistic`)."""
ALGOS = ("sac", "td3")
REWARDS = ("cimurs", "hu", "grando", "ours")
"""In the paper's column order (Tables 3 and 4: Cimurs, Hu, Grando, ours)."""
TABLE5_COLUMNS = (("td3", "hu"), ("sac", "hu"), ("sac", "ours"))
"""The paper's Table 5 columns: TD3-Hu, SAC-Hu, SAC-ours."""
CI_LEVEL = "0.95"
"""Interval shown in the tables and used for the significance marks."""

PAPER = {
    "td3": {
        "test_1": {"cimurs": 63.4, "hu": 81.6, "grando": 56.2, "ours": 86.4},
        "test_2": {"cimurs": 51.4, "hu": 54.2, "grando": 36.6, "ours": 57.2},
        "test_3": {"cimurs": 18.2, "hu": 38.4, "grando": 33.8, "ours": 42.0},
    },
    "sac": {
        "test_1": {"cimurs": 80.2, "hu": 88.8, "grando": 64.8, "ours": 95.2},
        "test_2": {"cimurs": 61.0, "hu": 61.6, "grando": 45.2, "ours": 83.0},
        "test_3": {"cimurs": 35.6, "hu": 34.2, "grando": 31.6, "ours": 59.4},
    },
    "sim2sim": {
        "sim2sim_1": {"td3-hu": 75.0, "sac-hu": 83.5, "sac-ours": 91.0},
        "sim2sim_2": {"td3-hu": 72.5, "sac-hu": 76.5, "sac-ours": 92.5},
    },
}
"""Success rates (%) of the paper: Tables 3 (TD3), 4 (SAC) and 5 (CoppeliaSim maps 1-2)."""


@dataclass(frozen=True)
class Scale:
    """Budget of one combination at a sweep scale."""

    preset: str  # train.py preset
    train_flags: tuple[str, ...]  # extra train.py flags (budget, logging, checkpoints)
    map_schedule: str  # train.py --map-schedule
    train_eval_trials: int  # train.py's own end-of-run evaluation on the training maps
    test_trials: int  # eval.py trials per test map
    sim2sim_trials: int  # eval.py trials per sim-to-sim map
    eval_max_steps: int  # eval.py --max-steps (SPEC §8: 1500)
    curve_window: int  # episodes in the reward-curve moving average
    note: str  # what it is for and what it costs


SCALES: dict[str, Scale] = {
    "tiny": Scale(
        preset="smoke",
        train_flags=tuple(
            "--num-envs 4 --total-steps 96 --warmup-steps 32 --batch-size 16 --buffer-size 256 "
            "--hidden 16 16 --log-every 8 --checkpoint-every 24".split()
        ),
        map_schedule="per-robot",
        train_eval_trials=1,
        test_trials=2,
        sim2sim_trials=2,
        eval_max_steps=40,
        curve_window=5,
        note="smoke-sized: about 35 s per combination on 2 CPU cores, nearly all of it "
        "compiling (about 15 s with a warm JAX compilation cache); tests, CI and the "
        "notebooks; the numbers mean nothing",
    ),
    "quick": Scale(
        preset="default",
        train_flags=tuple(
            "--num-envs 32 --updates-per-iter 2 --total-steps 512000 --delayed-horizon 10 "
            "--log-every 500 --checkpoint-every 5000".split()
        ),
        map_schedule="per-robot",
        train_eval_trials=15,
        test_trials=150,
        sim2sim_trials=100,
        eval_max_steps=1500,
        curve_window=500,
        note="the 8-combination sweep on a quiet 2-core CPU in about 75 min (under 2 h even "
        "if the estimate is 50 % low): default preset (2x256) with 32 robots and 2 updates "
        "per iteration for 512 k transitions (~7 min at ~1 200 transitions/s on the three "
        "training maps), then 150 trials per test map and 100 per sim-to-sim map (~1.6 min, "
        "most trials timing out) and compiles (~0.5 min): ~9.5 min per combination",
    ),
    "full": Scale(
        preset="paper",
        train_flags=(),
        map_schedule="global",
        train_eval_trials=200,
        test_trials=500,
        sim2sim_trials=200,
        eval_max_steps=1500,
        curve_window=500,
        note="the paper's protocol (SPEC §7-§8): 3x512 networks, one update per transition, "
        "20 000 episodes, global map switches every 500 episodes; 500 / 200 trials; for an "
        "accelerator",
    ),
}
"""Per-combination budgets of the sweep scales."""

FAST_COMPILE_FLAGS = (
    "--xla_backend_optimization_level=0",
    "--xla_cpu_use_fusion_emitters=false",
    "--xla_llvm_disable_expensive_passes=true",
)
"""XLA flags `python -m jaxnav.experiments paper --scale tiny` runs with (the command line only):
a tiny run spends its time compiling, and these cut XLA's CPU compile time about 3x (measured
on the tiny training program); they change speed, not results."""


def use_fast_compile() -> bool:
    """Add FAST_COMPILE_FLAGS to $XLA_FLAGS unless a JAX backend has already started (then the
    flags could no longer apply); returns whether they are in effect."""
    have = os.environ.get("XLA_FLAGS", "").split()
    missing = [f for f in FAST_COMPILE_FLAGS if f not in have]
    if not missing:
        return True
    try:
        from jax._src import xla_bridge

        started = xla_bridge.backends_are_initialized()
    except (ImportError, AttributeError):
        started = True  # cannot tell: leave XLA alone
    if started:
        return False
    os.environ["XLA_FLAGS"] = " ".join([*have, *missing])
    return True


@dataclass
class Combo:
    """One (algo, reward, seed) of the sweep and where its files go."""

    algo: str
    reward: str
    seed: int
    run_dir: Path

    @property
    def name(self) -> str:
        """`<algo>-<reward>-seed<k>`, the run folder's name."""
        return f"{self.algo}-{self.reward}-seed{self.seed}"

    @property
    def test_json(self) -> Path:
        return self.run_dir / "eval_test.json"

    @property
    def sim2sim_json(self) -> Path:
        return self.run_dir / "eval_sim2sim.json"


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


def map_path(stem: str) -> str:
    """maps/<stem>.yaml, relative to the repository root when that is the working folder."""
    p = MAPS_DIR / f"{stem}.yaml"
    try:
        return str(p.relative_to(Path.cwd()))
    except ValueError:
        return str(p)


def train_argv(combo: Combo, scale: Scale, resume: bool) -> list[str]:
    """train.py flags for a combination (identical on resume, except --resume for --out)."""
    maps = (run_maps(combo.run_dir) if resume else None) or [map_path(s) for s in TRAIN_MAPS]
    argv = [
        "--preset", scale.preset,
        "--algo", combo.algo,
        "--reward", combo.reward,
        "--seed", str(combo.seed),
        "--map-schedule", scale.map_schedule,
        "--eval-trials", str(scale.train_eval_trials),
        *scale.train_flags,
        "--maps", *maps,
    ]  # fmt: skip
    return [*argv, "--resume" if resume else "--out", str(combo.run_dir)]


def run_maps(run_dir: Path) -> list[str] | None:
    """The training-map paths a run folder's config.json names, when they are the training
    maps and exist from here (a resume must pass them exactly as the run did); else None."""
    try:
        maps = json.loads((run_dir / "config.json").read_text())["train"]["maps"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    ok = [Path(m).stem for m in maps] == list(TRAIN_MAPS) and all(Path(m).is_file() for m in maps)
    return list(maps) if ok else None


def eval_argv(combo: Combo, scale: Scale, which: str) -> list[str]:
    """eval.py flags for the test (`which` = "test") or sim-to-sim evaluation of a run."""
    stems, trials, fidelity, out = (
        (TEST_MAPS, scale.test_trials, "default", combo.test_json)
        if which == "test"
        else (SIM2SIM_MAPS, scale.sim2sim_trials, "realistic", combo.sim2sim_json)
    )
    argv = ["--run", str(combo.run_dir)]
    for s in stems:
        argv += ["--map", map_path(s)]
    return argv + [
        "--trials", str(trials),
        "--max-steps", str(scale.eval_max_steps),
        "--fidelity", fidelity,
        "--seed", "0",
        "--out", str(out),
    ]  # fmt: skip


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


def _call(main, argv: list[str], quiet: bool) -> int:
    """`main(argv)` in this process (its exit status; a SystemExit is returned as one);
    stdout and stderr go to a string when quiet, shown if it fails."""

    def call() -> int:
        try:
            return int(main(argv) or 0)
        except SystemExit as err:  # tyro's answer to flags it cannot parse
            return err.code if isinstance(err.code, int) else 1

    if not quiet:
        return call()
    sink = io.StringIO()
    with contextlib.redirect_stdout(sink), contextlib.redirect_stderr(sink):
        code = call()
    if code:
        sys.stderr.write(sink.getvalue()[-4000:])
    return code


class Interrupted(Exception):
    """train.py stopped by a signal (exit 130/143): the sweep stops too (it is resumable)."""

    def __init__(self, code: int):
        super().__init__(f"stopped by a signal (exit {code})")
        self.code = code


def run_combo(combo: Combo, scale: Scale, quiet: bool = False) -> ComboLog:
    """Train (or resume, or skip) and evaluate one combination; returns what was done."""
    from jaxnav import cli_eval, cli_train

    log = ComboLog()
    combo.run_dir.parent.mkdir(parents=True, exist_ok=True)
    state = train_state(combo)
    if state == "done":
        log.train = "skipped"
    else:
        t0 = time.time()
        print(f"experiments: training {combo.name} ({'resume' if state == 'resume' else 'new'})")
        code = _call(cli_train.main, train_argv(combo, scale, state == "resume"), quiet)
        log.train_s = round(time.time() - t0, 2)
        if code in (130, 143):
            raise Interrupted(code)
        if code or not (combo.run_dir / "summary.json").is_file():
            log.train = f"failed (exit {code})"
            log.test_eval = log.sim2sim_eval = "not run"
            log.errors.append(f"train.py exited {code}")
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
        code = _call(cli_eval.main, eval_argv(combo, scale, which), quiet)
        if code or not eval_done(path, stems, trials):
            setattr(log, attr, f"failed (exit {code})")
            log.errors.append(f"eval.py ({which}) exited {code}")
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


def combos(out: Path, algos, rewards, seeds) -> list[Combo]:
    """The sweep's combinations in run order: seed, then algo, then reward."""
    return [Combo(a, r, s, out / f"{a}-{r}-seed{s}") for s in seeds for a in algos for r in rewards]


# --------------------------------------------------------------------------- results


def _load_maps(path: Path) -> dict:
    try:
        return json.loads(path.read_text())["maps"]
    except (OSError, ValueError, KeyError):
        return {}


def pooled(records: Sequence[dict]) -> dict | None:
    """Successes and trials summed over seeds, with the Clopper-Pearson intervals."""
    from jaxnav.evaluation import CI_LEVELS, clopper_pearson

    if not records:
        return None
    k = sum(int(r["successes"]) for r in records)
    n = sum(int(r["trials"]) for r in records)
    return {
        "trials": n,
        "successes": k,
        "success_rate": k / n,
        "collision_rate": sum(int(r["collisions"]) for r in records) / n,
        "timeout_rate": sum(int(r["timeouts"]) for r in records) / n,
        "stuck": sum(int(r.get("stuck", 0)) for r in records),
        "ci": {f"{lvl:.2f}": list(clopper_pearson(k, n, lvl)) for lvl in CI_LEVELS},
        "per_seed": [float(r["success_rate"]) for r in records],
        "seeds": len(records),
    }


def compare(cells: dict[str, dict | None], ours: str) -> dict | None:
    """Ours against the best other column (by success rate): do their 95 % intervals overlap?"""
    mine = cells.get(ours)
    others = {k: v for k, v in cells.items() if k != ours and v is not None}
    if mine is None or not others:
        return None
    best = max(others, key=lambda k: (others[k]["success_rate"], k))
    lo, hi = mine["ci"][CI_LEVEL]
    olo, ohi = others[best]["ci"][CI_LEVEL]
    overlap = lo <= ohi and olo <= hi
    return {
        "ours": ours,
        "next_best": best,
        "ours_rate": mine["success_rate"],
        "next_best_rate": others[best]["success_rate"],
        "ours_ci": [lo, hi],
        "next_best_ci": [olo, ohi],
        "overlap": overlap,
        "significant": not overlap,
        "ours_better": mine["success_rate"] > others[best]["success_rate"],
    }


def collect(out: Path, todo: Sequence[Combo]) -> dict:
    """Per-combination records and the pooled per-(algo, reward) cells of Tables 3-5."""
    per_combo: dict[str, dict] = {}
    by_key: dict[tuple[str, str], dict[str, list]] = {}
    for c in todo:
        test, sim = _load_maps(c.test_json), _load_maps(c.sim2sim_json)
        summary = {}
        with contextlib.suppress(OSError, ValueError):
            summary = json.loads((c.run_dir / "summary.json").read_text())
        per_combo[c.name] = {
            "algo": c.algo,
            "reward": c.reward,
            "seed": c.seed,
            "run": os.path.relpath(c.run_dir, out),
            "episodes": summary.get("episodes"),
            "env_steps": summary.get("env_steps"),
            "param_checksum": summary.get("param_checksum"),
            "test": test,
            "sim2sim": sim,
        }
        slot = by_key.setdefault((c.algo, c.reward), {})
        for stem, rec in {**test, **sim}.items():
            slot.setdefault(stem, []).append(rec)
    cells = {
        f"{a}-{r}": {stem: pooled(recs) for stem, recs in maps.items()}
        for (a, r), maps in by_key.items()
    }
    return {"combinations": per_combo, "cells": cells}


def tables(cells: dict, algos: Sequence[str], rewards: Sequence[str]) -> list[dict]:
    """Tables 3 (TD3), 4 (SAC) and 5 (sim-to-sim) as rows of cells with significance marks."""
    out = []
    for number, algo in ((3, "td3"), (4, "sac")):
        if algo not in algos:
            continue
        cols = [f"{algo}-{r}" for r in REWARDS if r in rewards]
        rows = []
        for i, stem in enumerate(TEST_MAPS, 1):
            row = {c: cells.get(c, {}).get(stem) for c in cols}
            rows.append(
                {
                    "map": stem,
                    "label": f"Map {i} ({stem})",
                    "cells": row,
                    "paper": {f"{algo}-{r}": PAPER[algo][stem][r] for r in REWARDS},
                    "significance": compare(row, f"{algo}-ours"),
                }
            )
        out.append(
            {
                "number": number,
                "title": f"{algo.upper()}: success on the untrained test maps",
                "columns": cols,
                "rows": rows,
            }
        )
    every = [f"{a}-{r}" for a in ALGOS if a in algos for r in REWARDS if r in rewards]
    paper_cols = [f"{a}-{r}" for a, r in TABLE5_COLUMNS]
    for number, cols, title in (
        ("5", [c for c in paper_cols if c in every], "sim-to-sim (realistic fidelity)"),
        ("5b", every, "sim-to-sim, every combination"),
    ):
        if not cols or (number == "5b" and cols == [c for c in paper_cols if c in every]):
            continue  # nothing to show, or the same columns as Table 5
        rows = []
        for i, stem in enumerate(SIM2SIM_MAPS, 1):
            row = {c: cells.get(c, {}).get(stem) for c in cols}
            rows.append(
                {
                    "map": stem,
                    "label": f"Sim-to-sim map {i} ({stem})",
                    "cells": row,
                    "paper": dict(PAPER["sim2sim"][stem]),
                    "significance": compare(row, "sac-ours"),
                }
            )
        out.append({"number": number, "title": title, "columns": cols, "rows": rows})
    return out


def _label(col: str) -> str:
    algo, reward = col.split("-", 1)
    return f"{algo.upper()}-{'Ours' if reward == 'ours' else reward.capitalize()}"


def _cell(c: dict | None, bold: bool) -> str:
    if c is None:
        return "–"
    lo, hi = c["ci"][CI_LEVEL]
    text = f"{100 * c['success_rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"
    return f"**{text}**" if bold else text


def _sig_text(s: dict | None) -> str:
    if s is None:
        return "–"
    rel = "higher" if s["ours_better"] else "not higher"
    if s["overlap"]:
        return f"overlaps {_label(s['next_best'])} (not significant)"
    return f"disjoint from {_label(s['next_best'])}: ours {rel} (significant)"


def markdown(doc: dict) -> str:
    """tables.md: Tables 3-5 with intervals, the paper's numbers and the significance marks."""
    scale = doc["scale"]
    b = doc["budget"]
    lines = [
        f"# Paper tables, `{scale}` scale",
        "",
        f"Success rate with its {int(float(CI_LEVEL) * 100)} % Clopper-Pearson interval; "
        f"{b['test_trials']} trials per test map and {b['sim2sim_trials']} per sim-to-sim map "
        f"per seed (timeout {b['eval_max_steps']} steps), seeds {doc['seeds']} pooled. Training: "
        f"preset `{b['preset']}` {' '.join(b['train_flags'])}, map schedule "
        f"`{b['map_schedule']}`, maps {', '.join(TRAIN_MAPS)}. Bold: the best of a row. "
        '"Ours vs next best": whether ours\' interval overlaps that of the best other column '
        "(disjoint intervals = a significant difference).",
        "",
        f"Generated {doc['generated']} (commit {doc['provenance'].get('commit') or 'unknown'}).",
    ]
    if scale == "tiny":
        lines += ["", "**Tiny scale: a smoke test of the pipeline; the numbers mean nothing.**"]
    for t in doc["tables"]:
        cols = t["columns"]
        paper_cols = list(t["rows"][0]["paper"]) if t["rows"] else []
        lines += ["", f"## Table {t['number']}: {t['title']}", ""]
        head = " | ".join(map(_label, cols))
        lines += [
            f"| Scenario/Method | {head} | ours vs next best |",
            "|---|" + "---|" * (len(cols) + 1),
        ]
        for row in t["rows"]:
            got = row["cells"]
            top = max((c["success_rate"] for c in got.values() if c is not None), default=None)
            cells = " | ".join(
                _cell(got[c], got[c] is not None and got[c]["success_rate"] == top) for c in cols
            )
            lines.append(f"| {row['label']} | {cells} | {_sig_text(row['significance'])} |")
        if t["number"] == "5b":
            continue
        lines += ["", f"Paper (Table {t['number']}, success %):", ""]
        lines.append("| Scenario/Method | " + " | ".join(map(_label, paper_cols)) + " |")
        lines.append("|---|" + "---|" * len(paper_cols))
        for row in t["rows"]:
            vals = list(row["paper"].values())
            lines.append(
                f"| {row['label']} | "
                + " | ".join(f"**{v:.1f}**" if v == max(vals) else f"{v:.1f}" for v in vals)
                + " |"
            )
    failed = {k: v for k, v in doc["log"].items() if v.get("errors")}
    if failed:
        lines += ["", "## Failures", ""]
        lines += [f"- {k}: {'; '.join(v['errors'])}" for k, v in failed.items()]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- figure


def return_curve(metrics_csv: Path, window: int) -> tuple[np.ndarray, np.ndarray]:
    """(episodes, moving average of the episode return over the last `window` episodes).

    metrics.csv has one row per chunk: the cumulative episode count, the episodes finished in
    the chunk and their mean return; the average weighs each row by its episode count.
    """
    from jaxnav.viz import read_columns

    cols = read_columns(metrics_csv)
    if not cols or "episodes" not in cols or "episode_return" not in cols:
        return np.zeros(0), np.zeros(0)
    ep = cols["episodes"]
    n = cols.get("chunk_episodes", np.diff(np.concatenate([[0.0], ep])))
    ret = cols["episode_return"]
    ok = np.isfinite(ret) & np.isfinite(ep) & (n > 0)
    ep, n, ret = ep[ok], n[ok], ret[ok]
    if not len(ep):
        return np.zeros(0), np.zeros(0)
    csum = np.concatenate([[0.0], np.cumsum(ret * n)])
    ccount = np.concatenate([[0.0], np.cumsum(n)])
    lo = np.searchsorted(ep, ep - max(window, 1), side="right")
    lo = np.minimum(lo, np.arange(len(ep)))  # at least the row itself
    idx = np.arange(1, len(ep) + 1)
    return ep, (csum[idx] - csum[lo]) / (ccount[idx] - ccount[lo])


def plot_reward_curves(
    out: Path, todo: Sequence[Combo], rewards: Sequence[str], window: int, path: Path
) -> Path:
    """The paper's reward figure: one panel per reward, TD3 red, SAC blue, one line per seed."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    panels = [r for r in REWARDS if r in rewards] + [r for r in rewards if r not in REWARDS]
    ncols = 2 if len(panels) > 1 else 1
    nrows = math.ceil(len(panels) / ncols)
    fig = Figure(figsize=(5.2 * ncols, 3.4 * nrows))
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    colors = {"td3": "tab:red", "sac": "tab:blue"}
    names = {
        "cimurs": "Reward function of Cimurs et al.",
        "hu": "Reward function of Hu et al.",
        "grando": "Reward function of Grando et al.",
        "ours": "Our reward function",
    }
    for ax, reward in zip(axes, panels, strict=False):
        seen = set()
        for c in todo:
            if c.reward != reward:
                continue
            x, y = return_curve(c.run_dir / "metrics.csv", window)
            if not len(x):
                continue
            label = c.algo.upper() if c.algo not in seen else None
            seen.add(c.algo)
            ax.plot(x, y, color=colors.get(c.algo, "tab:gray"), lw=1.4, alpha=0.85, label=label)
        ax.set_title(names.get(reward, f"Reward {reward}"), fontsize=10)
        ax.set_xlabel("episodes")
        ax.set_ylabel(f"return (moving avg, {window} ep.)")
        ax.grid(alpha=0.3)
        if seen:
            ax.legend(fontsize=8, loc="best")
        else:
            ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
    for ax in axes[len(panels) :]:
        ax.set_axis_off()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    fig.clear()
    return path


# --------------------------------------------------------------------------- report


def report(
    out: Path,
    scale_name: str,
    algos: Sequence[str],
    rewards: Sequence[str],
    seeds: Sequence[int],
    logs: dict[str, ComboLog] | None = None,
) -> dict:
    """Write results.json, tables.md and reward_curves.png from what is on disk; returns the doc."""
    from jaxnav.cli_train import provenance

    scale = SCALES[scale_name]
    todo = combos(out, algos, rewards, seeds)
    got = collect(out, todo)
    prov = provenance(int(seeds[0]) if seeds else 0)
    doc = {
        "scale": scale_name,
        "budget": asdict(scale),
        "algos": list(algos),
        "rewards": list(rewards),
        "seeds": list(seeds),
        "generated": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "provenance": prov,
        "test_maps": list(TEST_MAPS),
        "sim2sim_maps": list(SIM2SIM_MAPS),
        "ci_level": CI_LEVEL,
        "tables": tables(got["cells"], algos, rewards),
        "cells": got["cells"],
        "combinations": got["combinations"],
        "paper": PAPER,
        "log": {k: asdict(v) for k, v in (logs or {}).items()},
    }
    doc["significance"] = {
        f"table{t['number']}": {row["map"]: row["significance"] for row in t["rows"]}
        for t in doc["tables"]
    }
    out.mkdir(parents=True, exist_ok=True)
    from jaxnav.cli_eval import write_json_atomic

    write_json_atomic(out / "results.json", doc)
    (out / "tables.md").write_text(markdown(doc))
    plot_reward_curves(out, todo, rewards, scale.curve_window, out / "reward_curves.png")
    return doc


def sweep(
    scale_name: str,
    out: Path,
    algos: Sequence[str] = ALGOS,
    rewards: Sequence[str] = REWARDS,
    seeds: Sequence[int] = (0,),
    quiet: bool = False,
) -> tuple[dict, int]:
    """Run (or continue) the sweep and write the report; returns (results doc, exit status)."""
    scale = SCALES[scale_name]
    todo = combos(out, algos, rewards, seeds)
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
    doc = report(out, scale_name, algos, rewards, seeds, logs)
    print(f"experiments: {len(todo)} combinations in {time.time() - start:.0f} s; wrote")
    for name in ("tables.md", "results.json", "reward_curves.png"):
        print(f"  {out / name}")
    return doc, status


# --------------------------------------------------------------------------- CLI


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m jaxnav.experiments",
        description="Experiments that reproduce the paper's results.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    paper = sub.add_parser(
        "paper",
        help="train {SAC,TD3} x {ours,cimurs,hu,grando}, evaluate, write Tables 3-5 + curves",
        description=__doc__.split("\n\n")[0]
        + " Resumable: run the same command again to continue; finished steps are skipped. "
        + "Seeds run sequentially.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="scales:\n"
        + "\n".join(f"  {k:6s} {v.note}" for k, v in SCALES.items())
        + "\n\nfiles: DIR/<algo>-<reward>-seed<k>/ (train.py run folder + eval_test.json, "
        "eval_sim2sim.json), DIR/tables.md, DIR/results.json, DIR/reward_curves.png",
    )
    paper.add_argument("--scale", choices=sorted(SCALES), default="quick", help="budget (quick)")
    paper.add_argument("--seeds", type=int, default=1, help="seeds 0..K-1 per combination (1)")
    paper.add_argument("--out", default=None, help="results folder (runs/paper-<scale>)")
    paper.add_argument("--algos", nargs="+", choices=ALGOS, default=list(ALGOS))
    paper.add_argument("--rewards", nargs="+", default=list(REWARDS), help=" ".join(REWARDS))
    paper.add_argument(
        "--report-only",
        action="store_true",
        help="train and evaluate nothing: rebuild tables.md, results.json and the figure from "
        "the run folders already there",
    )
    paper.add_argument(
        "--quiet", action="store_true", help="hide train.py/eval.py output (shown on failure)"
    )
    return p


def main(argv: list[str] | None = None) -> int:
    """Entry point of `python -m jaxnav.experiments`; returns the exit status."""
    args = _parser().parse_args(argv)
    from jaxnav.rewards import available_rewards

    unknown = [r for r in args.rewards if r not in available_rewards()]
    if unknown:
        print(f"experiments: error: unknown rewards {unknown}", file=sys.stderr)
        return 2
    if args.seeds < 1:
        print("experiments: error: --seeds must be >= 1", file=sys.stderr)
        return 2
    out = Path(args.out or f"runs/paper-{args.scale}")
    seeds = list(range(args.seeds))
    if args.report_only:
        report(out, args.scale, args.algos, args.rewards, seeds)
        print(f"experiments: wrote {out / 'tables.md'}")
        return 0
    _, status = sweep(args.scale, out, args.algos, args.rewards, seeds, quiet=args.quiet)
    return status


if __name__ == "__main__":
    # The command line only: in-process callers of main() keep their XLA settings.
    if {"tiny", "--scale=tiny"} & set(sys.argv[1:]):
        use_fast_compile()
    sys.exit(main())
