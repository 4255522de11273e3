"""`python -m jaxnav.experiments paper`: the paper's reward x algorithm sweep, Tables 3-5, Fig. 5.

Trains every combination of {SAC, TD3} x {ours, cimurs, hu, grando} x seeds on the three
training maps (`jaxnav.run.loop.start`, in-process), one run folder per combination
(`DIR/<algo>-<reward>-seed<k>`), evaluates each run (`jaxnav.run.evaluate.evaluate_run`) on the
test maps (default fidelity) and the sim-to-sim maps (realistic fidelity), and writes

* `DIR/tables.md`: the analogues of the paper's Tables 3 (TD3 on test maps 1-3), 4 (SAC, the
  same; numbered as in the paper, whose TD3 table comes first) and 5 (sim-to-sim: TD3-hu,
  SAC-hu, SAC-ours, plus every evaluated combination), each cell the success rate with its 95 %
  Clopper-Pearson interval, the paper's numbers beside them, and per row whether ours' interval
  overlaps the next best column's;
* `DIR/results.json`: every EvalRecord, the pooled rates and intervals, the significance marks;
* `DIR/reward_curves.png`: moving average of the episode return against episodes from each
  run's `metrics.csv`, one panel per reward, TD3 red and SAC blue (the paper's reward figure);
  with several seeds, their mean and min-max band.

Seeds run sequentially (one after another, like every combination); with several seeds a
column pools the trials of all seeds (the interval then ignores the spread between seeds, which
`results.json` lists per seed).

Every step is resumable and skipped when done: a run folder with `summary.json` is trained, one
with a checkpoint but no summary is continued from its config.json, and an evaluation whose
JSON exists (with the expected maps and trial count) is not repeated. An interrupted sweep
therefore continues where it stopped when the same command runs again.

Modules: `protocol` (maps, the paper's numbers, scales, each combination's configs), `runner`
(training and evaluating combinations), `tables` (pooled results, tables, figure, report),
`compare` (evaluation documents of several seeds and setups in one table: `python -m
jaxnav.experiments compare LABEL=DIR ...`), `cli` (the command line). Scales (`SCALES`):
`tiny` (seconds per combination; tests, CI, notebooks), `quick` (the paper's protocol at
laptop scale: 12-35 minutes per combination and seed on 2 CPU cores, resumable across
sittings), `full` (the paper's protocol for an accelerator: the `paper` preset, 500 / 200
trials, the global map schedule).
"""

from jaxnav.experiments.protocol import (
    ALGOS,
    REWARDS,
    SCALES,
    SIM2SIM_MAPS,
    TEST_MAPS,
    TRAIN_MAPS,
    Combo,
    Scale,
    combos,
    train_configs,
)
from jaxnav.experiments.runner import run_combo, sweep
from jaxnav.experiments.tables import report

__all__ = [
    "ALGOS",
    "REWARDS",
    "SCALES",
    "SIM2SIM_MAPS",
    "TEST_MAPS",
    "TRAIN_MAPS",
    "Combo",
    "Scale",
    "combos",
    "main",
    "report",
    "run_combo",
    "sweep",
    "train_configs",
]


def main(argv: list[str] | None = None) -> int:
    """`python -m jaxnav.experiments` in this process; returns the exit status."""
    from jaxnav.experiments.cli import main as cli_main

    return cli_main(argv)
