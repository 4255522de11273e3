"""Evaluation documents of several seeds, and of several training setups, side by side.

`python -m jaxnav.experiments compare LABEL=DIR ...` reads every `eval*.json` document that
eval.py or `experiments generalisation` wrote under DIR, one seed per `seed<S>` folder (the
layout of `train.py --num-seeds`; a DIR without such folders is one seed), and the final
evaluation in `summary.json` for maps that no document covers, and prints one
Markdown row per map: each seed's success rate with its 95 % interval over the start/goal
pairs and its collision rate, the setup's rates pooled over its seeds (`tables.pooled`, the
(seed, pair) units as the samples), and, from the second setup on, whether its pooled interval
overlaps the first setup's. The tables of docs/results.md that compare presets over seeds are
made this way.
"""

from __future__ import annotations

import json
import re
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

from jaxnav.experiments.protocol import CI_LEVEL
from jaxnav.experiments.tables import pooled

_SEED_DIR = re.compile(r"seed(\d+)$")
REQUIRED = ("trials", "successes", "collisions", "timeouts", "success_rate", "per_pair")
"""EvalRecord fields the table reads."""


class CompareError(ValueError):
    """An argument or a document that cannot be compared; the message names it."""


@dataclass
class Setup:
    """One labelled training setup: per seed, per map, the EvalRecord dict and its file."""

    label: str
    folder: Path
    records: dict[int, dict[str, tuple[dict, Path]]] = field(default_factory=dict)

    @property
    def seeds(self) -> list[int]:
        """The seeds found, ascending."""
        return sorted(self.records)


def _seed_folders(folder: Path) -> list[tuple[int, Path]]:
    """(seed, folder) for each `seed<S>` folder of `folder`, or [(0, folder)] without any."""
    found = [
        (int(m.group(1)), p)
        for p in folder.iterdir()
        if p.is_dir() and (m := _SEED_DIR.fullmatch(p.name))
    ]
    return sorted(found) or [(0, folder)]


def load_setup(spec: str) -> Setup:
    """The Setup of one `LABEL=DIR` argument (CompareError naming the argument, folder, file
    or map that is missing, unreadable or given twice)."""
    label, sep, path = spec.partition("=")
    if not sep or not label or not path:
        raise CompareError(f"{spec!r}: expected LABEL=DIR, for example default=results/run")
    folder = Path(path)
    if not folder.is_dir():
        raise CompareError(f"{label}: {folder} is not a folder")
    setup = Setup(label, folder)
    for seed, seed_dir in _seed_folders(folder):
        maps: dict[str, tuple[dict, Path]] = {}
        for doc_path in sorted(seed_dir.glob("eval*.json")):
            for name, record in _records(doc_path, "maps").items():
                if name in maps:
                    raise CompareError(
                        f"{label}, seed {seed}: map {name!r} is in both {maps[name][1]} and "
                        f"{doc_path}"
                    )
                maps[name] = (record, doc_path)
        summary = seed_dir / "summary.json"
        if summary.is_file() and '"eval"' in summary.read_text():
            # train.py's final evaluation, for the maps no document covers
            for name, record in _records(summary, "eval").items():
                maps.setdefault(name, (record, summary))
        if maps:
            setup.records[seed] = maps
    if not setup.records:
        raise CompareError(f"{label}: no eval*.json document under {folder}")
    return setup


def _records(path: Path, key: str) -> dict[str, dict]:
    """The EvalRecord dicts by map of `path`'s `key` object (`maps` in eval.py's documents,
    `eval` in train.py's summary.json); CompareError naming the file and map otherwise."""
    try:
        records = json.loads(path.read_text())[key]
        if not isinstance(records, dict):
            raise TypeError(f"{key} is not an object")
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise CompareError(
            f"{path}: not an evaluation document (expected JSON with a {key!r} object, as "
            f"{'eval.py' if key == 'maps' else 'train.py'} writes): {err}"
        ) from err
    for name, record in records.items():
        missing = [k for k in REQUIRED if k not in record]
        if missing:
            raise CompareError(f"{path}: map {name!r} lacks {missing}")
    return records


def _interval(cell: dict) -> tuple[float, float] | None:
    """The 95 % interval over pairs of a pooled cell (None without per-pair counts)."""
    return tuple(cell["pair_ci"][CI_LEVEL]) if cell.get("pair_ci") else None


def _text(cell: dict | None) -> str:
    """`success % (interval over pairs), collisions %`, or `-` for no record."""
    if cell is None:
        return "-"
    ci = _interval(cell)
    span = f" ({100 * ci[0]:.1f}–{100 * ci[1]:.1f})" if ci else ""
    return f"{100 * cell['success_rate']:.1f}{span}, {100 * cell['collision_rate']:.1f}"


def table(setups: Sequence[Setup]) -> str:
    """The Markdown table: a row per map (in the order first found), columns per setup."""
    maps: list[str] = []
    for s in setups:
        for seed in s.seeds:
            maps += [m for m in s.records[seed] if m not in maps]
    head = ["map", "trials per seed"]
    for i, s in enumerate(setups):
        head += [f"{s.label} seed {seed}" for seed in s.seeds] + [f"{s.label} pooled"]
        if i:
            head.append(f"{s.label} vs {setups[0].label}")
    lines = [
        "| " + " | ".join(head) + " |",
        "|" + "---|" * len(head),
    ]
    for name in maps:
        trials = sorted(
            {r[name][0]["trials"] for s in setups for r in s.records.values() if name in r}
        )
        row = [name, "/".join(str(t) for t in trials)]
        first = None
        for i, s in enumerate(setups):
            found = [s.records[seed][name][0] for seed in s.seeds if name in s.records[seed]]
            row += [
                _text(pooled([s.records[seed][name][0]]) if name in s.records[seed] else None)
                for seed in s.seeds
            ]
            cell = pooled(found)
            row.append(_text(cell))
            if i == 0:
                first = cell
            else:
                row.append(_versus(cell, first))
        lines.append("| " + " | ".join(row) + " |")
    lines.append("")
    lines.append(
        "Success % (95 % interval over the start/goal pairs), collisions %. Pooled: over the "
        "seeds, the (seed, pair) units as the samples. `vs`: whether the pooled intervals are "
        "disjoint (higher / lower) or overlap."
    )
    return "\n".join(lines)


def _versus(cell: dict | None, first: dict | None) -> str:
    """`higher` / `lower` where the two pooled intervals are disjoint, else `overlap`."""
    a = _interval(cell) if cell else None
    b = _interval(first) if first else None
    if a is None or b is None:
        return "-"
    if a[0] > b[1]:
        return "higher"
    if a[1] < b[0]:
        return "lower"
    return "overlap"


def compare_table(specs: Sequence[str]) -> str:
    """The table for `LABEL=DIR` arguments (CompareError on bad input)."""
    if not specs:
        raise CompareError("give at least one LABEL=DIR")
    setups = [load_setup(s) for s in specs]
    labels = [s.label for s in setups]
    if len(set(labels)) != len(labels):
        raise CompareError(f"labels must differ, got {labels}")
    return table(setups)
