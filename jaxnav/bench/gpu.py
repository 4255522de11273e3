"""Accelerator check: env robot-steps/s up to 65 536 robots, time to 90 % on test_1.

One script of at most about 5 minutes.

Part 1, the simulator: robot-steps/s of the full step (LiDAR, G, reward, auto-reset; uniform
random actions) on `test_1` for N = 1 024, 4 096, 16 384 and 65 536 robots (the env benchmark's
timed scan, best of a few calls).

Part 2, learning: the `gpu` preset of `jaxnav.config.PRESETS` (SAC, `ours`, the three training
maps; what `train.py --preset gpu` trains) from scratch, evaluating the deterministic actor on
`test_1` (the protocol of §8 with `--eval-trials` trials over its 15 pairs) every
`--eval-every-s` seconds of training, until it reaches `--target` success (90 %) or the time
budget runs out. It reports the wall-clock to the target
(from the start of part 2, compiles included), or the best success and when it was seen, plus
the evaluation curve and training throughput. The budget is checked between training chunks, so
the first compile and the last evaluation can overrun it.

`--tiny` shrinks both parts to CPU sizes (N = 16, 64; the smoke preset's learner on the three
training maps for about 20 s) so that CI keeps the script working; its numbers mean nothing. One
JSON document, the last line on stdout.

    python -m jaxnav.bench gpu                   # on an accelerator: <= ~5 minutes
    python -m jaxnav.bench gpu --tiny            # CPU smoke test (~1 minute, mostly compiling)
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

import jaxnav
from jaxnav.bench.common import log, parser, print_document, provenance
from jaxnav.bench.env import auto_steps, jaxnav_runner, measure
from jaxnav.config import PRESETS, TRAIN_MAPS, EnvConfig, TrainConfig
from jaxnav.distributed import to_local
from jaxnav.evaluation import Evaluator
from jaxnav.mapgen import MAPS_DIR
from jaxnav.training import iterations_for, make_train

EVAL_MAP = "test_1"
SIZES = (1024, 4096, 16384, 65536)
TINY_SIZES = (16, 64)


def build_parser() -> argparse.ArgumentParser:
    """The `gpu` benchmark's flags."""
    p = parser("gpu", __doc__)
    p.add_argument(
        "--tiny", action="store_true",
        help="CPU smoke sizes (N = 16, 64; smoke preset, 20 s of training): keeps it working in CI",
    )  # fmt: skip
    p.add_argument(
        "--sizes", type=int, nargs="+", metavar="N",
        help=f"robot counts of part 1 (default {' '.join(map(str, SIZES))}; --tiny "
        f"{' '.join(map(str, TINY_SIZES))})",
    )  # fmt: skip
    p.add_argument(
        "--train-budget-s", type=float,
        help="seconds of part 2, compiles included (default 200; --tiny 20)",
    )  # fmt: skip
    p.add_argument("--target", type=float, default=0.9, help="success rate to reach (0.9)")
    p.add_argument(
        "--eval-every-s", type=float,
        help="seconds of training between evaluations on test_1 (default 15; --tiny 5)",
    )  # fmt: skip
    p.add_argument(
        "--eval-trials", type=int,
        help="trials per evaluation, cycling test_1's 15 pairs (default 60; --tiny 15)",
    )  # fmt: skip
    p.add_argument("--seed", type=int, default=0, help="training seed (%(default)s)")
    return p


def settings(args: argparse.Namespace) -> dict:
    """The effective sizes of both parts: flags over the `--tiny` or full defaults."""
    tiny = args.tiny
    chosen = {
        "sizes": list(args.sizes or (TINY_SIZES if tiny else SIZES)),
        "train_budget_s": args.train_budget_s or (20.0 if tiny else 200.0),
        "eval_every_s": args.eval_every_s or (5.0 if tiny else 15.0),
        "eval_trials": args.eval_trials or (15 if tiny else 60),
        "eval_max_steps": 200 if tiny else 1500,
        "preset": "smoke" if tiny else "gpu",
        "repeats": 2 if tiny else 3,
    }
    if min(chosen["sizes"]) < 1 or chosen["eval_trials"] < 1:
        raise SystemExit("bench gpu: --sizes and --eval-trials must be >= 1")
    if chosen["train_budget_s"] <= 0 or chosen["eval_every_s"] <= 0:
        raise SystemExit("bench gpu: --train-budget-s and --eval-every-s must be > 0")
    if not 0 < args.target <= 1:
        raise SystemExit(f"bench gpu: --target must be in (0, 1], got {args.target}")
    return chosen


def env_throughput(sizes, repeats: int) -> dict:
    """Part 1: {N: entry} with robot-steps/s of the full step on test_1 (the env benchmark's
    timed scan and `measure`)."""
    env, params = jaxnav.make_env([str(MAPS_DIR / f"{EVAL_MAP}.yaml")], EnvConfig())
    reset = jax.jit(env.batch_reset, static_argnums=2)
    results = {}
    for n in sizes:
        runner = jaxnav_runner(env, params, reset, n, auto_steps(n), repeats)
        try:
            results[str(n)] = measure({"jaxnav": runner})["jaxnav"]
        except Exception as err:  # e.g. out of device memory at the largest N: say so
            results[str(n)] = {"robot_steps_per_s": None, "reason": f"{type(err).__name__}: {err}"}
        log(f"gpu: env N={n}: {results[str(n)]['robot_steps_per_s']} robot-steps/s")
    return results


def train_config(preset: str, seed: int) -> TrainConfig:
    """The training program of `preset` on the three bundled training maps, seeded."""
    return PRESETS[preset].train.replace(maps=TRAIN_MAPS, seed=seed)


def time_to_target(cfg: TrainConfig, s: dict, target: float) -> dict:
    """Part 2: train `cfg` from scratch, evaluate on test_1 every `s["eval_every_s"]` seconds of
    training (`s["eval_trials"]` trials, `s["eval_max_steps"]`-step timeout), stop at the
    `target` success rate or after `s["train_budget_s"]` seconds (the check runs between
    chunks of at most 100 iterations): of wall-clock, or of training alone (evaluations
    excluded) when `s["budget_excludes_eval"]` is true."""
    t0 = time.perf_counter()
    seed = cfg.seed
    trainer = make_train(cfg)
    eval_cfg = cfg.env.replace(max_steps=s["eval_max_steps"])
    evaluator = Evaluator(
        trainer.agent.policy, [MAPS_DIR / f"{EVAL_MAP}.yaml"], eval_cfg, s["eval_trials"], seed=0
    )
    runner = trainer.init(jax.random.PRNGKey(seed))
    total = iterations_for(cfg) or 2**31 - 1  # the budget in time ends it first
    chunk = max(1, min(100, total))
    curve, train_s, eval_s, iterations = [], 0.0, 0.0, 0
    best = {"success_rate": -1.0}
    compile_s = None

    def spent() -> float:
        """Seconds counted against the budget."""
        wall = time.perf_counter() - t0
        return wall - eval_s if s.get("budget_excludes_eval") else wall

    while iterations < total:
        t_train = time.perf_counter()
        since = 0.0
        while since < s["eval_every_s"] and iterations < total:
            runner, metrics = trainer.run(runner, chunk)
            jax.block_until_ready(metrics)
            iterations += chunk
            since = time.perf_counter() - t_train
            if compile_s is None:
                compile_s = since
            if spent() > s["train_budget_s"]:
                break
        train_s += time.perf_counter() - t_train
        t_eval = time.perf_counter()
        record = evaluator(to_local(runner.agent.actor_params))[EVAL_MAP]
        eval_s += time.perf_counter() - t_eval
        wall = time.perf_counter() - t0
        point = {
            "wall_s": wall,
            "train_wall_s": wall - eval_s,  # compiles included, evaluations excluded
            "env_steps": int(runner.env_steps),
            "success_rate": float(record["success_rate"]),
            "collision_rate": float(record["collision_rate"]),
            "timeout_rate": float(record["timeout_rate"]),
        }
        curve.append(point)
        log(f"gpu: {point}")
        if point["success_rate"] > best["success_rate"]:
            best = point
        if point["success_rate"] >= target or spent() > s["train_budget_s"]:
            break
    reached = best["success_rate"] >= target
    steps = int(runner.env_steps)
    losses_finite = all(bool(np.isfinite(np.asarray(v)).all()) for v in metrics.values())
    return {
        "preset": s.get("preset"),
        "seed": seed,
        "config": {
            "num_envs": cfg.num_envs,
            "updates_per_iter": cfg.updates_per_iter,
            "batch_size": cfg.agent.batch_size,
            "hidden": list(cfg.agent.hidden),
            "maps": [Path(m).stem for m in cfg.maps],
            "eval_map": EVAL_MAP,
            "eval_trials": s["eval_trials"],
            "eval_max_steps": s["eval_max_steps"],
        },
        "target": target,
        "reached": reached,
        "time_to_target_s": best["wall_s"] if reached else None,
        "best": best,
        "curve": curve,
        "first_chunk_s": compile_s,
        "train_s": train_s,
        "eval_s": eval_s,
        "env_steps": steps,
        "env_steps_per_s": steps / train_s if train_s > 0 else None,
        "updates_per_s": iterations * cfg.updates_per_iter / train_s if train_s > 0 else None,
        "losses_finite": losses_finite,
    }


def run(args: argparse.Namespace) -> dict:
    """The accelerator-check document; see the module docstring."""
    s = settings(args)
    t0 = time.perf_counter()
    log(f"gpu: part 1, env throughput at N = {s['sizes']}")
    env = env_throughput(s["sizes"], s["repeats"])
    env_s = time.perf_counter() - t0
    log(f"gpu: part 2, preset {s['preset']} until {args.target:.0%} on {EVAL_MAP}")
    train = time_to_target(train_config(s["preset"], args.seed), s, args.target)
    return {
        "bench": "gpu",
        "tiny": bool(args.tiny),
        "settings": s,
        "env": env,
        "env_part_s": env_s,
        "train": train,
        "wall_s": time.perf_counter() - t0,
        **provenance(),
    }


def main(argv: list[str]) -> int:
    """Run the accelerator check with these flags; print its document on stdout (one line)."""
    args = build_parser().parse_args(argv)
    print_document(lambda: run(args))
    return 0
