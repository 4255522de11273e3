"""Crash-safe file replacement shared by the run folder, eval.py and the actor export."""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Any


def atomic_write(path: str | Path, write: Callable[[IO[Any]], None], binary: bool = False) -> Path:
    """Replace `path` with what `write(file)` writes, so a crash leaves the old or the new file.

    The content goes to a temporary file in the same folder (created if missing), is flushed and
    fsynced, made world-readable (0644) and renamed over `path`; on any error the temporary file
    is removed and the error re-raised. Text files are written with `newline=""` (no newline
    translation). Returns `path`.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"newline": ""})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(FileNotFoundError):
            os.unlink(tmp)
        raise
    return path


def write_text_atomic(path: str | Path, text: str) -> Path:
    """Replace `path` with `text` so that a crash leaves either the old or the new file."""
    return atomic_write(path, lambda f: f.write(text))


def write_json_atomic(path: str | Path, doc: Any) -> Path:
    """Write `doc` as indented JSON to `path` atomically."""
    import json

    return write_text_atomic(path, json.dumps(doc, indent=2) + "\n")
