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
"""

from __future__ import annotations

import json
import os
import secrets
from pathlib import Path
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

DATA_AXIS = "data"
"""Name of the mesh axis robots and sampled batches are split along."""

ENV_VARS = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
"""Environment variables read when the corresponding train.py flag is not given."""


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
    jax.distributed.initialize(coordinator, num_processes, process_id)
    return True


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
