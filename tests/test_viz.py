"""Plots write real PNGs for tiny hand-made maps and fake data; the demo CLI runs end to end."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from jaxnav.maps import map_from_array
from jaxnav.viz import (
    draw_map,
    map_extent,
    moving_average,
    plot_learning_curve,
    plot_scan,
    plot_trajectories,
    read_columns,
    save_gif,
)

ROOT = Path(__file__).resolve().parent.parent
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"


def assert_png(path: Path) -> None:
    """The file exists, starts with the PNG signature and is over 1 KB."""
    data = Path(path).read_bytes()
    assert data[:8] == PNG_SIGNATURE
    assert len(data) > 1024


@pytest.fixture
def tiny_map():
    """A 20x30-cell room (0.1 m cells, origin (-1, 2)) with a wall along the top rows."""
    occ = np.zeros((20, 30), bool)
    occ[0, :] = occ[:, 0] = occ[:, -1] = True
    occ[15:, 10:12] = True  # a stub hanging from the top wall (high rows = high y)
    occ[-1, :] = True
    return map_from_array(occ, 0.1, origin=(-1.0, 2.0), name="tiny")


def test_map_extent_follows_origin_and_resolution(tiny_map):
    assert map_extent(tiny_map) == pytest.approx((-1.0, 2.0, 2.0, 4.0))


def test_draw_map_puts_row_zero_at_the_bottom(tiny_map):
    fig = Figure()
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    draw_map(ax, tiny_map)
    image = ax.get_images()[0]
    assert image.origin == "lower"
    assert tuple(image.get_extent()) == pytest.approx(map_extent(tiny_map))
    assert ax.get_aspect() == 1.0


def test_plot_trajectories_writes_png(tiny_map, tmp_path):
    paths = [
        np.array([[-0.5, 2.5], [0.0, 2.8], [0.5, 3.0]]),
        np.array([[1.5, 2.5], [1.2, 2.6]]),
        np.array([[0.0, 3.5]]),
        np.zeros((0, 2)),
    ]
    goals = [[0.6, 3.1], [1.0, 3.5], [0.5, 3.5], [0.0, 3.0]]
    outcomes = ["success", "collision", "timeout", "running"]
    out = plot_trajectories(
        tiny_map, paths, goals=goals, outcomes=outcomes, path=tmp_path / "a" / "t.png", title="x"
    )
    assert out == tmp_path / "a" / "t.png"
    assert_png(out)
    bare = plot_trajectories(tiny_map, paths[:2], path=tmp_path / "bare.png")
    assert_png(bare)


def test_plot_learning_curve_from_csv_skips_missing_columns(tmp_path):
    csv = tmp_path / "metrics.csv"
    rows = ["env_steps,episodes,success_rate,collision_rate,wall_s"]
    rows += [f"{100 * i},{i},{i / 20:.3f},{1 - i / 20:.3f},{0.1 * i}" for i in range(20)]
    csv.write_text("\n".join(rows) + "\n")
    out = plot_learning_curve(
        csv, tmp_path / "curve.png", ys=("success_rate", "episode_return", "collision_rate")
    )
    assert_png(out)
    cols = read_columns(csv)
    assert set(cols) == {"env_steps", "episodes", "success_rate", "collision_rate", "wall_s"}
    assert cols["env_steps"][-1] == 1900


def test_plot_learning_curve_from_dict_and_without_x(tmp_path):
    data = {"success_rate": [0.0, 0.5, 1.0], "episode_return": [-1, "", 3.0]}
    assert_png(plot_learning_curve(data, tmp_path / "d.png", window=2))


@pytest.mark.parametrize("content", ["", "env_steps,success_rate,episode_return\n"])
def test_plot_learning_curve_empty_csv_says_no_data(tmp_path, content):
    csv = tmp_path / "empty.csv"
    csv.write_text(content)
    assert_png(plot_learning_curve(csv, tmp_path / "empty.png"))


def test_moving_average_is_trailing_and_nan_aware():
    got = moving_average(np.array([1.0, 3.0, np.nan, 5.0]), 2)
    np.testing.assert_allclose(got, [1.0, 2.0, 3.0, 5.0])
    assert moving_average(np.array([]), 3).shape == (0,)


def test_plot_scan_draws_beams(tiny_map):
    fig = Figure()
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    draw_map(ax, tiny_map)
    angles = np.linspace(-np.pi / 2, np.pi / 2, 9)
    plot_scan(ax, (0.0, 3.0, 0.3), np.full(9, 0.5), angles, max_range=0.5)
    assert len(ax.collections) == 1
    assert len(ax.collections[0].get_segments()) == 9


def test_save_gif(tmp_path):
    frames = [np.full((8, 8, 3), v, np.uint8) for v in (0, 128, 255)]
    out = save_gif(frames, tmp_path / "a.gif")
    assert out.read_bytes()[:6] in (b"GIF87a", b"GIF89a")


def test_demo_help_documents_every_flag(capsys):
    from jaxnav.demo import main

    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    for flag in ("--map", "--robots", "--steps", "--seed", "--out", "--max-steps"):
        assert flag in text


def test_demo_cli_writes_png(tmp_path):
    env = dict(os.environ, MPLBACKEND="Agg")  # with conftest's compilation cache
    cmd = [sys.executable, "-m", "jaxnav.demo", "--robots", "2", "--steps", "40"]
    cmd += ["--map", str(ROOT / "maps" / "train_small.yaml"), "--out", str(tmp_path / "demo")]
    proc = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "2 robots, 40 steps" in proc.stdout
    assert_png(tmp_path / "demo" / "trajectories.png")
