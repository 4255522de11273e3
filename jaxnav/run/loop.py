"""One training run on the host: check and record the configs, compile the training program
(ahead of time, with a line before and after, the seconds going to summary.json's `compile_s`),
drive it chunk by chunk (progress bar, metrics, TensorBoard, periodic evaluation, checkpoints,
signals), then export the actor, draw the learning curve, evaluate on the training maps (a line
per map as it starts and finishes) and write summary.json. A disk that fills up stops the run
with exit 4, the last finished checkpoint kept. In a multi-process run, a lost process or a
collective that hangs past `--collective-timeout-s` ends every other process with one line (the
last good checkpoint, the command that resumes every process) and exit 5
(`jaxnav.distributed.FailureGuard`).

`start(cfg, run)` (folder, signals, multi-host start, then `train`) is the Python API that the
command line (`jaxnav.cli.train`) and the paper sweep (`jaxnav.experiments`) call; both return
the process exit status (see EXIT_CODES).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import shlex
import sys
import time
from pathlib import Path

from jaxnav.config import ConfigError, LaunchConfig, RunConfig, TrainConfig
from jaxnav.fileio import write_json_atomic
from jaxnav.run.folder import (
    config_document,
    default_run_dir,
    read_config,
    resume_refusals,
    version_changes,
)
from jaxnav.run.logs import (
    MapProgress,
    MetricsLog,
    PeriodicEval,
    TensorBoardLog,
    episodes_per_map,
    learner_is_finite,
    map_columns,
    summarise_chunk,
)
from jaxnav.run.resources import check_resources, disk_full_message, state_size
from jaxnav.run.seeds import SeedCheckpointers, lockstep, part, seed_dirs, seed_keys, seed_list
from jaxnav.run.signals import StopSignal

DISK_FULL = 4
"""Exit status of a run whose disk filled up (or whose file-size limit was reached) mid-run."""

LOST_PROCESS = 5
"""Exit status of the processes of a multi-process run that lost one of its processes (or whose
collective timed out); `jaxnav.distributed.LOST_PROCESS`."""

EXIT_CODES = {
    0: "done",
    2: "bad settings, a run folder that cannot be written or resumed, or too little memory/disk",
    3: "non-finite loss or parameters (the last good checkpoint is kept)",
    DISK_FULL: "the disk filled up during the run (the last finished checkpoint is kept; "
    "resumable once there is room)",
    LOST_PROCESS: "multi-process run: a process was lost or a collective timed out "
    "(--collective-timeout-s); resumable by starting every process with --resume",
    130: "stopped by SIGINT (resumable)",
    143: "stopped by SIGTERM (resumable)",
}
"""Exit statuses of `train` (and of `python train.py`)."""


def _say(message: str) -> None:
    """Print a progress line to stdout at once, above the progress bar if one is drawn."""
    from tqdm import tqdm

    tqdm.write(message, file=sys.stdout)
    sys.stdout.flush()


class ChunkPrograms:
    """`trainer.run` compiled ahead of time (`lower(...).compile()`), once per chunk length.

    The first call for a length prints a line, compiles, and prints the seconds it took
    (`seconds` adds them up); every call runs the compiled executable, the same program the
    jitted `trainer.run` would run, so the numbers are those of `trainer.run(runner, n)`.
    """

    def __init__(self, trainer, say=_say, guard=None):
        self.trainer, self.say = trainer, say
        self.guard = guard
        """A multi-process run's `FailureGuard`, whose watchdog pauses while compiling."""
        self.compiled: dict[int, object] = {}
        self.seconds = 0.0
        """Seconds spent compiling in this process."""

    def __call__(self, runner, n: int):
        """(runner, metrics) after `n` iterations from `runner` (which is donated)."""
        if n not in self.compiled:
            first = not self.compiled
            self.say(
                f"train.py: compiling the training program ({n} iterations per chunk"
                f"{'' if first else ', the last chunk'})..."
            )
            start = time.perf_counter()
            with self.guard.paused() if self.guard is not None else contextlib.nullcontext():
                self.compiled[n] = self.trainer.run.lower(runner, n).compile()
            took = time.perf_counter() - start
            self.seconds += took
            self.say(f"train.py: compiled in {took:.1f} s")
        return self.compiled[n](runner)


def load_run_maps(specs: tuple[str, ...], flag: str) -> list:
    """The Maps of `--maps` / `--eval-maps` (files and procedural specs); ConfigError naming the
    file or spec at fault. Called before anything compiles."""
    from jaxnav.mapgen import load_maps
    from jaxnav.maps import MapError

    try:
        return load_maps(specs)
    except MapError as err:
        raise ConfigError(f"{flag}: {err}") from err


def resume_command(run_dir: Path, launch: LaunchConfig | None = None) -> str:
    """The command that continues the run in `run_dir` (its configs are in its config.json);
    `launch`: this process's multi-host settings, repeated."""
    flags = launch.flags() if launch is not None else ()
    return shlex.join(["python", "train.py", "--resume", str(run_dir), *flags])


def start(
    cfg: TrainConfig,
    run: RunConfig,
    *,
    resume: str | Path | None = None,
    preset: str = "custom",
    fidelity: str = "default",
    launch: LaunchConfig | None = None,
) -> int:
    """Train `cfg` with the run options `run` in this process: join the multi-host run (if
    `launch` or the JAX_* variables ask for one), check the maps and the run folder
    (`resume`, else `run.out`, else `runs/<algo>-<reward>-seed<seed>`), take over SIGINT and
    SIGTERM, and call `train`. Returns the exit status (EXIT_CODES); problems found before
    anything compiles are printed as one line naming the setting or file."""
    import jax

    from jaxnav import distributed

    launch = launch if launch is not None else LaunchConfig()
    try:
        maps = load_run_maps(cfg.maps, "--maps")
        eval_maps = load_run_maps(run.eval_maps, "--eval-maps") if run.eval_maps else []
        if resume and run.out and Path(run.out).absolute() != Path(resume).absolute():
            raise ConfigError(
                f"--out {run.out} and --resume {resume} name different folders; --resume alone "
                "continues a run in its folder"
            )
        if launch.collective_timeout_s is not None and not launch.collective_timeout_s > 0:
            raise ValueError(
                f"--collective-timeout-s must be > 0, got {launch.collective_timeout_s}"
            )
        # Before anything touches a device; a multi-host run waits here for all its processes.
        distributed.initialize(launch.coordinator, launch.num_processes, launch.process_id)
        distributed.check_run(cfg.num_envs, cfg.agent.batch_size)
        if run.num_seeds > 1 and (distributed.is_multi_process() or len(jax.devices()) > 1):
            raise ValueError(
                f"--num-seeds {run.num_seeds} trains its seeds on one device in one process; "
                f"this run has {len(jax.devices())} devices in {jax.process_count()} "
                "process(es): train one seed per run there"
            )
    except ValueError as err:
        print(f"train.py: error: {err}", file=sys.stderr)
        return 2
    run_dir = Path(resume or run.out or default_run_dir(cfg))
    try:
        run_dir.mkdir(parents=True, exist_ok=True)
        probe = run_dir / f".write_test.{distributed.process_index()}"
        probe.write_text("ok")
        probe.unlink()
    except OSError as err:
        print(f"train.py: error: run folder {run_dir} is not writable: {err}", file=sys.stderr)
        return 2
    # A multi-process run: a lost process or a hung collective ends this one with one line.
    guard = distributed.FailureGuard(run_dir, launch) if distributed.is_multi_process() else None
    if not distributed.owns_folder(run_dir):
        # A lower-numbered process writes this shared folder; this one trains in lockstep with
        # it (same work, same results) and writes into a scratch folder removed at exit.
        # Checkpoints are process 0's alone (`distributed.RunCheckpointer`).
        print(f"train.py: {run_dir} is written by a lower-numbered process")
        run_dir = distributed.scratch_dir()
    stop = StopSignal().install()
    try:
        return train(
            cfg,
            run,
            run_dir,
            resume=bool(resume),
            preset=preset,
            fidelity=fidelity,
            stop=stop,
            launch=launch,
            maps=maps,
            eval_maps=eval_maps,
            guard=guard,
        )
    except Exception as err:
        if guard is not None:
            guard.fail_on(err)  # a failed collective: one line and exit LOST_PROCESS
        raise
    finally:
        stop.release()


def train(
    cfg: TrainConfig,
    run: RunConfig,
    run_dir: Path,
    *,
    resume: bool = False,
    preset: str = "custom",
    fidelity: str = "default",
    stop: StopSignal | None = None,
    launch: LaunchConfig | None = None,
    maps: list | None = None,
    eval_maps: list | None = None,
    guard=None,
) -> int:
    """Run (or, with `resume`, continue) training into `run_dir`, then export, plot and evaluate;
    returns the exit status (EXIT_CODES).

    A resumed run must have the configs recorded in its config.json, but for a larger budget
    (refused otherwise, naming each field). `preset` / `fidelity`: how the configs were chosen,
    recorded in config.json. `stop`: its signal ends the run at the next chunk boundary with a
    checkpoint (exit 130/143). `launch`: this process's multi-host settings, for the resume
    command printed then. `maps` / `eval_maps`: the loaded Maps of `cfg.maps` / `run.eval_maps`
    (loaded here when None). `guard`: a multi-process run's `distributed.FailureGuard`, told
    the iteration and last checkpoint, its watchdog armed for every chunk.
    """
    import jax
    from tqdm import tqdm

    # evaluation, export and viz are what `finish` uses, loaded now: a run that ends hours
    # later exports and evaluates with the code it started with, even if files change.
    from jaxnav import distributed, evaluation, export, viz  # noqa: F401
    from jaxnav.checkpoint import Checkpointer, CheckpointError, disk_full_reason, fault_point
    from jaxnav.training import iterations_for, make_train

    stop = stop if stop is not None else StopSignal()
    config_path = run_dir / "config.json"
    if resume and config_path.exists():
        try:
            saved = read_config(run_dir)
        except ConfigError as err:
            print(f"train.py: error: cannot resume {run_dir}: {err}", file=sys.stderr)
            return 2
        refusals = resume_refusals(saved, cfg, run)
        if refusals:
            print(
                f"train.py: error: cannot resume {run_dir}: only a larger budget (--total-steps, "
                f"--total-episodes) may be given beside --resume; these settings differ from "
                f"its config.json: {'; '.join(refusals)}",
                file=sys.stderr,
            )
            return 2
        preset, fidelity = saved.preset, saved.fidelity
        if saved.filled:
            print(
                f"train.py: note: {config_path} has no {', '.join(saved.filled)} (added to "
                "config.json after the folder was written); filled with this jaxnav's defaults, "
                "which are the values its run used"
            )
        changed = version_changes(saved)
        if changed:
            print(
                "train.py: warning: package versions differ from the run's ("
                + ", ".join(f"{k} {a} -> {b}" for k, (a, b) in changed.items())
                + "): the resumed run may not match an uninterrupted one exactly",
                file=sys.stderr,
            )
    elif resume and any((run_dir / "checkpoints").glob("[0-9]*")):
        print(
            f"train.py: warning: {config_path} is missing; the flags cannot be checked against "
            "the run's (the checkpoint's shapes still are)",
            file=sys.stderr,
        )
    config_doc = config_document(cfg, run, preset, fidelity)

    maps = maps if maps is not None else load_run_maps(cfg.maps, "--maps")
    if eval_maps is None:
        eval_maps = load_run_maps(run.eval_maps, "--eval-maps") if run.eval_maps else []
    seeds = seed_list(cfg.seed, run.num_seeds)
    folders = seed_dirs(run_dir, seeds)
    k = len(seeds)
    trainer = make_train(cfg, maps, num_seeds=k)
    print(f"train.py: {distributed.describe(trainer.mesh, cfg.num_envs)}")
    if k > 1:
        print(f"train.py: seeds {seeds} in one program, one folder each: {run_dir}/seed<S>")
    problem = check_resources(trainer, cfg, run, run_dir)
    if problem:
        print(f"train.py: error: {problem}", file=sys.stderr)
        return 2
    bar = ckpt = None
    tbs: list = []
    writing = str(config_path)  # what a full disk interrupts, for its message
    try:
        write_json_atomic(config_path, config_doc)
        if k > 1:  # each seed folder is a single-seed run folder of its own
            for seed, folder in zip(seeds, folders, strict=True):
                folder.mkdir(exist_ok=True)
                one = run.replace(num_seeds=1, out=str(folder))
                doc = config_document(cfg.replace(seed=seed), one, preset, fidelity)
                write_json_atomic(folder / "config.json", doc)
        runner = trainer.init(seed_keys(seeds))
        ckpt_dir = run_dir / "checkpoints" if k == 1 else run_dir / "seed<S>" / "checkpoints"
        if k > 1:
            ckpt = SeedCheckpointers(folders, run.keep_checkpoints)
        elif jax.process_count() == 1:
            ckpt = Checkpointer(ckpt_dir, keep=run.keep_checkpoints)
        else:
            ckpt = distributed.RunCheckpointer(ckpt_dir, run.keep_checkpoints)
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
            *map_columns(trainer.env.bank.names),
            "next_map",
            "seed",
        ]
        keep_rows = last_saved = None
        if resume and ckpt.latest_step() is not None:
            try:
                runner, meta = ckpt.restore(like=runner)
            except CheckpointError as err:
                ckpt.close()
                print(f"train.py: error: cannot resume {run_dir}: {err}", file=sys.stderr)
                return 2
            for skipped in getattr(ckpt, "skipped", []):
                print(f"train.py: warning: skipped unusable checkpoint {skipped}", file=sys.stderr)
            keep_rows = int(meta["metrics_rows"])
            last_saved = lockstep(runner.iteration)
            if guard is not None:
                guard.iteration = guard.saved = last_saved
            if meta.get("light"):
                print("train.py: resuming from a light checkpoint (no replay buffer): not exact")
            print(
                f"train.py: resumed {run_dir} at iteration {lockstep(runner.iteration)} "
                f"(checkpoint {ckpt_dir / str(lockstep(runner.iteration))})"
            )
        elif resume:
            print(f"train.py: {run_dir} has no checkpoint: starting from the beginning")
        writing = f"{run_dir / 'metrics.csv'} and timing.csv"
        kept_rows = keep_rows if keep_rows is not None else 0
        logs = [MetricsLog(folder, columns, keep_rows=kept_rows) for folder in folders]
        log = logs[0]
        periodics = []
        if run.eval_maps and run.eval_every:
            resumed_at = lockstep(runner.iteration) if keep_rows is not None else None
            writing = ", ".join(str(folder / "eval.csv") for folder in folders)
            periodics = [
                PeriodicEval(trainer, run, eval_maps, folder, resumed_at) for folder in folders
            ]
        eval_every = math.ceil(run.eval_every / run.log_every) * run.log_every
        resumed_steps = lockstep(runner.env_steps) if keep_rows is not None else None
        tbs = [TensorBoardLog.open(folder, resumed_steps, say=_say) for folder in folders]
        tbs = [tb for tb in tbs if tb is not None]
        programs = ChunkPrograms(trainer, guard=guard)

        chunk = run.log_every
        ckpt_every = math.ceil(run.checkpoint_every / chunk) * chunk
        target_iters = iterations_for(cfg)
        start = time.time()
        bar = tqdm(
            total=target_iters or cfg.total_episodes,
            initial=lockstep(runner.iteration) if target_iters else fewest_episodes(runner),
            unit="it" if target_iters else "ep",
            dynamic_ncols=True,
        )
        while True:
            if guard is not None:  # this chunk, with its collectives, must end in time
                guard.iteration = int(runner.iteration)
                guard.arm(f"the chunk after iteration {guard.iteration}")
            if distributed.stop_everywhere(stop):  # all processes stop at the same chunk
                break
            done_iters = lockstep(runner.iteration)
            if target_iters and done_iters >= target_iters:
                break
            if cfg.total_episodes and fewest_episodes(runner) >= cfg.total_episodes:
                break
            n = min(chunk, target_iters - done_iters) if target_iters else chunk
            chunk_start = time.time()
            runner, metrics = programs(runner, n)
            names = trainer.env.bank.names
            rows = [
                {
                    **summarise_chunk(
                        part(metrics, i, k), trainer.loss_names, part(runner, i, k), names
                    ),
                    "seed": seed,
                }
                for i, seed in enumerate(seeds)
            ]
            row = rows[0]
            if guard is not None:
                guard.iteration = lockstep(runner.iteration)
            bad = [
                seed
                for i, (seed, r) in enumerate(zip(seeds, rows, strict=True))
                if not learner_is_finite(r, trainer.loss_names, part(runner, i, k))
            ]
            if bad:
                bar.close()
                print(
                    f"train.py: error: non-finite loss or parameters by iteration "
                    f"{lockstep(runner.iteration)}"
                    f"{f' (seeds {bad})' if k > 1 else ''}; stopping. The last good checkpoint "
                    f"is kept in {ckpt_dir}",
                    file=sys.stderr,
                )
                return 3
            writing = f"{log.path} and timing.csv"
            now = time.time() - start
            for i, seed_log in enumerate(logs):
                seed_log.append(rows[i], now)
            for tb, r in zip(tbs, rows, strict=False):
                tb.metrics(r, columns)
            if periodics and lockstep(runner.iteration) % eval_every == 0:
                for i, periodic in enumerate(periodics):
                    writing = str(periodic.path)
                    rates = periodic(part(runner, i, k))
                    if tbs:
                        tbs[i].evaluation(row["env_steps"], rates)
            bar.update(n if target_iters else fewest_episodes(runner) - bar.n)
            bar.set_postfix(
                ep=row["episodes"],
                succ=f"{row['success_rate']:.2f}",
                steps_s=f"{n * cfg.num_envs / max(time.time() - chunk_start, 1e-9):.0f}",
            )
            if lockstep(runner.iteration) % ckpt_every == 0:
                writing = f"checkpoint {ckpt_dir / str(lockstep(runner.iteration))}"
                ckpt.save(
                    lockstep(runner.iteration),
                    runner,
                    _ckpt_meta(runner, log),
                    run.light_checkpoints,
                )
                last_saved = lockstep(runner.iteration)
                if guard is not None:
                    guard.saved = last_saved
            fault_point(
                "pause-after-chunk", lockstep(runner.iteration), stop=lambda: stop.requested
            )
        bar.close()
        for tb in tbs:
            tb.close()
        tbs = []
        iteration = lockstep(runner.iteration)
        if iteration not in (0, last_saved):  # not saved at this iteration yet
            writing = f"checkpoint {ckpt_dir / str(iteration)}"
            ckpt.save(iteration, runner, _ckpt_meta(runner, log), run.light_checkpoints)
            if guard is not None:
                guard.saved = iteration
        if guard is not None:
            guard.disarm()
        saved = ckpt.latest_step()
        ckpt.close()
        ckpt = None
        if stop.requested:
            where = (
                f"checkpoint: {ckpt_dir / str(saved)}"
                if saved is not None
                else "no checkpoint was written"
            )
            print(
                f"train.py: stopped by {stop.name} at iteration {lockstep(runner.iteration)}; "
                f"{where}. Resume with:\n  {resume_command(run_dir, launch)}",
                file=sys.stderr,
            )
            return stop.exit_code
        stop.release()  # from here on (evaluation), a signal stops the process as usual
        writing = f"the run's outputs (actor.npz, learning_curve.png, summary.json) in {run_dir}"
        if k == 1:
            return finish(cfg, run, run_dir, trainer, runner, maps, compile_s=programs.seconds)
        summaries = {}
        for i, (seed, folder) in enumerate(zip(seeds, folders, strict=True)):
            print(f"train.py: seed {seed} ({folder})")
            mine = part(runner, i, k)
            finish(cfg.replace(seed=seed), run, folder, trainer, mine, maps, programs.seconds)
            summaries[str(seed)] = json.loads((folder / "summary.json").read_text())
        write_json_atomic(run_dir / "summary.json", {"seeds": summaries})
        print(f"run folder: {run_dir} (seeds {seeds})")
        return 0
    except (OSError, CheckpointError) as err:
        reason = disk_full_reason(err)
        if reason is None:
            raise
        kept = None
        for closing in (bar, *tbs, ckpt):
            try:
                if closing is ckpt and ckpt is not None and ckpt.latest_step() is not None:
                    kept = ckpt_dir / str(ckpt.latest_step())
                if closing is not None:
                    closing.close()
            except Exception:  # noqa: BLE001 - the disk is full; the message below matters
                pass
        message = disk_full_message(
            run_dir,
            writing,
            state_size(trainer, cfg),
            run.light_checkpoints,
            reason,
            kept,
            resume_command(run_dir, launch),
        )
        print(f"train.py: error: {message}", file=sys.stderr)
        return DISK_FULL


def _ckpt_meta(runner, log: MetricsLog) -> dict:
    return {
        "iteration": lockstep(runner.iteration),
        "env_steps": lockstep(runner.env_steps),
        "episodes": lockstep(runner.episodes),  # a seed batch's checkpointers write each seed's
        "metrics_rows": log.rows,
    }


def fewest_episodes(runner) -> int:
    """Episodes finished by the seed with the fewest (the run's only seed's, for one): an
    episode budget runs until every seed has reached it."""
    import numpy as np

    return int(np.min(np.asarray(runner.episodes)))


def map_schedule_summary(cfg: TrainConfig, episodes: int, env_steps: int) -> dict:
    """How the run's maps were drawn: the schedule, its block length and, for the `global` and
    `cycle` schedules, how many times the batch's count (episodes, or transitions with
    `map_switch_steps`) crossed a block (each crossing draws the map anew under `global`,
    possibly the same one, and takes the next under `cycle`)."""
    env = cfg.env
    if env.map_switch_steps:  # only with a batch schedule (EnvConfig checks)
        redraws = env_steps // env.map_switch_steps
        return {
            "schedule": env.map_schedule,
            "switch_steps": env.map_switch_steps,
            "redraws": redraws,
        }
    out = {"schedule": env.map_schedule, "switch_episodes": env.map_switch_episodes}
    if env.batch_schedule:
        out["redraws"] = episodes // env.map_switch_episodes
    return out


def finish(
    cfg: TrainConfig,
    run: RunConfig,
    run_dir: Path,
    trainer,
    runner,
    maps: list,
    compile_s: float | None = None,
) -> int:
    """Export the actor, draw the learning curve, evaluate on the training maps (a line per map
    as it starts and finishes), write summary.json (`compile_s`: the seconds this process spent
    compiling the training program)."""
    import jax

    from jaxnav.config import EVAL_ENV
    from jaxnav.distributed import to_local
    from jaxnav.evaluation import Evaluator
    from jaxnav.export import export_actor, param_checksum
    from jaxnav.viz import plot_learning_curve

    actor = to_local(runner.agent.actor_params)  # replicated over devices (and processes)
    export_actor(actor, cfg.agent, cfg.env, run_dir / "actor.npz")
    plot_learning_curve(run_dir / "metrics.csv", run_dir / "learning_curve.png")
    records = {}
    if run.eval_trials:
        policy = jax.jit(lambda obs: trainer.agent.policy(actor, obs))
        eval_cfg = dataclasses.replace(cfg.env, max_steps=EVAL_ENV.max_steps)
        evaluator = Evaluator(policy, maps, eval_cfg, run.eval_trials, seed=0)
        evaluator.stems = MapProgress(evaluator.stems, "final evaluation", run.eval_trials, _say)
        records = evaluator(None)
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
        "episodes_per_map": episodes_per_map(run_dir / "metrics.csv", trainer.env.bank.names),
        "map_schedule": map_schedule_summary(cfg, int(runner.episodes), int(runner.env_steps)),
        "compile_s": None if compile_s is None else round(compile_s, 2),
    }
    write_json_atomic(run_dir / "summary.json", summary)
    for stem, rec in records.items():
        lo, hi = rec["ci"]["0.95"]
        print(
            f"{stem}: success {rec['success_rate']:.1%} (95% CI {lo:.1%}-{hi:.1%}) over "
            f"{rec['trials']} trials; collisions {rec['collision_rate']:.1%}, timeouts "
            f"{rec['timeout_rate']:.1%}"
        )
    print(f"run folder: {run_dir}")
    return 0
