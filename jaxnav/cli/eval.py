"""`python eval.py`: evaluate a run's checkpoint or an exported actor by the SPEC §8 protocol.

Flow: every input is checked first (flags, run folder, checkpoint, actor file, maps, pairs,
fidelity), so bad input exits with status 2 and a message naming the culprit before anything is
compiled or written. Then the policy's dense layers are loaded (from the run's checkpoint via
`jaxnav.checkpoint.Checkpointer`, or from `actor.npz` via `jaxnav.policy_numpy.NumpyPolicy`) into
one JAX forward pass (`layers_policy`: the agents' `DeterministicActor` network, which is also the
greedy head of SAC), and `jaxnav.evaluation.Evaluator` runs all trials of each map in one jitted
rollout. The result `{"maps": {stem: EvalRecord}, "provenance": {...}}` is written atomically and
summarised as a Markdown table on stdout.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime as _dt
import json
import math
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import tyro

from jaxnav.config import ConfigError as UsageError
from jaxnav.config import train_config_from_dict
from jaxnav.fileio import write_json_atomic
from jaxnav.run.folder import jaxnav_version, provenance

GIF_FRAMES = 60
"""Most frames in the `--render` GIF."""


@dataclass
class Args:
    """Evaluate a trained navigation policy by the SPEC §8 protocol.

    Give either --run RUN_DIR (its config.json and last checkpoint, or --checkpoint N) or
    --actor actor.npz with at least one --map. Per map, trial t uses start/goal pair t mod P
    and its own key folded from (--seed, t); the policy is deterministic. Writes
    {"maps": {stem: EvalRecord}, "provenance": {...}} as JSON and prints a Markdown table.
    Bad input exits with status 2 before anything is compiled or written.
    """

    run: str | None = None
    """Run folder written by train.py (uses its config.json and checkpoints/)."""
    checkpoint: int | None = None
    """Checkpoint step of --run to evaluate (default: the newest one)."""
    actor: str | None = None
    """Exported actor.npz (NumpyPolicy format) to evaluate instead of a run; needs --map."""
    map: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """Map YAML (ROS map_server) to evaluate on; repeat the flag for several maps (default with
    --run: the run's training maps)."""
    pairs: Annotated[tuple[str, ...], tyro.conf.UseAppendAction] = ()
    """Start/goal pairs YAML, one per --map in the same order (default: STEM.pairs.yaml beside
    each map if present, else 15 pairs drawn with the spawn sampler from a fixed seed)."""
    trials: int = 500
    """Trials per map (they cycle through the pairs)."""
    seed: int = 0
    """Seed the trial keys are folded from (start heading, sensor noise)."""
    max_steps: int = 1500
    """Timeout in control steps (SPEC §8: 1500)."""
    fidelity: str = "default"
    """Simulator fidelity: default (SPEC §2-§3) or realistic (SPEC §9: acceleration limits,
    latency, Gaussian noise, dropped beams, radius 0.26 m)."""
    out: str | None = None
    """Output JSON (default: RUN_DIR/eval.json with --run, ./eval.json with --actor)."""
    render: bool = False
    """Also write OUT_STEM_<map>.png (trajectories of the first --render-trials trials) and
    OUT_STEM_<map>.gif (trial 0 animated) beside the output JSON."""
    render_trials: int = 15
    """Trials drawn in each --render picture."""
    trial_chunk: int = -1
    """Trials stepped together per rollout call, grouped by pair, so that finished chunks stop
    costing: -1 = automatic (32 on a CPU, all at once on an accelerator), 0 = all at once.
    Outcomes can differ in rare trials between chunk sizes (rounding; see BENCHMARKS.md)."""


@dataclass
class Plan:
    """Everything checked and loaded on the host before any JAX work."""

    args: Args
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


def _check_flags(args: Args) -> None:
    """Flag-level errors (no files read)."""
    if (args.run is None) == (args.actor is None):
        raise UsageError("give exactly one of --run RUN_DIR or --actor actor.npz")
    if args.checkpoint is not None and args.run is None:
        raise UsageError("--checkpoint needs --run")
    if args.checkpoint is not None and args.checkpoint < 0:
        raise UsageError(f"--checkpoint must be >= 0, got {args.checkpoint}")
    if args.actor is not None and not args.map:
        raise UsageError("--actor needs at least one --map")
    if args.trials < 1:
        raise UsageError(f"--trials must be >= 1, got {args.trials}")
    if args.max_steps < 1:
        raise UsageError(f"--max-steps must be >= 1, got {args.max_steps}")
    if not 0 <= args.seed < 2**32:
        raise UsageError(f"--seed must be in [0, 2**32), got {args.seed}")
    if args.render_trials < 1:
        raise UsageError(f"--render-trials must be >= 1, got {args.render_trials}")
    if args.trial_chunk < -1:
        raise UsageError(
            f"--trial-chunk must be -1 (automatic), 0 (all at once) or > 0, got {args.trial_chunk}"
        )
    if args.pairs and len(args.pairs) != len(args.map):
        raise UsageError(
            f"--pairs given {len(args.pairs)} times for {len(args.map)} --map flags; give one "
            "pairs file per --map, in the same order"
        )
    from jaxnav.config import FIDELITIES

    if args.fidelity not in FIDELITIES:
        raise UsageError(f"--fidelity {args.fidelity!r}: expected one of {tuple(FIDELITIES)}")


def _load_maps(paths: Sequence[str], flag: str) -> list:
    """Maps loaded on the host (files or procedural specs); UsageError naming the culprit."""
    from jaxnav.mapgen import load_maps
    from jaxnav.maps import MapError

    try:
        return load_maps(paths)
    except MapError as err:
        raise UsageError(f"{flag}: {err}") from err


def _load_pairs(paths: Sequence[str], count: int) -> list:
    """Pairs arrays per map (None: the map's default); UsageError naming a bad file."""
    from jaxnav.maps import MapError, load_pairs

    if not paths:
        return [None] * count
    out = []
    for path in paths:
        if not Path(path).is_file():
            raise UsageError(f"--pairs: pairs file {path!r} does not exist")
        try:
            out.append(load_pairs(path))
        except MapError as err:
            raise UsageError(f"--pairs: {err}") from err
    return out


def _plan_run(args: Args) -> Plan:
    """Check a --run folder and prepare the restore of its checkpoint."""
    from jaxnav.checkpoint import Checkpointer, CheckpointError

    run = Path(args.run)
    if not run.is_dir():
        raise UsageError(f"--run: run folder {args.run!r} does not exist")
    config_path = run / "config.json"
    if not config_path.is_file():
        raise UsageError(f"--run: {config_path} does not exist (not a train.py run folder?)")
    try:
        doc = json.loads(config_path.read_text())
    except (OSError, ValueError) as err:
        raise UsageError(f"--run: {config_path} is not readable JSON: {err}") from err
    if not isinstance(doc, dict) or "train" not in doc:
        raise UsageError(f"--run: {config_path} has no 'train' section")
    train_cfg = train_config_from_dict(doc["train"], f"{config_path}: train")
    ckpt_dir = run / "checkpoints"
    if not ckpt_dir.is_dir():
        raise UsageError(f"--run: {ckpt_dir} does not exist (no checkpoint to evaluate)")
    try:
        with _quiet_absl(), Checkpointer(ckpt_dir, read_only=True) as ckpt:
            steps = ckpt.all_steps()
    except Exception as err:  # noqa: BLE001 - orbax raises many kinds on odd folders
        raise UsageError(f"--run: cannot list checkpoints in {ckpt_dir}: {err}") from err
    if not steps:
        raise UsageError(f"--run: no checkpoint in {ckpt_dir}")
    if args.checkpoint is not None and args.checkpoint not in steps:
        raise UsageError(f"--checkpoint {args.checkpoint}: not in {ckpt_dir} (have {steps})")
    try:  # the training maps rebuild the checkpoint's shapes
        train_maps = _load_maps(train_cfg.maps, "--run")
    except UsageError as err:
        raise UsageError(
            f"{err} (a training map of {config_path}; run from the folder train.py ran in)"
        ) from None
    maps = _load_maps(args.map, "--map") if args.map else train_maps
    pairs = _load_pairs(args.pairs, len(maps))
    from jaxnav.config import fidelity_config

    env_cfg = fidelity_config(args.fidelity, train_cfg.env.replace(max_steps=args.max_steps))

    def load_layers():
        import jax

        from jaxnav.export import actor_layers, param_checksum
        from jaxnav.training import make_train

        trainer = make_train(train_cfg, maps=train_maps)
        like = jax.eval_shape(trainer.init, jax.random.PRNGKey(0)).agent.actor_params
        try:  # the actor's arrays alone: not the replay buffer or the optimiser state
            with _quiet_absl(), Checkpointer(ckpt_dir, read_only=True) as ckpt:
                actor, meta = ckpt.restore(args.checkpoint, like=like, prefix="agent.actor_params")
                skipped = list(ckpt.skipped)
        except CheckpointError as err:
            raise UsageError(f"--run: {err}") from err
        # Without --checkpoint, unusable newest steps are skipped (named in `skipped`).
        step = args.checkpoint if args.checkpoint is not None else steps[-1 - len(skipped)]
        result.source.update(
            checkpoint=int(step),
            skipped_checkpoints=skipped,
            checkpoint_metadata=meta,
            param_checksum=param_checksum(actor),
        )
        agent = train_cfg.agent
        return actor_layers(actor, agent.algo), float(agent.v_max), float(agent.w_max)

    out = Path(args.out) if args.out else run / "eval.json"
    source = {
        "kind": "run",
        "run": str(run),
        "checkpoint": args.checkpoint if args.checkpoint is not None else steps[-1],
        "algo": train_cfg.agent.algo,
        "hidden": list(train_cfg.agent.hidden),
        "reward": train_cfg.env.reward,
    }
    result = Plan(args, env_cfg, maps, pairs, out, source, load_layers)
    return result


def _plan_actor(args: Args) -> Plan:
    """Check an --actor file and the maps; the simulator takes the file's observation layout."""
    from jaxnav.config import EnvConfig, fidelity_config
    from jaxnav.policy_numpy import NumpyPolicy, PolicyFileError

    path = Path(args.actor)
    try:
        policy = NumpyPolicy.load(path)
    except PolicyFileError as err:
        raise UsageError(f"--actor: {err}") from err
    spec, meta = policy.spec, policy.metadata
    layout = dict(
        v_max=spec.v_max,
        w_max=spec.w_max,
        max_range=spec.max_range,
        num_beams=spec.num_beams,
        beam_group=spec.beam_group,
        fov_deg=float(meta["fov_deg"]),
    )
    for key, name in (("goal_radius", "goal_radius"), ("control_dt", "control_dt")):
        if key in meta and np.asarray(meta[key]).shape == ():
            layout[name] = float(meta[key])
    try:
        base = EnvConfig(max_steps=args.max_steps, **layout)
    except ValueError as err:
        raise UsageError(f"--actor: {path}: metadata gives an invalid simulator: {err}") from err
    want = np.array([base.max_range, math.pi, base.v_max, base.w_max])
    if not np.allclose(spec.head_divisors, want, rtol=1e-6):
        raise UsageError(
            f"--actor: {path}: obs_head_divisors {spec.head_divisors.tolist()} differ from the "
            f"simulator's observation scaling {want.tolist()}"
        )
    from jaxnav.policy_numpy import beam_angles

    if not np.allclose(spec.beam_angles, beam_angles(base.num_beams, base.fov_deg), atol=1e-6):
        raise UsageError(f"--actor: {path}: beam_angles_rad are not the simulator's even spread")
    env_cfg = fidelity_config(args.fidelity, base)
    maps = _load_maps(args.map, "--map")
    pairs = _load_pairs(args.pairs, len(maps))

    def load_layers():
        layers = [(np.asarray(k, np.float32), np.asarray(b, np.float32)) for k, b in policy.layers]
        return layers, spec.v_max, spec.w_max

    out = Path(args.out) if args.out else Path("eval.json")
    source = {
        "kind": "actor",
        "actor": str(path),
        "algo": policy.algo,
        "hidden": [int(k.shape[1]) for k, _ in policy.layers[:-1]],
        "param_checksum": policy.param_checksum,
    }
    return Plan(args, env_cfg, maps, pairs, out, source, load_layers)


def plan(args: Args) -> Plan:
    """Check every input and load what the host can; UsageError names the first problem."""
    _check_flags(args)
    p = _plan_run(args) if args.run is not None else _plan_actor(args)
    if p.out.is_dir():
        raise UsageError(f"--out: {p.out} is a directory; give a JSON file name")
    return p


# --------------------------------------------------------------------------- policy


def layers_params(layers: Sequence[tuple[np.ndarray, np.ndarray]]) -> dict:
    """Dense layers (kernel [in, out], bias [out]; hidden ones, then the 2-output head) as the
    flax variables of `jaxnav.agents.networks.DeterministicActor`."""
    import jax.numpy as jnp

    dense = lambda k, b: {
        "kernel": jnp.asarray(k, jnp.float32),
        "bias": jnp.asarray(b, jnp.float32),
    }
    torso = {f"hidden_{i}": dense(k, b) for i, (k, b) in enumerate(layers[:-1])}
    return {"params": {"torso": torso, "out": dense(*layers[-1])}}


def layers_policy(hidden: Sequence[int], v_max: float, w_max: float) -> Callable:
    """`policy(params, obs [B, obs_dim]) -> actions [B, 2]` for `layers_params` weights.

    The one forward pass behind both sources: the agents' actor network followed by the squash
    v = v_max sigmoid(z0), omega = w_max tanh(z1), i.e. `Agent.policy` of TD3 and, on the
    exported mean head, of SAC (what `NumpyPolicy` computes in NumPy).
    """
    from jaxnav.agents.networks import DeterministicActor, squash

    net = DeterministicActor(tuple(int(h) for h in hidden))

    def policy(params, obs):
        return squash(net.apply(params, obs), v_max, w_max)

    return policy


# --------------------------------------------------------------------------- output


def markdown_table(records: dict) -> str:
    """The Markdown summary table of {stem: EvalRecord}."""
    head = (
        "| map | trials | success % [95% CI] | collision % | timeout % | stuck | mean steps "
        "| mean path length (m) |"
    )
    rows = [head, "|---|---:|---|---:|---:|---:|---:|---:|"]
    fmt = lambda x, spec: "–" if x is None else format(x, spec)
    for stem, r in records.items():
        lo, hi = r["ci"]["0.95"]
        rows.append(
            f"| {stem} | {r['trials']} | {100 * r['success_rate']:.1f} "
            f"[{100 * lo:.1f}, {100 * hi:.1f}] | {100 * r['collision_rate']:.1f} | "
            f"{100 * r['timeout_rate']:.1f} | {r['stuck']} | "
            f"{fmt(r['mean_steps_success'], '.1f')} | {fmt(r['mean_path_length_success'], '.2f')} |"
        )
    return "\n".join(rows)


def eval_provenance(p: Plan, wall_s: float, pair_files: list) -> dict:
    """Where the numbers come from: code, devices, settings and the policy's source."""
    import jax

    from jaxnav.evaluation import DEFAULT_PAIR_COUNT, DEFAULT_PAIRS_SEED, trial_chunk_size

    base = provenance(p.args.seed)
    base.update(
        jaxnav=jaxnav_version(),
        device=str(jax.devices()[0]),
        device_kind=jax.devices()[0].device_kind,
        date=_dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        trials=p.args.trials,
        max_steps=p.args.max_steps,
        trials_per_call=trial_chunk_size(p.args.trial_chunk, p.args.trials),
        fidelity=p.args.fidelity,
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
                title=f"{stem}: first {len(tracks)} trials ({p.args.fidelity} fidelity)",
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


# --------------------------------------------------------------------------- main


def evaluate(p: Plan) -> dict:
    """Run the protocol for a checked plan; returns the output document (also written)."""
    from jaxnav.evaluation import Evaluator

    start = time.time()
    layers, v_max, w_max = p.load_layers()
    hidden = [int(k.shape[1]) for k, _ in layers[:-1]]
    if layers[0][0].shape[0] != p.env_cfg.obs_dim:
        raise UsageError(
            f"the policy reads {layers[0][0].shape[0]} inputs but the simulator observes "
            f"{p.env_cfg.obs_dim}"
        )
    policy = layers_policy(hidden, v_max, w_max)
    record = min(p.args.render_trials, p.args.trials) if p.args.render else 0
    try:
        evaluator = Evaluator(
            policy,
            p.maps,
            p.env_cfg,
            p.args.trials,
            p.args.seed,
            p.pairs,
            record_paths=record,
            trial_chunk=p.args.trial_chunk,
        )
    except ValueError as err:  # pairs that do not fit the map or the robot
        raise UsageError(str(err)) from err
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


def main(argv: list[str] | None = None) -> int:
    """Entry point of `python eval.py`; returns the exit status (2 for bad input)."""
    args = tyro.cli(Args, args=argv)
    try:
        p = plan(args)
        p.extra["argv"] = list(sys.argv[1:] if argv is None else argv)
        doc = evaluate(p)
    except UsageError as err:
        print(f"eval.py: error: {err}", file=sys.stderr)
        return 2
    print(markdown_table(doc["maps"]))
    print(f"eval.py: wrote {p.out}", file=sys.stderr)
    return 0


__all__ = [
    "Args",
    "layers_params",
    "layers_policy",
    "main",
    "markdown_table",
    "plan",
]
