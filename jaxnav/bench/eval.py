"""Wall-clock of the evaluation protocol, worst case (every trial runs to the timeout).

The protocol of `eval.py --actor A --map maps/test_3.yaml --trials 500` (1500-step timeout), run
through `jaxnav.evaluation.Evaluator`, with a paper-size SAC actor (3x512) whose head is set to
stand still (v = 0, omega = 0), so that no trial ends early: all 500 trials run the full 1500
steps, the most work the protocol can do on a map. The hidden layers keep their random weights,
so every step costs the full network. The time is measured around the whole evaluation, in this
process: loading the maps, compiles and the rollout. It is timed once per
`--trial-chunks` value (the Evaluator's `trial_chunk`, eval.py `--trial-chunk`: the automatic
chunks, then all trials at once), one after the other, so the cost of stepping the trials in
chunks shows beside the single call. `--actor` times a trained, exported actor instead (its
trials end when they end: where chunks pay off). One JSON document, the last line on stdout.

    python -m jaxnav.bench eval                     # the paper-size case (issue: <= 2 minutes)
    python -m jaxnav.bench eval --trials 4 --max-steps 20 --hidden 16 16    # tests
    python -m jaxnav.bench eval --actor runs/sac-ours-seed0/actor.npz --trials 200 \\
        --map maps/train_small.yaml --map maps/train_medium.yaml --map maps/train_large.yaml
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp

from jaxnav.agents import make_agent
from jaxnav.bench.common import log, parser, print_document, provenance
from jaxnav.config import AgentConfig, EnvConfig
from jaxnav.evaluation import Evaluator, trial_chunk_size
from jaxnav.export import exported_env_config, layers_params, layers_policy
from jaxnav.mapgen import MAPS_DIR, load_maps
from jaxnav.policy_numpy import NumpyPolicy

STAND_STILL_BIAS = -10.0
"""Pre-squash mean of v: tanh(-10) = -1 to float precision, so v = 0.5 v_max (1 + tanh) ~ 0."""

Policy = tuple[Callable[[Any, jax.Array], jax.Array], Any, EnvConfig]
"""(policy_fn(params, obs) -> actions, params, the simulator the policy is evaluated in)."""


def build_parser() -> argparse.ArgumentParser:
    """The `eval` benchmark's flags."""
    p = parser("eval", __doc__)
    p.add_argument(
        "--map",
        action="append",
        default=None,
        help="map YAML; repeat for several (default: test_3)",
    )
    p.add_argument("--trials", type=int, default=500, help="trials (%(default)s)")
    p.add_argument("--max-steps", type=int, default=1500, help="timeout in steps (%(default)s)")
    p.add_argument(
        "--hidden",
        type=int,
        nargs="+",
        default=[512, 512, 512],
        metavar="W",
        help="actor hidden widths (default: the paper's 512 512 512)",
    )
    p.add_argument(
        "--actor",
        default=None,
        help="exported actor.npz to time instead of the standing-still one",
    )
    p.add_argument(
        "--trial-chunks", type=int, nargs="+", default=[-1, 0], metavar="C",
        help="trial chunk sizes timed in turn (eval.py --trial-chunk; default: -1 0: automatic, "
        "all at once)",
    )  # fmt: skip
    return p


def standing_policy(hidden, max_steps: int) -> Policy:
    """A SAC actor with random hidden layers and a head that commands (0, 0), in the default
    simulator with a `max_steps` timeout."""
    env_cfg = EnvConfig(max_steps=max_steps)
    agent = make_agent(AgentConfig(hidden=tuple(hidden)), env_cfg)
    params = agent.init(jax.random.PRNGKey(0), env_cfg.obs_dim).actor_params
    head = params["params"]["mean"]
    head["kernel"] = jnp.zeros_like(head["kernel"])
    head["bias"] = jnp.array([STAND_STILL_BIAS, 0.0], jnp.float32)
    return agent.policy, params, env_cfg


def exported_policy(path: str, max_steps: int) -> Policy:
    """The deterministic actor of an `actor.npz` as a JAX forward pass (the actor network, then
    v = v_max sigmoid(z0), omega = w_max tanh(z1)), in the simulator its metadata describes."""
    policy = NumpyPolicy.load(path)
    env_cfg = exported_env_config(policy, max_steps)
    hidden = [int(k.shape[1]) for k, _ in policy.layers[:-1]]
    forward = layers_policy(hidden, policy.spec.v_max, policy.spec.w_max)
    return forward, layers_params(policy.layers), env_cfg


def timed_evaluation(policy: Policy, maps: list[str], trials: int, chunk: int) -> dict:
    """One evaluation of every map with `chunk` trials per call, timed from loading the maps to
    the last record (compiles included): its entry of `runs`."""
    policy_fn, params, env_cfg = policy
    t0 = time.perf_counter()
    evaluator = Evaluator(policy_fn, load_maps(maps), env_cfg, trials, seed=0, trial_chunk=chunk)
    records = evaluator(params).values()
    wall_s = time.perf_counter() - t0
    return {
        "trial_chunk": chunk,
        "trials_per_call": trial_chunk_size(chunk, trials),
        "wall_s": wall_s,
        "successes": sum(r["successes"] for r in records),
        "timeout_rate": sum(r["timeouts"] for r in records) / (len(maps) * trials),
    }


def run(args: argparse.Namespace) -> dict:
    """The eval-timing document; see the module docstring."""
    if args.trials < 1 or args.max_steps < 1 or min(args.hidden) < 1:
        raise SystemExit("bench eval: --trials, --max-steps and --hidden must be >= 1")
    maps = args.map or [str(MAPS_DIR / "test_3.yaml")]
    if args.actor is None:
        policy = standing_policy(args.hidden, args.max_steps)
    else:
        policy = exported_policy(args.actor, args.max_steps)
    runs = []
    for chunk in args.trial_chunks:
        log(f"eval: {args.trials} trials x {args.max_steps} steps per map, trial chunk {chunk}")
        runs.append(timed_evaluation(policy, maps, args.trials, chunk))
    first = runs[0]
    walls = {r["trial_chunk"]: r["wall_s"] for r in runs}
    return {
        "bench": "eval",
        "map": "+".join(Path(m).stem for m in maps),
        "actor": "standing still" if args.actor is None else str(args.actor),
        "trials": args.trials,
        "max_steps": args.max_steps,
        "hidden": list(args.hidden) if args.actor is None else None,
        "wall_s": first["wall_s"],
        "timeout_rate": first["timeout_rate"],
        "all_trials_ran_to_the_timeout": first["timeout_rate"] == 1.0,
        "trial_steps_per_s": len(maps) * args.trials * args.max_steps / first["wall_s"],
        "runs": runs,
        "speedup_auto_chunks_vs_all_at_once": (
            walls[0] / walls[-1] if 0 in walls and -1 in walls else None
        ),
        **provenance(),
    }


def main(argv: list[str]) -> int:
    """Run the `eval` benchmark with these flags; print its document on stdout (one line)."""
    args = build_parser().parse_args(argv)
    print_document(lambda: run(args))
    return 0
