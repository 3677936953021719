"""Compile a script's programs ahead of time in worker processes, into JAX's persistent cache.

Used by bench.py, env_solver_probe.py and rejax_compare.py (``--precompile N``): each worker
reruns the script with ``--compile-only --only I`` and prints one JSON line; the parent then
times the programs one at a time and loads them from the cache. Measured on a 16-core H100
host (docs/performance.md): XLA:GPU compiles are multi-threaded, so more than two or three
workers make every compile slower (14 made each 3-4x slower); keep N small.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import tempfile
import time

CACHE_ENV = {
    "JAX_COMPILATION_CACHE_DIR": "/tmp/expectjax-jax-cache",
    "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
    "XLA_PYTHON_CLIENT_PREALLOCATE": "false",
}


def wants_cache(argv) -> bool:
    return any(x.startswith("--precompile") or x == "--compile-only" for x in argv)


def enable_cache() -> None:
    """Sets the persistent-cache variables (before jax is imported; existing values win)."""
    for k, v in CACHE_ENV.items():
        os.environ.setdefault(k, v)


def drop_option(argv, name: str) -> list:
    """argv without ``name VALUE`` / ``name=VALUE``."""
    out, skip = [], False
    for x in argv:
        if skip:
            skip = False
        elif x == name:
            skip = True
        elif not x.startswith(name + "="):
            out.append(x)
    return out


def run_workers(script: str, argv, n_jobs: int, workers: int) -> tuple[list, float]:
    """Runs ``script *argv --compile-only --only i`` for i < n_jobs, ``workers`` at a time.
    Returns the JSON rows the workers printed (an error row for a worker that printed none)
    and the wall time. If this process is stopped (SIGTERM, e.g. by ``timeout``, or Ctrl-C),
    its workers are killed with it: left running, they would keep compiling and slow down
    whatever the device runs next."""
    argv = drop_option(argv, "--precompile")
    t0, todo, procs, rows = time.perf_counter(), list(range(n_jobs)), [], []

    def on_term(signum, frame):
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, on_term)
    try:
        while todo or procs:
            while todo and len(procs) < max(1, workers):
                cmd = [sys.executable, os.path.abspath(script), *argv, "--compile-only", "--only", str(todo.pop(0))]
                # output to files, not pipes: a worker's XLA warnings can outgrow a pipe's buffer,
                # and a worker blocked on a full pipe never exits
                out, err = tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")
                procs.append((subprocess.Popen(cmd, stdout=out, stderr=err, text=True), out, err))
            time.sleep(0.5)
            for job in [j for j in procs if j[0].poll() is not None]:
                procs.remove(job)
                pr, out, err = job
                out.seek(0), err.seek(0)
                lines = [ln for ln in out.read().splitlines() if ln.startswith("{")]
                rows += [json.loads(ln) for ln in lines] or [
                    {"kind": "compile", "error": f"worker exit {pr.returncode}: {err.read()[-300:]}"}]
                out.close(), err.close()
    finally:
        for pr, out, err in procs:
            pr.kill()
            pr.wait()
            out.close(), err.close()
        signal.signal(signal.SIGTERM, previous)
    return rows, round(time.perf_counter() - t0, 1)


def wait_for(path) -> None:
    """Blocks until ``path`` exists (a no-op for None): lets a shell script order GPU phases."""
    while path and not os.path.exists(path):
        time.sleep(1)
