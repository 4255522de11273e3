"""Trained actors shipped with the package, each beside its card (docs/results.md, "The shipped
default policy").

A shipped policy NAME is two files in this folder: `NAME.npz`, an exported actor in
`jaxnav.policy_numpy`'s format, and `NAME.json`, its card: how it was trained (preset, seed,
commit, transitions) and how it did, map by map, by the evaluation protocol. Wherever an
`actor.npz` path is read (`eval.py --actor`, `NumpyPolicy.load`, `jaxnav.deploy`,
`experiments generalisation --actor`), a shipped name may stand in for it when no file of that
name exists: `eval.py --actor default --map maps/test_1.yaml`.

`python -m jaxnav.experiments ship --run RUN --name NAME --eval EVAL.json ...` writes both files
from a train.py run folder and eval.py results. Imports nothing but the standard library, so a
robot without JAX can use it.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

SHIPPED_DIR = Path(__file__).resolve().parent
"""The folder holding the shipped actors and their cards."""

CARD_FORMAT = 1
"""Version of the card layout written by `jaxnav.experiments ship`."""


def names() -> list[str]:
    """Names of the shipped policies (those with both an actor and a card), sorted."""
    return sorted(p.stem for p in SHIPPED_DIR.glob("*.npz") if p.with_suffix(".json").is_file())


def actor_path(name: str) -> Path:
    """The shipped actor file of `name`; KeyError listing the names if there is none."""
    if name not in names():
        raise KeyError(f"no shipped policy {name!r}; shipped: {names()}")
    return SHIPPED_DIR / f"{name}.npz"


def card(name: str) -> dict[str, Any]:
    """The card of shipped policy `name` (its JSON document)."""
    actor_path(name)
    return json.loads((SHIPPED_DIR / f"{name}.json").read_text())


def resolve(path_or_name: str | Path) -> Path:
    """An actor file: `path_or_name` itself when that file exists or it is not a shipped name,
    else the shipped actor of that name (so a local file always wins over a shipped name)."""
    path = Path(path_or_name)
    if path.exists() or str(path_or_name) not in names():
        return path
    return actor_path(str(path_or_name))


def file_sha256(path: str | Path) -> str:
    """SHA-256 hex of a file's bytes (the card's `actor_sha256`)."""
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()
