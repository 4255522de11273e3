"""`python -m jaxnav.experiments paper | generalisation | ship | compare`: the experiments'
command line."""

from __future__ import annotations

import argparse
import json
import sys
import textwrap
from pathlib import Path

from jaxnav.experiments.protocol import ALGOS, REWARDS, SCALES, VARIANTS
from jaxnav.experiments.runner import sweep
from jaxnav.experiments.tables import report

DESCRIPTION = (
    "The paper's reward x algorithm sweep: train {SAC, TD3} x {ours, cimurs, hu, grando} x "
    "seeds on the three training maps, evaluate each policy on the test maps (default "
    "fidelity) and the sim-to-sim maps (realistic fidelity), and write the analogues of the "
    "paper's Tables 3-5 (tables.md, results.json) and its reward figure (reward_curves.png)."
)
"""The head of `--help`."""

GENERALISATION = (
    "Evaluate a policy by the paper's protocol on the held-out suite (jaxnav.heldout): "
    "generated maps 15-60 m across at 0.03, 0.05 and 0.1 m, offices, rooms, halls and traps "
    "with ragged and broken walls, unknown patches and thin table legs, 15 start/goal pairs "
    "per map drawn from a fixed seed. Writes eval.py's JSON document and prints its table "
    "(success, collision and timeout rates with intervals, stuck counts)."
)
"""The head of `generalisation --help` (the suite's names are appended)."""


def _suite_names() -> list[str]:
    """One line per held-out map: name, kind, size and resolution."""
    from jaxnav.heldout import SUITE

    return [
        f"{s.name}: {s.kind}, {s.size_m[0]:g} x {s.size_m[1]:g} m at {s.resolution} m"
        for s in SUITE
    ]


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m jaxnav.experiments",
        description="Experiments that reproduce the paper's results.",
    )
    sub = p.add_subparsers(dest="command", required=True)
    paper = sub.add_parser(
        "paper",
        help="train {SAC,TD3} x {ours,cimurs,hu,grando}, evaluate, write Tables 3-5 + curves",
        description=DESCRIPTION
        + " Resumable: run the same command again to continue; finished steps are skipped. "
        + "Seeds run sequentially.",
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog="scales:\n"
        + "\n".join(f"  {k:6s} {v.note}" for k, v in SCALES.items())
        + "\n\nfiles: DIR/<algo>-<reward>-seed<k>/ (train.py run folder + eval_test.json, "
        "eval_sim2sim.json; sac_delayed-<reward>-seed<k>/ for the variant), DIR/tables.md, "
        "DIR/records.csv (one row per combination, seed and map), DIR/results.json, "
        "DIR/reward_curves.png",
    )
    paper.add_argument("--scale", choices=sorted(SCALES), default="quick", help="budget (quick)")
    paper.add_argument("--seeds", type=int, default=3, help="seeds 0..K-1 per combination (3)")
    paper.add_argument(
        "--variants",
        nargs="+",
        choices=VARIANTS,
        default=list(VARIANTS),
        help="paper: TD3 with the delayed terminal reward over the last 10 steps, SAC without "
        "(as the paper); sac_delayed: SAC with it too, an extra labelled variant (both)",
    )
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
    gen = sub.add_parser(
        "generalisation",
        help="evaluate a run (or an actor) on the held-out suite of SLAM-like generated maps",
        description=textwrap.fill(GENERALISATION, 88)
        + "\n\nmaps:\n  "
        + "\n  ".join(_suite_names()),
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    source = gen.add_mutually_exclusive_group(required=True)
    source.add_argument("--run", help="run folder (its config and newest checkpoint)")
    source.add_argument(
        "--actor", help="exported actor.npz instead of a run, or a shipped name (default)"
    )
    gen.add_argument(
        "--maps", nargs="+", default=None, metavar="NAME",
        help="suite maps to evaluate (default: all of them)",
    )  # fmt: skip
    gen.add_argument("--trials", type=int, default=150, help="trials per map (150)")
    gen.add_argument("--seed", type=int, default=0, help="trial seed (0)")
    gen.add_argument(
        "--guide-lookahead", type=float, default=0.0, metavar="M",
        help="drive under the global planner, its waypoint M metres of path ahead as the goal "
        "(eval.py --guide-lookahead; 0 = off, the paper's protocol)",
    )  # fmt: skip
    gen.add_argument(
        "--out", default=None,
        help="output JSON (RUN/eval_heldout.json; with --actor, eval_heldout.json beside the "
        "file, or in this folder for a shipped name)",
    )  # fmt: skip
    ship = sub.add_parser(
        "ship",
        help="copy a run's actor into jaxnav/policies/NAME.npz with its card NAME.json",
        description="Ship a trained policy with the package: copies RUN/actor.npz to "
        "jaxnav/policies/NAME.npz and writes its card NAME.json (preset, seed, commit, the "
        "run's final evaluation and every --eval document's maps, each checked to evaluate "
        "this actor). Then `eval.py --actor NAME`, NumpyPolicy.load(NAME) and jaxnav.deploy "
        "find it by name.",
    )
    ship.add_argument("--run", required=True, help="train.py run folder (actor.npz, summary)")
    ship.add_argument(
        "--name", required=True, help="shipped name (`default` replaces the shipped default)"
    )
    ship.add_argument(
        "--eval", nargs="*", default=[], metavar="JSON",
        help="eval.py / generalisation documents of this actor to put on the card",
    )  # fmt: skip
    ship.add_argument(
        "--out", default=None, help="folder to write to (the installed jaxnav/policies)"
    )
    cmp = sub.add_parser(
        "compare",
        help="evaluation documents of several seeds and setups side by side (Markdown)",
        description="Print one Markdown row per map: each seed's success rate with its 95 % "
        "interval over the start/goal pairs and its collision rate, the rates pooled over the "
        "seeds, and whether each setup's pooled interval overlaps the first one's. Reads every "
        "eval*.json (eval.py, experiments generalisation) in DIR/seed<S>/, the folders of "
        "train.py --num-seeds, or in DIR itself as one seed, and the final evaluation of "
        "summary.json (train.py) for maps no eval*.json covers.",
    )
    cmp.add_argument(
        "setups", nargs="+", metavar="LABEL=DIR",
        help="a label for the table and the folder of its evaluation documents",
    )  # fmt: skip
    return p


def compare_command(args: argparse.Namespace) -> int:
    """`python -m jaxnav.experiments compare`: the per-seed and pooled table."""
    from jaxnav.experiments.compare import CompareError, compare_table

    try:
        print(compare_table(args.setups))
    except CompareError as err:
        print(f"experiments: error: {err}", file=sys.stderr)
        return 2
    return 0


def ship_command(args: argparse.Namespace) -> int:
    """`python -m jaxnav.experiments ship`: the actor and its card into jaxnav/policies."""
    from jaxnav.experiments.ship import ShipError, card_table, ship
    from jaxnav.policy_numpy import PolicyFileError

    try:
        path = ship(args.run, args.name, args.eval, args.out)
    except (ShipError, PolicyFileError) as err:
        print(f"experiments: error: {err}", file=sys.stderr)
        return 2
    print(card_table(json.loads(path.read_text())))
    print(f"experiments: wrote {path} and {path.with_suffix('.npz')}", file=sys.stderr)
    return 0


def generalisation(args: argparse.Namespace) -> int:
    """`python -m jaxnav.experiments generalisation`: eval.py's protocol on the suite."""
    from jaxnav import heldout
    from jaxnav.config import ConfigError, EvalConfig
    from jaxnav.run import evaluate as run_evaluate

    names = args.maps or list(heldout.NAMES)
    unknown = [n for n in names if n not in heldout.NAMES]
    if unknown:
        print(f"experiments: error: unknown held-out maps {unknown}", file=sys.stderr)
        return 2
    src = Path(args.run or args.actor)
    out = args.out or str((src if args.run else src.parent) / "eval_heldout.json")
    try:
        cfg = EvalConfig(
            run=args.run,
            actor=args.actor,
            map=(heldout.PREFIX + ",".join(names),),
            trials=args.trials,
            seed=args.seed,
            out=out,
            guide_lookahead=args.guide_lookahead,
        )
        doc = run_evaluate.evaluate(run_evaluate.plan(cfg))
    except (ConfigError, ValueError) as err:
        print(f"experiments: error: {err}", file=sys.stderr)
        return 2
    print(run_evaluate.markdown_table(doc["maps"]))
    print(f"experiments: wrote {out}", file=sys.stderr)
    return 0


def main(argv: list[str] | None = None) -> int:
    """Entry point of `python -m jaxnav.experiments`; returns the exit status."""
    args = _parser().parse_args(argv)
    if args.command == "generalisation":
        return generalisation(args)
    if args.command == "ship":
        return ship_command(args)
    if args.command == "compare":
        return compare_command(args)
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
        report(out, args.scale, args.algos, args.rewards, seeds, variants=args.variants)
        print(f"experiments: wrote {out / 'tables.md'}")
        return 0
    _, status = sweep(
        args.scale, out, args.algos, args.rewards, seeds, quiet=args.quiet, variants=args.variants
    )
    return status
