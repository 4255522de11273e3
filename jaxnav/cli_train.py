"""`python train.py`: flags, presets, the host loop (progress, logs, checkpoints), the summary."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Literal

import numpy as np

from jaxnav.fileio import atomic_write

PRESETS: dict[str, dict] = {
    "default": dict(
        hidden=(256, 256),
        num_envs=32,
        updates_per_iter=2,
        batch_size=256,
        buffer_size=1_000_000,
        warmup_steps=10_000,
        total_steps=640_000,
        delayed_reward=True,
        delayed_horizon=3,
    ),
    "smoke": dict(
        maps=("maps/train_small.yaml",),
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
    "gpu": dict(
        hidden=(256, 256),
        num_envs=1024,
        updates_per_iter=16,
        batch_size=1024,
        buffer_size=2_000_000,
        warmup_steps=20_000,
        total_steps=50_000_000,
        delayed_reward=True,
        log_every=50,
        checkpoint_every=1000,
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
"""`default`: sized for a laptop CPU (2x256 networks, 32 robots, two updates per iteration,
640 k transitions on the three training maps (the quick sweep's 512 k plus a quarter: the
10-minute budget had room, and at 512 k the training success was still climbing),
terminal rewards spread over the last 3 transitions rather than SPEC §7's 10: chosen by
measurement, see README "Training results");
`smoke`: seconds, for tests and CI, on train_small only; `gpu`: one accelerator (1024 robots,
16 updates of batch 1024 per iteration; a starting point, not yet measured on a GPU: run
`python -m jaxnav.bench gpu`); `paper`: SPEC §7 exactly (3x512, batch 256, one update per
collected transition, 20 000 episodes), for accelerators. Presets without `maps` train on
TRAIN_MAPS."""

TRAIN_MAPS = ("maps/train_small.yaml", "maps/train_medium.yaml", "maps/train_large.yaml")
"""The bundled training maps (SPEC §9), the default of every preset but smoke."""


@dataclass
class Args:
    """Train a LiDAR navigation policy (SAC or TD3) on occupancy maps.

    Unset flags take the preset's value. Presets: default (laptop CPU: 2x256 networks, 32 robots,
    two updates per iteration, terminal rewards spread over the last 3 transitions, 640k
    transitions; smaller networks than the paper's as they are faster per update on a CPU),
    smoke (seconds; tests; train_small only),
    gpu (one accelerator: 1024 robots, 16 updates of batch 1024 per iteration; not yet measured
    on a GPU), paper (SPEC §7: 3x512, one update per transition, 20 000 episodes; accelerators).
    Every preset but smoke trains on the three bundled training maps.

    Ctrl-C (SIGINT) or SIGTERM: checkpoint at the end of the current chunk, print the resume
    command, exit 130 / 143 (a second signal stops at once; the last checkpoint stays usable).
    Exit codes: 0 done, 2 bad flags or a run folder that cannot be written or resumed, or too
    little memory or disk, 3 non-finite loss, 130/143 stopped by a signal (resumable).
    """

    preset: Literal["default", "smoke", "gpu", "paper"] = "default"
    """Base settings the other flags override."""
    algo: Literal["sac", "td3"] = "sac"
    """Learning algorithm."""
    reward: str = "ours"
    """Reward strategy: ours, cimurs, cimurs_code, hu, grando (or a registered name)."""
    maps: tuple[str, ...] = ()
    """Training maps (default: the preset's; the three bundled training maps, smoke: train_small):
    map YAML files (ROS map_server format) and/or procedural specs
    `procedural:KIND[:seed=S][:count=N][:size=W|WxH][:res=R]` (KIND boxes, rooms or traps; e.g.
    procedural:rooms:seed=3:count=8 draws eight fresh 20x20 m room maps, seeds 3..10)."""
    fidelity: str = "default"
    """Simulator fidelity: default (SPEC §2-§3) or realistic (SPEC §9: acceleration limits,
    latency, Gaussian range noise, dropped beams, radius 0.26 m); the final evaluation uses it
    too."""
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
    """Spread terminal rewards over the last 10 stored transitions (SPEC §7). Unset: on for TD3
    and in the default preset (without it SAC on `ours` learns to circle safely instead of
    driving to the goal: 7% deterministic success after 16k updates, measured), else off."""
    delayed_horizon: int | None = None
    """Stored transitions a terminal reward is spread back over when delayed rewards are on
    (SPEC §7: 10; default preset: 3, as a collision penalty spread over 10 steps taught the
    robot to keep about a metre from walls and miss goals beside them, measured; the price is
    more collisions on the 40 m map, see README)."""
    seed: int = 0
    """Seed of every random number in the run."""
    out: str | None = None
    """Run folder (default: runs/<algo>-<reward>-seed<seed>)."""
    resume: str | None = None
    """Continue the run in this folder from its latest good checkpoint (same flags; the budget may
    grow). A folder without a checkpoint starts over."""
    log_every: int | None = None
    """Iterations per compiled chunk: one metrics row and one progress update each (500)."""
    checkpoint_every: int | None = None
    """Iterations between checkpoints, rounded up to a multiple of log_every (5000)."""
    keep_checkpoints: int = 3
    """Checkpoints kept (older ones are deleted)."""
    light_checkpoints: bool = False
    """Leave the replay buffer out of checkpoints (smaller; resume is then not exact)."""
    eval_maps: tuple[str, ...] = ()
    """Held-out maps (files or procedural specs, as --maps) evaluated during training
    (generalisation), logged to RUN/eval.csv."""
    eval_every: int = 0
    """Iterations between evaluations on --eval-maps (0 = never; rounded to log_every)."""
    periodic_eval_trials: int = 60
    """Trials per map in each periodic evaluation (1500-step timeout, deterministic policy)."""
    eval_trials: int | None = None
    """Evaluation trials per training map at the end (deterministic policy, 1500-step timeout;
    200, smoke preset 30); 0 skips that evaluation (summary.json's "eval" is then {}; evaluate
    later with eval.py --run)."""
    coordinator: str | None = None
    """Multi-host: HOST:PORT of process 0's coordinator, the same for every process (default
    $JAX_COORDINATOR_ADDRESS). Without it and --num-processes: one process, all local devices."""
    num_processes: int | None = None
    """Multi-host: number of processes (default $JAX_NUM_PROCESSES)."""
    process_id: int | None = None
    """Multi-host: this process's index in [0, --num-processes) (default $JAX_PROCESS_ID)."""


RESUMABLE_FIELDS = ("total_steps", "total_episodes")
"""TrainConfig fields that may change when a run is resumed (its budget)."""

RUN_FORMAT = 1
"""Version of the run-folder layout (config.json, metrics.csv, checkpoints); a folder of another
version is not resumed."""

RUN_DEFAULTS = {"log_every": 500, "checkpoint_every": 5000, "eval_trials": 200}
"""Host-loop settings used when neither the flag nor the preset sets them."""


def resolve_run_options(args: Args) -> Args:
    """`args` with the host-loop options and the maps filled from the preset or RUN_DEFAULTS."""
    preset = PRESETS[args.preset]
    filled = {
        k: getattr(args, k) if getattr(args, k) is not None else preset.get(k, default)
        for k, default in RUN_DEFAULTS.items()
    }
    filled["maps"] = training_maps(args)
    return dataclasses.replace(args, **filled)


def training_maps(args: Args) -> tuple[str, ...]:
    """--maps, or the preset's maps when the flag is not given."""
    return tuple(args.maps) or tuple(PRESETS[args.preset].get("maps", TRAIN_MAPS))


class UsageError(ValueError):
    """A flag combination that cannot run; reported before anything compiles."""


def build_config(args: Args):
    """(TrainConfig, effective settings dict) from flags over the preset; UsageError if invalid."""
    from jaxnav.agents import AgentConfig
    from jaxnav.config import FIDELITIES, EnvConfig, fidelity_config
    from jaxnav.rewards import available_rewards
    from jaxnav.training import TrainConfig

    base = dict(PRESETS[args.preset])
    settings = dict(base)
    for name in (
        "num_envs total_steps total_episodes updates_per_iter batch_size buffer_size "
        "warmup_steps hidden delayed_horizon"
    ).split():
        value = getattr(args, name)
        if value is not None:
            settings[name] = value
    settings.setdefault("total_steps", 0)
    settings.setdefault("total_episodes", 0)
    if args.reward not in available_rewards():
        raise UsageError(f"--reward {args.reward!r}: expected one of {available_rewards()}")
    if args.fidelity not in FIDELITIES:
        raise UsageError(f"--fidelity {args.fidelity!r}: expected one of {tuple(FIDELITIES)}")
    if args.eval_every < 0 or args.periodic_eval_trials < 1:
        raise UsageError("--eval-every must be >= 0 and --periodic-eval-trials >= 1")
    if not settings["total_steps"] and not settings["total_episodes"]:
        raise UsageError("set --total-steps or --total-episodes (one of them must be > 0)")
    for name in ("log_every", "checkpoint_every", "keep_checkpoints"):
        if getattr(args, name) < 1:
            raise UsageError(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if args.eval_trials < 0:
        raise UsageError(
            f"--eval-trials must be >= 0 (0 = no final evaluation), got {args.eval_trials}"
        )
    try:
        env = fidelity_config(
            args.fidelity, EnvConfig(reward=args.reward, map_schedule=args.map_schedule)
        )
        agent = AgentConfig(
            algo=args.algo, hidden=tuple(settings["hidden"]), batch_size=settings["batch_size"]
        )
        cfg = TrainConfig(
            env=env,
            agent=agent,
            maps=training_maps(args),
            num_envs=settings["num_envs"],
            updates_per_iter=settings["updates_per_iter"],
            buffer_size=settings["buffer_size"],
            warmup_steps=settings["warmup_steps"],
            total_steps=settings["total_steps"],
            total_episodes=settings["total_episodes"],
            delayed_reward=(
                args.delayed_reward
                if args.delayed_reward is not None
                else base.get("delayed_reward")
            ),
            delayed_horizon=settings.get("delayed_horizon", TrainConfig.delayed_horizon),
            seed=args.seed,
        )
    except ValueError as err:
        raise UsageError(str(err)) from err
    if cfg.capacity_per_env > 2**31 - 1:  # the buffer indexes its slots with int32
        raise UsageError(
            f"--buffer-size {cfg.buffer_size}: {cfg.capacity_per_env:,} slots per robot exceed "
            f"the replay buffer's int32 index range (at most {(2**31 - 1) * cfg.num_envs:,} "
            f"transitions for {cfg.num_envs} robots)"
        )
    return cfg


def load_run_maps(specs: tuple[str, ...], flag: str) -> list:
    """The Maps of `--maps` / `--eval-maps` (files and procedural specs); UsageError naming the
    file or spec at fault. Called before anything compiles."""
    from jaxnav.mapgen import load_maps
    from jaxnav.maps import MapError

    try:
        return load_maps(specs)
    except MapError as err:
        raise UsageError(f"{flag}: {err}") from err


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


def write_atomic(path: Path, text: str) -> None:
    """Replace `path` with `text` so that a crash leaves either the old or the new file."""
    atomic_write(path, lambda f: f.write(text))


def _csv_text(rows: list[list]) -> str:
    import io

    buf = io.StringIO()
    csv.writer(buf).writerows(rows)
    return buf.getvalue()


class MetricsLog:
    """Appends rows to RUN/metrics.csv (deterministic) and RUN/timing.csv (wall-clock).

    `keep_rows`: rows to keep from an earlier process (a resumed run keeps the rows its checkpoint
    counted and drops later ones, which the resumed run writes again).
    """

    def __init__(self, run_dir: Path, columns: list[str], keep_rows: int | None = None):
        self.path = run_dir / "metrics.csv"
        self.timing_path = run_dir / "timing.csv"
        self.columns = columns
        self.rows = 0
        for path, cols in ((self.path, columns), (self.timing_path, ["iteration", "wall_s"])):
            existing = []
            if keep_rows is not None and path.exists():
                with path.open(newline="") as f:
                    existing = list(csv.reader(f))[1 : keep_rows + 1]
                if len(existing) < keep_rows:
                    print(
                        f"train.py: warning: {path} has {len(existing)} rows, the checkpoint "
                        f"counted {keep_rows}; rows are missing",
                        file=sys.stderr,
                    )
            write_atomic(path, _csv_text([cols, *existing]))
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

    def __init__(
        self, trainer, args: Args, maps: list, run_dir: Path, resume_iteration: int | None
    ):
        from jaxnav.config import EVAL_ENV
        from jaxnav.evaluation import Evaluator

        cfg = dataclasses.replace(trainer.cfg.env, max_steps=EVAL_ENV.max_steps)
        self.evaluator = Evaluator(
            trainer.agent.policy, maps, cfg, args.periodic_eval_trials, seed=0
        )
        self.path = run_dir / "eval.csv"
        kept = []
        if resume_iteration is not None and self.path.exists():
            with self.path.open(newline="") as f:
                kept = [r for r in list(csv.reader(f))[1:] if r and int(r[0]) <= resume_iteration]
        write_atomic(self.path, _csv_text([self.COLUMNS, *kept]))

    def __call__(self, runner) -> dict[str, float]:
        """Evaluate now; returns {map: success_rate} and appends the rows."""
        from jaxnav.distributed import to_local

        records = self.evaluator(to_local(runner.agent.actor_params))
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


class StopSignal:
    """While installed, the first SIGINT or SIGTERM asks the host loop to stop at the next chunk
    boundary (it then checkpoints and exits 128 + the signal number); a second one stops the
    process at once. Signals the parent ignores (e.g. SIGINT of a background job) stay ignored."""

    def __init__(self) -> None:
        self.signum: int | None = None
        self._previous: dict = {}

    def install(self) -> StopSignal:
        """Take over SIGINT and SIGTERM (main thread only; elsewhere a no-op)."""
        import signal
        import threading

        if threading.current_thread() is threading.main_thread():
            for sig in (signal.SIGINT, signal.SIGTERM):
                if signal.getsignal(sig) is not signal.SIG_IGN:
                    self._previous[sig] = signal.signal(sig, self._handle)
        return self

    def release(self) -> None:
        """Give the signals back to their previous handlers."""
        import signal

        for sig, handler in self._previous.items():
            signal.signal(sig, handler)
        self._previous = {}

    def _handle(self, signum: int, frame) -> None:
        import signal

        if self.signum is not None:  # asked twice: stop now, as if we had not caught it
            signal.signal(signum, signal.SIG_DFL)
            os.kill(os.getpid(), signum)
            return
        self.signum = signum
        # os.write, not print: the handler may interrupt a print (tqdm's, for one).
        os.write(
            2,
            f"\ntrain.py: {signal.Signals(signum).name} received: stopping at the end of this "
            "chunk with a checkpoint (send it again to stop at once)\n".encode(),
        )

    @property
    def requested(self) -> bool:
        """Whether a stop was asked for."""
        return self.signum is not None

    @property
    def name(self) -> str:
        import signal

        return signal.Signals(self.signum).name if self.signum else ""

    @property
    def exit_code(self) -> int:
        """128 + the signal number (130 SIGINT, 143 SIGTERM), the shell's convention."""
        return 128 + (self.signum or 0)


def resume_command(argv: list[str] | None, run_dir: Path) -> str:
    """The command line that resumes this run: its flags, with --resume RUN instead of --out."""
    flags, skip = [], False
    for arg in sys.argv[1:] if argv is None else argv:
        if skip:
            skip = False
        elif arg in ("--out", "--resume"):
            skip = True
        elif not arg.startswith(("--out=", "--resume=")):
            flags.append(arg)
    return shlex.join(["python", "train.py", *flags, "--resume", str(run_dir)])


def _flatten(doc: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in doc.items():
        if isinstance(v, dict):
            out.update(_flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def jaxnav_version() -> str | None:
    """The installed jaxnav's version (None when it is not installed as a package)."""
    from importlib import metadata

    try:
        return metadata.version("jaxnav")
    except metadata.PackageNotFoundError:
        return None


def resume_differences(old: dict, new: dict) -> list[str]:
    """`field (run X, now Y)` for each difference that forbids resuming a run folder whose
    config.json is `old` with the config document `new` (budget fields may differ)."""
    diffs = []
    for key in ("run_format", "jaxnav_version"):
        if key in old and old[key] != new[key]:
            diffs.append(f"{key} (run {old[key]}, now {new[key]})")
    was, now = _flatten(old.get("train", {})), _flatten(new["train"])
    for key in sorted(set(was) | set(now)):
        if key.split(".")[0] not in RESUMABLE_FIELDS and was.get(key) != now.get(key):
            diffs.append(f"{key} (run {was.get(key, 'unset')}, now {now.get(key, 'unset')})")
    return diffs


def available_memory() -> int | None:
    """Bytes of host memory still free for this process: MemAvailable (else free pages), capped
    by a cgroup limit; None when unknown."""
    avail = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemAvailable:"):
                avail = int(line.split()[1]) * 1024
    except (OSError, ValueError, IndexError):
        pass
    if avail is None:
        try:
            avail = os.sysconf("SC_AVPHYS_PAGES") * os.sysconf("SC_PAGE_SIZE")
        except (AttributeError, OSError, ValueError):
            pass
    cgroup = Path("/sys/fs/cgroup")
    for limit_file, usage_file in (
        ("memory.max", "memory.current"),  # cgroup v2
        ("memory/memory.limit_in_bytes", "memory/memory.usage_in_bytes"),  # v1
    ):
        try:
            limit = int((cgroup / limit_file).read_text())
            room = limit - int((cgroup / usage_file).read_text())
        except (OSError, ValueError):
            continue
        if limit < 1 << 60:  # "max" / huge means no limit
            avail = room if avail is None else min(avail, room)
    return avail


HOST_COPIES = {"cpu": 3.0, "accelerator": 2.0}
"""Host memory a run needs, in multiples of its state: on CPU the state itself plus the copies a
checkpoint save or restore makes (measured ~2.7x at resume); on an accelerator only those copies."""


def _gb(n: float) -> str:
    for unit, size in (("TB", 1e12), ("GB", 1e9)):
        if n >= size / 10:
            return f"{n / size:.1f} {unit}"
    return f"{n / 1e6:.1f} MB"


def check_resources(trainer, cfg, args: Args, run_dir: Path) -> str | None:
    """Why the run cannot fit this machine's memory or the run folder's disk (None if it fits),
    from the shapes of its state alone (nothing is allocated); warns when the disk is tight."""
    import shutil

    import jax

    from jaxnav.replay import bytes_per_transition

    per_transition = bytes_per_transition(trainer.env.obs_dim)
    transitions = cfg.num_envs * cfg.capacity_per_env
    buffer_bytes = transitions * per_transition
    try:
        shapes = jax.eval_shape(trainer.init, jax.random.PRNGKey(0))
        total = sum(
            math.prod(x.shape) * np.dtype(x.dtype).itemsize
            for x in jax.tree_util.tree_leaves(shapes)
        )
    except Exception:  # noqa: BLE001 - the estimate is best effort; the buffer dominates anyway
        total = buffer_bytes
    other = max(total - buffer_bytes, 0)
    what = (
        f"replay buffer {_gb(buffer_bytes)} = {transitions:,} transitions x {per_transition} B, "
        f"robots and learner {_gb(other)} for {cfg.num_envs} robots"
    )
    cpu = jax.default_backend() == "cpu"
    factor = HOST_COPIES["cpu" if cpu else "accelerator"]
    avail = available_memory()
    if avail is not None and total * factor > avail:
        fit = int((avail / factor - other) // per_transition)
        hint = (
            f"at most about {fit:,} transitions fit: use a smaller --buffer-size"
            if fit >= cfg.num_envs
            else "even the robots alone do not fit: use a smaller --num-envs and --buffer-size"
        )
        return (
            f"not enough memory: the run's state takes {_gb(total)} ({what}) and needs about "
            f"{factor:g}x that in host memory ({'the state plus ' if cpu else ''}the copies a "
            f"checkpoint save or resume makes), but {_gb(avail)} is available; {hint}"
        )
    if not cpu:
        stats = getattr(jax.local_devices()[0], "memory_stats", lambda: None)() or {}
        if "bytes_limit" in stats:
            free = stats["bytes_limit"] - stats.get("bytes_in_use", 0)
            per_device = total / max(jax.local_device_count(), 1)
            if per_device > free:
                return (
                    f"not enough device memory: the run's state takes about {_gb(per_device)} "
                    f"per device ({what}) but {_gb(free)} is free on {jax.local_devices()[0]}; "
                    "use a smaller --buffer-size or --num-envs"
                )
    ckpt_bytes = other if args.light_checkpoints else total
    try:
        free_disk = shutil.disk_usage(run_dir).free
    except OSError:
        return None
    advice = "free space, pass --light-checkpoints (no replay buffer) or a smaller --buffer-size"
    if ckpt_bytes > free_disk:
        return (
            f"not enough disk space in {run_dir}: one checkpoint can take up to {_gb(ckpt_bytes)} "
            f"but {_gb(free_disk)} is free; {advice}"
        )
    if ckpt_bytes * (args.keep_checkpoints + 1) > free_disk:
        print(
            f"train.py: warning: {_gb(free_disk)} free in {run_dir}; {args.keep_checkpoints} kept "
            f"checkpoints plus the one being written can take up to "
            f"{_gb(ckpt_bytes * (args.keep_checkpoints + 1))}; {advice}",
            file=sys.stderr,
        )
    return None


def main(argv: list[str] | None = None) -> int:
    """Entry point of `python train.py`; returns the exit status."""
    import tyro

    args = resolve_run_options(tyro.cli(Args, args=argv))
    try:
        cfg = build_config(args)
        maps = load_run_maps(args.maps, "--maps")
        eval_maps = load_run_maps(args.eval_maps, "--eval-maps") if args.eval_maps else []
    except UsageError as err:
        print(f"train.py: error: {err}", file=sys.stderr)
        return 2
    from jaxnav import distributed

    try:  # before anything touches a device; a multi-host run waits here for all its processes
        distributed.initialize(args.coordinator, args.num_processes, args.process_id)
        distributed.check_run(cfg.num_envs, cfg.agent.batch_size)
    except ValueError as err:
        print(f"train.py: error: {err}", file=sys.stderr)
        return 2
    if args.resume and args.out and Path(args.out).absolute() != Path(args.resume).absolute():
        print(
            f"train.py: error: --out {args.out} and --resume {args.resume} name different "
            "folders; --resume alone continues a run in its folder",
            file=sys.stderr,
        )
        return 2
    run_dir = Path(args.resume or args.out or f"runs/{args.algo}-{args.reward}-seed{args.seed}")
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / f".write_test.{distributed.process_index()}"
        probe.write_text("ok")
        probe.unlink()
    except OSError as err:
        print(f"train.py: error: run folder {run_dir} is not writable: {err}", file=sys.stderr)
        return 2
    if not distributed.owns_folder(run_dir):
        # A lower-numbered process writes this shared folder; this one trains in lockstep with
        # it (same work, same results) and writes into a scratch folder removed at exit.
        # Checkpoints are process 0's alone (`distributed.RunCheckpointer`).
        print(f"train.py: {run_dir} is written by a lower-numbered process")
        run_dir = distributed.scratch_dir()
    stop = StopSignal().install()
    try:
        return train(cfg, args, run_dir, stop=stop, argv=argv, maps=maps, eval_maps=eval_maps)
    finally:
        stop.release()


def train(
    cfg,
    args: Args,
    run_dir: Path,
    stop: StopSignal | None = None,
    argv: list[str] | None = None,
    maps: list | None = None,
    eval_maps: list | None = None,
) -> int:
    """Run (or resume) training into `run_dir`, then export, plot and evaluate.

    `stop`: its signal ends the run at the next chunk boundary with a checkpoint (exit 130/143);
    `argv`: the command's flags, for the resume command printed then; `maps` / `eval_maps`: the
    loaded Maps of `cfg.maps` / `args.eval_maps` (loaded here when None).
    """
    import jax
    from tqdm import tqdm

    from jaxnav import distributed
    from jaxnav.checkpoint import Checkpointer, CheckpointError, fault_point
    from jaxnav.training import iterations_for, make_train

    stop = stop if stop is not None else StopSignal()
    config_doc = {
        "train": config_to_dict(cfg),
        "preset": args.preset,
        "run_format": RUN_FORMAT,
        "jaxnav_version": jaxnav_version(),
        **provenance(cfg.seed),
    }
    config_path = run_dir / "config.json"
    if args.resume and config_path.exists():
        try:
            old = json.loads(config_path.read_text())
        except (OSError, ValueError) as err:
            print(
                f"train.py: error: cannot resume {run_dir}: {config_path} is unreadable ({err}), "
                "so the flags cannot be checked against the run's",
                file=sys.stderr,
            )
            return 2
        # The budget may grow on resume; everything else must match.
        diff = resume_differences(old, config_doc)
        if diff:
            print(
                f"train.py: error: cannot resume {run_dir}: it was trained with a different "
                f"config or version (config.json vs this command; fields differ: "
                f"{'; '.join(diff)}); pass the same flags (with the jaxnav that wrote it) to "
                "resume",
                file=sys.stderr,
            )
            return 2
        changed = {
            k: (v, config_doc["versions"].get(k))
            for k, v in old.get("versions", {}).items()
            if config_doc["versions"].get(k) != v
        }
        if changed:
            print(
                "train.py: warning: package versions differ from the run's ("
                + ", ".join(f"{k} {a} -> {b}" for k, (a, b) in changed.items())
                + "): the resumed run may not match an uninterrupted one exactly",
                file=sys.stderr,
            )
    elif args.resume and any((run_dir / "checkpoints").glob("[0-9]*")):
        print(
            f"train.py: warning: {config_path} is missing; the flags cannot be checked against "
            "the run's (the checkpoint's shapes still are)",
            file=sys.stderr,
        )

    maps = maps if maps is not None else load_run_maps(cfg.maps, "--maps")
    if eval_maps is None:
        eval_maps = load_run_maps(args.eval_maps, "--eval-maps") if args.eval_maps else []
    trainer = make_train(cfg, maps)
    print(f"train.py: {distributed.describe(trainer.mesh, cfg.num_envs)}")
    problem = check_resources(trainer, cfg, args, run_dir)
    if problem:
        print(f"train.py: error: {problem}", file=sys.stderr)
        return 2
    write_atomic(config_path, json.dumps(config_doc, indent=2))
    runner = trainer.init(jax.random.PRNGKey(cfg.seed))
    ckpt_dir = run_dir / "checkpoints"
    ckpt = (
        Checkpointer(ckpt_dir, keep=args.keep_checkpoints)
        if jax.process_count() == 1
        else distributed.RunCheckpointer(ckpt_dir, args.keep_checkpoints)
    )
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
    keep_rows = last_saved = None
    if args.resume and ckpt.latest_step() is not None:
        try:
            runner, meta = ckpt.restore(like=runner)
        except CheckpointError as err:
            ckpt.close()
            print(f"train.py: error: cannot resume {run_dir}: {err}", file=sys.stderr)
            return 2
        for skipped in getattr(ckpt, "skipped", []):
            print(f"train.py: warning: skipped unusable checkpoint {skipped}", file=sys.stderr)
        keep_rows = int(meta["metrics_rows"])
        last_saved = int(runner.iteration)
        if meta.get("light"):
            print("train.py: resuming from a light checkpoint (no replay buffer): not exact")
        print(
            f"train.py: resumed {run_dir} at iteration {int(runner.iteration)} (checkpoint "
            f"{ckpt_dir / str(int(runner.iteration))})"
        )
    elif args.resume:
        print(f"train.py: {run_dir} has no checkpoint: starting from the beginning")
    log = MetricsLog(run_dir, columns, keep_rows=keep_rows if keep_rows is not None else 0)
    periodic = None
    if args.eval_maps and args.eval_every:
        resumed_at = int(runner.iteration) if keep_rows is not None else None
        periodic = PeriodicEval(trainer, args, eval_maps, run_dir, resumed_at)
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
        if distributed.stop_everywhere(stop):  # all processes stop at the same chunk
            break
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
            last_saved = int(runner.iteration)
        fault_point("pause-after-chunk", int(runner.iteration), stop=lambda: stop.requested)
    bar.close()
    if tb is not None:
        tb.close()
    if int(runner.iteration) not in (0, last_saved):  # not saved at this iteration yet
        ckpt.save(int(runner.iteration), runner, _ckpt_meta(runner, log), args.light_checkpoints)
    saved = ckpt.latest_step()
    ckpt.close()
    if stop.requested:
        where = (
            f"checkpoint: {ckpt_dir / str(saved)}"
            if saved is not None
            else "no checkpoint was written"
        )
        print(
            f"train.py: stopped by {stop.name} at iteration {int(runner.iteration)}; {where}. "
            f"Resume with:\n  {resume_command(argv, run_dir)}",
            file=sys.stderr,
        )
        return stop.exit_code
    stop.release()  # from here on (evaluation), a signal stops the process as usual
    return finish(cfg, args, run_dir, trainer, runner, maps)


def _ckpt_meta(runner, log: MetricsLog) -> dict:
    return {
        "iteration": int(runner.iteration),
        "env_steps": int(runner.env_steps),
        "episodes": int(runner.episodes),
        "metrics_rows": log.rows,
    }


def finish(cfg, args, run_dir, trainer, runner, maps: list) -> int:
    """Export the actor, draw the learning curve, evaluate on the training maps, write summary."""
    import jax

    from jaxnav.config import EVAL_ENV
    from jaxnav.distributed import to_local
    from jaxnav.evaluation import evaluate_policy
    from jaxnav.export import export_actor, param_checksum
    from jaxnav.viz import plot_learning_curve

    actor = to_local(runner.agent.actor_params)  # replicated over devices (and processes)
    export_actor(actor, cfg.agent, cfg.env, run_dir / "actor.npz")
    plot_learning_curve(run_dir / "metrics.csv", run_dir / "learning_curve.png")
    records = {}
    if args.eval_trials:
        policy = jax.jit(lambda obs: trainer.agent.policy(actor, obs))
        eval_cfg = dataclasses.replace(cfg.env, max_steps=EVAL_ENV.max_steps)
        records = evaluate_policy(policy, maps, eval_cfg, trials=args.eval_trials, seed=0)
    else:
        print("final evaluation skipped (--eval-trials 0); run eval.py --run on the run folder")
    summary = {
        "eval": records,
        "devices": jax.device_count(),
        "processes": jax.process_count(),
        "param_checksum": param_checksum(actor),
        "iterations": int(runner.iteration),
        "env_steps": int(runner.env_steps),
        "episodes": int(runner.episodes),
    }
    write_atomic(run_dir / "summary.json", json.dumps(summary, indent=2))
    for stem, rec in records.items():
        lo, hi = rec["ci"]["0.95"]
        print(
            f"{stem}: success {rec['success_rate']:.1%} (95% CI {lo:.1%}-{hi:.1%}) over "
            f"{rec['trials']} trials; collisions {rec['collision_rate']:.1%}, timeouts "
            f"{rec['timeout_rate']:.1%}"
        )
    print(f"run folder: {run_dir}")
    return 0
