"""Training robot-steps/s and updates/s against the number of devices and robots.

The fused training loop's throughput against the number of devices it is split over
(`jaxnav.distributed`) and the number of robots.

For each device count D (a fresh subprocess each: on CPU with D forced host devices,
``--xla_force_host_platform_device_count=D``; on an accelerator host the first D devices) and
each robot count N, `make_train` builds the run on a D-device mesh (warm-up 0, one update per
iteration), one call of `run` of K iterations compiles and warms up, then the best of a few timed
calls gives robot-steps/s (K * N / s) and updates/s. Every entry also carries the actor's
parameter sum, and the document the relative difference to the 1-device run of the same size:
the global config, not D, fixes the result (float reduction order aside).

Forced host devices share the machine's cores, so on a CPU this shows correctness and the cost
of splitting (collectives, smaller per-device batches), not a speed-up; run it on a multi-GPU
host for real scaling. The document is the last line on stdout.

    python -m jaxnav.bench scaling                    # devices 1 2, robots 8 64 256
    python -m jaxnav.bench scaling --quick            # smoke test: 8 robots, few iterations
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

import jax
import numpy as np

from jaxnav.bench.common import DEFAULT_MAP, REPO_ROOT, log, machine_info, parser, print_document
from jaxnav.config import AgentConfig, TrainConfig
from jaxnav.distributed import data_mesh
from jaxnav.training import make_train

DEFAULT_DEVICES = (1, 2)
DEFAULT_SIZES = (8, 64, 256)
QUICK_SIZES = (8,)
FORCE_FLAG = "--xla_force_host_platform_device_count"


def build_parser() -> argparse.ArgumentParser:
    """The `scaling` benchmark's flags."""
    p = parser("scaling", __doc__)
    p.add_argument(
        "--devices", type=int, nargs="+", default=list(DEFAULT_DEVICES), metavar="D",
        help="device counts (default: %(default)s)",
    )  # fmt: skip
    p.add_argument(
        "--sizes", type=int, nargs="+", metavar="N",
        help=f"robot counts, each divisible by every D (default {' '.join(map(str, DEFAULT_SIZES))}"
        f"; --quick: {' '.join(map(str, QUICK_SIZES))})",
    )  # fmt: skip
    p.add_argument("--iters", type=int, help="iterations per timed call (default 32; --quick: 4)")
    p.add_argument("--repeats", type=int, help="timed calls, best reported (default 3; --quick 1)")
    p.add_argument(
        "--hidden", type=int, nargs="+", metavar="W",
        help="hidden widths of actor and critics (default 256 256; --quick: 32 32)",
    )  # fmt: skip
    p.add_argument(
        "--batch-size", type=int, help="transitions per update (default 256; --quick 16)"
    )
    p.add_argument("--map", default=str(DEFAULT_MAP), help="map YAML (default: %(default)s)")
    p.add_argument("--quick", action="store_true", help="smoke test: tiny sizes, seconds per D")
    p.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    return p


def settings(args: argparse.Namespace) -> dict:
    """The benchmark's effective sizes (flags over the defaults or --quick's)."""
    q = args.quick
    return {
        "devices": sorted(set(args.devices)),
        "sizes": list(args.sizes or (QUICK_SIZES if q else DEFAULT_SIZES)),
        "iters": args.iters or (4 if q else 32),
        "repeats": args.repeats or (1 if q else 3),
        "hidden": list(args.hidden or ((32, 32) if q else (256, 256))),
        "batch_size": args.batch_size or (16 if q else 256),
        "map": args.map,
    }


def run(args: argparse.Namespace) -> dict:
    """The `scaling` document (or, with --worker, one device count's entries)."""
    s = settings(args)
    if args.worker:
        return worker(s)
    bad = [n for n in s["sizes"] if any(n % d for d in s["devices"])]
    if bad or min(s["devices"]) < 1 or any(s["batch_size"] % d for d in s["devices"]):
        raise SystemExit(
            f"bench scaling: robot counts {bad or s['sizes']} and batch size {s['batch_size']} "
            f"must be divisible by every device count {s['devices']}"
        )
    backend = jax.default_backend()
    results, forced = {}, backend == "cpu"
    for d in s["devices"]:
        env = dict(os.environ)
        if forced:
            flags = [f for f in env.get("XLA_FLAGS", "").split() if not f.startswith(FORCE_FLAG)]
            env["XLA_FLAGS"] = " ".join([*flags, f"{FORCE_FLAG}={d}"])
        elif d > jax.device_count():
            results[str(d)] = {"error": f"only {jax.device_count()} {backend} devices"}
            continue
        cmd = [sys.executable, "-m", "jaxnav.bench", "scaling", "--worker", "--devices", str(d)]
        cmd += ["--sizes", *map(str, s["sizes"]), "--iters", str(s["iters"])]
        cmd += ["--repeats", str(s["repeats"]), "--hidden", *map(str, s["hidden"])]
        cmd += ["--batch-size", str(s["batch_size"]), "--map", s["map"]]
        log(f"scaling: {d} device(s): {' '.join(cmd[1:])}")
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True, cwd=REPO_ROOT)
        if proc.returncode != 0:
            sys.stderr.write(proc.stderr[-4000:])
            raise SystemExit(f"bench scaling: the {d}-device worker failed ({proc.returncode})")
        results[str(d)] = json.loads(proc.stdout.strip().splitlines()[-1])
    base = results.get("1", {})
    for entries in results.values():
        for n, entry in entries.items():
            ref = base.get(n, {}).get("actor_param_abs_sum") if isinstance(base, dict) else None
            if isinstance(entry, dict) and ref:
                diff = abs(entry["actor_param_abs_sum"] - ref) / ref
                entry["param_rel_diff_vs_1_device"] = diff
    return {
        "bench": "scaling",
        "settings": s,
        "forced_host_devices": forced,
        "results": results,
        "note": "forced host devices share the CPU cores: correctness and overhead, not speed-up"
        if forced
        else f"{backend} devices",
        "machine": machine_info(),
    }


def abs_sum(leaves) -> float:
    """Sum of |x| over arrays, in float64."""
    return float(sum(np.abs(np.asarray(x, np.float64)).sum() for x in leaves))


def worker(s: dict) -> dict:
    """Entries {N: {...}} for the first D devices of this process."""
    (d,) = s["devices"]
    mesh = data_mesh(jax.devices()[:d])
    out = {}
    for n in s["sizes"]:
        cfg = TrainConfig(
            agent=AgentConfig(hidden=tuple(s["hidden"]), batch_size=s["batch_size"]),
            maps=(s["map"],),
            num_envs=n,
            buffer_size=max(n * 64, s["batch_size"]),
            warmup_steps=0,
        )
        trainer = make_train(cfg, mesh=mesh)
        runner = trainer.init(jax.random.PRNGKey(0))
        t0 = time.perf_counter()
        runner, metrics = trainer.run(runner, s["iters"])
        jax.block_until_ready(runner)
        first = time.perf_counter() - t0
        best, updates = float("inf"), 0
        for _ in range(s["repeats"]):
            t0 = time.perf_counter()
            runner, metrics = trainer.run(runner, s["iters"])
            jax.block_until_ready((runner, metrics))
            best = min(best, time.perf_counter() - t0)
            updates = int(np.asarray(metrics["updated"]).sum()) * cfg.updates_per_iter
        leaves = jax.tree_util.tree_leaves(runner.agent.actor_params)
        out[str(n)] = {
            "devices": d,
            "num_robots": n,
            "robots_per_device": n // d,
            "iterations": s["iters"],
            "best_call_s": best,
            "first_call_s": first,
            "robot_steps_per_s": s["iters"] * n / best,
            "updates_per_s": updates / best,
            "compiles": trainer.run._cache_size(),
            "actor_param_abs_sum": abs_sum(leaves),
        }
        log(f"scaling: D={d} N={n}: {out[str(n)]}")
    return out


def main(argv: list[str]) -> int:
    """Run the `scaling` benchmark (or, with --worker, one device count) with these flags; print
    its document on stdout (one line)."""
    args = build_parser().parse_args(argv)
    print_document(lambda: run(args))
    return 0
