"""`python -m jaxnav.experiments ship`: a trained run's actor and its card into `jaxnav.policies`.

The card (`NAME.json` beside `NAME.npz`) records where the actor came from (preset, seed,
commit, transitions, `param_checksum`) and how it did: the run's final evaluation on its
training maps (`summary.json`) and every eval.py document given, map by map (trials, successes,
collisions, timeouts, stuck, the 95 % Clopper-Pearson interval of the success rate over the
trials and the one over the start/goal pairs (`jaxnav.evaluation.pair_interval`), fidelity).
Every evaluation must be of this actor (its `param_checksum`), so one card never mixes policies.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from jaxnav import policies
from jaxnav.evaluation import pair_interval, pairs_tried
from jaxnav.fileio import atomic_write, write_text_atomic

RECORD_KEYS = ("trials", "successes", "collisions", "timeouts", "stuck")
"""The counts a card keeps of each EvalRecord."""


class ShipError(ValueError):
    """A run or evaluation that cannot make a card; the message names the file and the fault."""


def _read_json(path: Path) -> dict:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise ShipError(f"{path}: no such file") from None
    except json.JSONDecodeError as err:
        raise ShipError(f"{path}: not valid JSON ({err})") from None


def _row(where: Path, name: str, record: dict, fidelity: str, source: str) -> dict[str, Any]:
    """One card row from an EvalRecord (ShipError naming file, map and field if one is missing)."""
    try:
        row = {"map": name, "fidelity": fidelity, "source": source}
        row.update({k: int(record[k]) for k in RECORD_KEYS[:4]})
        if "stuck" in record:
            row["stuck"] = int(record["stuck"])
        row["success_rate"] = float(record["success_rate"])
        row["success_ci95"] = [float(v) for v in record["ci"]["0.95"]]
        if "pair_ci" in record:  # the pairs as the samples (jaxnav.evaluation.pair_interval)
            row["success_pair_ci95"] = [float(v) for v in record["pair_ci"]["0.95"]]
        elif record.get("per_pair"):  # a record from before pair_ci: the same interval
            pairs = pairs_tried(record["per_pair"])
            row["success_pair_ci95"] = list(pair_interval(row["success_rate"], pairs))
        row["collision_rate"] = float(record["collision_rate"])
        if record.get("guide_lookahead_m"):  # under the global planner (eval.py flag)
            row["guide_lookahead_m"] = float(record["guide_lookahead_m"])
    except (KeyError, TypeError, ValueError) as err:
        raise ShipError(
            f"{where}: map {name!r}: expected an EvalRecord with {RECORD_KEYS[:4]}, "
            f"success_rate, collision_rate and ci['0.95'] ({type(err).__name__}: {err})"
        ) from None
    return row


def card_rows(
    run_dir: Path, summary: dict, fidelity: str, evals: list[Path]
) -> list[dict[str, Any]]:
    """The card's results: the run's final evaluation (at the run's `fidelity`), then each
    eval.py document's maps."""
    checksum = summary["param_checksum"]
    rows = [
        _row(run_dir / "summary.json", m, rec, fidelity, "train.py final evaluation")
        for m, rec in summary.get("eval", {}).items()
    ]
    for path in evals:
        doc = _read_json(path)
        if "maps" not in doc or "provenance" not in doc:
            raise ShipError(f"{path}: expected eval.py's document (keys 'maps', 'provenance')")
        prov = doc["provenance"]
        if "fidelity" not in prov:
            raise ShipError(f"{path}: provenance has no 'fidelity'")
        got = prov.get("source", {}).get("param_checksum")
        if got != checksum:
            raise ShipError(
                f"{path}: evaluates a policy with param_checksum {got}, not the run's "
                f"{checksum} ({run_dir / 'summary.json'})"
            )
        source = f"eval.py, commit {str(prov.get('commit'))[:7]}, {prov.get('date', '?')[:10]}"
        rows += [_row(path, m, rec, prov["fidelity"], source) for m, rec in doc["maps"].items()]
    return rows


def ship(
    run_dir: str | Path, name: str, evals: list[str | Path], out_dir: str | Path | None = None
) -> Path:
    """Copy `run_dir/actor.npz` to `OUT/NAME.npz` and write its card `OUT/NAME.json` (OUT:
    `jaxnav.policies.SHIPPED_DIR` by default); returns the card's path."""
    from jaxnav.policy_numpy import NumpyPolicy

    run_dir, out = Path(run_dir), Path(out_dir or policies.SHIPPED_DIR)
    if not name.isidentifier():
        raise ShipError(f"--name: expected a plain name (letters, digits, _), got {name!r}")
    summary = _read_json(run_dir / "summary.json")
    config = _read_json(run_dir / "config.json")
    actor = run_dir / "actor.npz"
    policy = NumpyPolicy.load(actor)
    if policy.param_checksum != summary.get("param_checksum"):
        raise ShipError(
            f"{actor}: param_checksum {policy.param_checksum} differs from "
            f"{run_dir / 'summary.json'}'s {summary.get('param_checksum')}"
        )
    fidelity = config.get("fidelity", "default")
    rows = card_rows(run_dir, summary, fidelity, [Path(p) for p in evals])
    train = config.get("train", {})
    card = {
        "card_format": policies.CARD_FORMAT,
        "name": name,
        "actor_file": f"{name}.npz",
        "actor_sha256": policies.file_sha256(actor),
        "param_checksum": policy.param_checksum,
        "algo": policy.algo,
        "hidden": [int(k.shape[1]) for k, _ in policy.layers[:-1]],
        "preset": config.get("preset"),
        "seed": config.get("seed"),
        "commit": config.get("commit"),
        "jaxnav_version": config.get("jaxnav_version"),
        "training_maps": train.get("maps"),
        "reward": train.get("env", {}).get("reward"),
        "env_steps": summary.get("env_steps"),
        "episodes": summary.get("episodes"),
        "results": rows,
    }
    # Both files atomically, the actor first: a crash leaves the old pair, or the new actor
    # beside the old card (whose actor_sha256 then says it is stale), never half a file.
    atomic_write(out / f"{name}.npz", lambda f: f.write(actor.read_bytes()), binary=True)
    return write_text_atomic(out / f"{name}.json", json.dumps(card, indent=1) + "\n")


def card_table(card: dict[str, Any]) -> str:
    """The card's results as a Markdown table (success with its 95 % interval, collisions)."""
    lines = [
        "| map | fidelity | trials | success % (95 % CI over trials; over pairs) | collision % "
        "| stuck |",
        "|---|---|---|---|---|---|",
    ]
    for r in card["results"]:
        lo, hi = (100 * v for v in r["success_ci95"])
        plo, phi = (100 * v for v in r.get("success_pair_ci95", (float("nan"),) * 2))
        mode = r["fidelity"]
        if r.get("guide_lookahead_m"):
            mode += f", planner {r['guide_lookahead_m']:g} m"
        lines.append(
            f"| {r['map']} | {mode} | {r['trials']} | {100 * r['success_rate']:.1f} "
            f"({lo:.1f}-{hi:.1f}; {plo:.1f}-{phi:.1f}) | {100 * r['collision_rate']:.1f} | "
            f"{r.get('stuck', '')} |"
        )
    return "\n".join(lines)
