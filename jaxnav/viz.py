"""Plots and trajectory pictures (host only; never imported by `jaxnav.sim` or `jaxnav.env`).

Saved figures are `matplotlib.figure.Figure` objects rendered by the Agg canvas, without pyplot,
so nothing needs a display and a notebook's backend is left alone; `draw_map` and `plot_scan`
draw on any axes.
World coordinates are metres with the map origin as in its YAML (lower-left corner).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.colors import ListedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Circle

from jaxnav.maps import Map

DPI = 120
OUTCOME_COLORS = {
    "success": "tab:green",
    "collision": "tab:red",
    "timeout": "tab:orange",
    "running": "tab:gray",
}
"""Line colour per episode outcome; `running` = the episode had not ended when recording stopped."""
DEFAULT_COLOR = "tab:blue"
_MAP_CMAP = ListedColormap(["white", "#303030"])


def _new_figure(figsize: tuple[float, float]) -> Figure:
    """A pyplot-free figure on an Agg canvas."""
    fig = Figure(figsize=figsize)
    FigureCanvasAgg(fig)
    return fig


def _finish(fig: Figure, path: str | Path) -> Path:
    """Save `fig` as a PNG at `path` (parents created), release it and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI, format="png")
    fig.clear()
    return path


def map_extent(m: Map) -> tuple[float, float, float, float]:
    """(left, right, bottom, top) of the map in world metres."""
    h, w = m.occupied.shape
    ox, oy = m.origin
    return (ox, ox + w * m.resolution, oy, oy + h * m.resolution)


def draw_map(ax: Axes, m: Map) -> Axes:
    """Draw the occupancy grid in world metres (obstacles dark, free white) with equal aspect."""
    ax.imshow(
        np.asarray(m.occupied, bool).astype(np.uint8),
        origin="lower",
        extent=map_extent(m),
        cmap=_MAP_CMAP,
        vmin=0,
        vmax=1,
        interpolation="nearest",
        zorder=0,
    )
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    return ax


def _figure_for_map(m: Map, base: float = 7.0) -> tuple[Figure, Axes]:
    """A figure whose shape follows the map's aspect ratio."""
    left, right, bottom, top = map_extent(m)
    aspect = (top - bottom) / max(right - left, 1e-9)
    width = base if aspect <= 1 else base / aspect
    height = max(2.5, min(base * 1.5, width * aspect))
    fig = _new_figure((width + 1.8, height + 0.6))
    return fig, fig.add_subplot()


def plot_trajectories(
    m: Map,
    paths: Sequence[Any],
    starts: Sequence[Any] | None = None,
    goals: Sequence[Any] | None = None,
    outcomes: Sequence[str | None] | None = None,
    path: str | Path = "trajectories.png",
    title: str | None = None,
    goal_radius: float = 0.5,
    labels: Sequence[str] | None = None,
) -> Path:
    """Save a PNG of robot paths ([T_i, 2] world xy each) on the map, coloured by outcome.

    Starts default to each path's first point; `labels` (default: the robot index, when at most
    30 paths) are written beside each start and goal so pairs can be told apart.
    """
    fig, ax = _figure_for_map(m)
    draw_map(ax, m)
    n = len(paths)
    if labels is None and n <= 30:
        labels = [str(i) for i in range(n)]
    text_kw = dict(fontsize=7, zorder=5, textcoords="offset points", xytext=(4, 4))
    seen: dict[str, str] = {}
    for i in range(n):
        xy = np.asarray(paths[i], float).reshape(-1, 2)
        outcome = outcomes[i] if outcomes is not None else None
        color = OUTCOME_COLORS.get(outcome, DEFAULT_COLOR) if outcome else DEFAULT_COLOR
        if outcome:
            seen.setdefault(outcome, color)
        if len(xy):
            ax.plot(xy[:, 0], xy[:, 1], "-", color=color, lw=1.6, alpha=0.9, zorder=2)
            ax.plot(xy[-1, 0], xy[-1, 1], "o", ms=3.5, color=color, zorder=3)
        start = starts[i] if starts is not None else (xy[0] if len(xy) else None)
        if start is not None:
            sx, sy = np.asarray(start, float)[:2]
            ax.plot(sx, sy, "^", ms=7, mfc=color, mec="black", mew=0.8, zorder=4)
            if labels is not None:
                ax.annotate(labels[i], (sx, sy), **text_kw)
        if goals is not None:
            gx, gy = np.asarray(goals[i], float)[:2]
            ax.add_patch(
                Circle((gx, gy), goal_radius, fill=False, ec=color, lw=1.2, ls="--", zorder=3)
            )
            ax.plot(gx, gy, "*", ms=11, mfc=color, mec="black", mew=0.6, zorder=4)
            if labels is not None:
                ax.annotate(labels[i], (gx, gy), **text_kw)
    handles = [Line2D([], [], color=c, lw=2, label=name) for name, c in seen.items()]
    handles.append(Line2D([], [], ls="", marker="^", mfc="white", mec="black", label="start"))
    if goals is not None:
        handles.append(
            Line2D([], [], ls="", marker="*", ms=10, mfc="white", mec="black", label="goal")
        )
    ax.legend(handles=handles, loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8)
    left, right, bottom, top = map_extent(m)
    ax.set_xlim(left, right)
    ax.set_ylim(bottom, top)
    ax.set_title(title if title is not None else f"{m.name}: {n} trajectories")
    fig.tight_layout()
    return _finish(fig, path)


def _to_float(value: Any) -> float:
    """A CSV cell as a float (NaN when empty or not a number)."""
    try:
        return float(value)
    except (TypeError, ValueError):
        return math.nan


def read_columns(source: str | Path | Mapping[str, Sequence[Any]]) -> dict[str, np.ndarray]:
    """Float columns of a metrics CSV with a header (or of a dict of columns); {} when empty."""
    if isinstance(source, Mapping):
        return {str(k): np.array([_to_float(v) for v in vals]) for k, vals in source.items()}
    path = Path(source)
    if not path.exists() or path.stat().st_size == 0:
        return {}
    with path.open(newline="", encoding="utf-8") as f:
        rows = list(csv.reader(f))
    if not rows:
        return {}
    header = [h.strip() for h in rows[0]]
    body = [r for r in rows[1:] if any(c.strip() for c in r)]
    return {
        name: np.array([_to_float(r[j]) if j < len(r) else math.nan for r in body])
        for j, name in enumerate(header)
        if name
    }


def moving_average(values: np.ndarray, window: int) -> np.ndarray:
    """Trailing mean over the last `window` finite values (shorter at the start; NaN-aware)."""
    v = np.asarray(values, float)
    finite = np.isfinite(v)
    csum = np.concatenate([[0.0], np.cumsum(np.where(finite, v, 0.0))])
    ccount = np.concatenate([[0], np.cumsum(finite)])
    idx = np.arange(1, len(v) + 1)
    lo = np.maximum(idx - max(int(window), 1), 0)
    count = ccount[idx] - ccount[lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(count > 0, (csum[idx] - csum[lo]) / np.maximum(count, 1), np.nan)


def plot_learning_curve(
    source: str | Path | Mapping[str, Sequence[Any]],
    path: str | Path = "learning_curve.png",
    x: str = "env_steps",
    ys: Sequence[str] = ("success_rate", "episode_return"),
    window: int = 10,
    title: str | None = None,
) -> Path:
    """Save a PNG with one subplot per present y column (raw and moving average) against `x`."""
    cols = read_columns(source)
    present = [
        y for y in ys if y in cols and len(cols[y]) and np.isfinite(cols[y]).any() and y != x
    ]
    if not present:
        fig = _new_figure((6, 3))
        ax = fig.add_subplot()
        ax.text(0.5, 0.5, "no data", ha="center", va="center", fontsize=16, color="gray")
        ax.set_axis_off()
        if title:
            ax.set_title(title)
        return _finish(fig, path)
    x_col = cols.get(x)
    use_x = x_col is not None and x != "" and np.isfinite(x_col).any()
    fig = _new_figure((7, 2.4 * len(present) + 0.6))
    axes = fig.subplots(len(present), 1, sharex=True, squeeze=False)
    for ax, y in zip(axes[:, 0], present, strict=True):
        vals = cols[y]
        same = use_x and len(x_col) == len(vals)
        xs = x_col if same else np.arange(len(vals), dtype=float)
        ax.plot(xs, vals, color="tab:blue", alpha=0.3, lw=1, label="raw")
        ax.plot(xs, moving_average(vals, window), color="tab:blue", lw=2, label=f"mean of {window}")
        ax.set_ylabel(y)
        ax.grid(alpha=0.3)
    axes[0, 0].legend(fontsize=8, loc="best")
    axes[-1, 0].set_xlabel(x if use_x else "row")
    if title:
        axes[0, 0].set_title(title)
    fig.tight_layout()
    return _finish(fig, path)


def seed_band(curves: Sequence[tuple[np.ndarray, np.ndarray]], points: int = 200):
    """Mean and min-max band over seeds of curves [(x, values)] (x increasing: episodes,
    seconds), on a grid of `points` x values where every curve has data (their common range):
    (grid, mean, low, high), each [points]; None when fewer than two curves overlap."""
    curves = [(x, y) for x, y in curves if len(x)]
    if len(curves) < 2:
        return None
    start = max(float(x[0]) for x, _ in curves)
    stop = min(float(x[-1]) for x, _ in curves)
    if stop <= start:
        return None
    grid = np.linspace(start, stop, points)
    ys = np.stack([np.interp(grid, x, y) for x, y in curves])
    return grid, ys.mean(axis=0), ys.min(axis=0), ys.max(axis=0)


def draw_seed_curves(ax: Axes, curves, color: str, label: str, marker: str = "") -> None:
    """Curves [(x, y)] of one configuration over seeds on `ax`: their mean with the min-max band
    (`seed_band`) when two or more overlap, else each curve as a line (labelled once)."""
    band = seed_band(curves)
    if band is None:
        for i, (x, y) in enumerate(curves):
            ax.plot(x, y, marker + "-", color=color, lw=1.4, ms=3, label=label if i == 0 else None)
        return
    grid, mean, low, high = band
    ax.fill_between(grid, low, high, color=color, alpha=0.2, lw=0)
    name = f"{label} (mean, min-max of {len(curves)} seeds)"
    ax.plot(grid, mean, color=color, lw=1.6, label=name)


def plot_success_against_time(
    curves: Mapping[str, Sequence[tuple[Sequence[float], Sequence[float]]]],
    path: str | Path,
    title: str = "",
) -> Path:
    """Success rate against training minutes, one colour per label: `curves[label]` holds one
    (seconds, success rates) curve per seed, drawn as their mean with the min-max band
    (`seed_band`) when two or more overlap, else as lines with markers. Saved as a PNG."""
    fig = _new_figure((6.4, 4.0))
    ax = fig.add_subplot()
    for i, (label, runs) in enumerate(curves.items()):
        runs = [(np.asarray(x, float) / 60.0, np.asarray(y, float)) for x, y in runs]
        draw_seed_curves(ax, runs, f"C{i}", label, marker="o")
    ax.set_xlabel("training wall-clock (minutes; compile included, evaluations excluded)")
    ax.set_ylabel("success rate")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right", fontsize=8)
    if title:
        ax.set_title(title, fontsize=9)
    fig.tight_layout()
    return _finish(fig, path)


def plot_scan(
    ax: Axes,
    pose: Sequence[float],
    ranges: Sequence[float],
    beam_angles: Sequence[float],
    max_range: float | None = None,
    color: str = "tab:cyan",
) -> Axes:
    """Draw LiDAR beams from `pose` (x, y, θ); `beam_angles` are radians relative to the heading."""
    x, y, theta = (float(v) for v in np.asarray(pose, float)[:3])
    r = np.asarray(ranges, float)
    a = theta + np.asarray(beam_angles, float)
    ends = np.stack([x + r * np.cos(a), y + r * np.sin(a)], axis=1)
    segs = np.stack([np.broadcast_to([x, y], ends.shape), ends], axis=1)
    ax.add_collection(LineCollection(segs, colors=color, linewidths=0.3, alpha=0.5, zorder=2))
    hit = r < max_range - 1e-6 if max_range is not None else np.ones(len(r), bool)
    ax.plot(ends[hit, 0], ends[hit, 1], ".", ms=1.5, color="tab:red", zorder=3)
    ax.plot(x, y, "o", ms=5, color="black", zorder=4)
    ax.arrow(x, y, 0.4 * math.cos(theta), 0.4 * math.sin(theta), width=0.03, color="black")
    return ax


def save_gif(
    frames_or_paths: Sequence[np.ndarray | str | Path], path: str | Path, fps: float = 10.0
) -> Path:
    """Save uint8 image arrays ([H, W] or [H, W, 3|4]) or image files as a looping GIF."""
    from PIL import Image

    frames = [
        Image.open(f).convert("RGB")
        if isinstance(f, (str, Path))
        else Image.fromarray(np.asarray(f, np.uint8)).convert("RGB")
        for f in frames_or_paths
    ]
    if not frames:
        raise ValueError("save_gif needs at least one frame")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    frames[0].save(
        path,
        save_all=True,
        append_images=frames[1:],
        duration=max(1, round(1000 / fps)),
        loop=0,
    )
    return path
