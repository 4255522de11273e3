"""`python -m jaxnav.bench eval`: wall-clock of `eval.py`'s protocol in its worst case.

`eval.py --actor A --map maps/test_3.yaml --trials 500` (1500-step timeout) with a paper-size
SAC actor (3x512) whose head is set to stand still (v = 0, omega = 0), so that no trial ends
early: all 500 trials run the full 1500 steps, the most work the protocol can do on a map. The
hidden layers keep their random weights, so every step costs the full network. The time is
measured around the whole command, in this process: map loading, compiles, the rollout, the
JSON and the table. It is timed once per `--trial-chunks` value (eval.py `--trial-chunk`: the
automatic chunks, then all trials at once), one after the other, so the cost of stepping the
trials in chunks shows beside the single call. `--actor` times a trained actor instead (its
trials end when they end: where chunks pay off). One JSON document, the last line on stdout.

    python -m jaxnav.bench eval                     # the paper-size case (issue: <= 2 minutes)
    python -m jaxnav.bench eval --trials 4 --max-steps 20 --hidden 16 16    # tests
    python -m jaxnav.bench eval --actor runs/sac-ours-seed0/actor.npz --trials 200 \
        --map maps/train_small.yaml --map maps/train_medium.yaml --map maps/train_large.yaml
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from jaxnav.mapgen import MAPS_DIR  # the bundled maps/ folder

STAND_STILL_BIAS = -10.0
"""Pre-squash mean of v: tanh(-10) = -1 to float precision, so v = 0.5 v_max (1 + tanh) ~ 0."""


def add_parser(sub) -> None:
    """Register the `eval` sub-command on the bench's sub-parsers."""
    p = sub.add_parser(
        "eval",
        help="wall-clock of eval.py's protocol, worst case (every trial runs to the timeout)",
        description=__doc__.split("\n\n")[0],
    )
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
        help="eval.py --trial-chunk values timed in turn (default: -1 0: automatic, all at once)",
    )  # fmt: skip


def standing_actor(hidden, folder: Path) -> Path:
    """An exported SAC actor with random hidden layers and a head that commands (0, 0)."""
    import jax
    import jax.numpy as jnp

    from jaxnav.agents import AgentConfig, make_agent
    from jaxnav.config import EnvConfig
    from jaxnav.export import export_actor

    agent_cfg = AgentConfig(hidden=tuple(hidden))
    env_cfg = EnvConfig()
    params = make_agent(agent_cfg).init(jax.random.PRNGKey(0), env_cfg.obs_dim).actor_params
    head = params["params"]["mean"]
    head["kernel"] = jnp.zeros_like(head["kernel"])
    head["bias"] = jnp.array([STAND_STILL_BIAS, 0.0], jnp.float32)
    return export_actor(params, agent_cfg, env_cfg, folder / "actor.npz")


def run(args: argparse.Namespace) -> dict:
    """The eval-timing document; see the module docstring."""
    from jaxnav.bench import git_commit, log, machine_info, source_digest
    from jaxnav.cli_eval import main as eval_main

    if args.trials < 1 or args.max_steps < 1 or min(args.hidden) < 1:
        raise SystemExit("bench eval: --trials, --max-steps and --hidden must be >= 1")
    maps = args.map or [str(MAPS_DIR / "test_3.yaml")]
    runs = []
    with tempfile.TemporaryDirectory(prefix="jaxnav-bench-eval-") as tmp:
        folder = Path(tmp)
        actor = args.actor or standing_actor(args.hidden, folder)
        out = folder / "eval.json"
        argv = ["--actor", str(actor), "--trials", str(args.trials)]
        argv += [a for m in maps for a in ("--map", m)]
        argv += ["--max-steps", str(args.max_steps), "--out", str(out)]
        for chunk in args.trial_chunks:
            command = [*argv, "--trial-chunk", str(chunk)]
            log(f"eval: eval.py {' '.join(command)}")
            t0 = time.perf_counter()
            status = eval_main(command)
            wall_s = time.perf_counter() - t0
            if status != 0:
                raise SystemExit(f"bench eval: eval.py exited with {status}")
            doc = json.loads(out.read_text())
            records = doc["maps"].values()
            runs.append(
                {
                    "trial_chunk": chunk,
                    "trials_per_call": doc["provenance"]["trials_per_call"],
                    "wall_s": wall_s,
                    "successes": sum(r["successes"] for r in records),
                    "timeout_rate": sum(r["timeouts"] for r in records) / (len(maps) * args.trials),
                }
            )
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
        "machine": machine_info(),
        "commit": git_commit(),
        "source_sha256": source_digest(),
    }
