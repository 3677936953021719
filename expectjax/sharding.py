"""Runs sharded over every device of a host, and over hosts (``jax.distributed``).

The runs axis (the leading axis of every TrainState leaf) is laid on a one-axis
``jax.sharding.Mesh`` named ``"runs"``. The vmapped chunk is wrapped in ``shard_map``: every
device trains its own block of runs in the same compiled program, and nothing crosses devices
inside the chunk (runs are independent; the unbatched ``it0`` / ``n_iters`` are replicated).
``tests/test_sharding.py`` checks the compiled HLO has no collective at all.

Padding: a run count that the device count does not divide is padded up to
:func:`pad_count` by repeating the last run (its key and hyperparameters, :func:`pad_index`); padded runs
train like the others and are dropped from every result (metrics rows, params, evals). The
checkpoints hold the padded state; their meta records ``runs_padded`` so that a resume on a
different device count re-pads instead of failing.

Multi-host: :func:`initialize_distributed` calls ``jax.distributed.initialize`` (JAX's own
runtime) when a coordinator is given (config keys ``coordinator``, ``num_processes``,
``process_id``, or the env vars ``JAX_COORDINATOR_ADDRESS``, ``JAX_NUM_PROCESSES``,
``JAX_PROCESS_ID``). The mesh then spans ``jax.devices()`` (global, ordered by process), each
process builds only the rows of its own devices (``jax.make_array_from_callback``), metrics and
parameters reach the host with ``multihost_utils.process_allgather`` and only process 0 writes
the run folder's files (orbax checkpoints are written by all processes together: each writes its
own shards, so the folder must be on a file system every process sees).

Evaluation: :func:`sharded_rollout` shards one chunk's (point x episode) slots over a mesh
(``evaluate.run_slots(..., mesh=...)``); every slot is independent, so the returns are those of
the unsharded program.
"""

from __future__ import annotations

import os
from typing import Any, Callable, Optional, Union

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding
from jax.sharding import PartitionSpec as P

from expectjax.errors import ConfigError

__all__ = [
    "AXIS",
    "COLLECTIVES",
    "check_device_count",
    "initialize_distributed",
    "is_distributed",
    "make_mesh",
    "pad_count",
    "pad_index",
    "row_sharding",
    "shard_map",
    "shard_rows",
    "shard_state",
    "sharded_init",
    "sharded_chunk",
    "sharded_rollout",
    "to_host",
    "collectives_in",
]

AXIS = "runs"
# HLO op names of cross-device traffic; a sharded chunk must contain none of them
COLLECTIVES = ("all-gather", "all-reduce", "collective-permute", "all-to-all", "reduce-scatter",
               "collective-broadcast", "ragged-all-to-all")


def _mesh_error(msg: str) -> Exception:
    return ConfigError(msg)


# ------------------------------------------------------------------------------- processes
def is_distributed() -> bool:
    """Whether ``jax.distributed`` is initialised (possibly with one process)."""
    f = getattr(jax.distributed, "is_initialized", None)
    if f is not None:
        return bool(f())
    from jax._src import distributed as _d  # older jax

    return _d.global_state.client is not None


def initialize_distributed(coordinator: Optional[str] = None, num_processes: Optional[int] = None,
                           process_id: Optional[int] = None) -> bool:
    """``jax.distributed.initialize`` when a multi-process run is asked for; returns whether it is.

    Arguments win over the env vars ``JAX_COORDINATOR_ADDRESS`` / ``JAX_NUM_PROCESSES`` /
    ``JAX_PROCESS_ID``; with none of them (or one process) nothing is done: single process.
    Must run before anything initialises a JAX backend. On CPUs the cross-process collectives
    (``process_allgather``, orbax's barriers) need ``jax_cpu_collectives_implementation=gloo``,
    set here unless another implementation was chosen.
    """
    env = os.environ
    coordinator = coordinator or env.get("JAX_COORDINATOR_ADDRESS") or None
    if num_processes is None and env.get("JAX_NUM_PROCESSES"):
        num_processes = int(env["JAX_NUM_PROCESSES"])
    if process_id is None and env.get("JAX_PROCESS_ID"):
        process_id = int(env["JAX_PROCESS_ID"])
    if coordinator is None and num_processes is None and process_id is None:
        return False
    if num_processes is not None and num_processes <= 1:
        return False
    if coordinator is None or num_processes is None or process_id is None:
        raise _mesh_error(
            "a multi-process run needs coordinator=HOST:PORT, num_processes=N and process_id=I (or the env vars "
            f"JAX_COORDINATOR_ADDRESS, JAX_NUM_PROCESSES, JAX_PROCESS_ID); got coordinator={coordinator!r}, "
            f"num_processes={num_processes!r}, process_id={process_id!r}")
    if is_distributed():
        return True
    try:
        impl = jax.config.jax_cpu_collectives_implementation
    except AttributeError:
        impl = "gloo"
    if impl in (None, "", "none"):
        jax.config.update("jax_cpu_collectives_implementation", "gloo")
    jax.distributed.initialize(coordinator_address=coordinator, num_processes=int(num_processes),
                               process_id=int(process_id))
    return True


# ------------------------------------------------------------------------------------ mesh
def make_mesh(n_devices: Union[int, str] = "all", *, local: bool = False) -> Mesh:
    """A one-axis ``"runs"`` mesh over ``n_devices`` devices of every process ("all": all of them).

    ``n_devices`` counts the devices used per process (on one host: the devices used); the mesh
    spans every process's chosen devices, ordered by process, so each process's runs are a
    contiguous block. ``local=True``: this process's devices only (evaluation on one host).
    """
    devices = jax.local_devices() if local else jax.devices()
    by_proc: dict[int, list] = {}
    for d in sorted(devices, key=lambda d: (d.process_index, d.id)):
        by_proc.setdefault(d.process_index, []).append(d)
    if n_devices != "all":
        try:
            n = int(n_devices)
        except (TypeError, ValueError):
            raise _mesh_error(f"devices must be 'all' or a positive integer; got {n_devices!r}") from None
        n_local = len(jax.local_devices())
        if not 1 <= n <= n_local:
            raise _mesh_error(f"devices={n} but this process has {n_local} local device(s) "
                              f"({jax.local_devices()[0].platform}); use devices=all or 1..{n_local}")
        by_proc = {p: ds[:n] for p, ds in by_proc.items()}
    chosen = [d for p in sorted(by_proc) for d in by_proc[p]]
    return Mesh(np.array(chosen, dtype=object), (AXIS,))


def check_device_count(c) -> None:
    """devices=N of a config must not exceed this process's devices: raises ConfigError naming the
    local device count. Starts JAX's backend, so it runs when the run starts (after
    :func:`initialize_distributed`), not when a config is parsed; a multi-process config is checked
    by the mesh itself once jax.distributed is up."""
    d = str(c.devices).strip().lower()
    if d == "all" or any(x is not None for x in (c.coordinator, c.num_processes, c.process_id)) \
            or os.environ.get("JAX_COORDINATOR_ADDRESS"):
        return
    make_mesh(d)


def pad_count(n_runs: int, n_dev: int) -> int:
    """The smallest multiple of ``n_dev`` that is >= ``n_runs``."""
    if n_runs < 1 or n_dev < 1:
        raise ValueError(f"pad_count needs n_runs >= 1 and n_dev >= 1; got {n_runs}, {n_dev}")
    return -(-n_runs // n_dev) * n_dev


def pad_index(n_runs: int, n_dev: int) -> np.ndarray:
    """Row i of the padded runs axis is real run ``pad_index[i]``: 0..n-1, then the last repeated."""
    return np.minimum(np.arange(pad_count(n_runs, n_dev)), n_runs - 1)


def row_sharding(mesh: Mesh) -> NamedSharding:
    """The leading (runs) axis split over the mesh, the other axes whole."""
    return NamedSharding(mesh, P(AXIS))


def shard_map(f: Callable, mesh: Mesh, in_specs, out_specs) -> Callable:
    """``jax.shard_map`` where it exists, else ``jax.experimental.shard_map.shard_map``.

    The replication check (``check_vma`` / ``check_rep``) is off: the trainer's ``lax.cond``
    merges a per-run (varying) branch with constant zeros, which the check refuses although no
    collective is involved; the functions sharded here have no collectives, and every output is
    per-run (``out_specs`` split on the runs axis), so the check has nothing to protect.
    """
    sm = getattr(jax, "shard_map", None)
    if sm is not None:
        return sm(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_vma=False)
    from jax.experimental.shard_map import shard_map as esm  # older jax

    return esm(f, mesh=mesh, in_specs=in_specs, out_specs=out_specs, check_rep=False)


def _is_key(x) -> bool:
    return hasattr(x, "dtype") and jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key)


def shard_rows(x, mesh: Mesh) -> jax.Array:
    """A host (or fully addressable) array with the same value on every process -> a global array
    sharded over its leading axis; each process only materialises its own devices' rows."""
    sh = row_sharding(mesh)
    if isinstance(x, jax.Array) and x.sharding == sh:
        return x
    if isinstance(x, jax.Array) and not x.is_fully_addressable:
        return jax.jit(lambda y: y, out_shardings=sh)(x)
    host = np.asarray(x)
    return jax.make_array_from_callback(host.shape, sh, lambda idx: host[idx])


def shard_state(state: Any, mesh: Mesh) -> Any:
    """Every leaf of ``state`` (leading runs axis) sharded over the mesh; PRNG keys included."""

    def put(x):
        if _is_key(x):
            if isinstance(x, jax.Array) and x.sharding == row_sharding(mesh):
                return x
            impl = jax.random.key_impl(x)
            data = shard_rows(np.asarray(jax.random.key_data(x)) if x.is_fully_addressable else jax.random.key_data(x), mesh)
            return jax.jit(lambda d: jax.random.wrap_key_data(d, impl=impl), out_shardings=row_sharding(mesh))(data)
        return shard_rows(x, mesh)

    return jax.tree_util.tree_map(put, state)


# ---------------------------------------------------------------------------- programs
def sharded_init(trainer, mesh: Mesh) -> Callable:
    """``(key_data (R, ...), hyper) -> TrainState`` of R runs (R a multiple of the mesh size),
    each device initialising its own rows: ``shard_map`` of ``vmap(trainer.init)``. ``hyper`` is
    the runs' hyperparameter pytree (``Trainer.hyper``), every leaf with the leading runs axis
    (``{}`` for an algo without a sweep). The inputs may be host arrays (same value on every
    process); keys are ``jax.random.key_data`` of keys of the default implementation."""

    def local(key_data, hyper):
        return jax.vmap(trainer.init)(jax.random.wrap_key_data(key_data), hyper)

    f = jax.jit(shard_map(local, mesh, in_specs=(P(AXIS), P(AXIS)), out_specs=P(AXIS)))

    def init(key_data, hyper):
        return f(shard_rows(key_data, mesh), jax.tree_util.tree_map(lambda x: shard_rows(np.asarray(x), mesh), hyper))

    return init


def sharded_chunk(trainer, mesh: Mesh, donate: bool = True) -> Callable:
    """``jax.jit(shard_map(vmap(trainer.chunk, in_axes=(0, None, None))))``: the state and the
    metrics split over the mesh's runs axis, ``it0`` / ``n_iters`` replicated. No collective."""
    f = shard_map(jax.vmap(trainer.chunk, in_axes=(0, None, None)), mesh,
                  in_specs=(P(AXIS), P(), P()), out_specs=P(AXIS))
    return jax.jit(f, donate_argnums=(0,) if donate else ())


_ROLLOUTS: dict = {}


def sharded_rollout(ev, mesh: Mesh, batched: bool) -> Callable:
    """One evaluation chunk with its slots split over the mesh: ``(params, head, omegas (S, D),
    keys (S,)) -> ([R,] S)`` with S a multiple of the mesh size; the policy is replicated. Each
    device's while loop ends when its own slots are done; a slot's return does not depend on it."""
    k = (id(ev), mesh, batched)
    if k not in _ROLLOUTS:
        fn = ev.rollout_runs if batched else ev.rollout
        out = P(None, AXIS) if batched else P(AXIS)
        if getattr(ev, "with_value", False):  # (returns, value stats ([R,] F, S))
            out = (out, P(None, None, AXIS) if batched else P(None, AXIS))
        _ROLLOUTS[k] = (ev, jax.jit(shard_map(fn, mesh, in_specs=(P(), P(), P(AXIS), P(AXIS)), out_specs=out)))
    return _ROLLOUTS[k][1]


# ------------------------------------------------------------------------------ host side
def to_host(tree: Any) -> Any:
    """numpy values of a pytree of (possibly multi-process) arrays: ``jax.device_get`` when this
    process sees every shard, else ``process_allgather`` (a collective: every process calls it)."""
    leaves = jax.tree_util.tree_leaves(tree)
    if all(not isinstance(x, jax.Array) or x.is_fully_addressable for x in leaves):
        return jax.device_get(tree)
    from jax.experimental import multihost_utils

    return multihost_utils.process_allgather(tree, tiled=True)


def collectives_in(hlo_text: str) -> list[str]:
    """The collective ops named in an HLO module's text (``jax.jit(f).lower(...).compile().as_text()``)."""
    found = []
    for line in hlo_text.splitlines():
        s = line.strip()
        if "=" not in s:
            continue
        rhs = s.split("=", 1)[1]
        for op in COLLECTIVES:
            if f" {op}(" in rhs or f" {op}-start(" in rhs or rhs.lstrip().startswith((f"{op}(", f"{op}-start(")):
                found.append(s[:200])
    return found
