"""Atomic file writes: the whole file appears under its name, or nothing does.

Each writer writes a temporary file next to the target and renames it over the target
(``os.replace``, atomic on POSIX), so a reader or a killed process never sees half a file.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

__all__ = ["write_bytes_atomic", "write_text_atomic", "write_json_atomic", "json_default"]


def write_bytes_atomic(path, data: bytes) -> Path:
    """Writes ``data`` to ``path`` atomically (the parent folder is created if needed)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=path.name + ".", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise
    return path


def write_text_atomic(path, text: str) -> Path:
    return write_bytes_atomic(path, text.encode())


def json_default(x: Any):
    """numpy scalars and arrays as Python numbers and lists (``json.dumps(default=...)``)."""
    import numpy as np

    if isinstance(x, (np.floating, np.integer, np.bool_)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


def write_json_atomic(path, obj: Any) -> Path:
    """``obj`` as indented JSON (numpy values converted, NaN written as NaN) at ``path``."""
    return write_text_atomic(path, json.dumps(obj, indent=2, default=json_default))
