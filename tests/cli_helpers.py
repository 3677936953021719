"""Shared by the tests that run ``python -m expectjax.run`` (or another module) in a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def cli_env(extra: dict | None = None, unset: tuple[str, ...] = ()) -> dict:
    """This process's environment, the repository first on PYTHONPATH (kept: the GPU machine's
    packages live there), then ``extra``; the variables named in ``unset`` left out."""
    path = os.pathsep.join([str(ROOT)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []))
    env = {**os.environ, "PYTHONPATH": path, **(extra or {})}
    return {k: v for k, v in env.items() if k not in unset}


def cli(args, extra: dict | None = None, timeout: float = 600, module: str = "expectjax.run",
        unset: tuple[str, ...] = ()) -> subprocess.CompletedProcess:
    """``python -m MODULE ARGS`` from the repository root, its output captured."""
    return subprocess.run([sys.executable, "-m", module, *args], cwd=ROOT, env=cli_env(extra, unset),
                          capture_output=True, text=True, timeout=timeout)


def param_bytes(folder) -> dict[str, bytes]:
    """A run folder's parameter files (``params/run*.msgpack``), name -> bytes."""
    return {p.name: p.read_bytes() for p in sorted((Path(folder) / "params").iterdir())}
