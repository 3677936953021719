"""The chunked runner of the robust grid evaluation: the pure core's chunk programs
(:mod:`expectjax.evaluation.core`) called one chunk at a time from a Python loop (a progress
bar, a default chunk size from a memory estimate, the slots optionally split over a device
mesh), and the same slots played on MuJoCo C (:func:`c_grid_and_reference`).

:func:`run_slots` gives the same numbers as the pure ``Evaluator.returns`` (the same slot
layout); :func:`evaluate_grid` / :func:`evaluate_nominal` run it on the set's grid / at its
reference omega and summarise; :func:`grid_and_reference` evaluates both in one program. No
files are read or written here (the run folder is :mod:`expectjax.evaluate`'s).

Chunks: ``chunk_size`` slots per policy per program call; the last chunk is padded by
repeating the last real slot and the padding is dropped. The default chunk comes from a
bytes-per-slot estimate (:func:`default_chunk_size`).
"""

from __future__ import annotations

import dataclasses
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from expectjax.envs.robust import UncertaintySetLike
from expectjax.evaluation.core import Evaluator, set_dim, slot_layout, summarize

__all__ = [
    "GridResult",
    "NominalResult",
    "run_slots",
    "evaluate_grid",
    "evaluate_nominal",
    "grid_and_reference",
    "c_grid_and_reference",
    "bytes_per_slot",
    "default_memory_bytes",
    "default_chunk_size",
    "balanced_chunk",
]

CPU_MEMORY_BYTES = 1 << 30  # default budget of the live slot data on a CPU (or a device without stats)
DEVICE_MEMORY_FRACTION = 0.25  # on an accelerator: this fraction of its memory (replay buffers may live there)
SLOT_BYTES_FACTOR = 8  # estimated peak bytes of one slot / bytes of its carried env state
MAX_DEFAULT_CHUNK = 4096  # slots per policy; beyond this the progress bar stalls for little gain


# ------------------------------------------------------------------------ chunk sizes
def bytes_per_slot(env) -> int:
    """Estimated peak bytes of one evaluation slot: SLOT_BYTES_FACTOR x its carried env state.

    The carried state (``mjx.Data`` with its constraint arrays, obs, info) is measured with
    ``jax.eval_shape``. Measured on a CPU for hopper3 (XLA's ``memory_analysis`` of the
    compiled chunk): 6.7 kB of state, 17.7 kB of temporaries per slot (2.7x); the factor 8
    leaves room for other backends' buffer assignment and for the policy's activations.
    """
    shape = jax.eval_shape(env.reset, jax.random.key(0), jnp.asarray(env.uset.reference, jnp.float32))
    state = sum(int(np.prod(x.shape)) * np.dtype(x.dtype).itemsize for x in jax.tree_util.tree_leaves(shape))
    return SLOT_BYTES_FACTOR * max(state, 1)


def default_memory_bytes() -> int:
    """DEVICE_MEMORY_FRACTION of the default device's memory where it reports it, else 1 GiB."""
    try:
        stats = jax.devices()[0].memory_stats() or {}
    except Exception:  # noqa: BLE001 - backends without memory stats
        stats = {}
    limit = stats.get("bytes_limit")
    return int(DEVICE_MEMORY_FRACTION * limit) if limit else CPU_MEMORY_BYTES


def default_chunk_size(env, n_slots: int, n_runs: int = 1, memory_bytes: Optional[int] = None) -> int:
    """Slots per policy per program call: ``memory_bytes // (n_runs * bytes_per_slot)``, at most
    MAX_DEFAULT_CHUNK, then balanced so the chunks are of equal size up to < n_chunks slots of
    padding. ``memory_bytes`` defaults to :func:`default_memory_bytes`."""
    memory_bytes = default_memory_bytes() if memory_bytes is None else memory_bytes
    cap = max(1, min(MAX_DEFAULT_CHUNK, memory_bytes // (max(n_runs, 1) * bytes_per_slot(env))))
    return balanced_chunk(n_slots, cap)


def balanced_chunk(n_slots: int, cap: int) -> int:
    """The smallest chunk that needs as few chunks as ``cap`` does (minimises padding)."""
    n_chunks = -(-n_slots // max(1, cap))
    return -(-n_slots // n_chunks)


# ------------------------------------------------------------------------ chunked runner
@dataclasses.dataclass
class GridResult:
    """Grid evaluation of one policy (no leading axis) or of R policies (leading axis R)."""

    points: np.ndarray  # (K, D)
    returns: np.ndarray  # ([R,] K, E) per-episode returns
    mean: np.ndarray  # ([R,] K) R_k
    std: np.ndarray  # ([R,] K)
    worst: np.ndarray  # ([R,]) min_k R_k
    average: np.ndarray  # ([R,]) mean_k R_k
    worst_point: np.ndarray  # ([R,] D) the omega of the worst point
    chunk_size: int
    episode_length: int


@dataclasses.dataclass
class NominalResult:
    omega: np.ndarray  # (D,) the set's reference
    returns: np.ndarray  # ([R,] E)
    mean: np.ndarray  # ([R,])
    std: np.ndarray  # ([R,])


def run_slots(ev: Evaluator, params, head, omegas, key, *, episodes: int, chunk_size: Optional[int] = None,
              memory_bytes: Optional[int] = None, progress: bool = False, desc: str = "eval", mesh=None):
    """Per-episode returns ``([R,] K, E)`` with one compiled chunk program called per chunk.

    Same numbers as the pure ``ev.returns`` / ``ev.returns_runs`` (the same slot layout), plus
    a tqdm bar over chunks. ``head`` of shape ``(R,)`` means R stacked policies; a scalar, one.
    ``mesh`` (``expectjax.sharding.make_mesh``): each chunk's slots split over its devices, the
    policies replicated; ``chunk_size`` (all devices together) is then rounded up to a multiple of
    the device count and its default is per device. Slots are independent: the same returns.
    """
    from tqdm.auto import tqdm

    head = jnp.asarray(head, jnp.int32)
    batched = head.ndim == 1
    omegas = jnp.asarray(omegas, jnp.float32)
    n_slots = omegas.shape[0] * episodes
    n_dev = 1 if mesh is None else mesh.size  # --- sharded slots (docs/sharding.md)
    if chunk_size is None:
        chunk_size = n_dev * default_chunk_size(ev.env, -(-n_slots // n_dev), head.shape[0] if batched else 1, memory_bytes)
    chunk_size = -(-int(chunk_size) // n_dev) * n_dev
    om, ks, n = slot_layout(omegas, episodes, key, int(chunk_size))
    if mesh is None:
        fn = ev.jit_rollout_runs if batched else ev.jit_rollout
    else:
        from expectjax import sharding

        fn = sharding.sharded_rollout(ev, mesh, batched)
    outs = []
    for i in tqdm(range(om.shape[0]), desc=desc, unit="chunk", disable=not progress, dynamic_ncols=True):
        r = fn(params, head, om[i], ks[i])
        outs.append(jax.tree_util.tree_map(np.asarray, r if mesh is None else sharding.to_host(r)))

    def lay(*xs):  # slots are the last axis of every output (returns; value stats: ([R,] F, S))
        out = np.concatenate(xs, axis=-1)[..., :n]
        return out.reshape(out.shape[:-1] + (omegas.shape[0], episodes))

    return jax.tree_util.tree_map(lay, *outs), int(chunk_size)


def evaluate_grid(ev: Evaluator, params, head, *, points_per_dim: int = 10, episodes: int = 30, key=None,
                  omegas=None, chunk_size: Optional[int] = None, memory_bytes: Optional[int] = None,
                  progress: bool = False) -> GridResult:
    """The protocol on ``env.uset.grid(points_per_dim)`` (or on explicit ``omegas (K, D)``)."""
    key = jax.random.key(0) if key is None else key
    omegas = ev.env.uset.grid(points_per_dim) if omegas is None else omegas
    points = np.asarray(omegas, np.float32)
    returns, chunk = run_slots(ev, params, head, points, key, episodes=episodes, chunk_size=chunk_size,
                               memory_bytes=memory_bytes, progress=progress, desc="grid")
    s = summarize(returns)
    return GridResult(points=points, returns=returns, mean=s["mean"], std=s["std"], worst=s["worst"],
                      average=s["average"], worst_point=points[s["worst_index"]], chunk_size=chunk,
                      episode_length=ev.episode_length)


def evaluate_nominal(ev: Evaluator, params, head, *, episodes: int = 30, key=None,
                     chunk_size: Optional[int] = None, progress: bool = False) -> NominalResult:
    """``episodes`` episodes at the set's reference omega (paper Table 1: 30)."""
    key = jax.random.key(0) if key is None else key
    ref = np.asarray(ev.env.uset.reference, np.float32)
    returns, _ = run_slots(ev, params, head, ref[None], key, episodes=episodes, chunk_size=chunk_size,
                           progress=progress, desc="nominal")
    returns = returns[..., 0, :]
    return NominalResult(omega=ref, returns=returns, mean=returns.mean(-1), std=returns.std(-1))


def grid_and_reference(ev: Evaluator, params, head, *, points_per_dim: int, episodes: int, key,
                       nominal_only: bool = False, chunk_size: Optional[int] = None,
                       memory_bytes: Optional[int] = None, progress: bool = False, desc: str = "eval", mesh=None):
    """The set's grid and its reference omega in ONE program (the reference as the last point).

    Returns ``(points (K, D), grid returns ([R,] K, E), reference returns ([R,] E), chunk used)``;
    K = 0 when ``nominal_only`` or the env has no uncertainty set (D = 0).
    """
    uset: UncertaintySetLike = ev.env.uset
    D = set_dim(uset)
    ref = np.asarray(uset.reference, np.float32).reshape(1, D)
    points = ref[:0] if nominal_only or D == 0 else np.asarray(uset.grid(points_per_dim), np.float32).reshape(-1, D)
    returns, chunk = run_slots(ev, params, head, np.concatenate([points, ref], axis=0), key, episodes=episodes,
                               chunk_size=chunk_size, memory_bytes=memory_bytes, progress=progress, desc=desc, mesh=mesh)
    grid = jax.tree_util.tree_map(lambda x: x[..., :-1, :], returns)  # with_value: (returns, stats) each
    return points, grid, jax.tree_util.tree_map(lambda x: x[..., -1, :], returns), chunk


def c_grid_and_reference(trainer, env, actor, head, *, points_per_dim: int, episodes: int, seed: int,
                         nominal_only: bool = False, episode_length: Optional[int] = None,
                         chunk_size: Optional[int] = None, progress: bool = False, desc: str = "mujoco"):
    """:func:`grid_and_reference` on MuJoCo C (:func:`expectjax.mujoco_c.c_returns`): the
    same slots (points x episodes, the reference last), the same initial states, one jitted call
    of every stacked actor per step. Returns ``(points, grid (P, K, E), reference (P, E), chunk)``."""
    from expectjax import mujoco_c

    uset = env.uset
    D = set_dim(uset)
    ref = np.asarray(uset.reference, np.float32).reshape(1, D)
    points = ref[:0] if nominal_only or D == 0 else np.asarray(uset.grid(points_per_dim), np.float32).reshape(-1, D)
    P = int(np.shape(head)[0])
    T = int(env.episode_length if episode_length is None else episode_length)
    n = (points.shape[0] + 1) * episodes
    chunk = int(chunk_size) if chunk_size is not None else max(1, min(n, mujoco_c.DEFAULT_CHUNK // P))
    returns = mujoco_c.c_returns(mujoco_c.run_policy(trainer, actor, head), mujoco_c.c_engine(env),
                                     np.concatenate([points, ref], axis=0), episodes, seed, max_steps=T, n_policies=P,
                                     chunk=chunk, progress=progress, desc=desc)
    return points, returns[:, :-1], returns[:, -1], chunk
