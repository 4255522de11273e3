"""Write the tutorial notebooks (outputs stripped): `python notebooks/make_notebooks.py`.

The notebooks are generated from the cells below so that they stay small, reviewable and free
of outputs (and `ruff format`ted); edit this file, run it, and commit both. Every notebook reads
`JAXNAV_NOTEBOOK_TINY=1` (CI: tiny sizes, seconds) and `JAXNAV_NOTEBOOK_OUT` (where its runs go;
default `runs/`); `tests/test_notebooks.py` executes them that way.
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import nbformat
from nbformat.v4 import new_code_cell, new_markdown_cell, new_notebook

HERE = Path(__file__).resolve().parent

SETUP = """\
import os
from pathlib import Path

# Run from the repository root (maps/ and train.py's relative paths live there).
ROOT = Path.cwd().parent if Path.cwd().name == "notebooks" else Path.cwd()
os.chdir(ROOT)
TINY = os.environ.get("JAXNAV_NOTEBOOK_TINY") == "1"  # CI: tiny sizes, seconds
OUT = Path(os.environ.get("JAXNAV_NOTEBOOK_OUT", "runs"))
print(f"repository {ROOT}, runs in {OUT}, tiny={TINY}")"""


def quickstart() -> list:
    return [
        new_markdown_cell(
            "# Quickstart: train, evaluate, look at a trajectory\n\n"
            "Trains a small SAC policy with the `smoke` preset (in this process, through the "
            "Python API `jaxnav.run.loop.start` that `python train.py` calls), evaluates it with "
            "`eval.py`'s protocol (fixed start/goal pairs, deterministic policy, exact binomial "
            "intervals) and draws its trajectories on a test map.\n\n"
            "With `JAXNAV_NOTEBOOK_TINY=1` (CI) the run shrinks to the sweep's `tiny` budget: "
            "it then only shows that everything works."
        ),
        new_code_cell(SETUP),
        new_markdown_cell(
            "## Train\n\n"
            "`smoke` is sized for seconds to a few minutes on a CPU (2x32 networks, 8 robots, "
            "4 000 transitions on `train_small`). The run folder gets `config.json`, "
            "`metrics.csv`, checkpoints, `actor.npz`, `learning_curve.png` and `summary.json`."
        ),
        new_code_cell(
            """\
from jaxnav.config import PRESETS
from jaxnav.experiments import SCALES, Combo, train_configs
from jaxnav.run.loop import start

RUN = OUT / "quickstart-sac-ours"
smoke = PRESETS["smoke"]  # a TrainConfig and a RunConfig; .replace(...) changes any field
cfg, run = smoke.train, smoke.run.replace(out=str(RUN))
if TINY:  # the sweep's tiny budget on the three training maps (programs shared with it)
    cfg, run = train_configs(Combo("sac", "ours", 0, RUN), SCALES["tiny"])
if (RUN / "summary.json").exists():
    print(f"{RUN} is already trained")
else:
    assert start(cfg, run, preset="smoke") == 0"""
        ),
        new_code_cell(
            """\
import json

from IPython.display import Image, display

summary = json.loads((RUN / "summary.json").read_text())
for stem, rec in summary["eval"].items():
    lo, hi = rec["ci"]["0.95"]
    print(f"{stem}: success {rec['success_rate']:.1%} (95% CI {lo:.1%}-{hi:.1%}), "
          f"{rec['trials']} trials")
display(Image(filename=str(RUN / "learning_curve.png")))"""
        ),
        new_markdown_cell(
            "## Evaluate on an untrained map\n\n"
            "`eval.py --run RUN --map maps/test_1.yaml --render` runs the evaluation protocol "
            "(§8 of docs/paper.md) and "
            "draws the first trials (green: success, red: collision, orange: timeout)."
        ),
        new_code_cell(
            """\
from jaxnav.cli import eval as cli_eval  # what `python eval.py ...` runs

trials, max_steps = (2, 40) if TINY else (30, 1500)
out = RUN / "eval_test_1.json"
code = cli_eval.main([
    "--run", str(RUN), "--map", "maps/test_1.yaml", "--trials", str(trials),
    "--max-steps", str(max_steps), "--render", "--render-trials", str(min(trials, 6)),
    "--out", str(out),
])
assert code == 0
record = json.loads(out.read_text())["maps"]["test_1"]
lo, hi = record["ci"]["0.95"]
print(f"test_1: success {record['success_rate']:.1%} [{lo:.1%}, {hi:.1%}], "
      f"collisions {record['collision_rate']:.1%}, timeouts {record['timeout_rate']:.1%}")
display(Image(filename=str(RUN / "eval_test_1_test_1.png")))"""
        ),
        new_markdown_cell(
            "## The policy without JAX\n\n"
            "`actor.npz` holds the actor as plain arrays; `NumpyPolicy` runs it with NumPy only "
            "(for a robot without JAX)."
        ),
        new_code_cell(
            """\
import numpy as np

from jaxnav.policy_numpy import NumpyPolicy

policy = NumpyPolicy.load(RUN / "actor.npz")
obs = np.zeros((1, 61), np.float32)
obs[0, 0], obs[0, 4:] = 0.5, 1.0  # goal 10 m straight ahead, nothing in view
print("(v, omega) =", policy(obs))"""
        ),
    ]


def paper_tables() -> list:
    return [
        new_markdown_cell(
            "# The paper's tables from a sweep\n\n"
            "`python -m jaxnav.experiments paper --scale quick` trains {SAC, TD3} x {ours, "
            "cimurs, hu, grando}, evaluates every policy on the test maps and (realistic "
            "fidelity) the sim-to-sim maps, and writes `tables.md`, `results.json` and "
            "`reward_curves.png`. This notebook reads such a results folder. Set `RESULTS_DIR` "
            "below; when it holds no `results.json`, a `tiny` sweep of two combinations (SAC "
            "with ours and hu) runs instead, so the notebook always works (its numbers then "
            "mean nothing)."
        ),
        new_code_cell(
            SETUP
            + """

RESULTS_DIR = Path(os.environ.get("JAXNAV_RESULTS_DIR", "runs/paper-quick"))  # parameter"""
        ),
        new_code_cell(
            """\
import json

from jaxnav import experiments

if not (RESULTS_DIR / "results.json").exists():
    RESULTS_DIR = OUT / "paper-tiny"
    print(f"no results.json: running the tiny sweep (2 combinations) into {RESULTS_DIR}")
    argv = ["paper", "--scale", "tiny", "--algos", "sac", "--rewards", "ours", "hu"]
    assert experiments.main([*argv, "--out", str(RESULTS_DIR), "--quiet"]) == 0
doc = json.loads((RESULTS_DIR / "results.json").read_text())
print(f"scale {doc['scale']}: algos {doc['algos']}, rewards {doc['rewards']}, "
      f"seeds {doc['seeds']}, {doc['budget']['test_trials']} trials per test map")"""
        ),
        new_markdown_cell(
            "## Tables 3-5\n\n"
            "Each cell: success rate and its 95 % Clopper-Pearson interval. The last column says "
            "whether ours' interval overlaps that of the best other column (disjoint = a "
            "significant difference). The paper's numbers follow each table."
        ),
        new_code_cell(
            """\
from IPython.display import Markdown, display

display(Markdown((RESULTS_DIR / "tables.md").read_text()))"""
        ),
        new_markdown_cell("## Success with intervals, per map"),
        new_code_cell(
            """\
import matplotlib.pyplot as plt
import numpy as np

test_tables = [t for t in doc["tables"] if t["number"] in (3, 4, "5")]
fig, axes = plt.subplots(1, len(test_tables), figsize=(5 * len(test_tables), 3.4), squeeze=False)
for ax, table in zip(axes[0], test_tables, strict=True):
    cols = table["columns"]
    width = 0.8 / max(len(cols), 1)
    for j, col in enumerate(cols):
        rates, err = [], [[], []]
        for row in table["rows"]:
            cell = row["cells"][col]
            r = cell["success_rate"] if cell else np.nan
            lo, hi = cell["ci"]["0.95"] if cell else (np.nan, np.nan)
            rates.append(100 * r)
            err[0].append(100 * (r - lo))
            err[1].append(100 * (hi - r))
        x = np.arange(len(table["rows"])) + (j - (len(cols) - 1) / 2) * width
        ax.bar(x, rates, width, yerr=err, capsize=3, label=col)
    ax.set_xticks(range(len(table["rows"])), [r["map"] for r in table["rows"]])
    ax.set_ylim(0, 105)
    ax.set_ylabel("success % (95% CI)")
    ax.set_title(f"Table {table['number']}", fontsize=10)
    ax.legend(fontsize=7)
fig.tight_layout()"""
        ),
        new_markdown_cell("## Which differences are significant?"),
        new_code_cell(
            """\
for table in doc["tables"]:
    for row in table["rows"]:
        s = row["significance"]
        if s is None:
            continue
        verdict = "overlap: not significant" if s["overlap"] else (
            "disjoint: ours significantly " + ("better" if s["ours_better"] else "worse"))
        print(f"Table {table['number']:>2} {row['map']:>9}: {s['ours']} "
              f"{100 * s['ours_rate']:5.1f}% [{100 * s['ours_ci'][0]:.1f}, "
              f"{100 * s['ours_ci'][1]:.1f}] vs {s['next_best']} "
              f"{100 * s['next_best_rate']:5.1f}% [{100 * s['next_best_ci'][0]:.1f}, "
              f"{100 * s['next_best_ci'][1]:.1f}] -> {verdict}")"""
        ),
        new_markdown_cell(
            "## Reward curves (the paper's reward figure)\n\n"
            "Moving average of the episode return against episodes, TD3 red, SAC blue."
        ),
        new_code_cell(
            """\
from IPython.display import Image

display(Image(filename=str(RESULTS_DIR / "reward_curves.png")))"""
        ),
    ]


def maps_and_sensors() -> list:
    return [
        new_markdown_cell(
            "# Maps, the LiDAR and the information gain G\n\n"
            "The eight maps of §9 of docs/paper.md, one 684-beam scan drawn on a map with its 57 "
            "group "
            "minima (the observation), and the per-robot grid of known cells whose growth G "
            "drives the paper's reward (r = G/d + ...), through one episode."
        ),
        new_code_cell(SETUP),
        new_markdown_cell("## The eight maps (start/goal pairs of the test maps)"),
        new_code_cell(
            """\
import matplotlib.pyplot as plt
import numpy as np

from jaxnav.evaluation import pairs_path
from jaxnav.maps import load_map, load_pairs
from jaxnav.viz import draw_map

STEMS = ["train_small", "train_medium", "train_large", "test_1", "test_2", "test_3",
         "sim2sim_1", "sim2sim_2"]
maps = {s: load_map(f"maps/{s}.yaml") for s in STEMS}
fig, axes = plt.subplots(2, 4, figsize=(16, 8))
for ax, (stem, m) in zip(axes.ravel(), maps.items(), strict=True):
    draw_map(ax, m)
    p = pairs_path(f"maps/{stem}.yaml")
    if p is not None and p.is_file():
        pairs = load_pairs(p)
        ax.plot(pairs[:, 0, 0], pairs[:, 0, 1], "o", ms=3, color="tab:green")
        ax.plot(pairs[:, 1, 0], pairs[:, 1, 1], "s", ms=3, color="tab:red")
    w, h = m.size_m
    ax.set_title(f"{stem} ({w:.0f} x {h:.0f} m)", fontsize=10)
fig.tight_layout()"""
        ),
        new_markdown_cell(
            "## One LiDAR scan\n\n"
            "`jaxnav.lidar_scan(map, pose)` gives 684 ranges in metres over 270°; the policy sees "
            "the minimum of each group of 12, divided by the 20 m range (57 values, "
            "`jaxnav.decimate`)."
        ),
        new_code_cell(
            """\
import jax.numpy as jnp

import jaxnav
from jaxnav.sim.lidar import beam_offsets
from jaxnav.viz import map_extent, plot_scan

cfg = jaxnav.EnvConfig()
m = maps["test_3"]
start = load_pairs(pairs_path("maps/test_3.yaml"))[0, 0]
pose = (float(start[0]), float(start[1]), 0.5)
ranges = np.asarray(jaxnav.lidar_scan(m, pose, cfg))
groups = np.asarray(jaxnav.decimate(jnp.asarray(ranges), cfg))  # normalised: x 20 m
angles = beam_offsets(cfg)
print(f"{ranges.size} beams, {groups.size} group minima; nearest return {ranges.min():.2f} m")

fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 5.5), gridspec_kw={"width_ratios": [1.2, 1]})
draw_map(ax, m)
plot_scan(ax, pose, ranges, angles, max_range=cfg.max_range)
(x0, x1, y0, y1), reach = map_extent(m), cfg.max_range + 1
ax.set_xlim(max(x0, pose[0] - reach), min(x1, pose[0] + reach))
ax.set_ylim(max(y0, pose[1] - reach), min(y1, pose[1] + reach))
ax.set_title("684 beams from the first start of test_3")
ax2.plot(np.degrees(angles), ranges, lw=0.8, label="684 ranges")
group_deg = np.degrees(angles.reshape(cfg.num_groups, -1).mean(axis=1))
ax2.step(group_deg, groups * cfg.max_range, where="mid", color="tab:red", label="57 group minima")
ax2.set_xlabel("beam angle relative to the heading [deg] (+ = left)")
ax2.set_ylabel("range [m]")
ax2.legend()
fig.tight_layout()"""
        ),
        new_markdown_cell(
            "## Known cells and G through an episode\n\n"
            "Each robot keeps a grid of 0.5 m cells; a cell becomes known when a beam crosses "
            "it. G is the number of cells a step's scan adds: large when the robot turns into "
            "unseen space. A hand-written reactive policy (`jaxnav.demo.reactive_policy`) drives "
            "one robot on `train_medium`."
        ),
        new_code_cell(
            """\
import jax

from jaxnav.demo import reactive_policy

steps = 30 if TINY else 200
env, params = jaxnav.make_env(["maps/train_medium.yaml"], jaxnav.EnvConfig(max_steps=400))


@jax.jit
def episode(key):
    k_reset, k_run = jax.random.split(key)
    obs, state = env.reset(k_reset, params)

    def step(carry, k):
        obs, state = carry
        action = reactive_policy(obs[None], env.cfg)[0]
        obs2, nxt, reward, term, trunc, info = env.step(k, state, action, params)
        done = term | trunc
        return (obs2, nxt), (state.pose, state.known, info["gain"], info["distance"], done)

    _, out = jax.lax.scan(step, (obs, state), jax.random.split(k_run, steps))
    return state, out


state0, (poses, known, gain, dist, done) = jax.device_get(episode(jax.random.PRNGKey(3)))
end = int(np.argmax(done)) + 1 if done.any() else steps  # the first episode only
print(f"{end} steps; G per step: max {gain[:end].max():.0f}, total {gain[:end].sum():.0f} cells")"""
        ),
        new_code_cell(
            """\
m = maps["train_medium"]
kc, grid = cfg.knowledge_cell, env.knowledge
margin = grid.margin
shown = sorted({0, end // 3, 2 * end // 3, end - 1})
fig, axes = plt.subplots(1, len(shown) + 1, figsize=(4.2 * (len(shown) + 1), 4.2))
for ax, t in zip(axes, shown, strict=False):
    draw_map(ax, m)
    cells = known[t][margin : margin + grid.rows, margin : margin + grid.cols]
    ox, oy = m.origin
    ax.imshow(np.ma.masked_where(~cells, cells), origin="lower", cmap="summer", alpha=0.45,
              extent=(ox, ox + grid.cols * kc, oy, oy + grid.rows * kc), zorder=1)
    ax.plot(poses[: t + 1, 0], poses[: t + 1, 1], "-", color="tab:blue", lw=1.5)
    ax.plot(*state0.goal, "*", ms=12, color="tab:red")
    ax.set_title(f"step {t}: {int(cells.sum())} known cells", fontsize=10)
axes[-1].bar(np.arange(end), gain[:end], color="tab:green")
axes[-1].set_xlabel("step")
axes[-1].set_ylabel("G (new cells)")
axes[-1].set_title("information gain per step", fontsize=10)
fig.tight_layout()"""
        ),
    ]


NOTEBOOKS = {
    "01_quickstart.ipynb": quickstart,
    "02_paper_tables.ipynb": paper_tables,
    "03_maps_and_sensors.ipynb": maps_and_sensors,
}


def build(name: str) -> nbformat.NotebookNode:
    """The notebook `name` with no outputs."""
    nb = new_notebook(cells=NOTEBOOKS[name]())
    nb.metadata = {
        "kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
        "language_info": {"name": "python"},
    }
    for i, cell in enumerate(nb.cells):
        cell["id"] = f"c{i:02d}"
    nbformat.validate(nb)
    return nb


def main() -> None:
    paths = []
    for name in NOTEBOOKS:
        nbformat.write(build(name), HERE / name)
        paths.append(str(HERE / name))
        print(f"wrote {HERE / name}")
    if shutil.which("ruff"):  # the committed cells are ruff-formatted, as the rest of the code
        subprocess.run(["ruff", "format", "--quiet", *paths], check=True)


if __name__ == "__main__":
    main()
