"""A run folder's `config.json`: what it records, how a resume reads it back and checks it.

Folders written before a field existed: `ADDED_FIELDS` lists the fields that run-folder format 1
documents may lack, each with the value that reproduces the runs of folders without it. Reading
such a folder fills a listed field silently when this jaxnav's default is that value, and refuses
it (ConfigError naming the field and both jaxnav versions) when the default would change the run;
a missing field that is not listed is refused too, since nothing says how the run used it.
"""

from __future__ import annotations

import dataclasses
import json
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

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


def git_commit() -> str | None:
    """The commit of the jaxnav source tree this process runs (None outside a git checkout)."""
    try:
        return (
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
        return None


def provenance(seed: int) -> dict:
    """Commit, package versions and devices of this run."""
    import jax

    def version(mod: str) -> str | None:
        try:
            return __import__(mod).__version__
        except Exception:  # noqa: BLE001 - a missing package is reported as None
            return None

    return {
        "commit": git_commit(),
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
class AddedField:
    """A config.json field that run-folder format 1 documents may lack (it was added later)."""

    path: str
    """Its dotted place in config.json: `run` (a whole section), `fidelity`, `train.env.foo`."""
    old: Any | Callable[[dict], Any]
    """The value (as config.json writes it: lists, not tuples) that reproduces the runs of
    folders without it, or a function of the config.json document that gives it (e.g. one value
    per preset)."""
    since: str
    """The first jaxnav version that writes it."""
    meaning: str = ""
    """What the old value means, for people reading the table."""

    def old_value(self, doc: dict) -> Any:
        """The value that reproduces the runs of `doc`'s folder."""
        return _json(self.old(doc) if callable(self.old) else self.old)


_RUN_OPTIONS_BEFORE_RUN_SECTION = {
    name: {
        "log_every": log_every,
        "checkpoint_every": checkpoint_every,
        "keep_checkpoints": 3,
        "light_checkpoints": False,
        "eval_maps": [],
        "eval_every": 0,
        "periodic_eval_trials": 60,
        "eval_trials": eval_trials,
        "num_seeds": 1,
    }
    for name, (log_every, checkpoint_every, eval_trials) in {
        "default": (500, 5000, 200),
        "smoke": (50, 200, 30),
        "gpu": (50, 1000, 200),
        "paper": (500, 5000, 200),
    }.items()
}
"""Per preset, the host-loop settings train.py used (unless flags changed them) before config.json
recorded a `run` section; `out` is left out (the folder itself)."""
PRESETS_BEFORE_RUN_SECTION = tuple(_RUN_OPTIONS_BEFORE_RUN_SECTION)
"""The presets that existed before config.json recorded a `run` section; folders of a preset
added later (`transfer`) always have one."""


def _run_options_before_run_section(doc: dict) -> dict | None:
    return _RUN_OPTIONS_BEFORE_RUN_SECTION.get(doc.get("preset", "default"))


ADDED_FIELDS: tuple[AddedField, ...] = (
    AddedField(
        "run",
        _run_options_before_run_section,
        "0.1.0",
        "the preset's host-loop settings (log_every, checkpoint_every, eval_trials, ...)",
    ),
    AddedField(
        "fidelity",
        "default",
        "0.1.0",
        "a label only: the simulator's settings are in train.env, which format 1 recorded",
    ),
    AddedField("run.num_seeds", 1, "0.1.0", "one seed per run folder"),
    AddedField("train.env.radius_range", None, "0.1.0", "every episode's robot had `radius`"),
    AddedField("train.env.obs_history", 1, "0.1.0", "the policy saw one observation"),
    AddedField("train.env.history_stride", 1, "0.1.0", "no stacked observations to space"),
    AddedField("train.env.map_switch_steps", 0, "0.1.0", "map blocks counted in episodes"),
    AddedField("train.env.obs_clearance", False, "0.1.0", "the policy saw the ranges"),
)
"""Fields added to config.json after run-folder format 1 first shipped, with the values that
reproduce folders that lack them. A new config field needs an entry here (e.g.
`AddedField("train.env.foo", <value before foo existed>, "0.2.0")`); tests/test_run_folder.py
fails until it has one."""


def _json(value: Any) -> Any:
    """`value` as config.json holds it (tuples as lists, dataclasses as dicts)."""
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        value = dataclasses.asdict(value)
    return json.loads(json.dumps(value, default=list))


def _section_class(cls: type, name: str) -> type | None:
    """The config dataclass that field `name` of `cls` holds (None for a plain value)."""
    f = next((f for f in dataclasses.fields(cls) if f.name == name), None)
    if f is None or f.default_factory is dataclasses.MISSING:
        return None
    value = f.default_factory()
    return type(value) if dataclasses.is_dataclass(value) else None


def _missing_fields(doc: dict) -> list[str]:
    """Dotted paths of the fields this jaxnav's configs have and `doc` lacks (a missing
    section is one path; `run.out` is not counted: a resume uses the folder itself)."""

    def walk(cls: type, section: dict, prefix: str) -> list[str]:
        out = []
        for f in dataclasses.fields(cls):
            path = f"{prefix}.{f.name}"
            sub = _section_class(cls, f.name)
            if f.name not in section:
                out.append(path)
            elif sub is not None and isinstance(section[f.name], dict):
                out += walk(sub, section[f.name], path)
        return out

    missing = [key for key in ("run", "fidelity") if key not in doc]
    if isinstance(doc.get("run"), dict):
        missing += [p for p in walk(RunConfig, doc["run"], "run") if p != "run.out"]
    return missing + walk(TrainConfig, doc["train"], "train")


def current_default(path: str, doc: dict) -> Any:
    """What this jaxnav fills in for the field `path` when `doc` lacks it (JSON form)."""
    from jaxnav.config import PRESETS

    if path == "fidelity":
        return "default"
    if path == "run":
        run = config_to_dict(PRESETS[doc.get("preset", "default")].run)
        run.pop("out")
        return run
    head, *names = path.split(".")
    cls: type = {"train": TrainConfig, "run": RunConfig}[head]
    for name in names[:-1]:
        cls = _section_class(cls, name)
    f = next(f for f in dataclasses.fields(cls) if f.name == names[-1])
    return _json(f.default if f.default_factory is dataclasses.MISSING else f.default_factory())


def _versions(doc: dict) -> tuple[str, str]:
    """(who wrote `doc`, who reads it): jaxnav version, commit when known, run format."""
    was = f"jaxnav {doc.get('jaxnav_version') or 'of unknown version'}"
    if doc.get("commit"):
        was += f" at commit {str(doc['commit'])[:12]}"
    was += f", run format {doc.get('run_format', 'unknown')}"
    now, commit = jaxnav_version() or "of unknown version", git_commit()
    return was, now + (f" at commit {commit[:12]}" if commit else "")


def _where(path: str) -> str:
    parent = path.rpartition(".")[0]
    return f"config.json's {parent} section" if parent else "config.json"


def missing_field_refusals(
    doc: dict, table: tuple[AddedField, ...] | None = None
) -> tuple[list[str], list[str]]:
    """(refusals, filled) for the fields `doc` (a config.json document) lacks.

    A field of `table` (default `ADDED_FIELDS`) whose old value is this jaxnav's default is
    `filled` (the default keeps the run as it was); one whose default differs, and one the table
    does not list, gives a refusal naming the field, both versions and the value to add."""
    table = ADDED_FIELDS if table is None else table
    known = {entry.path: entry for entry in table}
    refusals, filled = [], []
    for path in _missing_fields(doc):
        default = current_default(path, doc)
        entry = known.get(path)
        old = entry.old_value(doc) if entry is not None else None
        if entry is not None and old == default:
            filled.append(path)
            continue
        was, now = _versions(doc)
        name = path.rpartition(".")[2]
        if entry is None or old is None:
            refusals.append(
                f"config.json has no field {path} (written by {was}), and this jaxnav ({now}) "
                f"has no record of the value that reproduces runs without it (it would default "
                f'it to {json.dumps(default)}); add "{name}": <the value the run used> to '
                f"{_where(path)}"
            )
        else:
            refusals.append(
                f"config.json has no field {path} (written by {was}); this jaxnav ({now}) would "
                f"default it to {json.dumps(default)}, which changes the run; add "
                f'"{name}": {json.dumps(old)} to {_where(path)} to keep the old behaviour'
            )
    return refusals, filled


@dataclass(frozen=True)
class SavedRun:
    """What a run folder's `config.json` says: the configs to resume with, and its provenance."""

    train: TrainConfig
    run: RunConfig
    preset: str
    fidelity: str
    doc: dict
    """The whole document as read."""
    filled: tuple[str, ...] = ()
    """Fields the document lacks that were filled with this jaxnav's defaults, which are the
    values its run used (`ADDED_FIELDS`)."""


def read_config(run_dir: Path) -> SavedRun:
    """The configs recorded in `run_dir/config.json`; ConfigError naming the file and field.

    Fields the document lacks are checked against `ADDED_FIELDS` (see the module doc): filled
    when this jaxnav's default keeps the run as it was (a folder written before config.json
    carried the run options gets its preset's run options, the host-loop settings then in
    force), else refused naming the field and both jaxnav versions."""
    from jaxnav.config import PRESETS

    path = Path(run_dir) / "config.json"
    try:
        doc = json.loads(path.read_text())
    except FileNotFoundError as err:
        raise ConfigError(f"{path} does not exist (not a train.py run folder?)") from err
    except (OSError, ValueError) as err:
        raise ConfigError(f"{path} is unreadable ({err})") from err
    if not isinstance(doc, dict) or not isinstance(doc.get("train"), dict):
        raise ConfigError(f"{path}: expected a JSON object with a 'train' section")
    preset = doc.get("preset", "default")
    if not isinstance(preset, str) or preset not in PRESETS:
        raise ConfigError(f"{path}: preset {preset!r} is not one of {tuple(PRESETS)}")
    train = train_config_from_dict(doc["train"], f"{path}: train")
    if "run" in doc:
        run = run_config_from_dict(doc["run"], f"{path}: run")
    else:
        run = PRESETS[preset].run.replace(out=str(run_dir))
    refusals, filled = missing_field_refusals(doc)
    if refusals:
        raise ConfigError("; ".join(refusals))
    return SavedRun(train, run, preset, str(doc.get("fidelity", "default")), doc, tuple(filled))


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

    Only the budget (`BUDGET_FIELDS`) may change, and only grow; a folder written by another
    run-folder format or jaxnav version is refused too."""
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
    return {k: (v, now.get(k)) for k, v in saved.doc.get("versions", {}).items() if now.get(k) != v}
