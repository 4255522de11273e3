"""The sweep's results: pooled records, the analogues of the paper's Tables 3-5 with
significance marks, the reward-curve figure, and the report files."""

from __future__ import annotations

import contextlib
import csv
import datetime as _dt
import io
import json
import math
import os
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path

import numpy as np

from jaxnav.experiments.protocol import (
    ALGOS,
    CI_LEVEL,
    PAPER,
    REWARDS,
    SCALES,
    SIM2SIM_MAPS,
    TABLE5_COLUMNS,
    TEST_MAPS,
    TRAIN_MAPS,
    VARIANTS,
    Combo,
    combos,
)
from jaxnav.fileio import write_json_atomic, write_text_atomic

# --------------------------------------------------------------------------- results


def _load_maps(path: Path) -> dict:
    try:
        return json.loads(path.read_text())["maps"]
    except (OSError, ValueError, KeyError):
        return {}


def pooled(records: Sequence[dict]) -> dict | None:
    """Successes and trials summed over seeds, with the Clopper-Pearson intervals over the
    trials (`ci`) and over the (seed, start/goal pair) units (`pair_ci`,
    `jaxnav.evaluation.pair_interval`: a deterministic policy's trials of one pair nearly
    always end alike, so the pairs are the independent samples)."""
    from jaxnav.evaluation import CI_LEVELS, clopper_pearson, pair_interval, pairs_tried

    if not records:
        return None
    k = sum(int(r["successes"]) for r in records)
    n = sum(int(r["trials"]) for r in records)
    units = sum(pairs_tried(r.get("per_pair", [])) for r in records)
    pair_ci = (
        {f"{lvl:.2f}": list(pair_interval(k / n, units, lvl)) for lvl in CI_LEVELS}
        if units
        else None
    )
    return {
        "trials": n,
        "successes": k,
        "success_rate": k / n,
        "collision_rate": sum(int(r["collisions"]) for r in records) / n,
        "timeout_rate": sum(int(r["timeouts"]) for r in records) / n,
        "stuck": sum(int(r.get("stuck", 0)) for r in records),
        "ci": {f"{lvl:.2f}": list(clopper_pearson(k, n, lvl)) for lvl in CI_LEVELS},
        "pair_ci": pair_ci,
        "pair_units": units,
        "per_seed": [float(r["success_rate"]) for r in records],
        "seeds": len(records),
    }


SIGNIFICANCE_LEVELS = ("0.95", "0.99")
"""The confidence levels at which tables.md marks a difference (the paper states both)."""


def _disjoint(a: dict | None, b: dict | None, key: str, level: str) -> bool | None:
    """Whether the `key` intervals (`ci` or `pair_ci`) of two cells at `level` are disjoint
    (None when either lacks them)."""
    if not (a and b and a.get(key) and b.get(key)):
        return None
    lo, hi = a[key][level]
    olo, ohi = b[key][level]
    return not (lo <= ohi and olo <= hi)


def compare(cells: dict[str, dict | None], ours: str) -> dict | None:
    """Ours against the best other column (by success rate): are their intervals disjoint, at
    `CI_LEVEL` (`overlap`, `significant`) and at each of `SIGNIFICANCE_LEVELS` (`levels`), over
    the trials and over the start/goal pairs?"""
    mine = cells.get(ours)
    others = {k: v for k, v in cells.items() if k != ours and v is not None}
    if mine is None or not others:
        return None
    best = max(others, key=lambda k: (others[k]["success_rate"], k))
    other = others[best]
    overlap = not _disjoint(mine, other, "ci", CI_LEVEL)
    pairs = _disjoint(mine, other, "pair_ci", CI_LEVEL)
    return {
        "ours": ours,
        "next_best": best,
        "ours_rate": mine["success_rate"],
        "next_best_rate": other["success_rate"],
        "ours_ci": mine["ci"][CI_LEVEL],
        "next_best_ci": other["ci"][CI_LEVEL],
        "overlap": overlap,
        "significant": not overlap,
        "overlap_pairs": None if pairs is None else not pairs,
        "significant_over_pairs": pairs,
        "levels": {
            lvl: {
                "trials": _disjoint(mine, other, "ci", lvl),
                "pairs": _disjoint(mine, other, "pair_ci", lvl),
            }
            for lvl in SIGNIFICANCE_LEVELS
        },
        "ours_better": mine["success_rate"] > other["success_rate"],
    }


def collect(out: Path, todo: Sequence[Combo]) -> dict:
    """Per-combination records and the pooled per-(algo, reward) cells of Tables 3-5."""
    per_combo: dict[str, dict] = {}
    by_key: dict[str, dict[str, list]] = {}
    for c in todo:
        test, sim = _load_maps(c.test_json), _load_maps(c.sim2sim_json)
        summary = {}
        with contextlib.suppress(OSError, ValueError):
            summary = json.loads((c.run_dir / "summary.json").read_text())
        per_combo[c.name] = {
            "algo": c.algo,
            "reward": c.reward,
            "variant": c.variant,
            "commit": _commit_of(c.run_dir),
            "seed": c.seed,
            "run": os.path.relpath(c.run_dir, out),
            "episodes": summary.get("episodes"),
            "env_steps": summary.get("env_steps"),
            "param_checksum": summary.get("param_checksum"),
            "test": test,
            "sim2sim": sim,
        }
        slot = by_key.setdefault(c.key, {})
        for stem, rec in {**test, **sim}.items():
            slot.setdefault(stem, []).append(rec)
    cells = {
        key: {stem: pooled(recs) for stem, recs in maps.items()} for key, maps in by_key.items()
    }
    return {"combinations": per_combo, "cells": cells}


RECORD_COLUMNS = (
    "algo", "reward", "variant", "seed", "map", "trials", "successes", "collisions", "timeouts",
    "commit",
)  # fmt: skip
"""The columns of records.csv: one row per combination x seed x evaluated map."""


def _commit_of(run_dir: Path) -> str | None:
    """The short commit hash a run trained at (its config.json), or None."""
    with contextlib.suppress(OSError, ValueError):
        commit = json.loads((run_dir / "config.json").read_text()).get("commit")
        return commit[:7] if commit else None
    return None


def record_rows(combinations: dict) -> list[dict]:
    """records.csv's rows (RECORD_COLUMNS) from `collect`'s per-combination entries."""
    rows = []
    for c in combinations.values():
        for stem, rec in {**c["test"], **c["sim2sim"]}.items():
            rows.append(
                {
                    "algo": c["algo"],
                    "reward": c["reward"],
                    "variant": c["variant"],
                    "seed": c["seed"],
                    "map": stem,
                    "trials": rec["trials"],
                    "successes": rec["successes"],
                    "collisions": rec["collisions"],
                    "timeouts": rec["timeouts"],
                    "commit": c["commit"] or "",
                }
            )
    return rows


def write_records(path: Path, combinations: dict) -> Path:
    """records.csv: one tidy row per combination x seed x map (`record_rows`)."""
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=RECORD_COLUMNS)
    writer.writeheader()
    writer.writerows(record_rows(combinations))
    write_text_atomic(path, buf.getvalue())
    return path


def tables(cells: dict, algos: Sequence[str], rewards: Sequence[str]) -> list[dict]:
    """Tables 3 (TD3), 4 (SAC), 4b (SAC with the delayed reward, when run) and 5 (sim-to-sim)
    as rows of cells with significance marks."""
    out = []
    kinds = [(3, "td3", "td3"), (4, "sac", "sac")]
    if any(k.startswith("sac_delayed-") for k in cells):
        kinds.append(("4b", "sac_delayed", "sac"))
    for number, algo, paper_algo in kinds:
        if paper_algo not in algos:
            continue
        cols = [f"{algo}-{r}" for r in REWARDS if r in rewards]
        rows = []
        for i, stem in enumerate(TEST_MAPS, 1):
            row = {c: cells.get(c, {}).get(stem) for c in cols}
            rows.append(
                {
                    "map": stem,
                    "label": f"Map {i} ({stem})",
                    "cells": row,
                    "paper": {f"{paper_algo}-{r}": PAPER[paper_algo][stem][r] for r in REWARDS},
                    "significance": compare(row, f"{algo}-ours"),
                }
            )
        out.append(
            {
                "number": number,
                "title": f"{_algo_label(algo)}: success on the untrained test maps"
                + (" (extra variant, not in the paper)" if algo != paper_algo else ""),
                "columns": cols,
                "rows": rows,
            }
        )
    every = [f"{a}-{r}" for a in ALGOS if a in algos for r in REWARDS if r in rewards]
    paper_cols = [f"{a}-{r}" for a, r in TABLE5_COLUMNS]
    for number, cols, title in (
        ("5", [c for c in paper_cols if c in every], "sim-to-sim (realistic fidelity)"),
        ("5b", every, "sim-to-sim, every combination"),
    ):
        if not cols or (number == "5b" and cols == [c for c in paper_cols if c in every]):
            continue  # nothing to show, or the same columns as Table 5
        rows = []
        for i, stem in enumerate(SIM2SIM_MAPS, 1):
            row = {c: cells.get(c, {}).get(stem) for c in cols}
            rows.append(
                {
                    "map": stem,
                    "label": f"Sim-to-sim map {i} ({stem})",
                    "cells": row,
                    "paper": dict(PAPER["sim2sim"][stem]),
                    "significance": compare(row, "sac-ours"),
                }
            )
        out.append({"number": number, "title": title, "columns": cols, "rows": rows})
    return out


def _algo_label(algo: str) -> str:
    return "SAC+delayed" if algo == "sac_delayed" else algo.upper()


def _label(col: str) -> str:
    algo, reward = col.split("-", 1)
    return f"{_algo_label(algo)}-{'Ours' if reward == 'ours' else reward.capitalize()}"


def _cell(c: dict | None, bold: bool, paper: float | None = None) -> str:
    """A table cell: pooled success with its interval, the seeds' range and the paper's."""
    if c is None:
        return "–" if paper is None else f"–; paper {paper:.1f}"
    lo, hi = c["ci"][CI_LEVEL]
    text = f"{100 * c['success_rate']:.1f} % [{100 * lo:.1f}, {100 * hi:.1f}]"
    text = f"**{text}**" if bold else text
    seeds = c.get("per_seed") or []
    if len(seeds) > 1:
        text += f"; seeds {100 * min(seeds):.1f}–{100 * max(seeds):.1f}"
    if paper is not None:
        text += f"; paper {paper:.1f}"
    return text


def _level_text(marks: dict, unit: str) -> str:
    """`significant at 99 %` (the strictest level whose intervals are disjoint), `not
    significant`, or "" without intervals over `unit`."""
    got = [lvl for lvl in SIGNIFICANCE_LEVELS if marks[lvl][unit]]
    if any(marks[lvl][unit] is None for lvl in SIGNIFICANCE_LEVELS):
        return ""
    if not got:
        return "not significant"
    strictest = max(got, key=float)
    return f"significant at {round(float(strictest) * 100)} %"


def _sig_text(s: dict | None) -> str:
    if s is None:
        return "–"
    rel = "above" if s["ours_better"] else "below"
    levels = s.get("levels")
    if levels is None:  # a results.json written before the levels existed
        return f"ours {rel} {_label(s['next_best'])}"
    parts = [f"{_level_text(levels, 'trials')} over trials"]
    if _level_text(levels, "pairs"):
        parts.append(f"{_level_text(levels, 'pairs')} over pairs")
    return f"ours {rel} {_label(s['next_best'])}: " + ", ".join(parts)


def _paper_value(row: dict, col: str) -> float | None:
    """The paper's number for a column of a row (the SAC one for the `sac_delayed` variant)."""
    algo, reward = col.split("-", 1)
    key = f"{'sac' if algo == 'sac_delayed' else algo}-{reward}"
    return row["paper"].get(key)


def _overrides(budget: dict) -> str:
    """The settings a scale changes over its preset, as `field=value` (env, agent, run)."""
    parts = [
        f"{prefix}{k}={v}"
        for prefix, group in (("", "train"), ("agent.", "agent"), ("", "run"))
        for k, v in budget.get(group, {}).items()
    ]
    return ", ".join(parts) or "its own settings"


def markdown(doc: dict) -> str:
    """tables.md: Tables 3-5 with intervals, the paper's numbers and the significance marks."""
    scale = doc["scale"]
    b = doc["budget"]
    lines = [
        f"# Paper tables, `{scale}` scale",
        "",
        f"Success rate with its {int(float(CI_LEVEL) * 100)} % Clopper-Pearson interval; "
        f"{b['test_trials']} trials per test map and {b['sim2sim_trials']} per sim-to-sim map "
        f"per seed (timeout {b['eval_max_steps']} steps), seeds {doc['seeds']} pooled. Training: "
        f"preset `{b['preset']}` with {_overrides(b)}, map schedule "
        f"`{b['map_schedule']}`, maps {', '.join(TRAIN_MAPS)}. Bold: the best of a row. "
        '"Ours vs next best": whether ours\' interval overlaps that of the best other column '
        "(disjoint intervals = a significant difference) at 95 % and at 99 %, over the trials "
        "as the paper counts them and over the start/goal pairs (a deterministic policy's "
        "trials of one pair nearly always end alike, so the pairs of all seeds are the "
        "independent samples; `results.json` has both intervals). Each cell: the pooled rate "
        "and interval, the lowest and highest seed, and the paper's number.",
        "",
        f"Generated {doc['generated']} (commit {doc['provenance'].get('commit') or 'unknown'}).",
    ]
    if scale == "tiny":
        lines += ["", "**Tiny scale: a smoke test of the pipeline; the numbers mean nothing.**"]
    for t in doc["tables"]:
        cols = t["columns"]
        lines += ["", f"## Table {t['number']}: {t['title']}", ""]
        head = " | ".join(map(_label, cols))
        lines += [
            f"| Scenario/Method | {head} | ours vs next best |",
            "|---|" + "---|" * (len(cols) + 1),
        ]
        for row in t["rows"]:
            got = row["cells"]
            top = max((c["success_rate"] for c in got.values() if c is not None), default=None)
            cells = " | ".join(
                _cell(
                    got[c],
                    got[c] is not None and got[c]["success_rate"] == top,
                    _paper_value(row, c),
                )
                for c in cols
            )
            lines.append(f"| {row['label']} | {cells} | {_sig_text(row['significance'])} |")
    failed = {k: v for k, v in doc["log"].items() if v.get("errors")}
    if failed:
        lines += ["", "## Failures", ""]
        lines += [f"- {k}: {'; '.join(v['errors'])}" for k, v in failed.items()]
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- figure


def return_curve(metrics_csv: Path, window: int) -> tuple[np.ndarray, np.ndarray]:
    """(episodes, moving average of the episode return over the last `window` episodes).

    metrics.csv has one row per chunk: the cumulative episode count, the episodes finished in
    the chunk and their mean return; the average weighs each row by its episode count.
    """
    from jaxnav.viz import read_columns

    cols = read_columns(metrics_csv)
    if not cols or "episodes" not in cols or "episode_return" not in cols:
        return np.zeros(0), np.zeros(0)
    ep = cols["episodes"]
    n = cols.get("chunk_episodes", np.diff(np.concatenate([[0.0], ep])))
    ret = cols["episode_return"]
    ok = np.isfinite(ret) & np.isfinite(ep) & (n > 0)
    ep, n, ret = ep[ok], n[ok], ret[ok]
    if not len(ep):
        return np.zeros(0), np.zeros(0)
    csum = np.concatenate([[0.0], np.cumsum(ret * n)])
    ccount = np.concatenate([[0.0], np.cumsum(n)])
    lo = np.searchsorted(ep, ep - max(window, 1), side="right")
    lo = np.minimum(lo, np.arange(len(ep)))  # at least the row itself
    idx = np.arange(1, len(ep) + 1)
    return ep, (csum[idx] - csum[lo]) / (ccount[idx] - ccount[lo])


def plot_reward_curves(
    out: Path, todo: Sequence[Combo], rewards: Sequence[str], window: int, path: Path
) -> Path:
    """The paper's reward figure: one panel per reward, TD3 red, SAC blue (the `sac_delayed`
    variant green); with several seeds, their mean and their min-max band (`viz.seed_band`),
    else one line per run."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    from jaxnav.viz import draw_seed_curves

    panels = [r for r in REWARDS if r in rewards] + [r for r in rewards if r not in REWARDS]
    ncols = 2 if len(panels) > 1 else 1
    nrows = math.ceil(len(panels) / ncols)
    fig = Figure(figsize=(5.2 * ncols, 3.4 * nrows))
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False).ravel()
    colors = {"td3": "tab:red", "sac": "tab:blue", "sac_delayed": "tab:green"}
    names = {
        "cimurs": "Reward function of Cimurs et al.",
        "hu": "Reward function of Hu et al.",
        "grando": "Reward function of Grando et al.",
        "ours": "Our reward function",
    }
    for ax, reward in zip(axes, panels, strict=False):
        groups: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
        for c in todo:
            if c.reward == reward:
                curve = return_curve(c.run_dir / "metrics.csv", window)
                if len(curve[0]):
                    groups.setdefault(c.algo if c.variant == "paper" else c.variant, []).append(
                        curve
                    )
        for name, curves in groups.items():
            draw_seed_curves(ax, curves, colors.get(name, "tab:gray"), name.upper())
        ax.set_title(names.get(reward, f"Reward {reward}"), fontsize=10)
        ax.set_xlabel("episodes")
        ax.set_ylabel(f"return (moving avg, {window} ep.)")
        ax.grid(alpha=0.3)
        if groups:
            ax.legend(fontsize=8, loc="best")
        else:
            ax.text(0.5, 0.5, "no data", ha="center", va="center", transform=ax.transAxes)
    for ax in axes[len(panels) :]:
        ax.set_axis_off()
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    fig.clear()
    return path


# --------------------------------------------------------------------------- report


def report(
    out: Path,
    scale_name: str,
    algos: Sequence[str],
    rewards: Sequence[str],
    seeds: Sequence[int],
    logs: dict | None = None,
    variants: Sequence[str] = VARIANTS,
) -> dict:
    """Write results.json, records.csv, tables.md and reward_curves.png from what is on disk;
    returns the doc.

    `logs`: what the sweep did per combination (`runner.ComboLog`s), kept in results.json."""
    from jaxnav.run.folder import provenance

    scale = SCALES[scale_name]
    todo = combos(out, algos, rewards, seeds, variants)
    got = collect(out, todo)
    prov = provenance(int(seeds[0]) if seeds else 0)
    doc = {
        "scale": scale_name,
        "budget": asdict(scale),
        "algos": list(algos),
        "rewards": list(rewards),
        "seeds": list(seeds),
        "variants": [v for v in VARIANTS if v in variants],
        "generated": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "provenance": prov,
        "test_maps": list(TEST_MAPS),
        "sim2sim_maps": list(SIM2SIM_MAPS),
        "ci_level": CI_LEVEL,
        "tables": tables(got["cells"], algos, rewards),
        "cells": got["cells"],
        "combinations": got["combinations"],
        "paper": PAPER,
        "log": {k: asdict(v) for k, v in (logs or {}).items()},
    }
    doc["significance"] = {
        f"table{t['number']}": {row["map"]: row["significance"] for row in t["rows"]}
        for t in doc["tables"]
    }
    out.mkdir(parents=True, exist_ok=True)
    write_json_atomic(out / "results.json", doc)
    write_records(out / "records.csv", got["combinations"])
    (out / "tables.md").write_text(markdown(doc))
    plot_reward_curves(out, todo, rewards, scale.curve_window, out / "reward_curves.png")
    return doc
