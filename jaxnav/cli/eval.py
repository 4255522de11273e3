"""`python eval.py`: evaluate a run's checkpoint or an exported actor by the §8 protocol.

The flags are the fields of `jaxnav.config.EvalConfig`; `jaxnav.run.evaluate` checks every input
first (so bad input exits with status 2 and a message naming the culprit before anything is
compiled or written), runs the protocol and writes the JSON; this prints its Markdown table.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass
from typing import Annotated

import tyro

from jaxnav.config import ConfigError, EvalConfig
from jaxnav.run import evaluate as run_evaluate

DESCRIPTION = (
    "Evaluate a trained navigation policy by the paper's protocol (§8 of docs/paper.md).\n\n"
    "Give either --run RUN (its config.json and newest checkpoint, or --checkpoint N) or --actor "
    "actor.npz with at least one --map. Per map, trial t uses start/goal pair t mod P and its own "
    'key folded from (--seed, t); the policy is deterministic. Writes {"maps": {stem: '
    'EvalRecord}, "provenance": {...}} as JSON and prints a Markdown table. Bad input exits '
    "with status 2 before anything is compiled or written."
)
"""The head of `--help`."""


@dataclass(frozen=True)
class EvalArgs:
    """The command line of `python eval.py`: the EvalConfig fields as top-level flags."""

    eval: Annotated[EvalConfig, tyro.conf.arg(name="")]


def parse(argv: list[str] | None = None) -> EvalConfig:
    """EvalConfig from the command line (`sys.argv[1:]` when None); ConfigError for settings
    that cannot run. `--map` and `--pairs` are repeated, once per map."""
    try:
        return tyro.cli(
            EvalArgs,
            args=argv,
            config=(tyro.conf.UseAppendAction,),
            description=DESCRIPTION,
            prog="eval.py",
        ).eval
    except ValueError as err:  # EvalConfig's own checks (ConfigError is a ValueError)
        raise ConfigError(str(err)) from err


def main(argv: list[str] | None = None) -> int:
    """Entry point of `python eval.py`; returns the exit status (2 for bad input)."""
    try:
        cfg = parse(argv)
        plan = run_evaluate.plan(cfg)
        plan.extra["argv"] = list(sys.argv[1:] if argv is None else argv)
        doc = run_evaluate.evaluate(plan)
    except ConfigError as err:
        print(f"eval.py: error: {err}", file=sys.stderr)
        return 2
    print(run_evaluate.markdown_table(doc["maps"]))
    print(f"eval.py: wrote {plan.out}", file=sys.stderr)
    return 0
