"""A persistent XLA compilation cache for expectjax's command-line programs.

Compiling a training program takes ~35 s on an H100 and minutes on a CPU (MJX physics inside a
scan); most of a sweep's invocations compile a program some earlier invocation already compiled
(the same env, network sizes and run count; alphas and seeds are arguments, not constants). JAX
can keep compiled executables on disk, keyed by the program, the compile options, the XLA
flags, the devices and the jax / jaxlib versions, and load one instead of compiling it again.
``python -m expectjax.run`` (and the evaluation and table scripts) turn that on:

- the folder is ``$EXPECTJAX_COMPILE_CACHE`` when set, else jax's own ``JAX_COMPILATION_CACHE_DIR``
  when set, else ``$XDG_CACHE_HOME/expectjax/xla`` (``~/.cache/expectjax/xla``);
- ``EXPECTJAX_COMPILE_CACHE=off`` (or ``0``, ``false``, ``no``) turns it off;
- only programs that took >= 1 s to compile are kept (jax's default threshold).

The folder grows with every new program; delete it at will (``rm -rf ~/.cache/expectjax``).
Timing scripts (``experiments/bench.py``, ``env_solver_probe.py``, ``update_probe.py``) do not
call :func:`enable`: they report compile times, which a cache would turn into load times.
"""

from __future__ import annotations

import os
import warnings

ENV = "EXPECTJAX_COMPILE_CACHE"
_OFF = ("0", "off", "false", "no", "none")
_STATS = {"loaded": 0, "stored": 0, "saved_s": 0.0}  # this process's cache traffic (jax.monitoring events)
_listening = False


def resolve() -> str | None:
    """The cache folder the environment asks for, or None when it asks for no cache."""
    value = os.environ.get(ENV)
    if value is not None:
        value = value.strip()
        return None if value.lower() in _OFF or not value else os.path.expanduser(value)
    if os.environ.get("JAX_COMPILATION_CACHE_DIR"):
        return os.environ["JAX_COMPILATION_CACHE_DIR"]
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return os.path.join(base, "expectjax", "xla")


def enable(path: str | None = None) -> str | None:
    """Point jax's persistent compilation cache at ``path`` (default :func:`resolve`).

    Call it before the first jitted call of the process (jax sets its cache up at the first
    compile; later changes of the folder may not take). Returns the folder in use, or None
    when the cache stays off: asked off (which also overrides a ``JAX_COMPILATION_CACHE_DIR``),
    or the folder cannot be created (then a warning says why, and programs compile as without
    a cache).
    """
    import jax

    if path is None and os.environ.get(ENV) is None and jax.config.jax_compilation_cache_dir:
        _listen()
        return jax.config.jax_compilation_cache_dir  # set in code already: keep it
    path = resolve() if path is None else path
    if path is None:  # asked off: also over a JAX_COMPILATION_CACHE_DIR that jax read at import
        if jax.config.jax_compilation_cache_dir:
            jax.config.update("jax_compilation_cache_dir", None)
        return None
    try:
        os.makedirs(path, exist_ok=True)
    except OSError as e:
        warnings.warn(f"expectjax: no compilation cache ({ENV}={path!r} cannot be created: {e}); "
                      f"set {ENV} to a writable folder, or to 'off'", RuntimeWarning, stacklevel=2)
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    _listen()
    return path


def _listen() -> None:
    global _listening
    if _listening:
        return
    from jax import monitoring

    def on_event(event: str, **_) -> None:
        if event == "/jax/compilation_cache/cache_hits":
            _STATS["loaded"] += 1
        elif event == "/jax/compilation_cache/cache_misses":  # recorded when an entry is written
            _STATS["stored"] += 1

    def on_duration(event: str, secs: float, **_) -> None:
        if event == "/jax/compilation_cache/compile_time_saved_sec":
            _STATS["saved_s"] += secs

    try:
        monitoring.register_event_listener(on_event)
        monitoring.register_event_duration_secs_listener(on_duration)
    except (AttributeError, TypeError):  # a jax without these hooks: the cache works, uncounted
        _STATS.update(loaded=None, stored=None, saved_s=None)
    _listening = True


def stats() -> dict:
    """This process's use of the cache: its folder (None when off), the programs loaded from it,
    the programs compiled and stored in it, and the compile seconds the loads saved (as jax
    estimates them: the stored compile time less the load time). The counts are None on a jax
    without ``jax.monitoring``'s listeners."""
    import jax

    saved = _STATS["saved_s"]
    return {"folder": jax.config.jax_compilation_cache_dir or None, "programs_loaded": _STATS["loaded"],
            "programs_stored": _STATS["stored"], "compile_s_saved": None if saved is None else round(saved, 1)}
