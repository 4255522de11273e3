"""K seeds in one program against K single-seed runs one after another: the training wall-clock.

Both sides run the same training program of a preset (the `default` one unless told) for the
same iterations past the warm-up, so gradient updates run in every timed call:

* ``batched``: `make_train(cfg, num_seeds=K)`, one jitted call advancing all K seeds;
* ``sequential``: `make_train(cfg)`, the K seeds' runners advanced one after the other.

Compilation is not timed (a warm-up call each); the timed calls alternate round-robin, so both
see the same machine load. `speedup` is sequential seconds over batched seconds for the same
work (K x iterations x robots transitions and the same updates).

    python -m jaxnav.bench seeds --num-seeds 4
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp

from jaxnav.bench.common import log, now_utc, parser, print_document, provenance
from jaxnav.bench.timing import Runner, time_round_robin
from jaxnav.config import PRESETS
from jaxnav.training import make_train


def runners(cfg, k: int, iters: int, repeats: int) -> dict[str, Runner]:
    """The two sides, each past its warm-up (no exploration-only iterations left)."""
    warm_iters = -(-cfg.warmup_steps // cfg.num_envs)
    one = make_train(cfg)
    batch = make_train(cfg, num_seeds=k)
    keys = [jax.random.PRNGKey(s) for s in range(k)]
    seq = [one.init(key) for key in keys]
    seq = [one.run(r, warm_iters)[0] for r in seq]
    bat = batch.run(batch.init(jnp.stack(keys)), warm_iters)[0]

    def sequential(carry):
        return [one.run(r, iters)[0] for r in carry]

    def batched(carry):
        return batch.run(carry, iters)[0]

    common = dict(n=k * cfg.num_envs, steps=iters, repeats=repeats)
    return {
        "sequential": Runner(call=sequential, carry=seq, **common),
        "batched": Runner(call=batched, carry=bat, **common),
    }


def run(args: argparse.Namespace) -> dict:
    """The JSON document: seconds per call of each side and their ratio."""
    preset = PRESETS[args.preset].train
    cfg = preset.replace(warmup_steps=args.warmup_steps, total_steps=0, total_episodes=1)
    if args.num_envs:
        cfg = cfg.replace(num_envs=args.num_envs)
    log(f"seeds: K={args.num_seeds}, preset {args.preset}, {cfg.num_envs} robots per seed")
    sides = runners(cfg, args.num_seeds, args.iterations, args.repeats)
    warm, timed, _ = time_round_robin(sides, "seeds")
    best = {name: min(t) for name, t in timed.items()}
    transitions = args.num_seeds * cfg.num_envs * args.iterations
    return {
        "bench": "seeds",
        "date": now_utc(),
        **provenance(),
        "backend": jax.default_backend(),
        "preset": args.preset,
        "num_seeds": args.num_seeds,
        "num_envs_per_seed": cfg.num_envs,
        "updates_per_iter": cfg.updates_per_iter,
        "batch_size": cfg.agent.batch_size,
        "hidden": list(cfg.agent.hidden),
        "iterations_per_call": args.iterations,
        "results": {
            name: {
                "best_s": best[name],
                "times_s": timed[name],
                "warmup_s": warm[name],
                "transitions_per_s": transitions / best[name],
            }
            for name in sides
        },
        "speedup": best["sequential"] / best["batched"],
    }


def build_parser() -> argparse.ArgumentParser:
    """Flags of `python -m jaxnav.bench seeds`."""
    p = parser("seeds", __doc__)
    p.add_argument("--num-seeds", type=int, default=4, help="seeds K (default: 4)")
    p.add_argument("--preset", choices=sorted(PRESETS), default="default", help="(default)")
    p.add_argument("--num-envs", type=int, default=0, help="robots per seed (0: the preset's)")
    p.add_argument("--iterations", type=int, default=100, help="per timed call (default: 100)")
    p.add_argument("--repeats", type=int, default=3, help="timed calls per side (default: 3)")
    p.add_argument(
        "--warmup-steps", type=int, default=512,
        help="exploration transitions before updates start, run before timing (default: 512)",
    )  # fmt: skip
    return p


def main(argv: list[str]) -> int:
    """Entry point; prints the JSON document."""
    args = build_parser().parse_args(argv)
    if args.num_seeds < 2 or args.iterations < 1 or args.repeats < 1 or args.num_envs < 0:
        build_parser().error("--num-seeds must be >= 2, --iterations and --repeats >= 1")
    print_document(lambda: run(args), indent=1)
    return 0
