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
- only programs that took >= 1 s to compile are kept (jax's default threshold);
- the folder is kept under ``$EXPECTJAX_COMPILE_CACHE_MAX_GB`` (default 4; ``0`` or ``inf``: no
  bound): when :func:`enable` finds it larger, it deletes the entries used longest ago (by
  access time, then write time) until it fits, sparing those younger than a minute (another
  process may be writing them; a value that is not a number warns and keeps the default).
  jax's own size bound needs ``filelock``; this needs nothing. The bound applies to a folder
  :func:`enable` sets; one that jax already has (set in code, or through jax's own
  ``JAX_COMPILATION_CACHE_DIR`` without ``$EXPECTJAX_COMPILE_CACHE``) is left to jax as it is.

Delete the folder at will (``rm -rf ~/.cache/expectjax``).
Timing scripts (``experiments/probes/bench.py``, ``env_solver_probe.py``, ``update_probe.py``) do not
call :func:`enable`: they report compile times, which a cache would turn into load times.
"""

from __future__ import annotations

import os
import warnings

ENV = "EXPECTJAX_COMPILE_CACHE"
MAX_ENV = "EXPECTJAX_COMPILE_CACHE_MAX_GB"
DEFAULT_MAX_GB = 4.0
_DEFAULT_MAX_BYTES = int(DEFAULT_MAX_GB * 2**30)
_ACCEPTED = "accepted: a number of GiB >= 0; 0 or inf for no bound"
_OFF = ("0", "off", "false", "no", "none")
_STATS = {"loaded": 0, "stored": 0, "saved_s": 0.0, "pruned": 0}  # this process's cache traffic (jax.monitoring events)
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
    try:
        max_bytes = max_cache_bytes()
    except ValueError as e:  # the cache only saves time: a bad bound warns, and the default holds
        warnings.warn(f"expectjax: {MAX_ENV}={e}; keeping the default bound of {DEFAULT_MAX_GB:g} GiB",
                      RuntimeWarning, stacklevel=2)
        max_bytes = _DEFAULT_MAX_BYTES
    if max_bytes is not None:
        _STATS["pruned"] += prune(path, max_bytes)
    jax.config.update("jax_compilation_cache_dir", path)
    _listen()
    return path


def max_cache_bytes() -> int | None:
    """The size bound ``$EXPECTJAX_COMPILE_CACHE_MAX_GB`` asks for, in bytes (None: no bound)."""
    raw = os.environ.get(MAX_ENV, "").strip()
    if not raw:
        return _DEFAULT_MAX_BYTES
    try:
        gb = float(raw)
    except ValueError:
        raise ValueError(f"{raw!r} is not a number ({_ACCEPTED})") from None
    if gb < 0 or gb != gb:
        raise ValueError(f"{raw!r} is negative or NaN ({_ACCEPTED})")
    return None if gb == 0 or gb == float("inf") else int(gb * 2**30)


def prune(path: str, max_bytes: int, min_age_s: float = 60.0, now: float | None = None) -> int:
    """Deletes the files of ``path`` used longest ago (access time, then modification time)
    until the folder's files total at most ``max_bytes``; files modified less than ``min_age_s``
    ago are never deleted. Returns how many were deleted. Plain file operations: call it outside
    jitted code (``enable`` does)."""
    import time

    now = time.time() if now is None else now
    entries = []
    try:
        with os.scandir(path) as it:
            for e in it:
                try:
                    if e.is_file(follow_symlinks=False):
                        st = e.stat(follow_symlinks=False)
                        entries.append((max(st.st_atime, st.st_mtime), st.st_mtime, st.st_size, e.path))
                except OSError:  # deleted meanwhile by another process
                    continue
    except OSError:
        return 0
    total = sum(size for _, _, size, _ in entries)
    deleted = 0
    for _, mtime, size, file in sorted(entries):
        if total <= max_bytes:
            break
        if now - mtime < min_age_s:
            continue
        try:
            os.remove(file)
        except OSError:
            continue
        total -= size
        deleted += 1
    return deleted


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
    the programs compiled and stored in it, the compile seconds the loads saved (as jax
    estimates them: the stored compile time less the load time), and the old entries deleted to
    keep it under its size bound. The counts of programs are None on a jax without
    ``jax.monitoring``'s listeners."""
    import jax

    saved = _STATS["saved_s"]
    return {"folder": jax.config.jax_compilation_cache_dir or None, "programs_loaded": _STATS["loaded"],
            "programs_stored": _STATS["stored"], "compile_s_saved": None if saved is None else round(saved, 1),
            "entries_pruned": _STATS["pruned"]}
