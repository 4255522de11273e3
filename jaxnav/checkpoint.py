"""Run checkpoints with orbax: save the whole `Runner`, keep the last k, resume exactly.

Layout: `directory/<step>/` is one orbax `CheckpointManager` step with three items:
`state` (a flat dict `{field: array}` of every Runner leaf, named by its path such as
`agent.actor_params.params.torso.hidden_0.kernel` or `replay.obs`), `metadata` (the caller's JSON
dict: iteration, env_steps, config digest, ...) and `manifest` (JSON: format, `light`, per field
its shape, dtype and SHA-256, or `stored: false` for a field left out, and the SHA-256 of the
metadata and of the manifest itself).

Atomicity: orbax writes a step into `<step>.orbax-checkpoint-tmp*` and renames it into place when
every item is on disk, so a crash mid-write leaves the previous steps untouched. Such a leftover
folder is never listed as a step; a Checkpointer removes it (with a warning naming it) when it
opens the folder. Saves are synchronous. A crash while keep-k deletes an old step can leave that
old step partly deleted; it then fails verification and is skipped like a corrupt one.

Integrity: `restore` checks the saved shapes and dtypes against the template (a mismatch raises
CheckpointError naming the field, with no fallback: the template is wrong, not the file), the
manifest and metadata against their own SHA-256 (format 2) and each restored leaf against its
SHA-256, so truncated or bit-flipped arrays, manifest or metadata are caught (damage elsewhere
either fails to read or changes nothing restored); a step that fails to read or verify is named in
a warning (and in `skipped`) and the previous step is tried. A step written by a newer manifest
format raises CheckpointError. `restore(prefix=...)` (readers) reads and verifies one part of the
runner only; `restore_actor` uses it to read a run's actor parameters alone (what eval.py
evaluates): orbax reads just those arrays, so neither the replay buffer nor the optimiser state
is read, and the template comes from the agent's `init` shapes, not from the training program.

Fault injection (for crash tests): the environment variable `JAXNAV_FAULT` holds comma-separated
`point:step` entries; at a named point of the run with that step, `fault_point` prints a line to
stderr, creates the file `$JAXNAV_FAULT_MARKER` (when set) and sleeps `$JAXNAV_FAULT_PAUSE_S`
seconds (default 300), so a test can kill the process at a known moment. Points:
`pause-in-checkpoint-write:<step>` (here: every item of the step is written to its tmp folder,
nothing is renamed into place yet) and `pause-after-chunk:<iteration>` (train.py: after the
chunk ending at that iteration is logged and, when due, checkpointed; a SIGINT/SIGTERM ends that
pause early). Unset, it costs nothing.

A full disk: a save that fails because the disk (or the process's file-size limit) ran out
removes that step's unfinished files, leaves the earlier steps as they were and raises
DiskFullError (a CheckpointError) naming the step and the reason.

Light checkpoints (`save(..., light=True)`) leave the replay buffer out (manifest marks every
`replay.*` field `stored: false`, shapes still recorded); `restore` then gives a zeroed, empty
buffer (ptr = size = 0) of the template's shape, so a resumed run continues, but not exactly.
"""

from __future__ import annotations

import dataclasses
import errno
import hashlib
import json
import logging
import os
import shutil
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

log = logging.getLogger(__name__)

T = TypeVar("T")

FORMAT = 2
"""Version of the manifest layout (1: no manifest/metadata digests; still read)."""
TMP_MARKER = ".orbax-checkpoint-tmp"
"""In the name of orbax's folder for a step being written."""
BUFFER_FIELD = "replay"
"""Runner attribute that light checkpoints leave out."""
ACTOR_FIELD = "agent.actor_params"
"""Field prefix of the actor's parameters in the `state` item (what `restore_actor` reads)."""


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable, corrupt or does not fit the template."""


class DiskFullError(CheckpointError):
    """A checkpoint could not be written: the disk or the file-size limit ran out. The step's
    unfinished files are removed; earlier steps are untouched."""

    def __init__(self, path: Path, reason: str):
        super().__init__(
            f"{path}: out of disk space ({reason}); its unfinished files are removed, the "
            "earlier checkpoints are kept"
        )
        self.path = path
        """The step that could not be written."""
        self.reason = reason
        """The system's words for it (`No space left on device`, `File too large`, ...)."""


DISK_FULL_ERRNOS = (errno.ENOSPC, errno.EFBIG, errno.EDQUOT)
"""errno values of a write that ran out of room: no space left, past the file-size limit
(RLIMIT_FSIZE), over the disk quota."""


def disk_full_reason(exc: BaseException | None) -> str | None:
    """The system's words (`No space left on device`, ...) when `exc`, or an exception it was
    raised from, is a write that ran out of room (`DISK_FULL_ERRNOS`; an OSError, or the text of
    an orbax/tensorstore error carrying the code); None otherwise."""
    seen = set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        if isinstance(exc, OSError) and exc.errno in DISK_FULL_ERRNOS:
            return os.strerror(exc.errno)
        text = str(exc)
        for code in DISK_FULL_ERRNOS:
            if f"os_error_code='{code}'" in text or os.strerror(code) in text:
                return os.strerror(code)
        exc = exc.__cause__ or exc.__context__
    return None


def _name(path: tuple) -> str:
    """Dotted field name of a key path: `agent.actor_opt_state.0.mu.params.torso...`."""
    parts = []
    for k in path:
        for attr in ("name", "key", "idx"):
            if hasattr(k, attr):
                parts.append(str(getattr(k, attr)))
                break
        else:
            parts.append(str(k))
    return ".".join(parts)


def _fields(tree: Any) -> tuple[list[str], list[Any], Any]:
    """Field names, leaves and treedef of a pytree."""
    pairs, treedef = jax.tree_util.tree_flatten_with_path(tree)
    return [_name(p) for p, _ in pairs], [x for _, x in pairs], treedef


def _is_buffer(name: str) -> bool:
    """Whether a field belongs to the replay buffer."""
    return name == BUFFER_FIELD or name.startswith(BUFFER_FIELD + ".")


def _digest(x: np.ndarray) -> str:
    """SHA-256 hex of an array's C-order bytes."""
    return hashlib.sha256(np.ascontiguousarray(x).tobytes()).hexdigest()


def _json_digest(doc: Any) -> str:
    """SHA-256 hex of a JSON document in canonical form (sorted keys, no spaces)."""
    text = json.dumps(doc, sort_keys=True, separators=(",", ":"), allow_nan=True)
    return hashlib.sha256(text.encode()).hexdigest()


FAULT_ENV = "JAXNAV_FAULT"
"""Environment variable arming fault points (`point:step[,point:step...]`); see the module doc."""


def fault_armed(point: str, step: int) -> bool:
    """Whether `$JAXNAV_FAULT` names `point` at `step`."""
    spec = os.environ.get(FAULT_ENV, "")
    return f"{point}:{int(step)}" in {e.strip() for e in spec.split(",")}


def fault_point(point: str, step: int, stop: Callable[[], bool] | None = None) -> None:
    """Pause here when `$JAXNAV_FAULT` names `point` at `step` (a hook for crash tests).

    Prints a line to stderr, creates `$JAXNAV_FAULT_MARKER` if set, then sleeps
    `$JAXNAV_FAULT_PAUSE_S` seconds (default 300) or until `stop()` is true.
    """
    if not fault_armed(point, step):
        return
    seconds = float(os.environ.get("JAXNAV_FAULT_PAUSE_S", "300"))
    print(
        f"jaxnav: fault point {point}:{step}: pausing {seconds:g} s (pid {os.getpid()})",
        file=sys.stderr,
        flush=True,
    )
    marker = os.environ.get("JAXNAV_FAULT_MARKER")
    if marker:
        Path(marker).write_text(f"{point}:{step} {os.getpid()}\n")
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline and not (stop is not None and stop()):
        time.sleep(0.05)


class _PauseFuture:
    """A commit future that pauses at the fault point when orbax waits for it."""

    def __init__(self, step: int):
        self.step = step

    def result(self, timeout: float | None = None) -> None:
        fault_point("pause-in-checkpoint-write", self.step)


class _PauseHandler(ocp.AsyncCheckpointHandler):
    """Handler of the item a save gets only while `pause-in-checkpoint-write` is armed for it.

    Orbax waits for the items' commit futures in order, so with this item last the pause comes
    after every other item is written into the tmp folder and before the step is renamed into
    place. It writes nothing itself.
    """

    async def async_save(self, directory, args: _PauseSave):
        return [_PauseFuture(args.step)]

    def save(self, directory, args: _PauseSave) -> None:
        _PauseFuture(args.step).result()

    def restore(self, directory, args: Any = None) -> None:
        return None


@ocp.args.register_with_handler(_PauseHandler, for_save=True)
@dataclasses.dataclass
class _PauseSave(ocp.args.CheckpointArgs):
    step: int = 0


@ocp.args.register_with_handler(_PauseHandler, for_restore=True)
@dataclasses.dataclass
class _PauseRestore(ocp.args.CheckpointArgs):
    pass


class Checkpointer:
    """Saves and restores a run's `Runner` under `directory`, keeping the last `keep` steps."""

    def __init__(
        self,
        directory: str | Path,
        keep: int = 3,
        read_only: bool = False,
        process: int | None = None,
    ):
        """`read_only=True` (readers such as eval.py) creates and removes nothing, so a run
        that is still writing its checkpoints is left alone. `process`: in a multi-process run,
        this process's index: the checkpointer then works in this process alone (orbax
        synchronises no other process; `jaxnav.distributed.RunCheckpointer` gathers the
        runner first)."""
        if not isinstance(keep, int) or keep < 1:
            raise ValueError(f"keep must be an int >= 1, got {keep!r}")
        self.directory = Path(directory).absolute()
        self.keep = keep
        self.read_only = read_only
        self._partial: ocp.CheckpointManager | None = None
        self.skipped: list[str] = []
        """`path: reason` of each step the last `restore` passed over as unusable."""
        self.restored_step: int | None = None
        """The step the last successful `restore` read (None before one)."""
        self._failed: list[int] = []
        """Steps whose save ran out of disk space (their tmp folders are removed)."""
        if not read_only:
            self._remove_unfinished_writes()
        options = ocp.CheckpointManagerOptions(
            max_to_keep=keep,
            create=not read_only,
            cleanup_tmp_directories=not read_only,
            read_only=read_only,
            enable_async_checkpointing=False,
        )
        handlers = None
        if process is not None:  # this process alone, as its own primary host, for every item
            alone = ocp.options.MultiprocessingOptions(
                primary_host=process,
                active_processes={process},
                barrier_sync_key_prefix=f"jaxnav-process{process}",
            )
            options = dataclasses.replace(options, multiprocessing_options=alone)
            handlers = dict(
                state=ocp.StandardCheckpointHandler(multiprocessing_options=alone),
                metadata=ocp.JsonCheckpointHandler(multiprocessing_options=alone),
                manifest=ocp.JsonCheckpointHandler(multiprocessing_options=alone),
                fault_pause=_PauseHandler(),
            )
        self._manager = ocp.CheckpointManager(
            self.directory, options=options, item_handlers=handlers
        )

    def _partial_reader(self) -> ocp.CheckpointManager:
        """The read-only manager used by `restore(prefix=...)` (made on first use)."""
        if self._partial is None:
            options = ocp.CheckpointManagerOptions(
                create=False, cleanup_tmp_directories=False, read_only=True
            )
            self._partial = ocp.CheckpointManager(self.directory, options=options)
        return self._partial

    def _remove_unfinished_writes(self) -> None:
        """Delete the tmp folders of writes a crash interrupted (they are never steps)."""
        if not self.directory.is_dir():
            return
        for leftover in sorted(self.directory.glob(f"*{TMP_MARKER}*")):
            log.warning(
                "removing %s: an unfinished checkpoint write (the process stopped mid-save)",
                leftover,
            )
            shutil.rmtree(leftover, ignore_errors=True)

    def _remove_failed_writes(self) -> None:
        """Delete the tmp folders of the saves that ran out of disk space."""
        for step in self._failed:
            for unfinished in self.directory.glob(f"{step}{TMP_MARKER}*"):
                shutil.rmtree(unfinished, ignore_errors=True)

    def path(self, step: int) -> Path:
        """Folder of one step."""
        return self.directory / str(step)

    def all_steps(self) -> list[int]:
        """Finished steps, oldest first."""
        return sorted(self._manager.all_steps())

    def latest_step(self) -> int | None:
        """Newest finished step (None when there is none)."""
        steps = self.all_steps()
        return steps[-1] if steps else None

    def save(self, step: int, runner: Any, metadata: dict, light: bool = False) -> None:
        """Write `runner` and JSON `metadata` as `step` and wait until it is on disk.

        Steps >= `step` already there (a resumed run rewriting its own future) are deleted first;
        earlier steps are untouched. `light=True` leaves the replay buffer out. DiskFullError
        when the disk or the file-size limit runs out (the step's unfinished files are removed).
        """
        try:
            metadata = json.loads(json.dumps(metadata))
        except (TypeError, ValueError) as e:
            raise CheckpointError(f"{self.path(step)}: metadata is not JSON-able: {e}") from e
        names, leaves, _ = _fields(runner)
        arrays = [np.asarray(x) for x in jax.device_get(leaves)]
        state, fields = {}, {}
        for name, x in zip(names, arrays, strict=True):
            stored = not (light and _is_buffer(name))
            fields[name] = {"shape": list(x.shape), "dtype": str(x.dtype), "stored": stored}
            if stored:
                state[name] = x
                fields[name]["sha256"] = _digest(x)
        manifest = {
            "format": FORMAT,
            "light": bool(light),
            "fields": fields,
            "metadata_sha256": _json_digest(metadata),
        }
        manifest["manifest_sha256"] = _json_digest(manifest)
        for old in self.all_steps():
            if old >= step:
                log.warning("replacing checkpoint %s (saving step %d)", self.path(old), step)
                self._manager.delete(old)
        items = dict(
            state=ocp.args.StandardSave(state),
            metadata=ocp.args.JsonSave(metadata),
            manifest=ocp.args.JsonSave(manifest),
        )
        if fault_armed("pause-in-checkpoint-write", step):
            items["fault_pause"] = _PauseSave(step)  # last: see _PauseHandler
        args = ocp.args.Composite(**items)
        try:
            saved = self._manager.save(step, args=args)
            if saved:
                self._manager.wait_until_finished()
        except Exception as e:  # orbax/tensorstore raise many kinds for a failed write
            reason = disk_full_reason(e)
            if reason is None:
                raise
            try:  # let orbax's writer threads end before the step's files are removed
                self._manager.wait_until_finished()
            except Exception:  # noqa: BLE001 - they fail the same way
                pass
            self._failed.append(step)
            self._remove_failed_writes()  # give the space back
            raise DiskFullError(self.path(step), reason) from e
        if not saved:
            raise CheckpointError(f"{self.path(step)}: orbax declined to save step {step}")

    def restore(
        self, step: int | None = None, *, like: T, prefix: str | None = None
    ) -> tuple[T, dict]:
        """(runner, metadata) of `step` (default: newest good one) onto the structure of `like`.

        `like` is a runner (or `jax.eval_shape` of `trainer.init`) of the same config; leaves
        come back on each template leaf's sharding. With `step=None`, an unreadable or corrupt
        newest step is skipped with a warning in favour of the one before.

        `prefix` (read-only checkpointers only) restores one part of the runner: `like` is then
        that part's template, e.g. `runner.agent.actor_params` with `prefix=
        "agent.actor_params"`, and only its arrays are read and verified (an evaluation needs
        the actor, not the replay buffer).
        """
        if prefix is not None and not self.read_only:
            raise ValueError("restore(prefix=...) is for read-only checkpointers")
        steps = self.all_steps()
        if not steps:
            raise CheckpointError(f"{self.directory}: no checkpoints")
        if step is not None and step not in steps:
            raise CheckpointError(f"{self.path(step)}: no such checkpoint (have {steps})")
        candidates = [step] if step is not None else steps[::-1]
        problems = []
        self.skipped = []
        for s in candidates:
            try:
                out = self._restore_step(s, like, prefix)
            except _Corrupt as e:
                where, reason = e.args
                problems.append(f"{where}: {reason}")
                self.skipped.append(problems[-1])
                if step is None:
                    log.warning(
                        "checkpoint %s is unusable (%s); trying an earlier one", where, reason
                    )
                continue
            self.restored_step = s
            return out
        raise CheckpointError("no usable checkpoint: " + "; ".join(problems))

    def _restore_step(self, step: int, like: T, prefix: str | None = None) -> tuple[T, dict]:
        """Restore one step (the fields under `prefix`, or all); raises _Corrupt when its files
        are unreadable or fail to verify."""
        where = self.path(step)
        try:
            manifest = self._manager.restore(
                step, args=ocp.args.Composite(manifest=ocp.args.JsonRestore())
            )["manifest"]
            fields = manifest["fields"]
            light = bool(manifest["light"])
            version = int(manifest.get("format", 1))
        except Exception as e:  # orbax/tensorstore raise many kinds on damaged files
            raise _Corrupt(where, f"manifest unreadable: {e!r}") from e
        if version >= 2:
            claimed = manifest.get("manifest_sha256")
            body = {k: v for k, v in manifest.items() if k != "manifest_sha256"}
            if claimed != _json_digest(body):
                raise _Corrupt(where, "manifest fails its checksum")
        if version > FORMAT:
            raise CheckpointError(
                f"{where} has manifest format {version}, newer than this jaxnav reads "
                f"({FORMAT}); resume it with the jaxnav version that wrote it"
            )
        names, leaves, treedef = _fields(like)
        if prefix is None:
            state_args = ocp.args.StandardRestore()
        else:
            names = [f"{prefix}.{n}" for n in names]
            fields = {n: f for n, f in fields.items() if n.startswith(prefix + ".")}
            wanted = {  # orbax reads just these arrays
                n: jax.ShapeDtypeStruct(tuple(fields[n]["shape"]), np.dtype(fields[n]["dtype"]))
                for n in names
                if n in fields and fields[n]["stored"]
            }
            state_args = ocp.args.PyTreeRestore(item=wanted, partial_restore=True)
        self._check_fits(where, fields, names, leaves)
        try:
            # A manager keeps the handler type of the first restore of each item, so partial
            # (PyTree) restores go through a second, read-only manager of the same folder.
            manager = self._manager if prefix is None else self._partial_reader()
            out = manager.restore(
                step,
                args=ocp.args.Composite(state=state_args, metadata=ocp.args.JsonRestore()),
            )
            state, metadata = out["state"], out["metadata"]
        except Exception as e:
            raise _Corrupt(where, f"data unreadable: {e!r}") from e
        if version >= 2 and _json_digest(metadata) != manifest.get("metadata_sha256"):
            raise _Corrupt(where, "metadata fails its checksum")
        restored = []
        for name, tmpl in zip(names, leaves, strict=True):
            info = fields[name]
            if not info["stored"]:
                restored.append(jnp.zeros(tmpl.shape, tmpl.dtype))
                continue
            x = np.asarray(state[name]) if name in state else None
            if x is None or x.shape != tmpl.shape or _digest(x) != info["sha256"]:
                raise _Corrupt(where, f"field {name!r} is missing or fails its checksum")
            restored.append(_put(x, getattr(tmpl, "sharding", None)))
        if light and (prefix is None or _is_buffer(prefix)):
            log.warning(
                "%s is a light checkpoint: the replay buffer restarts empty, so the resumed run "
                "will not match an uninterrupted one",
                where,
            )
        return jax.tree_util.tree_unflatten(treedef, restored), metadata

    @staticmethod
    def _check_fits(where: Path, fields: dict, names: list[str], leaves: list[Any]) -> None:
        """Raise CheckpointError unless the saved names, shapes and dtypes match the template's."""
        problems = [
            f"field {n!r} is in the template but not the checkpoint"
            for n in names
            if n not in fields
        ]
        problems += [
            f"field {n!r} is in the checkpoint but not the template"
            for n in fields
            if n not in names
        ]
        for name, tmpl in zip(names, leaves, strict=True):
            info = fields.get(name)
            want = (list(tmpl.shape), str(np.dtype(tmpl.dtype)))
            if info is not None and (info["shape"], info["dtype"]) != want:
                problems.append(
                    f"field {name!r}: checkpoint has {info['dtype']}{info['shape']}, "
                    f"template has {want[1]}{want[0]}"
                )
        if problems:
            raise CheckpointError(
                f"{where} does not fit the run (different config?): " + "; ".join(problems)
            )

    def close(self) -> None:
        """Finish pending work and release the managers."""
        try:
            self._manager.close()
            if self._partial is not None:
                self._partial.close()
        finally:
            self._remove_failed_writes()  # a writer thread may have outlived the failed save

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclasses.dataclass(frozen=True)
class RestoredActor:
    """What `restore_actor` read: the actor's parameters and where they came from."""

    params: Any
    """The actor's flax variables, on the structure of the template."""
    metadata: dict
    """The step's JSON metadata (iteration, env_steps, ...)."""
    step: int
    """The step read."""
    skipped: list[str]
    """`path: reason` of each newer step passed over as unusable (only without `step`)."""


def restore_actor(directory: str | Path, step: int | None, like: T) -> RestoredActor:
    """The actor parameters of checkpoint `step` (None: the newest usable one) under
    `directory`, read-only, with nothing else of the runner read or verified.

    `like` is the actor's template, e.g. `jax.eval_shape` of the agent's `init` for the run's
    configs, `.actor_params`; only the `agent.actor_params.*` arrays of the step are read
    (orbax's partial restore), checked against the template's shapes and dtypes and against
    their recorded SHA-256. The replay buffer and the optimiser state stay on disk, so the
    cost does not grow with the buffer. CheckpointError names the folder or step when there
    is no such step, the files do not fit the template, or no step is usable.
    """
    directory = Path(directory)
    if not directory.is_dir():
        raise CheckpointError(f"{directory.absolute()}: no such checkpoint folder")
    with Checkpointer(directory, read_only=True) as ckpt:
        params, metadata = ckpt.restore(step, like=like, prefix=ACTOR_FIELD)
        return RestoredActor(params, metadata, int(ckpt.restored_step), list(ckpt.skipped))


def _put(x: np.ndarray, sharding: Any) -> jax.Array:
    """The whole array `x` (the same on every process) on `sharding`; a sharding that spans
    several processes gets each process's own shards."""
    if sharding is None:
        return jnp.asarray(x)
    if sharding.is_fully_addressable:
        return jax.device_put(x, sharding)
    return jax.make_array_from_callback(x.shape, sharding, lambda index: x[index])


class _Corrupt(Exception):
    """Internal: (path, reason) of a step whose files are damaged."""
