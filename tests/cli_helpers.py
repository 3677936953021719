"""Shared by the tests that run ``python -m expectjax.run`` (or another module) in a subprocess."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
FAULT_RUN = ROOT / "tests" / "fault_run.py"  # expectjax.run with a SIGKILL or a stop request injected


def cli_env(extra: dict | None = None, unset: tuple[str, ...] = ()) -> dict:
    """This process's environment, the repository first on PYTHONPATH (kept: the GPU machine's
    packages live there), then ``extra``; the variables named in ``unset`` left out."""
    path = os.pathsep.join([str(ROOT)] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []))
    env = {**os.environ, "PYTHONPATH": path, **(extra or {})}
    return {k: v for k, v in env.items() if k not in unset}


def fault_command(args, kill_after: int = 0, stop_after: int = 0) -> list[str]:
    """The command line of ``expectjax.run ARGS`` with a SIGKILL after ``kill_after`` chunks or a
    SIGTERM's stop request after ``stop_after`` chunks (0: none), through tests/fault_run.py."""
    flags = [*(["--kill-after", str(kill_after)] if kill_after else []),
             *(["--stop-after", str(stop_after)] if stop_after else [])]
    return [sys.executable, str(FAULT_RUN), *flags, *args]


def cli(args, extra: dict | None = None, timeout: float = 600, module: str = "expectjax.run",
        unset: tuple[str, ...] = (), kill_after: int = 0, stop_after: int = 0) -> subprocess.CompletedProcess:
    """``python -m MODULE ARGS`` from the repository root, its output captured. ``kill_after`` /
    ``stop_after`` (``expectjax.run`` only): a SIGKILL / a SIGTERM's stop request after that many
    chunks, injected by tests/fault_run.py."""
    if kill_after or stop_after:
        assert module == "expectjax.run", module
        cmd = fault_command(args, kill_after=kill_after, stop_after=stop_after)
    else:
        cmd = [sys.executable, "-m", module, *args]
    return subprocess.run(cmd, cwd=ROOT, env=cli_env(extra, unset), capture_output=True, text=True, timeout=timeout)


def param_bytes(folder) -> dict[str, bytes]:
    """A run folder's parameter files (``params/run*.msgpack``), name -> bytes."""
    return {p.name: p.read_bytes() for p in sorted((Path(folder) / "params").iterdir())}
