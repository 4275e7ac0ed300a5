"""Atomic files: write to a temporary file in the same folder, fsync, then ``os.replace``.

A reader therefore sees the previous complete file or the new complete file, never a
partial one, even when the writer is killed with SIGKILL.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def _atomic(path: Path, write) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    umask = os.umask(0)
    os.umask(umask)
    try:
        # mkstemp makes the file private (0600); results are for sharing like any other file
        os.fchmod(fd, 0o666 & ~umask)
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_text(path: Path, text: str) -> Path:
    """Atomically write a text file."""
    return _atomic(path, lambda f: f.write(text.encode()))


def write_json(path: Path, data: Any) -> Path:
    """Atomically write JSON (refusing NaN and Inf, which are not JSON)."""
    return write_text(path, json.dumps(data, indent=2, allow_nan=False) + "\n")


def write_npz(path: Path, **arrays: np.ndarray) -> Path:
    """Atomically write an ``.npz`` archive."""
    return _atomic(path, lambda f: np.savez(f, **arrays))


def read_npz(path: Path) -> dict[str, np.ndarray]:
    """Read a complete ``.npz`` archive into memory."""
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}
