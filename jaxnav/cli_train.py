"""`python train.py`: flags, presets, the host loop (progress, logs, checkpoints), the summary."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

PRESETS: dict[str, dict] = {
    "default": dict(
        hidden=(256, 256),
        num_envs=64,
        updates_per_iter=1,
        batch_size=256,
        buffer_size=1_000_000,
        warmup_steps=10_000,
        total_steps=1_000_000,
    ),
    "smoke": dict(
        hidden=(32, 32),
        num_envs=8,
        updates_per_iter=1,
        batch_size=64,
        buffer_size=20_000,
        warmup_steps=500,
        total_steps=4_000,
        eval_trials=30,
        log_every=50,
        checkpoint_every=200,
    ),
    "paper": dict(
        hidden=(512, 512, 512),
        num_envs=64,
        updates_per_iter=64,
        batch_size=256,
        buffer_size=1_000_000,
        warmup_steps=10_000,
        total_episodes=20_000,
    ),
}
"""`default`: sized for a laptop CPU (2x256 networks, 64 robots, one update per iteration);
`smoke`: seconds, for tests and CI; `paper`: SPEC §7 exactly (3x512, batch 256, one update per
collected transition, 20 000 episodes), for accelerators."""


@dataclass
class Args:
    """Train a LiDAR navigation policy (SAC or TD3) on occupancy maps.

    Unset flags take the preset's value. Presets: default (laptop CPU: 2x256 networks, 64 robots,
    one update per iteration, 1M transitions), smoke (seconds; tests), paper (SPEC §7: 3x512,
    one update per transition, 20 000 episodes; for accelerators).
    """

    preset: Literal["default", "smoke", "paper"] = "default"
    """Base settings the other flags override."""
    algo: Literal["sac", "td3"] = "sac"
    """Learning algorithm."""
    reward: str = "ours"
    """Reward strategy: ours, cimurs, cimurs_code, hu, grando (or a registered name)."""
    maps: tuple[str, ...] = ("maps/train_small.yaml",)
    """Training map YAML files (ROS map_server format)."""
    map_schedule: Literal["per-robot", "global"] = "per-robot"
    """per-robot: each robot redraws its map after 500 of its episodes; global: all robots switch
    each time the total episode count passes a multiple of 500 (the paper's behaviour)."""
    num_envs: int | None = None
    """Robots stepping in lockstep."""
    total_steps: int | None = None
    """Stop after this many transitions (0 = no limit)."""
    total_episodes: int | None = None
    """Stop after this many finished episodes (0 = no limit)."""
    updates_per_iter: int | None = None
    """Gradient updates per iteration (one iteration adds one transition per robot)."""
    batch_size: int | None = None
    """Transitions per gradient update."""
    buffer_size: int | None = None
    """Replay capacity in transitions."""
    warmup_steps: int | None = None
    """Transitions with uniform random actions before learning starts."""
    hidden: tuple[int, ...] | None = None
    """Hidden layer widths of actor and critics (the paper: 512 512 512)."""
    delayed_reward: bool | None = None
    """Spread terminal rewards over the last 10 stored transitions (default: on for TD3 only)."""
    seed: int = 0
    """Seed of every random number in the run."""
    out: str | None = None
    """Run folder (default: runs/<algo>-<reward>-seed<seed>)."""
    resume: str | None = None
    """Continue the run in this folder from its latest good checkpoint."""
    log_every: int | None = None
    """Iterations per compiled chunk: one metrics row and one progress update each (500)."""
    checkpoint_every: int | None = None
    """Iterations between checkpoints, rounded up to a multiple of log_every (5000)."""
    keep_checkpoints: int = 3
    """Checkpoints kept (older ones are deleted)."""
    light_checkpoints: bool = False
    """Leave the replay buffer out of checkpoints (smaller; resume is then not exact)."""
    eval_maps: tuple[str, ...] = ()
    """Held-out maps evaluated during training (generalisation), logged to RUN/eval.csv."""
    eval_every: int = 0
    """Iterations between evaluations on --eval-maps (0 = never; rounded to log_every)."""
    periodic_eval_trials: int = 60
    """Trials per map in each periodic evaluation (1500-step timeout, deterministic policy)."""
    eval_trials: int | None = None
    """Evaluation trials per training map at the end (deterministic policy, 1500-step timeout;
    200, smoke preset 30)."""


RESUMABLE_FIELDS = ("total_steps", "total_episodes")
"""TrainConfig fields that may change when a run is resumed (its budget)."""

RUN_DEFAULTS = {"log_every": 500, "checkpoint_every": 5000, "eval_trials": 200}
"""Host-loop settings used when neither the flag nor the preset sets them."""


def resolve_run_options(args: Args) -> Args:
    """`args` with the host-loop options filled from the preset or RUN_DEFAULTS."""
    preset = PRESETS[args.preset]
    filled = {
        k: getattr(args, k) if getattr(args, k) is not None else preset.get(k, default)
        for k, default in RUN_DEFAULTS.items()
    }
    return dataclasses.replace(args, **filled)


class UsageError(ValueError):
    """A flag combination that cannot run; reported before anything compiles."""


def build_config(args: Args):
    """(TrainConfig, effective settings dict) from flags over the preset; UsageError if invalid."""
    from jaxnav.agents import AgentConfig
    from jaxnav.config import EnvConfig
    from jaxnav.rewards import available_rewards
    from jaxnav.training import TrainConfig

    base = dict(PRESETS[args.preset])
    settings = dict(base)
    for name in (
        "num_envs total_steps total_episodes updates_per_iter batch_size buffer_size "
        "warmup_steps hidden"
    ).split():
        value = getattr(args, name)
        if value is not None:
            settings[name] = value
    settings.setdefault("total_steps", 0)
    settings.setdefault("total_episodes", 0)
    if args.reward not in available_rewards():
        raise UsageError(f"--reward {args.reward!r}: expected one of {available_rewards()}")
    for flag, paths in (("--maps", args.maps), ("--eval-maps", args.eval_maps)):
        for path in paths:
            if not Path(path).is_file():
                raise UsageError(f"{flag}: map file {path!r} does not exist")
    if args.eval_every < 0 or args.periodic_eval_trials < 1:
        raise UsageError("--eval-every must be >= 0 and --periodic-eval-trials >= 1")
    if not settings["total_steps"] and not settings["total_episodes"]:
        raise UsageError("set --total-steps or --total-episodes (one of them must be > 0)")
    for name in ("log_every", "checkpoint_every", "keep_checkpoints", "eval_trials"):
        if getattr(args, name) < 1:
            raise UsageError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    try:
        env = EnvConfig(reward=args.reward, map_schedule=args.map_schedule)
        agent = AgentConfig(
            algo=args.algo, hidden=tuple(settings["hidden"]), batch_size=settings["batch_size"]
        )
        cfg = TrainConfig(
            env=env,
            agent=agent,
            maps=tuple(args.maps),
            num_envs=settings["num_envs"],
            updates_per_iter=settings["updates_per_iter"],
            buffer_size=settings["buffer_size"],
            warmup_steps=settings["warmup_steps"],
            total_steps=settings["total_steps"],
            total_episodes=settings["total_episodes"],
            delayed_reward=args.delayed_reward,
            seed=args.seed,
        )
    except ValueError as err:
        raise UsageError(str(err)) from err
    return cfg


def config_to_dict(cfg) -> dict:
    """The TrainConfig as plain JSON-able data."""
    return json.loads(json.dumps(dataclasses.asdict(cfg), default=list))


def provenance(seed: int) -> dict:
    """Commit, package versions and devices of this run."""
    import subprocess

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


class MetricsLog:
    """Appends rows to RUN/metrics.csv (deterministic) and RUN/timing.csv (wall-clock)."""

    def __init__(self, run_dir: Path, columns: list[str], keep_rows: int | None = None):
        self.path = run_dir / "metrics.csv"
        self.timing_path = run_dir / "timing.csv"
        self.columns = columns
        self.rows = 0
        for path, cols in ((self.path, columns), (self.timing_path, ["iteration", "wall_s"])):
            existing = []
            if keep_rows is not None and path.exists():
                with path.open() as f:
                    existing = list(csv.reader(f))[1 : keep_rows + 1]
            with path.open("w", newline="") as f:
                writer = csv.writer(f)
                writer.writerow(cols)
                writer.writerows(existing)
            if path == self.path:
                self.rows = len(existing)

    def append(self, row: dict, wall_s: float) -> None:
        """Write one metrics row and its timing row."""
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow([_fmt(row.get(c)) for c in self.columns])
        with self.timing_path.open("a", newline="") as f:
            csv.writer(f).writerow([row["iteration"], f"{wall_s:.3f}"])
        self.rows += 1


def _fmt(value) -> str:
    if value is None:
        return ""
    if isinstance(value, float):
        return repr(round(value, 6))
    return str(value)


class PeriodicEval:
    """Evaluates the current actor on held-out maps every so often; rows go to RUN/eval.csv."""

    COLUMNS = ["iteration", "env_steps", "map", "success_rate", "collision_rate", "timeout_rate"]

    def __init__(self, trainer, args: Args, run_dir: Path, resume_iteration: int | None):
        from jaxnav.config import EVAL_ENV
        from jaxnav.evaluation import Evaluator

        cfg = dataclasses.replace(trainer.cfg.env, max_steps=EVAL_ENV.max_steps)
        self.evaluator = Evaluator(
            trainer.agent.policy, list(args.eval_maps), cfg, args.periodic_eval_trials, seed=0
        )
        self.path = run_dir / "eval.csv"
        kept = []
        if resume_iteration is not None and self.path.exists():
            with self.path.open() as f:
                kept = [r for r in list(csv.reader(f))[1:] if int(r[0]) <= resume_iteration]
        with self.path.open("w", newline="") as f:
            csv.writer(f).writerows([self.COLUMNS, *kept])

    def __call__(self, runner) -> dict[str, float]:
        """Evaluate now; returns {map: success_rate} and appends the rows."""
        records = self.evaluator(runner.agent.actor_params)
        with self.path.open("a", newline="") as f:
            writer = csv.writer(f)
            for stem, rec in records.items():
                writer.writerow(
                    [int(runner.iteration), int(runner.env_steps), stem]
                    + [_fmt(float(rec[k])) for k in self.COLUMNS[3:]]
                )
        return {stem: rec["success_rate"] for stem, rec in records.items()}


def tensorboard_writer(run_dir: Path):
    """A tensorboardX SummaryWriter in RUN/tb when tensorboardX is installed, else None."""
    try:
        from tensorboardX import SummaryWriter
    except ImportError:
        return None
    return SummaryWriter(str(run_dir / "tb"))


def summarise_chunk(metrics: dict, loss_names, runner) -> dict:
    """One metrics row from a chunk's per-iteration arrays."""
    m = {k: np.asarray(v) for k, v in metrics.items()}
    episodes = int(m["episodes"].sum())
    per = (lambda k: float(m[k].sum()) / episodes) if episodes else (lambda k: float("nan"))
    updated = m["updated"].astype(bool)
    row = {
        "iteration": int(runner.iteration),
        "env_steps": int(runner.env_steps),
        "episodes": int(runner.episodes),
        "chunk_episodes": episodes,
        "success_rate": per("successes"),
        "collision_rate": per("collisions"),
        "timeout_rate": per("timeouts"),
        "episode_return": per("return_sum"),
        "episode_length": per("length_sum"),
    }
    row["updates"] = int(updated.sum())
    for name in loss_names:
        row[name] = float(m[name][updated].mean()) if updated.any() else float("nan")
    return row


def learner_is_finite(row: dict, loss_names, runner) -> bool:
    """False when a chunk with updates produced a non-finite loss or actor parameter."""
    import jax

    if row["updates"] and not all(math.isfinite(row[k]) for k in loss_names):
        return False
    leaves = jax.tree_util.tree_leaves(runner.agent.actor_params)
    return all(bool(np.isfinite(np.asarray(leaf)).all()) for leaf in leaves)


def main(argv: list[str] | None = None) -> int:
    """Entry point of `python train.py`; returns the exit status."""
    import tyro

    args = resolve_run_options(tyro.cli(Args, args=argv))
    try:
        cfg = build_config(args)
    except UsageError as err:
        print(f"train.py: error: {err}", file=sys.stderr)
        return 2
    run_dir = Path(args.resume or args.out or f"runs/{args.algo}-{args.reward}-seed{args.seed}")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / ".write_test"
        probe.write_text("ok")
        probe.unlink()
    except OSError as err:
        print(f"train.py: error: run folder {run_dir} is not writable: {err}", file=sys.stderr)
        return 2
    return train(cfg, args, run_dir)


def train(cfg, args: Args, run_dir: Path) -> int:
    """Run (or resume) training into `run_dir`, then export, plot and evaluate."""
    import jax
    from tqdm import tqdm

    from jaxnav.checkpoint import Checkpointer
    from jaxnav.training import iterations_for, make_train

    config_doc = {"train": config_to_dict(cfg), "preset": args.preset, **provenance(cfg.seed)}
    config_path = run_dir / "config.json"
    if args.resume and config_path.exists():
        old = json.loads(config_path.read_text()).get("train", {})
        new = config_doc["train"]
        # The budget may grow on resume; everything else must match.
        diff = sorted(
            k for k in set(old) | set(new) if k not in RESUMABLE_FIELDS and old.get(k) != new.get(k)
        )
        if diff:
            print(
                f"train.py: error: {run_dir} was trained with a different config "
                f"(fields differ: {', '.join(diff)}); pass the same flags to resume",
                file=sys.stderr,
            )
            return 2
    config_path.write_text(json.dumps(config_doc, indent=2))

    trainer = make_train(cfg)
    runner = trainer.init(jax.random.PRNGKey(cfg.seed))
    ckpt = Checkpointer(run_dir / "checkpoints", keep=args.keep_checkpoints)
    columns = [
        "iteration",
        "env_steps",
        "episodes",
        "chunk_episodes",
        "success_rate",
        "collision_rate",
        "timeout_rate",
        "episode_return",
        "episode_length",
        "updates",
        *trainer.loss_names,
    ]
    keep_rows = None
    if args.resume and ckpt.latest_step() is not None:
        runner, meta = ckpt.restore(like=runner)
        keep_rows = int(meta["metrics_rows"])
        if meta.get("light"):
            print("train.py: resuming from a light checkpoint (no replay buffer): not exact")
        print(f"train.py: resumed {run_dir} at iteration {int(runner.iteration)}")
    log = MetricsLog(run_dir, columns, keep_rows=keep_rows if keep_rows is not None else 0)
    periodic = None
    if args.eval_maps and args.eval_every:
        resumed_at = int(runner.iteration) if keep_rows is not None else None
        periodic = PeriodicEval(trainer, args, run_dir, resumed_at)
    eval_every = math.ceil(args.eval_every / args.log_every) * args.log_every
    tb = tensorboard_writer(run_dir)

    chunk = args.log_every
    ckpt_every = math.ceil(args.checkpoint_every / chunk) * chunk
    target_iters = iterations_for(cfg)
    start = time.time()
    bar = tqdm(
        total=target_iters or cfg.total_episodes,
        initial=int(runner.iteration) if target_iters else int(runner.episodes),
        unit="it" if target_iters else "ep",
        dynamic_ncols=True,
    )
    while True:
        done_iters = int(runner.iteration)
        if target_iters and done_iters >= target_iters:
            break
        if cfg.total_episodes and int(runner.episodes) >= cfg.total_episodes:
            break
        n = min(chunk, target_iters - done_iters) if target_iters else chunk
        chunk_start = time.time()
        runner, metrics = trainer.run(runner, n)
        row = summarise_chunk(metrics, trainer.loss_names, runner)
        if not learner_is_finite(row, trainer.loss_names, runner):
            bar.close()
            print(
                f"train.py: error: non-finite loss or parameters by iteration "
                f"{int(runner.iteration)}; stopping. The last good checkpoint is kept in "
                f"{run_dir / 'checkpoints'}",
                file=sys.stderr,
            )
            return 3
        log.append(row, time.time() - start)
        if tb is not None:
            for k, v in row.items():
                if k != "iteration" and isinstance(v, (int, float)) and math.isfinite(v):
                    tb.add_scalar(k, v, row["env_steps"])
        if periodic is not None and int(runner.iteration) % eval_every == 0:
            for stem, rate in periodic(runner).items():
                if tb is not None:
                    tb.add_scalar(f"eval/{stem}/success_rate", rate, row["env_steps"])
        bar.update(n if target_iters else row["chunk_episodes"])
        bar.set_postfix(
            ep=row["episodes"],
            succ=f"{row['success_rate']:.2f}",
            steps_s=f"{n * cfg.num_envs / max(time.time() - chunk_start, 1e-9):.0f}",
        )
        if int(runner.iteration) % ckpt_every == 0:
            ckpt.save(
                int(runner.iteration), runner, _ckpt_meta(runner, log), args.light_checkpoints
            )
    bar.close()
    if tb is not None:
        tb.close()
    ckpt.save(int(runner.iteration), runner, _ckpt_meta(runner, log), args.light_checkpoints)
    ckpt.close()
    return finish(cfg, args, run_dir, trainer, runner)


def _ckpt_meta(runner, log: MetricsLog) -> dict:
    return {
        "iteration": int(runner.iteration),
        "env_steps": int(runner.env_steps),
        "episodes": int(runner.episodes),
        "metrics_rows": log.rows,
    }


def finish(cfg, args, run_dir, trainer, runner) -> int:
    """Export the actor, draw the learning curve, evaluate on the training maps, write summary."""
    import jax

    from jaxnav.config import EVAL_ENV
    from jaxnav.evaluation import evaluate_policy
    from jaxnav.export import export_actor, param_checksum
    from jaxnav.viz import plot_learning_curve

    actor = runner.agent.actor_params
    export_actor(actor, cfg.agent, cfg.env, run_dir / "actor.npz")
    plot_learning_curve(run_dir / "metrics.csv", run_dir / "learning_curve.png")
    policy = jax.jit(lambda obs: trainer.agent.policy(actor, obs))
    eval_cfg = dataclasses.replace(cfg.env, max_steps=EVAL_ENV.max_steps)
    records = evaluate_policy(policy, list(cfg.maps), eval_cfg, trials=args.eval_trials, seed=0)
    summary = {
        "eval": records,
        "devices": jax.device_count(),
        "processes": jax.process_count(),
        "param_checksum": param_checksum(actor),
        "iterations": int(runner.iteration),
        "env_steps": int(runner.env_steps),
        "episodes": int(runner.episodes),
    }
    (run_dir / "summary.json").write_text(json.dumps(summary, indent=2))
    for stem, rec in records.items():
        lo, hi = rec["ci"]["0.95"]
        print(
            f"{stem}: success {rec['success_rate']:.1%} (95% CI {lo:.1%}-{hi:.1%}) over "
            f"{rec['trials']} trials; collisions {rec['collision_rate']:.1%}, timeouts "
            f"{rec['timeout_rate']:.1%}"
        )
    print(f"run folder: {run_dir}")
    return 0
