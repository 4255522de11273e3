"""What many robots buy: success on test_1 against training wall-clock for N robots.

For each robot count N and seed, the `default` preset's training program (SAC, `ours`, 2x256,
the three training maps) with N robots trains from scratch for `--budget-s` seconds, and the
deterministic actor is evaluated on `test_1` (the protocol of §8, `--eval-trials` trials over
its 15 pairs, 1500-step timeout) every `--eval-every-s` seconds of training (the gpu
benchmark's part 2, `jaxnav.bench.gpu.time_to_target`). The learner keeps pace with the robots
as the `default` (32 robots, 2 updates of 256) and `gpu` (1 024 robots, 16 updates of 1 024)
presets do: every new transition is sampled 16 times on average, with a batch of max(256, N)
(`learner_for`), the many-robots, large-batch regime of FastTD3.

Each (N, seed) writes `OUT/<preset>-n<N>-seed<S>.json` and is skipped when that file exists, so an
interrupted study continues where it stopped. The document (one JSON line on stdout) holds
every finished curve; `OUT/parallelism.png` draws success against training minutes per N (mean
and min-max band over seeds).

    python -m jaxnav.bench parallelism --out runs/parallelism            # N = 32 256 1024 4096
    python -m jaxnav.bench parallelism --robots 32 256 --seeds 0 1 2 --budget-s 600
    python -m jaxnav.bench parallelism --out runs/parallelism --report-only
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

from jaxnav.bench.common import log, parser, print_document, provenance
from jaxnav.bench.gpu import EVAL_MAP, time_to_target
from jaxnav.config import PRESETS, TrainConfig
from jaxnav.fileio import write_json_atomic

ROBOTS = (32, 256, 1024, 4096)
SAMPLES_PER_TRANSITION = 16
"""Replay samples per new transition of the default and gpu presets (2 x 256 / 32, 16 x 1024 /
1024), kept at every N."""
MIN_BATCH = 256


def learner_for(n: int) -> tuple[int, int]:
    """(batch size, updates per iteration) for N robots: batch max(256, N), and the fewest
    updates that sample each new transition at least SAMPLES_PER_TRANSITION times on average."""
    batch = max(MIN_BATCH, n)
    return batch, math.ceil(SAMPLES_PER_TRANSITION * n / batch)


def train_config(n: int, seed: int, preset: str = "default") -> TrainConfig:
    """`preset`'s training program with N robots and their learner (`learner_for`), no step
    budget (the time budget ends it)."""
    base = PRESETS[preset].train
    batch, updates = learner_for(n)
    buffer = max(base.buffer_size, 64 * n)  # room for 64 iterations of every robot
    return base.replace(
        num_envs=n,
        updates_per_iter=updates,
        buffer_size=buffer,
        total_steps=0,
        total_episodes=0,
        seed=seed,
        agent=base.agent.replace(batch_size=batch),
    )


def build_parser() -> argparse.ArgumentParser:
    """The parallelism study's flags."""
    p = parser("parallelism", __doc__)
    p.add_argument("--robots", type=int, nargs="+", default=list(ROBOTS), help="robot counts N")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], help="training seeds (0)")
    p.add_argument(
        "--preset", choices=sorted(PRESETS), default="default", help="training program (default)"
    )
    p.add_argument(
        "--budget-s", type=float, default=900.0,
        help="seconds of training per run, its compile included, evaluations not (%(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--eval-every-s", type=float, default=90.0, help="seconds between evaluations (90)"
    )
    p.add_argument(
        "--eval-trials", type=int, default=30, help="trials per evaluation on test_1 (30)"
    )
    p.add_argument("--eval-max-steps", type=int, default=1500, help="evaluation timeout (1500)")
    p.add_argument("--out", default="runs/parallelism", help="folder of the per-run JSON files")
    p.add_argument(
        "--report-only", action="store_true", help="run nothing: collect the files and draw"
    )
    return p


def run_file(out: Path, n: int, seed: int, preset: str = "default") -> Path:
    """Where the run of N robots, `seed` and `preset` keeps its result."""
    return out / f"{preset}-n{n}-seed{seed}.json"


def _check_settings(path: Path, s: dict) -> None:
    """Refuse a finished run measured with other settings: one figure, one protocol."""
    got = json.loads(path.read_text()).get("settings")
    if got != s:
        raise SystemExit(
            f"bench parallelism: {path} was measured with {got}, not {s}; give the same "
            "flags or another --out"
        )


def figure(out: Path, runs: list[dict]) -> Path:
    """`OUT/parallelism.png`: success on test_1 against training minutes, one colour per N."""
    from jaxnav.viz import plot_success_against_time

    curves: dict[str, list] = {}
    for r in sorted(runs, key=lambda r: (r["config"]["num_envs"], r["seed"])):
        c = r["config"]
        label = f"N={c['num_envs']}, {c['updates_per_iter']} x {c['batch_size']}"
        xs = [p["train_wall_s"] for p in r["curve"]]
        curves.setdefault(label, []).append((xs, [p["success_rate"] for p in r["curve"]]))
    title = f"{runs[0]['preset']} preset: success on {EVAL_MAP} (updates x batch per iteration)"
    return plot_success_against_time(curves, out / "parallelism.png", title)


def run(args: argparse.Namespace) -> dict:
    """Train what is missing, then the document of every finished run and the figure."""
    if min(args.robots) < 1 or args.budget_s <= 0 or args.eval_trials < 1:
        raise SystemExit("bench parallelism: --robots, --budget-s, --eval-trials must be > 0")
    out = Path(args.out)
    s = {
        "train_budget_s": args.budget_s,
        "eval_every_s": args.eval_every_s,
        "eval_trials": args.eval_trials,
        "eval_max_steps": args.eval_max_steps,
        "budget_excludes_eval": True,
    }
    for seed in args.seeds:
        for n in args.robots:
            path = run_file(out, n, seed, args.preset)
            if path.exists():
                _check_settings(path, s)
            if args.report_only or path.exists():
                continue
            log(f"parallelism: N={n}, seed {seed}, learner {learner_for(n)}, {args.budget_s} s")
            result = time_to_target(train_config(n, seed, args.preset), s, target=1.0)
            result["preset"] = args.preset
            write_json_atomic(path, {**result, "settings": s, **provenance()})
    files = [run_file(out, n, seed, args.preset) for seed in args.seeds for n in args.robots]
    runs = [json.loads(f.read_text()) for f in files if f.exists()]
    fig = figure(out, runs) if runs else None
    return {
        "bench": "parallelism",
        "settings": s,
        "figure": None if fig is None else str(fig),
        "runs": runs,
        **provenance(),
    }


def main(argv: list[str]) -> int:
    """Run the study with these flags; print its document on stdout (one line)."""
    args = build_parser().parse_args(argv)
    print_document(lambda: run(args))
    return 0
