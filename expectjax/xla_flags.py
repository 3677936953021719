"""The one XLA flag expectjax sets, at import, before jax starts a backend.

XLA:CPU can deadlock on batched Cholesky factorisations and triangular solves. jaxlib runs a
batched LAPACK call (``cho_factor`` / ``cho_solve`` under ``vmap``: MJX's mass-matrix factor
and its Newton solver step) as tasks on the intra-op thread pool and waits for them on a
thread of that same pool. When the thunk scheduler runs two such calls at once and they hold
every thread of the pool (both of a 2-core machine's), no thread is left to run their tasks,
and the program waits forever at 0% CPU. Measured on the 2-core CPU with jax 0.10.2: a scan of
two independent batched ``cho_factor`` + ``solve_triangular`` at batch 128 or more hangs
every time; MJX HumanoidStandup (nv = 23) hangs at 400 envs and runs at 128. Turning the
concurrency-optimised scheduler off (``--xla_cpu_enable_concurrency_optimized_scheduler=false``)
removes the hang in both (HumanoidStandup at 400 envs: ~4 s per batched step on the CPU)
without changing what is computed. ``tests/test_xla_flags.py`` runs the small reproducer.

Only added when XLA_FLAGS does not mention the flag already (set it to ``=true`` to keep the
default), when the installed jaxlib knows it (an unknown flag in XLA_FLAGS aborts XLA), and
when no jax backend has started yet (otherwise a warning says so). ``EXPECTJAX_NO_XLA_FLAGS=1``
turns this off. The flag concerns XLA:CPU only; GPU programs compile as before.
"""

from __future__ import annotations

import importlib.util
import mmap
import os
import sys
import warnings

FLAG = "--xla_cpu_enable_concurrency_optimized_scheduler=false"
_NAME = FLAG[2:].split("=")[0]
_LIBS = ("libjax_common.so", "xla_extension.so")  # where jaxlib keeps XLA (newer / older jaxlibs)


def jaxlib_knows(name: str = _NAME) -> bool:
    """Whether the installed jaxlib's XLA has a flag of this name (a read-only scan of its library)."""
    spec = importlib.util.find_spec("jaxlib")
    if spec is None or not spec.origin:
        return False
    folder = os.path.dirname(spec.origin)
    for lib in _LIBS:
        path = os.path.join(folder, lib)
        if os.path.isfile(path):
            try:
                with open(path, "rb") as f, mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as m:
                    return m.find(name.encode()) >= 0
            except (OSError, ValueError):
                return False
    return False


def _backends_started() -> bool:
    if "jax" not in sys.modules:
        return False
    try:
        from jax._src import xla_bridge
        return bool(xla_bridge.backends_are_initialized())
    except Exception:  # a jax without this private helper: assume not started
        return False


def apply() -> str | None:
    """Add FLAG to XLA_FLAGS where it is safe and useful; returns the flag added, or None."""
    flags = os.environ.get("XLA_FLAGS", "")
    if _NAME in flags or os.environ.get("EXPECTJAX_NO_XLA_FLAGS") or not jaxlib_knows():
        return None
    if _backends_started():
        warnings.warn(f"expectjax was imported after jax started its backends, so it could not add {FLAG} to "
                      "XLA_FLAGS: on a CPU with few cores, batched MJX physics (e.g. HumanoidStandup with many "
                      "envs) can then deadlock in XLA. Import expectjax first, or set the flag yourself.",
                      RuntimeWarning, stacklevel=3)
        return None
    os.environ["XLA_FLAGS"] = f"{flags} {FLAG}".strip()
    return FLAG
