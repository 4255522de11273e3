"""`python -m jaxnav.experiments paper ...`: the command line of the paper sweep."""

from __future__ import annotations

import argparse
import sys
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
        report(out, args.scale, args.algos, args.rewards, seeds, variants=args.variants)
        print(f"experiments: wrote {out / 'tables.md'}")
        return 0
    _, status = sweep(
        args.scale, out, args.algos, args.rewards, seeds, quiet=args.quiet, variants=args.variants
    )
    return status
