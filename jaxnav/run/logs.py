"""What a run writes as it goes: metrics.csv (deterministic), timing.csv (wall-clock), eval.csv
(periodic evaluations on held-out maps), TensorBoard event files in RUN/tb with the same numbers
(when tensorboardX, the `tb` extra, is installed; the run says once when it is not), and the
progress lines of the final evaluation."""

from __future__ import annotations

import csv
import dataclasses
import io
import math
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import numpy as np

from jaxnav.config import RunConfig
from jaxnav.fileio import write_text_atomic


def _csv_text(rows: list[list]) -> str:
    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    return buf.getvalue()


class MetricsLog:
    """Appends rows to RUN/metrics.csv (deterministic) and RUN/timing.csv (wall-clock).

    `keep_rows`: rows to keep from an earlier process (a resumed run keeps the rows its checkpoint
    counted and drops later ones, which the resumed run writes again). timing.csv's `wall_s`
    then carries on from the last kept row, so it counts the seconds of every sitting (the
    time between sittings excluded).
    """

    def __init__(self, run_dir: Path, columns: list[str], keep_rows: int | None = None):
        self.path = run_dir / "metrics.csv"
        self.timing_path = run_dir / "timing.csv"
        self.columns = columns
        self.rows = 0
        self.wall_offset_s = 0.0  # wall_s of the last kept timing row
        for path, cols in ((self.path, columns), (self.timing_path, ["iteration", "wall_s"])):
            existing = []
            if keep_rows is not None and path.exists():
                with path.open(newline="") as f:
                    existing = list(csv.reader(f))[1 : keep_rows + 1]
                if len(existing) < keep_rows:
                    print(
                        f"train.py: warning: {path} has {len(existing)} rows, the checkpoint "
                        f"counted {keep_rows}; rows are missing",
                        file=sys.stderr,
                    )
            write_text_atomic(path, _csv_text([cols, *existing]))
            if path == self.path:
                self.rows = len(existing)
            elif existing:
                self.wall_offset_s = _float_or_zero(existing[-1][-1])

    def append(self, row: dict, wall_s: float) -> None:
        """Write one metrics row and its timing row."""
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow([_fmt(row.get(c)) for c in self.columns])
        with self.timing_path.open("a", newline="") as f:
            csv.writer(f).writerow([row["iteration"], f"{self.wall_offset_s + wall_s:.3f}"])
        self.rows += 1


def _float_or_zero(text: str) -> float:
    """A timing cell as a float (0 for an empty or broken one: only the offset is lost)."""
    try:
        return float(text)
    except ValueError:
        return 0.0


def _fmt(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(round(value, 6))
    return str(value)


class PeriodicEval:
    """Evaluates the current actor on held-out maps every so often; rows go to RUN/eval.csv."""

    COLUMNS = ["iteration", "env_steps", "map", "success_rate", "collision_rate", "timeout_rate"]

    def __init__(
        self, trainer, run: RunConfig, maps: list, run_dir: Path, resume_iteration: int | None
    ):
        from jaxnav.config import EVAL_ENV
        from jaxnav.evaluation import Evaluator

        cfg = dataclasses.replace(trainer.cfg.env, max_steps=EVAL_ENV.max_steps)
        self.evaluator = Evaluator(
            trainer.agent.policy, maps, cfg, run.periodic_eval_trials, seed=0
        )
        self.path = run_dir / "eval.csv"
        kept = []
        if resume_iteration is not None and self.path.exists():
            with self.path.open(newline="") as f:
                kept = [r for r in list(csv.reader(f))[1:] if r and int(r[0]) <= resume_iteration]
        write_text_atomic(self.path, _csv_text([self.COLUMNS, *kept]))

    RATES = COLUMNS[3:]
    """The per-map numbers of a row (also TensorBoard's `eval/<map>/<rate>` scalars)."""

    def __call__(self, runner) -> dict[str, dict[str, float]]:
        """Evaluate now; appends the rows and returns {map: {rate: value}} (`RATES`)."""
        from jaxnav.distributed import to_local

        records = self.evaluator(to_local(runner.agent.actor_params))
        with self.path.open("a", newline="") as f:
            writer = csv.writer(f)
            for stem, rec in records.items():
                writer.writerow(
                    [int(runner.iteration), int(runner.env_steps), stem]
                    + [_fmt(float(rec[k])) for k in self.RATES]
                )
        return {stem: {k: float(rec[k]) for k in self.RATES} for stem, rec in records.items()}


TB_EXTRA = "pip install 'jaxnav[tb]'"
"""The command that installs tensorboardX, which turns TensorBoard logging on."""


def _csv_value(value) -> float | None:
    """The number a metrics.csv or eval.csv cell holds for `value` (floats rounded as `_fmt`
    writes them); None for an empty cell or one that is not a finite number."""
    if value is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    number = float(_fmt(value))
    return number if math.isfinite(number) else None


class TensorBoardLog:
    """TensorBoard event files in RUN/tb holding the numbers of metrics.csv and eval.csv.

    Every metrics.csv column is a scalar of the same name, and each periodic evaluation's rates
    are `eval/<map>/<rate>`, all on the step axis env_steps with the values the CSV files hold
    (floats rounded to 6 decimals; TensorBoard stores them as float32). Cells that are not
    finite numbers (a loss before learning starts) are left out. A resumed run writes a new
    event file that hides the old files' events after its checkpoint (tensorboardX's
    `purge_step`), as metrics.csv drops its rows after the checkpoint.
    """

    def __init__(self, writer):
        self.writer = writer

    @classmethod
    def open(
        cls, run_dir: Path, resumed_env_steps: int | None = None, say: Callable = print
    ) -> TensorBoardLog | None:
        """The log in RUN/tb, or None, with a line through `say` saying that TensorBoard logging
        is off and how to turn it on, when tensorboardX is not installed. `resumed_env_steps`:
        the env_steps of the checkpoint a resumed run continues from."""
        try:
            from tensorboardX import SummaryWriter
        except ImportError:
            say(
                f"train.py: TensorBoard logging is off: tensorboardX is not installed "
                f"({TB_EXTRA} turns it on; metrics.csv has the same numbers)"
            )
            return None
        purge = None if resumed_env_steps is None else int(resumed_env_steps) + 1
        return cls(SummaryWriter(str(run_dir / "tb"), purge_step=purge))

    def metrics(self, row: dict, columns: list[str]) -> None:
        """The scalars of one metrics.csv row (its `columns`), at its env_steps, written out at
        once (TensorBoard shows each chunk as it ends)."""
        for column in columns:
            value = _csv_value(row.get(column))
            if value is not None:
                self.writer.add_scalar(column, value, int(row["env_steps"]))
        self.writer.flush()

    def evaluation(self, env_steps: int, rates: dict[str, dict[str, float]]) -> None:
        """One periodic evaluation's rates ({map: {rate: value}}, as `PeriodicEval` returns)."""
        for stem, values in rates.items():
            for name, value in values.items():
                number = _csv_value(value)
                if number is not None:
                    self.writer.add_scalar(f"eval/{stem}/{name}", number, int(env_steps))

    def close(self) -> None:
        """Write out what is pending and close the event file."""
        self.writer.close()


class MapProgress(list):
    """A list of map stems that prints a line as each map's evaluation starts and finishes.

    `Evaluator.__call__` evaluates its maps one after the other by walking its `stems`; an
    Evaluator given this list in their place reports each map (`label`: what is evaluated) and
    computes nothing differently. Lines go through `say`.
    """

    def __init__(self, stems: list[str], label: str, trials: int, say: Callable = print):
        super().__init__(stems)
        self.label, self.trials, self.say = label, trials, say

    def __iter__(self) -> Iterator[str]:
        n = len(self)
        for i, stem in enumerate(list.__iter__(self)):
            self.say(f"{self.label}: {stem} ({i + 1}/{n}), {self.trials} trials...")
            start = time.perf_counter()
            yield stem  # the caller evaluates this map before asking for the next one
            self.say(f"{self.label}: {stem} done in {time.perf_counter() - start:.1f} s")


def map_columns(names) -> list[str]:
    """The metrics.csv columns of episodes finished per training map: `episodes_<name>`, with
    `_<index>` added to a name the bank holds more than once."""
    names = list(names)
    return [
        f"episodes_{n}" if names.count(n) == 1 else f"episodes_{n}_{i}" for i, n in enumerate(names)
    ]


def summarise_chunk(metrics: dict, loss_names, runner, map_names=()) -> dict:
    """One metrics row from a chunk's per-iteration arrays; with the bank's `map_names`, also
    the episodes the chunk finished on each map (`map_columns`) and `next_map`, the map new
    episodes start on at the chunk's end under the `global` schedule."""
    m = {k: np.asarray(v) for k, v in metrics.items()}
    episodes = int(m["episodes"].sum())
    per = (lambda k: float(m[k].sum()) / episodes) if episodes else (lambda k: float("nan"))
    updated = m["updated"].astype(bool)
    row = {
        "iteration": int(runner.iteration),
        "env_steps": int(runner.env_steps),
        "episodes": int(runner.episodes),
        "chunk_episodes": episodes,
        "success_rate": per("successes"),
        "collision_rate": per("collisions"),
        "timeout_rate": per("timeouts"),
        "episode_return": per("return_sum"),
        "episode_length": per("length_sum"),
    }
    row["updates"] = int(updated.sum())
    if map_names and "map_episodes" in m:
        per_map = m["map_episodes"].sum(axis=0)
        row.update(zip(map_columns(map_names), map(int, per_map), strict=True))
        row["next_map"] = list(map_names)[int(m["next_map"][-1])]
    for name in loss_names:
        row[name] = float(m[name][updated].mean()) if updated.any() else float("nan")
    return row


def episodes_per_map(metrics_csv: Path, map_names) -> dict[str, int]:
    """Episodes finished on each training map over a run, summed from its metrics.csv (keys:
    the `map_columns` without the `episodes_` prefix); {} when the file has no such columns."""
    columns = map_columns(map_names)
    totals = dict.fromkeys(columns, 0)
    with metrics_csv.open(newline="") as f:
        reader = csv.DictReader(f)
        if not set(columns) <= set(reader.fieldnames or ()):
            return {}
        for row in reader:
            for c in columns:
                totals[c] += int(row[c] or 0)
    return {c[len("episodes_") :]: v for c, v in totals.items()}


def learner_is_finite(row: dict, loss_names, runner) -> bool:
    """False when a chunk with updates produced a non-finite loss or actor parameter."""
    import jax

    if row["updates"] and not all(math.isfinite(row[k]) for k in loss_names):
        return False
    leaves = jax.tree_util.tree_leaves(runner.agent.actor_params)
    return all(bool(np.isfinite(np.asarray(leaf)).all()) for leaf in leaves)
