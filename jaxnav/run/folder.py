"""A run folder's `config.json`: what it records, how a resume reads it back and checks it."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from jaxnav.config import (
    BUDGET_FIELDS,
    ConfigError,
    RunConfig,
    TrainConfig,
    config_to_dict,
    run_config_from_dict,
    train_config_from_dict,
)

RUN_FORMAT = 1
"""Version of the run-folder layout (config.json, metrics.csv, checkpoints); a folder of another
version is not resumed."""

RUN_DEFAULT = "runs/{algo}-{reward}-seed{seed}"
"""The run folder when none is given."""


def default_run_dir(cfg: TrainConfig) -> Path:
    """`runs/<algo>-<reward>-seed<seed>`."""
    return Path(RUN_DEFAULT.format(algo=cfg.agent.algo, reward=cfg.env.reward, seed=cfg.seed))


def jaxnav_version() -> str | None:
    """The installed jaxnav's version (None when it is not installed as a package)."""
    from importlib import metadata

    try:
        return metadata.version("jaxnav")
    except metadata.PackageNotFoundError:
        return None


def provenance(seed: int) -> dict:
    """Commit, package versions and devices of this run."""
    import jax

    def version(mod: str) -> str | None:
        try:
            return __import__(mod).__version__
        except Exception:  # noqa: BLE001 - a missing package is reported as None
            return None

    try:
        commit = (
            subprocess.run(
                ["git", "rev-parse", "HEAD"],
                capture_output=True,
                text=True,
                timeout=5,
                cwd=Path(__file__).resolve().parent,
            ).stdout.strip()
            or None
        )
    except (OSError, subprocess.SubprocessError):
        commit = None
    return {
        "commit": commit,
        "versions": {m: version(m) for m in ("jax", "jaxlib", "flax", "optax", "numpy")},
        "devices": [str(d) for d in jax.devices()],
        "seed": seed,
        "python": sys.version.split()[0],
    }


def config_document(cfg: TrainConfig, run: RunConfig, preset: str, fidelity: str) -> dict:
    """The content of `config.json`: both configs, how they were chosen, and provenance."""
    return {
        "train": config_to_dict(cfg),
        "run": config_to_dict(run),
        "preset": preset,
        "fidelity": fidelity,
        "run_format": RUN_FORMAT,
        "jaxnav_version": jaxnav_version(),
        **provenance(cfg.seed),
    }


@dataclass(frozen=True)
class SavedRun:
    """What a run folder's `config.json` says: the configs to resume with, and its provenance."""

    train: TrainConfig
    run: RunConfig
    preset: str
    fidelity: str
    doc: dict
    """The whole document as read."""


def read_config(run_dir: Path) -> SavedRun:
    """The configs recorded in `run_dir/config.json`; ConfigError naming the file and field.

    A folder written before `config.json` carried the run options gets the defaults of its
    preset's run options (the host-loop settings then in force)."""
    from jaxnav.config import PRESETS

    path = Path(run_dir) / "config.json"
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError as err:
        raise ConfigError(f"{path} does not exist (not a train.py run folder?)") from err
    except (OSError, ValueError) as err:
        raise ConfigError(f"{path} is not readable JSON: {err}") from err
    if not isinstance(doc, dict) or not isinstance(doc.get("train"), dict):
        raise ConfigError(f"{path}: expected a JSON object with a 'train' section")
    preset = doc.get("preset", "default")
    if preset not in PRESETS:
        raise ConfigError(f"{path}: preset {preset!r} is not one of {tuple(PRESETS)}")
    train = train_config_from_dict(doc["train"], f"{path}: train")
    if "run" in doc:
        run = run_config_from_dict(doc["run"], f"{path}: run")
    else:
        run = PRESETS[preset].run.replace(out=str(run_dir))
    return SavedRun(train, run, preset, str(doc.get("fidelity", "default")), doc)


def _flatten(doc: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in doc.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def config_differences(
    old: TrainConfig | RunConfig, new: TrainConfig | RunConfig, allowed: tuple[str, ...] = ()
) -> list[str]:
    """`field (run X, now Y)` for each field of two configs that differs, top-level names in
    `allowed` excepted; nested fields are dotted (`agent.critic_lr`)."""
    was, now = _flatten(config_to_dict(old)), _flatten(config_to_dict(new))
    return [
        f"{key} (run {was.get(key, 'unset')}, now {now.get(key, 'unset')})"
        for key in sorted(set(was) | set(now))
        if key.split(".")[0] not in allowed and was.get(key) != now.get(key)
    ]


def resume_refusals(saved: SavedRun, train: TrainConfig, run: RunConfig) -> list[str]:
    """Why the configs of a resume command may not continue `saved` (empty: they may).

    Only the budget (`BUDGET_FIELDS`) may change, and only grow; a folder written by another run-folder format
    or jaxnav version is refused too."""
    diffs = []
    for key, now in (("run_format", RUN_FORMAT), ("jaxnav_version", jaxnav_version())):
        if key in saved.doc and saved.doc[key] != now:
            diffs.append(f"{key} (run {saved.doc[key]}, now {now})")
    diffs += config_differences(saved.train, train, BUDGET_FIELDS)
    for key in BUDGET_FIELDS:
        was, now = getattr(saved.train, key), getattr(train, key)
        if was and now and now < was or (not was and now):  # 0 means no limit
            diffs.append(f"{key} (run {was}, now {now}: the budget may only grow)")
    diffs += [f"run.{d}" for d in config_differences(saved.run, run, ("out",))]
    return diffs


def version_changes(saved: SavedRun) -> dict[str, tuple]:
    """Package versions that differ between the run's config.json and this process."""
    now = provenance(0)["versions"]
    return {
        k: (v, now.get(k)) for k, v in saved.doc.get("versions", {}).items() if now.get(k) != v
    }
