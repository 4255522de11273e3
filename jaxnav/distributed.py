"""Data-parallel training over devices and processes with JAX's own runtime (`jax.sharding`,
`jax.distributed`).

Design: the training program is written for the global batch of robots and stays one SPMD
program. A 1-D mesh with axis `"data"` spans every device of every process; the robot axis of
the env state, observations, episode counters and replay buffer is sharded along it, everything
else (agent parameters, optimiser state, PRNG key, counters) is replicated, and the learner's
sampled batch is sharded along the batch axis. XLA inserts the collectives (the gradient
all-reduce, the masked gather of sampled transitions, metric sums). Random numbers do not depend
on the sharding (`jax_threefry_partitionable`), so a run's global config fixes its result for any
device count up to float reduction order.

Multi-process: `initialize` starts `jax.distributed` (coordinator, process count and id from the
train.py flags or JAX_COORDINATOR_ADDRESS / JAX_NUM_PROCESSES / JAX_PROCESS_ID; CPU collectives
use gloo), after which `jax.devices()` lists every process's devices and each process steps the
robots of its own shards. `owns_folder` decides which process writes a possibly shared run folder;
`to_local` gives every process its own copy of replicated outputs (the trained parameters);
`RunCheckpointer` checkpoints a multi-process run (gathered, then written by process 0).

Failures of a multi-process run (`FailureGuard`): when a process dies (a collective fails, or
JAX's coordination service reports a task that stopped sending heartbeats or a lost leader) or a
collective hangs past `LaunchConfig.collective_timeout_s`, every other process prints one line
(the lost process if known, the last good checkpoint, the command that resumes every process)
and exits with LOST_PROCESS; the native runtime's messages and stack traces go to
RUN/process-I.log instead of the terminal.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import inspect
import json
import os
import re
import secrets
import shlex
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DATA_AXIS = "data"
"""Name of the mesh axis robots and sampled batches are split along."""

ENV_VARS = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
"""Environment variables read when the corresponding train.py flag is not given."""

LOST_PROCESS = 5
"""Exit status of a process whose multi-process run lost a process or timed out in a collective."""

HEARTBEAT_TIMEOUT_S = 60
"""Seconds without heartbeats after which JAX's coordination service declares a process dead
(JAX's default is 100): short enough that the others end within 90 s of a death that no
collective notices (a machine gone without closing its connections), long enough for a busy host."""

DEFAULT_COLLECTIVE_TIMEOUT_S = 600.0
"""`LaunchConfig.collective_timeout_s` when unset: see there."""


def initialize(
    coordinator: str | None = None, num_processes: int | None = None, process_id: int | None = None
) -> bool:
    """Start `jax.distributed` if a multi-process run is asked for; True when it was started.

    Unset arguments fall back to ENV_VARS; nothing is asked for (a single-process run) when
    all three are unset. Must run before JAX creates its backends (any array or device query).
    Raises ValueError for an incomplete or inconsistent request.
    """
    env = os.environ
    coordinator = coordinator or env.get("JAX_COORDINATOR_ADDRESS") or None
    try:
        if num_processes is None and env.get("JAX_NUM_PROCESSES"):
            num_processes = int(env["JAX_NUM_PROCESSES"])
        if process_id is None and env.get("JAX_PROCESS_ID"):
            process_id = int(env["JAX_PROCESS_ID"])
    except ValueError as err:
        raise ValueError(f"JAX_NUM_PROCESSES / JAX_PROCESS_ID must be integers: {err}") from err
    if coordinator is None and num_processes is None and process_id is None:
        return False
    if jax.distributed.is_initialized():
        return True
    if num_processes is not None and num_processes < 1:
        raise ValueError(f"--num-processes must be >= 1, got {num_processes}")
    if process_id is not None and not 0 <= process_id < (num_processes or process_id + 1):
        raise ValueError(
            f"--process-id must be in [0, --num-processes), got {process_id} of {num_processes}"
        )
    if coordinator is not None and ":" not in coordinator:
        raise ValueError(f"--coordinator must be HOST:PORT, got {coordinator!r}")
    if jax.config.jax_cpu_collectives_implementation in (None, "", "none"):
        # Cross-process collectives of the CPU backend (tests, CPU clusters) need gloo.
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    # Unset values are filled by JAX's cluster detection (SLURM, Open MPI, ...) or refused.
    extra = {}
    if "heartbeat_timeout_seconds" in inspect.signature(jax.distributed.initialize).parameters:
        extra["heartbeat_timeout_seconds"] = HEARTBEAT_TIMEOUT_S
    jax.distributed.initialize(coordinator, num_processes, process_id, **extra)
    return True


def is_multi_process() -> bool:
    """Whether this run has several processes (call after `initialize`)."""
    return jax.process_count() > 1


def data_mesh(devices=None) -> Mesh:
    """The 1-D mesh (axis DATA_AXIS) over `devices` (default: every device of every process)."""
    devices = jax.devices() if devices is None else list(devices)
    return Mesh(np.asarray(devices), (DATA_AXIS,))


def replicated(mesh: Mesh) -> NamedSharding:
    """Every device holds the whole array."""
    return NamedSharding(mesh, PartitionSpec())


def split_leading(mesh: Mesh) -> NamedSharding:
    """Axis 0 split over the mesh, the rest whole."""
    return NamedSharding(mesh, PartitionSpec(DATA_AXIS))


def check_divisible(num_envs: int, batch_size: int, num_devices: int) -> None:
    """ValueError unless robots and sampled batches split evenly over `num_devices`."""
    bad = [
        f"{name} ({value})"
        for name, value in (("num_envs", num_envs), ("batch_size", batch_size))
        if value % num_devices
    ]
    if bad:
        raise ValueError(
            f"{' and '.join(bad)} must be divisible by the number of devices ({num_devices}): "
            "robots and sampled batches are split evenly over the devices; change the value or "
            "the devices used (CUDA_VISIBLE_DEVICES, --num-processes)"
        )


def check_run(num_envs: int, batch_size: int) -> None:
    """ValueError unless a run fits the devices of all processes (call after `initialize`)."""
    check_divisible(num_envs, batch_size, jax.device_count())


def process_index() -> int:
    """This process's index (0 in a single-process run)."""
    return jax.process_index()


def describe(mesh: Mesh, num_envs: int) -> str:
    """One line on the devices a run uses, for its log."""
    devices = mesh.devices.size
    kinds = sorted({d.platform for d in mesh.devices.flat})
    procs = len({d.process_index for d in mesh.devices.flat})
    return (
        f"{devices} {'/'.join(kinds)} device{'s' * (devices != 1)} in {procs} "
        f"process{'es' * (procs != 1)} (this is process {jax.process_index()}), "
        f"{num_envs // devices} robots per device"
    )


def put_replicated(x: Any, mesh: Mesh) -> Any:
    """Host values (identical on every process) as arrays replicated over `mesh`."""
    sharding = replicated(mesh)

    def put(leaf):
        value = np.asarray(leaf)
        return jax.make_array_from_callback(value.shape, sharding, lambda index: value[index])

    return jax.tree_util.tree_map(put, x)


def to_local(tree: Any) -> Any:
    """The pytree with every array on one device of this process, for code that runs outside the
    mesh (export, evaluation): single-device arrays as they are, replicated ones as this
    process's first copy, sharded ones gathered (NumPy; collective across processes)."""

    def get(leaf):
        if not isinstance(leaf, jax.Array) or len(leaf.sharding.device_set) == 1:
            return leaf
        if leaf.is_fully_replicated:
            return leaf.addressable_data(0)
        if leaf.is_fully_addressable:
            return np.asarray(leaf)
        from jax.experimental import multihost_utils

        return np.asarray(multihost_utils.process_allgather(leaf, tiled=True))

    return jax.tree_util.tree_map(get, tree)


def owns_folder(run_dir: Path) -> bool:
    """Whether this process writes `run_dir` (which must exist): True unless a lower-numbered
    process sees the same folder (a shared file system), found by marker files. Every process
    must call it at the same point (it synchronises them)."""
    if jax.process_count() == 1:
        return True
    from jax.experimental import multihost_utils

    token = int(multihost_utils.broadcast_one_to_all(np.asarray(secrets.randbits(31), np.int32)))
    me = jax.process_index()
    marker = run_dir / f".jaxnav-process-{token}-{me}"
    marker.write_text(str(me))
    multihost_utils.sync_global_devices("jaxnav: run folder markers written")
    owner = min(int(p.name.rsplit("-", 1)[1]) for p in run_dir.glob(f".jaxnav-process-{token}-*"))
    multihost_utils.sync_global_devices("jaxnav: run folder markers read")
    marker.unlink(missing_ok=True)
    return owner == me


def stop_everywhere(stop: Any) -> bool:
    """Whether a stop was asked for in any process; `stop` has the `signum` (int or None) of a
    signal received here (train.py's StopSignal). In a multi-process run every process must
    call it at the same point: the processes agree (a tiny collective) so that all of them leave
    the training loop at the same chunk, and a process that received no signal takes over the
    other's `signum` (same exit status and message)."""
    if jax.process_count() == 1:
        return stop.signum is not None
    from jax.experimental import multihost_utils

    signums = multihost_utils.process_allgather(np.asarray(stop.signum or 0, np.int32))
    if stop.signum is None and signums.max() > 0:
        stop.signum = int(signums.max())
    return stop.signum is not None


def scratch_dir() -> Path:
    """A fresh temporary folder, removed when the process exits."""
    import atexit
    import shutil
    import tempfile

    path = Path(tempfile.mkdtemp(prefix=f"jaxnav-process{jax.process_index()}-"))
    atexit.register(shutil.rmtree, path, ignore_errors=True)
    return path


class RunCheckpointer:
    """The checkpointer of a multi-process run, with `jaxnav.checkpoint.Checkpointer`'s interface.

    Process 0 alone keeps the checkpoints, in its run folder (which is the shared one when the
    processes share a folder). Every process calls `save` at the same iteration (the training
    loop is in lockstep): the runner, whose robots and replay buffer are split over the
    processes, is gathered and process 0 writes it as a one-process checkpoint. `restore`
    (every process, on `--resume`) reads it on process 0, broadcasts it, and puts each
    process's shards back. The gathered runner is held in every process's host memory while it
    is saved or restored.
    """

    def __init__(self, directory: Path, keep: int):
        from jaxnav.checkpoint import Checkpointer

        self.directory = Path(directory)
        self.primary = jax.process_index() == 0
        self.inner = Checkpointer(directory, keep=keep, process=0) if self.primary else None
        self.skipped: list[str] = []
        latest = self.inner.latest_step() if self.primary else None
        self._latest = _broadcast_json(latest)  # collective: every process constructs one

    def all_steps(self) -> list[int]:
        """Process 0's steps (other processes: [])."""
        return self.inner.all_steps() if self.primary else []

    def latest_step(self) -> int | None:
        return self._latest

    def save(self, step: int, runner: Any, metadata: dict, light: bool = False) -> None:
        gathered = to_local(runner)  # collective: every process is here at this step
        if self.primary:
            self.inner.save(step, gathered, metadata, light)
        self._latest = step

    def restore(self, step: int | None = None, *, like: Any) -> tuple[Any, dict]:
        from jaxnav.checkpoint import CheckpointError, _put

        local_like = jax.tree_util.tree_map(lambda t: jax.ShapeDtypeStruct(t.shape, t.dtype), like)
        leaves, treedef = jax.tree_util.tree_flatten(local_like)
        arrays, metadata, error = [np.zeros(t.shape, t.dtype) for t in leaves], None, None
        if self.primary:
            try:
                restored, metadata = self.inner.restore(step, like=local_like)
                arrays = [np.asarray(x) for x in jax.tree_util.tree_leaves(restored)]
            except CheckpointError as err:
                error = str(err)
            self.skipped = self.inner.skipped
        error = _broadcast_json(error)
        if error is not None:
            raise CheckpointError(error if self.primary else f"process 0: {error}")
        metadata = _broadcast_json(metadata)
        arrays = [_broadcast_array(x) for x in arrays]
        shardings = [getattr(t, "sharding", None) for t in jax.tree_util.tree_leaves(like)]
        runner = [_put(x, sh) for x, sh in zip(arrays, shardings, strict=True)]
        return jax.tree_util.tree_unflatten(treedef, runner), metadata

    def close(self) -> None:
        if self.inner is not None:
            self.inner.close()


def _broadcast_array(x: np.ndarray) -> np.ndarray:
    """Process 0's array (every process passes one of the same shape and dtype), as raw bytes."""
    from jax.experimental import multihost_utils

    shape, dtype = np.shape(x), np.asarray(x).dtype
    flat = np.ascontiguousarray(x).reshape(-1)  # (ascontiguousarray makes a scalar 1-D)
    raw = multihost_utils.broadcast_one_to_all(flat.view(np.uint8))
    return np.asarray(raw).view(dtype).reshape(shape)


def _broadcast_json(value: Any) -> Any:
    """Process 0's JSON-able value, on every process (every process must call it)."""
    from jax.experimental import multihost_utils

    data = np.frombuffer(json.dumps(value).encode(), np.uint8) if jax.process_index() == 0 else None
    size = int(multihost_utils.broadcast_one_to_all(np.asarray(0 if data is None else data.size)))
    raw = _broadcast_array(data if data is not None else np.zeros(size, np.uint8))
    return json.loads(raw.tobytes().decode())


def _allgather_json(value: Any) -> list:
    """Every process's JSON-able value, in process order (every process must call it)."""
    from jax.experimental import multihost_utils

    data = np.frombuffer(json.dumps(value).encode(), np.uint8)
    sizes = np.asarray(multihost_utils.process_allgather(np.asarray(data.size, np.int32)))
    padded = np.zeros(int(sizes.max()), np.uint8)
    padded[: data.size] = data
    raw = np.asarray(multihost_utils.process_allgather(padded)).reshape(len(sizes), -1)
    return [json.loads(row[:n].tobytes().decode()) for row, n in zip(raw, sizes, strict=True)]


COLLECTIVE_FAILURE = re.compile(
    r"gloo|nccl|connection (reset|refused|closed)|socket closed|broken pipe|unavailable|"
    r"deadline_exceeded|coordination service|heartbeat",
    re.IGNORECASE,
)
"""What the text of an exception raised by a failed cross-process collective matches."""

_ABORT_HANDLER_TYPE = ctypes.CFUNCTYPE(None, ctypes.c_int)


class FailureGuard:
    """Ends this process cleanly when its multi-process run loses a process or hangs.

    Created by `jaxnav.run.loop.start` once the run folder exists (every process, at the same
    point: it gathers the processes' run folders). From then on:

    - file descriptor 2 (the native runtime's messages, C++ stack traces) goes to
      RUN/process-I.log, Python's `sys.stderr` to the original stderr;
    - a SIGABRT handler turns the coordination service's abort (a process stopped sending
      heartbeats, HEARTBEAT_TIMEOUT_S, or the leader, process 0, is gone) into `fail`;
    - `fail_on(err)` does the same for an exception of a failed collective (train's caller);
    - a watchdog thread calls `fail` when the deadline set by `arm` (every chunk of the
      training loop) passes before the next `arm` / `disarm`; `paused()` suspends it until
      the next `arm` (a chunk that compiles).

    `fail` prints one line to the original stderr: the lost process (if known), the last
    iteration done (`iteration`), the last good checkpoint (`saved`), this process's native
    log, and the command that resumes every process; then `os._exit(LOST_PROCESS)` (no atexit
    hooks: a shutdown barrier would wait for the lost process).
    """

    def __init__(self, run_dir: Path, launch: Any, timeout_s: float | None = None):
        self.me, self.count = jax.process_index(), jax.process_count()
        self.launch = launch
        self.timeout_s = float(
            timeout_s
            if timeout_s is not None
            else getattr(launch, "collective_timeout_s", None) or DEFAULT_COLLECTIVE_TIMEOUT_S
        )
        self.folders = [Path(f) for f in _allgather_json(str(Path(run_dir).absolute()))]
        self.log_path = Path(run_dir) / f"process-{self.me}.log"
        self.iteration: int | None = None
        self.saved: int | None = None
        self._lock = threading.Lock()
        self._deadline: float | None = None
        self._what = ""
        self._wake = threading.Event()
        self._stderr_fd = self._redirect_native_stderr()
        self._install_abort_handler()
        threading.Thread(target=self._watch, name="jaxnav-watchdog", daemon=True).start()

    # --- the native layer's stderr and abort ---------------------------------------------
    def _redirect_native_stderr(self) -> int:
        sys.stderr.flush()
        saved = os.dup(2)
        log = os.open(self.log_path, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        os.dup2(log, 2)
        os.close(log)
        sys.stderr = open(saved, "w", buffering=1, closefd=False)  # noqa: SIM115 - for the run
        return saved

    def _install_abort_handler(self) -> None:
        def on_abort(signum):
            self._on_abort()

        self._abort_handler = _ABORT_HANDLER_TYPE(on_abort)  # kept alive with the guard
        libc = ctypes.CDLL(None)
        libc.signal.restype = ctypes.c_void_p
        libc.signal.argtypes = [ctypes.c_int, ctypes.c_void_p]
        libc.signal(signal.SIGABRT, ctypes.cast(self._abort_handler, ctypes.c_void_p))

    def _on_abort(self) -> None:
        """SIGABRT (the coordination service's fatal error, or any native abort)."""
        time.sleep(0.2)  # let the native side finish writing its message to the log
        try:
            with self.log_path.open("rb") as f:
                f.seek(max(0, f.seek(0, os.SEEK_END) - 20000))
                tail = f.read().decode(errors="replace")
        except OSError:
            tail = ""
        if "distributed service detected fatal errors" not in tail and "PollForError" not in tail:
            self._print(
                f"train.py: error: the native runtime aborted this process (process {self.me}); "
                f"its message is in {self.log_path}"
            )
            os._exit(134)
        unhealthy = re.search(r"stopped sending heartbeats\):\s*([\d\s,]+)", tail)
        if unhealthy:
            lost = ", ".join(re.findall(r"\d+", unhealthy.group(1)))
            self.fail("it stopped sending heartbeats", lost=lost)
        if "leader task" in tail or "Socket closed" in tail:
            self.fail("the coordination service of process 0 is gone", lost="0")
        self.fail("the coordination service reported a failed process")

    # --- the watchdog ----------------------------------------------------------------
    def arm(self, what: str) -> None:
        """(Re)start the deadline: `fail` unless `arm` / `disarm` comes within the timeout."""
        self._what, self._deadline = what, time.monotonic() + self.timeout_s
        self._wake.set()

    def disarm(self) -> None:
        self._deadline = None

    @contextlib.contextmanager
    def paused(self):
        """No deadline inside nor after, until the next `arm`: the other processes may still be
        compiling when this one has finished, and this one waits for them in the chunk's
        collectives."""
        self._deadline = None
        yield

    def _watch(self) -> None:
        while True:
            deadline = self._deadline
            if deadline is None:
                self._wake.wait(1.0)
                self._wake.clear()
                continue
            if time.monotonic() >= deadline and self._deadline == deadline:
                self.fail(
                    f"{self._what} did not finish within the collective timeout of "
                    f"{self.timeout_s:g} s (--collective-timeout-s): a process is stopped or hung"
                )
            time.sleep(min(0.5, max(0.01, deadline - time.monotonic())))

    # --- failing ---------------------------------------------------------------------
    def is_collective_failure(self, err: BaseException) -> bool:
        """Whether `err` looks like the failure of a cross-process collective."""
        return bool(COLLECTIVE_FAILURE.search(f"{type(err).__name__}: {err}"))

    def fail_on(self, err: BaseException) -> None:
        """`fail` if `err` is a failed collective (else return)."""
        if not self.is_collective_failure(err):
            return
        text = " ".join(str(err).split())
        cause = re.sub(r"^.*\] ", "", text)[:160] or type(err).__name__
        self.fail(
            f"a collective failed: {cause}", lost=str(1 - self.me) if self.count == 2 else None
        )

    def resume_commands(self) -> str:
        """The commands that resume the run, one per process."""
        coordinator = self.launch.coordinator or os.environ.get("JAX_COORDINATOR_ADDRESS")
        if coordinator is None:
            from jax._src import distributed as jax_distributed

            coordinator = getattr(jax_distributed.global_state, "coordinator_address", None)
        parts = []
        for i in range(self.count):
            launch = dataclasses.replace(
                self.launch, coordinator=coordinator, num_processes=self.count, process_id=i
            )
            folder = str(self.folders[i]) if i < len(self.folders) else "RUN"
            cmd = shlex.join(["python", "train.py", "--resume", folder, *launch.flags()])
            parts.append(f"(process {i}) {cmd}")
        return "; ".join(parts)

    def fail(self, cause: str, lost: str | None = None) -> None:
        """Print the one line and end this process with LOST_PROCESS (does not return)."""
        with self._lock:
            who = f"process {lost}" if lost else "a peer process"
            at = f" after iteration {self.iteration}" if self.iteration is not None else ""
            where = (
                str(self.folders[0] / "checkpoints" / str(self.saved))
                if self.saved is not None
                else "none written (the run starts from the beginning)"
            )
            self._print(
                f"train.py: error: process {self.me} of {self.count} stops: lost {who} ({cause})"
                f"{at}; last good checkpoint: {where}; native log: {self.log_path}. Resume by "
                f"starting all {self.count} processes again: {self.resume_commands()}"
            )
            os._exit(LOST_PROCESS)

    def _print(self, line: str) -> None:
        with contextlib.suppress(Exception):
            sys.stdout.flush()
        os.write(self._stderr_fd, f"\n{line}\n".encode())
