"""Run checkpoints with orbax: save the whole `Runner`, keep the last k, resume exactly.

Layout: `directory/<step>/` is one orbax `CheckpointManager` step with three items:
`state` (a flat dict `{field: array}` of every Runner leaf, named by its path such as
`agent.actor_params.params.torso.hidden_0.kernel` or `replay.obs`), `metadata` (the caller's JSON
dict: iteration, env_steps, config digest, ...) and `manifest` (JSON: format, `light`, and per field
its shape, dtype and SHA-256, or `stored: false` for a field left out).

Atomicity: orbax writes a step into `<step>.orbax-checkpoint-tmp-*` and renames it into place when
finished, so a crash mid-write leaves the previous steps untouched (leftover tmp folders are never
listed and are removed when a Checkpointer opens the folder). Saves are synchronous.

Integrity: `restore` checks the saved shapes and dtypes against the template (a mismatch raises
CheckpointError naming the field, with no fallback: the template is wrong, not the file) and each
restored leaf against its SHA-256; a step that fails to read or verify is named in a warning and
the previous step is tried.

Light checkpoints (`save(..., light=True)`) leave the replay buffer out (manifest marks every
`replay.*` field `stored: false`, shapes still recorded); `restore` then gives a zeroed, empty
buffer (ptr = size = 0) of the template's shape, so a resumed run continues, but not exactly.
"""

from __future__ import annotations

import hashlib
import json
import logging
from pathlib import Path
from typing import Any, TypeVar

import jax
import jax.numpy as jnp
import numpy as np
import orbax.checkpoint as ocp

log = logging.getLogger(__name__)

T = TypeVar("T")

FORMAT = 1
"""Version of the manifest layout."""
BUFFER_FIELD = "replay"
"""Runner attribute that light checkpoints leave out."""


class CheckpointError(RuntimeError):
    """A checkpoint is missing, unreadable, corrupt or does not fit the template."""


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


class Checkpointer:
    """Saves and restores a run's `Runner` under `directory`, keeping the last `keep` steps."""

    def __init__(self, directory: str | Path, keep: int = 3):
        if not isinstance(keep, int) or keep < 1:
            raise ValueError(f"keep must be an int >= 1, got {keep!r}")
        self.directory = Path(directory).absolute()
        self.keep = keep
        options = ocp.CheckpointManagerOptions(
            max_to_keep=keep,
            create=True,
            cleanup_tmp_directories=True,
            enable_async_checkpointing=False,
        )
        self._manager = ocp.CheckpointManager(self.directory, options=options)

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
        earlier steps are untouched. `light=True` leaves the replay buffer out.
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
        manifest = {"format": FORMAT, "light": bool(light), "fields": fields}
        for old in self.all_steps():
            if old >= step:
                log.warning("replacing checkpoint %s (saving step %d)", self.path(old), step)
                self._manager.delete(old)
        args = ocp.args.Composite(
            state=ocp.args.StandardSave(state),
            metadata=ocp.args.JsonSave(metadata),
            manifest=ocp.args.JsonSave(manifest),
        )
        if not self._manager.save(step, args=args):
            raise CheckpointError(f"{self.path(step)}: orbax declined to save step {step}")
        self._manager.wait_until_finished()

    def restore(self, step: int | None = None, *, like: T) -> tuple[T, dict]:
        """(runner, metadata) of `step` (default: newest good one) onto the structure of `like`.

        `like` is a runner (or `jax.eval_shape` of `trainer.init`) of the same config; leaves
        come back on each template leaf's sharding. With `step=None`, an unreadable or corrupt
        newest step is skipped with a warning in favour of the one before.
        """
        steps = self.all_steps()
        if not steps:
            raise CheckpointError(f"{self.directory}: no checkpoints")
        if step is not None and step not in steps:
            raise CheckpointError(f"{self.path(step)}: no such checkpoint (have {steps})")
        candidates = [step] if step is not None else steps[::-1]
        problems = []
        for s in candidates:
            try:
                return self._restore_step(s, like)
            except _Corrupt as e:
                where, reason = e.args
                problems.append(f"{where}: {reason}")
                if step is None:
                    log.warning(
                        "checkpoint %s is unusable (%s); trying an earlier one", where, reason
                    )
        raise CheckpointError("no usable checkpoint: " + "; ".join(problems))

    def _restore_step(self, step: int, like: T) -> tuple[T, dict]:
        """Restore one step; raises _Corrupt when its files are unreadable or fail to verify."""
        where = self.path(step)
        try:
            manifest = self._manager.restore(
                step, args=ocp.args.Composite(manifest=ocp.args.JsonRestore())
            )["manifest"]
            fields = manifest["fields"]
            light = bool(manifest["light"])
        except Exception as e:  # orbax/tensorstore raise many kinds on damaged files
            raise _Corrupt(where, f"manifest unreadable: {e!r}") from e
        names, leaves, treedef = _fields(like)
        self._check_fits(where, fields, names, leaves)
        try:
            out = self._manager.restore(
                step,
                args=ocp.args.Composite(
                    state=ocp.args.StandardRestore(), metadata=ocp.args.JsonRestore()
                ),
            )
            state, metadata = out["state"], out["metadata"]
        except Exception as e:
            raise _Corrupt(where, f"data unreadable: {e!r}") from e
        restored = []
        for name, tmpl in zip(names, leaves, strict=True):
            info = fields[name]
            if not info["stored"]:
                restored.append(jnp.zeros(tmpl.shape, tmpl.dtype))
                continue
            x = np.asarray(state[name]) if name in state else None
            if x is None or x.shape != tmpl.shape or _digest(x) != info["sha256"]:
                raise _Corrupt(where, f"field {name!r} is missing or fails its checksum")
            sharding = getattr(tmpl, "sharding", None)
            restored.append(jax.device_put(x, sharding) if sharding else jnp.asarray(x))
        if light:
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
        """Finish pending work and release the manager."""
        self._manager.close()

    def __enter__(self) -> Checkpointer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class _Corrupt(Exception):
    """Internal: (path, reason) of a step whose files are damaged."""
