"""One evaluation by the §8 protocol, on the host: check every input (run folder, checkpoint,
actor file, maps, pairs, fidelity) before anything is compiled or written, load the policy's
dense layers (from the run's checkpoint via `jaxnav.checkpoint.restore_actor`, which reads the
actor's arrays alone on a template of the agent's `init` shapes: no training program is built
and the replay buffer is not read; or from `actor.npz` via `jaxnav.policy_numpy.NumpyPolicy`)
into one JAX forward pass (`jaxnav.export.layers_policy`), run every trial of each map with
`jaxnav.evaluation.Evaluator`, and write `{"maps": {stem: EvalRecord}, "provenance": {...}}`
atomically (plus pictures with `render`).

`plan(cfg)` then `evaluate(plan)` is what `python eval.py` runs; `evaluate_run` is the short
form for a run folder (the paper sweep's).
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from jaxnav.config import ConfigError, EvalConfig
from jaxnav.export import exported_env_config, layers_params, layers_policy
from jaxnav.fileio import write_json_atomic
from jaxnav.run.folder import jaxnav_version, provenance, read_config
from jaxnav.run.logs import MapProgress

GIF_FRAMES = 60
"""Most frames in the `render` GIF."""


@dataclass
class Plan:
    """Everything checked and loaded on the host before any JAX work."""

    cfg: EvalConfig  # what was asked for
    env_cfg: Any  # EnvConfig of the evaluation
    maps: list  # [Map]
    pairs: list  # [np.ndarray [P, 2, 2] or None]
    out: Path
    source: dict  # provenance of the policy
    load_layers: Callable[[], tuple[list[tuple[np.ndarray, np.ndarray]], float, float]]
    extra: dict = field(default_factory=dict)


# --------------------------------------------------------------------------- configs


# --------------------------------------------------------------------------- checks


@contextlib.contextmanager
def _quiet_absl():
    """Silence absl's warnings while orbax opens a run folder read-only (they are expected)."""
    import logging

    logger = logging.getLogger("absl")
    level = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(level)


def _load_maps(paths: Sequence[str], flag: str) -> list:
    """Maps loaded on the host (files or procedural specs); ConfigError naming the culprit."""
    from jaxnav.mapgen import load_maps
    from jaxnav.maps import MapError

    try:
        return load_maps(paths)
    except MapError as err:
        raise ConfigError(f"{flag}: {err}") from err


def _load_pairs(paths: Sequence[str], count: int) -> list:
    """Pairs arrays per map (None: the map's default); ConfigError naming a bad file."""
    from jaxnav.maps import MapError, load_pairs

    if not paths:
        return [None] * count
    out = []
    for path in paths:
        if not Path(path).is_file():
            raise ConfigError(f"--pairs: pairs file {path!r} does not exist")
        try:
            out.append(load_pairs(path))
        except MapError as err:
            raise ConfigError(f"--pairs: {err}") from err
    return out


def actor_template(train_cfg: Any) -> Any:
    """Shapes and dtypes (`jax.ShapeDtypeStruct`s) of the actor parameters a run of `train_cfg`
    checkpoints: `jax.eval_shape` of the agent's `init`, so nothing is computed or compiled."""
    import jax
    import jax.numpy as jnp

    from jaxnav.agents import make_agent

    agent = make_agent(train_cfg.agent, train_cfg.env)
    key = jax.ShapeDtypeStruct((2,), jnp.uint32)
    return jax.eval_shape(lambda k: agent.init(k, train_cfg.env.obs_dim), key).actor_params


def _plan_run(cfg: EvalConfig) -> Plan:
    """Check a --run folder and prepare the restore of its checkpoint's actor."""
    from jaxnav.checkpoint import Checkpointer

    run = Path(cfg.run)
    if not run.is_dir():
        raise ConfigError(f"--run: run folder {cfg.run!r} does not exist")
    config_path = run / "config.json"
    try:
        train_cfg = read_config(run).train
    except ConfigError as err:
        raise ConfigError(f"--run: {err}") from err
    ckpt_dir = run / "checkpoints"
    if not ckpt_dir.is_dir():
        raise ConfigError(f"--run: {ckpt_dir} does not exist (no checkpoint to evaluate)")
    try:
        with _quiet_absl(), Checkpointer(ckpt_dir, read_only=True) as ckpt:
            steps = ckpt.all_steps()
    except Exception as err:  # noqa: BLE001 - orbax raises many kinds on odd folders
        raise ConfigError(f"--run: cannot list checkpoints in {ckpt_dir}: {err}") from err
    if not steps:
        raise ConfigError(f"--run: no checkpoint in {ckpt_dir}")
    if cfg.checkpoint is not None and cfg.checkpoint not in steps:
        raise ConfigError(f"--checkpoint {cfg.checkpoint}: not in {ckpt_dir} (have {steps})")
    if cfg.map:
        maps = _load_maps(cfg.map, "--map")
    else:  # the run's training maps
        try:
            maps = _load_maps(train_cfg.maps, "--run")
        except ConfigError as err:
            raise ConfigError(
                f"{err} (a training map of {config_path}; run from the folder train.py ran in, "
                "or give --map)"
            ) from None
    pairs = _load_pairs(cfg.pairs, len(maps))
    from jaxnav.config import fidelity_config

    env_cfg = fidelity_config(cfg.fidelity, train_cfg.env.replace(max_steps=cfg.max_steps))

    def load_layers():
        from jaxnav.checkpoint import CheckpointError, restore_actor
        from jaxnav.export import actor_layers, param_checksum

        try:  # the actor's arrays alone: not the replay buffer or the optimiser state
            with _quiet_absl():
                got = restore_actor(ckpt_dir, cfg.checkpoint, actor_template(train_cfg))
        except CheckpointError as err:
            raise ConfigError(f"--run: {err}") from err
        # Without --checkpoint, unusable newest steps are skipped (named in `skipped`).
        result.source.update(
            checkpoint=got.step,
            skipped_checkpoints=got.skipped,
            checkpoint_metadata=got.metadata,
            param_checksum=param_checksum(got.params),
        )
        env = train_cfg.env  # the action bounds are the env's
        return actor_layers(got.params, train_cfg.agent.algo), float(env.v_max), float(env.w_max)

    out = Path(cfg.out) if cfg.out else run / "eval.json"
    source = {
        "kind": "run",
        "run": str(run),
        "checkpoint": cfg.checkpoint if cfg.checkpoint is not None else steps[-1],
        "algo": train_cfg.agent.algo,
        "hidden": list(train_cfg.agent.hidden),
        "reward": train_cfg.env.reward,
    }
    result = Plan(cfg, env_cfg, maps, pairs, out, source, load_layers)
    return result


def _plan_actor(cfg: EvalConfig) -> Plan:
    """Check an --actor file and the maps; the simulator takes the file's observation layout."""
    from jaxnav.config import fidelity_config
    from jaxnav.policy_numpy import NumpyPolicy, PolicyFileError

    try:  # a file, or the name of a shipped policy (jaxnav.policies)
        policy = NumpyPolicy.load(cfg.actor)
    except PolicyFileError as err:
        raise ConfigError(f"--actor: {err}") from err
    path = policy.path
    spec = policy.spec
    try:
        base = exported_env_config(policy, cfg.max_steps)
    except ValueError as err:
        raise ConfigError(f"--actor: {path}: {err}") from err
    env_cfg = fidelity_config(cfg.fidelity, base)
    maps = _load_maps(cfg.map, "--map")
    pairs = _load_pairs(cfg.pairs, len(maps))

    def load_layers():
        layers = [(np.asarray(k, np.float32), np.asarray(b, np.float32)) for k, b in policy.layers]
        return layers, spec.v_max, spec.w_max

    out = Path(cfg.out) if cfg.out else Path("eval.json")
    source = {
        "kind": "actor",
        "actor": str(path),
        "algo": policy.algo,
        "hidden": [int(k.shape[1]) for k, _ in policy.layers[:-1]],
        "param_checksum": policy.param_checksum,
    }
    return Plan(cfg, env_cfg, maps, pairs, out, source, load_layers)


def plan(cfg: EvalConfig) -> Plan:
    """Check every input and load what the host can; ConfigError names the first problem."""
    p = _plan_run(cfg) if cfg.run is not None else _plan_actor(cfg)
    if p.out.is_dir():
        raise ConfigError(f"--out: {p.out} is a directory; give a JSON file name")
    return p


def markdown_table(records: dict) -> str:
    """The Markdown summary table of {stem: EvalRecord}."""
    head = (
        "| map | trials | success % [95% CI] | [95% CI over pairs] | collision % | timeout % "
        "| stuck | mean steps | mean path length (m) |"
    )
    rows = [head, "|---|---:|---|---|---:|---:|---:|---:|---:|"]
    fmt = lambda x, spec: "–" if x is None else format(x, spec)
    for stem, r in records.items():
        lo, hi = r["ci"]["0.95"]
        plo, phi = r["pair_ci"]["0.95"] if "pair_ci" in r else (None, None)
        rows.append(
            f"| {stem} | {r['trials']} | {100 * r['success_rate']:.1f} "
            f"[{100 * lo:.1f}, {100 * hi:.1f}] | "
            + ("–" if plo is None else f"[{100 * plo:.1f}, {100 * phi:.1f}]")
            + f" | {100 * r['collision_rate']:.1f} | "
            f"{100 * r['timeout_rate']:.1f} | {r['stuck']} | "
            f"{fmt(r['mean_steps_success'], '.1f')} | {fmt(r['mean_path_length_success'], '.2f')} |"
        )
    return "\n".join(rows)


def eval_provenance(p: Plan, wall_s: float, pair_files: list) -> dict:
    """Where the numbers come from: code, devices, settings and the policy's source."""
    import jax

    from jaxnav.evaluation import DEFAULT_PAIR_COUNT, DEFAULT_PAIRS_SEED, trial_chunk_size

    base = provenance(p.cfg.seed)
    base.update(
        jaxnav=jaxnav_version(),
        device=str(jax.devices()[0]),
        device_kind=jax.devices()[0].device_kind,
        date=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        trials=p.cfg.trials,
        max_steps=p.cfg.max_steps,
        trials_per_call=trial_chunk_size(p.cfg.trial_chunk, p.cfg.trials),
        fidelity=p.cfg.fidelity,
        guide_lookahead_m=p.cfg.guide_lookahead,
        source=p.source,
        checkpoint=p.source.get("checkpoint"),
        pairs_files=pair_files,
        default_pairs={"count": DEFAULT_PAIR_COUNT, "seed": DEFAULT_PAIRS_SEED},
        env=json.loads(json.dumps(dataclasses.asdict(p.env_cfg), default=list)),
        wall_s=round(wall_s, 3),
        argv=list(p.extra.get("argv", [])),
    )
    return base


def render(p: Plan, stem_map: dict, records_paths: dict) -> list[Path]:
    """Trajectory PNG and one-trial GIF per map, beside the output JSON; returns the paths."""
    from jaxnav.viz import plot_trajectories, save_gif

    written = []
    for stem, paths in records_paths.items():
        m = stem_map[stem]
        base = p.out.with_name(f"{p.out.stem}_{stem}")
        xy, valid = np.asarray(paths["xy"]), np.asarray(paths["valid"])
        tracks = [xy[k][valid[k]] for k in range(len(xy))]
        written.append(
            plot_trajectories(
                m,
                tracks,
                starts=paths["start"],
                goals=paths["goal"],
                outcomes=paths["outcome"],
                path=base.with_suffix(".png"),
                title=f"{stem}: first {len(tracks)} trials ({p.cfg.fidelity} fidelity)",
                goal_radius=p.env_cfg.goal_radius,
                labels=[str(k) for k in range(len(tracks))],
            )
        )
        frames = trajectory_frames(
            m, tracks[0], paths["goal"][0], paths["outcome"][0], p.env_cfg, f"{stem}: trial 0"
        )
        written.append(save_gif(frames, base.with_suffix(".gif"), fps=10))
    return written


def trajectory_frames(m, xy: np.ndarray, goal, outcome: str, cfg, title: str) -> list:
    """RGB frames [H, W, 3] uint8 of one robot driving along `xy` [S + 1, 2] on map `m`."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.patches import Circle

    from jaxnav.viz import OUTCOME_COLORS, draw_map, map_extent

    left, right, bottom, top = map_extent(m)
    aspect = (top - bottom) / max(right - left, 1e-9)
    fig = Figure(figsize=(5.0, max(2.5, 5.0 * aspect) + 0.5), dpi=80)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    draw_map(ax, m)
    color = OUTCOME_COLORS.get(outcome, "tab:blue")
    gx, gy = (float(v) for v in np.asarray(goal)[:2])
    ax.add_patch(Circle((gx, gy), cfg.goal_radius, fill=False, ec="tab:green", ls="--"))
    ax.plot(gx, gy, "*", ms=10, color="tab:green")
    (line,) = ax.plot([], [], "-", color=color, lw=1.5)
    robot = Circle(tuple(xy[0]), cfg.radius, color=color, zorder=5)  # true size
    ax.add_patch(robot)
    (dot,) = ax.plot([xy[0, 0]], [xy[0, 1]], "o", ms=5, mfc=color, mec="black", zorder=6)
    ax.set_xlim(left, right)
    ax.set_ylim(bottom, top)
    n = len(xy)
    idx = np.unique(np.linspace(0, n - 1, min(GIF_FRAMES, n)).round().astype(int))
    frames = []
    for k in idx:
        line.set_data(xy[: k + 1, 0], xy[: k + 1, 1])
        robot.center = (float(xy[k, 0]), float(xy[k, 1]))
        dot.set_data([xy[k, 0]], [xy[k, 1]])
        ax.set_title(f"{title}, step {k}/{n - 1} ({outcome})", fontsize=9)
        canvas.draw()
        frames.append(np.asarray(canvas.buffer_rgba())[..., :3].copy())
    fig.clear()
    return frames


def _to_stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def evaluate(p: Plan, say: Callable[[str], None] = _to_stderr) -> dict:
    """Run the protocol for a checked plan; returns the output document (also written). Each
    map's start and end is reported through `say` (stderr by default)."""
    from jaxnav.evaluation import Evaluator

    start = time.time()
    layers, v_max, w_max = p.load_layers()
    hidden = [int(k.shape[1]) for k, _ in layers[:-1]]
    if layers[0][0].shape[0] != p.env_cfg.obs_dim:
        raise ConfigError(
            f"the policy reads {layers[0][0].shape[0]} inputs but the simulator observes "
            f"{p.env_cfg.obs_dim}"
        )
    policy = layers_policy(hidden, v_max, w_max)
    record = min(p.cfg.render_trials, p.cfg.trials) if p.cfg.render else 0
    try:
        evaluator = Evaluator(
            policy,
            p.maps,
            p.env_cfg,
            p.cfg.trials,
            p.cfg.seed,
            p.pairs,
            record_paths=record,
            trial_chunk=p.cfg.trial_chunk,
            guide_lookahead=p.cfg.guide_lookahead,
        )
    except ValueError as err:  # pairs that do not fit the map or the robot
        raise ConfigError(str(err)) from err
    evaluator.stems = MapProgress(evaluator.stems, "eval", p.cfg.trials, say)
    records = evaluator(layers_params(layers))
    paths = {stem: rec.pop("paths") for stem, rec in records.items() if "paths" in rec}
    doc = {
        "maps": records,
        "provenance": eval_provenance(p, time.time() - start, evaluator.pair_files),
    }
    write_json_atomic(p.out, doc)
    if paths:
        render(p, {m.name: m for m in p.maps}, paths)
    return doc


def evaluate_run(
    run_dir: str | Path,
    maps: Sequence[str],
    *,
    trials: int,
    max_steps: int = EvalConfig.max_steps,
    fidelity: str = "default",
    seed: int = 0,
    out: str | Path | None = None,
) -> dict:
    """Evaluate a run folder's newest checkpoint on `maps` (files or procedural specs); writes
    and returns the output document (ConfigError naming the input at fault)."""
    cfg = EvalConfig(
        run=str(run_dir),
        map=tuple(maps),
        trials=trials,
        max_steps=max_steps,
        fidelity=fidelity,
        seed=seed,
        out=None if out is None else str(out),
    )
    return evaluate(plan(cfg))
