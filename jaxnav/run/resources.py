"""Will the run fit? Host memory, device memory and the run folder's disk, from the shapes of the
run's state alone (nothing is allocated)."""

from __future__ import annotations

import dataclasses
import math
import os
import sys
from pathlib import Path

import numpy as np

from jaxnav.config import RunConfig, TrainConfig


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


@dataclasses.dataclass(frozen=True)
class StateSize:
    """Bytes of a run's state, from its shapes alone (nothing is allocated)."""

    total: int
    """The whole runner (what a full checkpoint stores, before compression)."""
    buffer: int
    """The replay buffer alone."""
    what: str
    """The sizes in words, for messages."""

    @property
    def other(self) -> int:
        """Robots and learner: everything but the replay buffer (a light checkpoint)."""
        return max(self.total - self.buffer, 0)

    def checkpoint(self, light: bool) -> int:
        """Bytes one checkpoint can take on disk at most (orbax compresses; this is the
        uncompressed size), light or full."""
        return self.other if light else self.total


def state_size(trainer, cfg: TrainConfig) -> StateSize:
    """The size of `trainer`'s state for `cfg`, from `jax.eval_shape` of its init."""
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
    return StateSize(total, buffer_bytes, what)


def free_disk(path: Path) -> int | None:
    """Bytes free on the disk holding `path` (None when it cannot be asked)."""
    import shutil

    try:
        return shutil.disk_usage(path).free
    except OSError:
        return None


def disk_full_message(
    run_dir: Path,
    writing: str,
    size: StateSize,
    light: bool,
    reason: str,
    kept: Path | None,
    resume: str,
) -> str:
    """The error of a run that ran out of disk space while `writing` (a file or checkpoint):
    the folder, the bytes one checkpoint needs (`size`, `light`), the bytes free, the checkpoint
    `kept` (None: none yet) and `resume`, the command that continues the run once there is
    room."""
    need = size.checkpoint(light)
    free = free_disk(run_dir)
    room = f"{_gb(free)} is free there now" if free is not None else "the free space is unknown"
    last = (
        f"the last finished checkpoint, {kept}, is kept"
        if kept is not None
        else "no checkpoint was finished yet"
    )
    return (
        f"out of disk space in {run_dir} while writing {writing} ({reason}): the run needs room "
        f"for one more checkpoint of up to {_gb(need)} ({need:,} bytes: "
        f"{'robots and learner; light checkpoints leave the buffer out' if light else size.what}"
        f"), and {room}; {last}. Free space and resume with:\n  {resume}"
    )


def check_resources(trainer, cfg: TrainConfig, run: RunConfig, run_dir: Path) -> str | None:
    """Why the run cannot fit this machine's memory or the run folder's disk (None if it fits),
    from the shapes of its state alone (nothing is allocated); warns when the disk is tight."""
    import jax

    from jaxnav.replay import bytes_per_transition

    size = state_size(trainer, cfg)
    total, other, what = size.total, size.other, size.what
    per_transition = bytes_per_transition(trainer.env.obs_dim)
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
    ckpt_bytes = size.checkpoint(run.light_checkpoints)
    free = free_disk(run_dir)
    if free is None:
        return None
    advice = "free space, pass --light-checkpoints (no replay buffer) or a smaller --buffer-size"
    if ckpt_bytes > free:
        return (
            f"not enough disk space in {run_dir}: one checkpoint can take up to {_gb(ckpt_bytes)} "
            f"but {_gb(free)} is free; {advice}"
        )
    if ckpt_bytes * (run.keep_checkpoints + 1) > free:
        print(
            f"train.py: warning: {_gb(free)} free in {run_dir}; {run.keep_checkpoints} kept "
            f"checkpoints plus the one being written can take up to "
            f"{_gb(ckpt_bytes * (run.keep_checkpoints + 1))}; {advice}",
            file=sys.stderr,
        )
    return None
