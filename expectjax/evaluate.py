"""Robust grid evaluation (the M2TD3 protocol): worst case and average over an uncertainty set.

Protocol (the paper's Section 6, M2TD3's evaluation): the grid is
``linspace(low, high, 10)`` per dimension (K = 10, 100, 1000 points); at every point k the
deterministic policy plays ``episodes`` (30) episodes of up to ``episode_length`` (1000) steps;
``R_k`` is the mean return at point k, the worst case is ``min_k R_k`` and the average is
``mean_k R_k``. The nominal score (paper Table 1) is the mean of 30 episodes at the set's
reference omega.

Pure core: :func:`make_evaluator` returns an :class:`Evaluator` whose ``rollout`` plays a batch
of (omega, key) slots in one ``lax.while_loop`` (``jax.vmap`` over slots inside; vmappable over
runs' parameters) and whose ``returns`` lays the (point x episode) slots out in fixed-size
chunks and maps over them (``lax.map``), so the whole evaluation is one jittable program of
bounded memory. :func:`evaluate_grid` / :func:`evaluate_nominal` run the same chunks from a
Python loop (progress bar) and summarise. Impure shell: :func:`evaluate_run_folder` and
``python -m expectjax.evaluate run=FOLDER`` (eval.json, eval.csv).

Choices worth knowing:

* Episode ``e`` starts from the reset key ``jax.random.split(key, episodes)[e]`` at every
  grid point (common random numbers): the points differ in physics only, not in initial
  states, and the same holds across the runs evaluated together.
* An episode stops counting at its first ``done`` (termination or the env's time limit) or
  after ``episode_length`` steps; its state is then frozen, so a finished slot never feeds a
  fallen robot's state back into the physics. The loop exits as soon as every slot of the
  chunk is done (terminating envs such as Hopper at hard omegas finish early).
* Chunks: ``chunk_size`` slots per policy per program call; the last chunk is padded by
  repeating the last real slot and the padding is dropped. The default chunk comes from a
  bytes-per-slot estimate (:func:`default_chunk_size`).
* ``std`` is the per-point standard deviation over episodes (ddof = 0).
* AutoExpectRL (``algo=auto``), ``auto_eval=best_return`` (default): "in the testing phase
  the best arm is chosen to maximize the reward" (paper, App. C). Every head is evaluated on the
  same slots; each run reports every head's nominal, worst and average scores (``heads`` in
  eval.json) and, as its own scores, those of its best head: the highest grid average
  (mean_k R_k), or the highest nominal mean where there is no grid. ``auto_eval=best_weight``
  evaluates only the head the bandit weights most at the end of training (what ``head`` in the
  run's parameters file names).

Value-estimation bias (``make_evaluator(..., value_fn=value_fn(trainer), gamma=...)``; eval.json's
``value_bias``, evals.jsonl's too): along the same deterministic episodes, the critic's
Q(s_t, mu(s_t)) against the discounted return that actually followed,
G_t = sum_{k >= t} gamma^(k - t) r_k, averaged over the visited states (the TD3 paper's
overestimation measure). It is accumulated inside the rollout, without storing the episode:
sum_t G_t = sum_k r_k E_k with the trace E_k = gamma E_{k-1} + [state k counted]. A state is
counted unless its episode was cut by the time limit (or the ``episode_length`` cap) within the
discount horizon H (gamma^H <= VALUE_TAIL, 459 steps at gamma = 0.99): there G_t lacks the part
Q estimates beyond the cut; states of episodes that terminated are all counted (nothing
follows a termination). Q is critic 0 (TD3's Q1, the critic the actor maximises) and ``q_min``
the minimum over critics (twin TD3's target; the same with one critic); AutoExpectRL's is the
critic head of the evaluated head (the reported one under ``auto_eval``). Initial states: ``q0``
against ``g0`` = G_0.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import sys
import time
from pathlib import Path
from typing import Any, Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from expectjax import compile_cache
from expectjax.envs.robust import UncertaintySetLike
from expectjax.errors import EvalError
from expectjax.io import write_json_atomic, write_text_atomic
from expectjax.layout import RunFolder
from expectjax.train import tree_where

__all__ = [
    "Evaluator",
    "GridResult",
    "NominalResult",
    "make_evaluator",
    "policy_fn",
    "episode_keys",
    "slot_layout",
    "default_chunk_size",
    "bytes_per_slot",
    "summarize",
    "evaluate_grid",
    "evaluate_nominal",
    "grid_and_reference",
    "load_run_folder",
    "LoadedRuns",
    "evaluate_run_folder",
    "evaluate_runs",
    "c_grid_and_reference",
    "compare_engines",
    "EvalArgs",
    "main",
]

AUTO_EVAL = ("best_return", "best_weight")
ENGINES = ("mjx", "mujoco", "both")  # engine=: the physics the policies are evaluated on
CPU_MEMORY_BYTES = 1 << 30  # default budget of the live slot data on a CPU (or a device without stats)
DEVICE_MEMORY_FRACTION = 0.25  # on an accelerator: this fraction of its memory (replay buffers may live there)
SLOT_BYTES_FACTOR = 8  # estimated peak bytes of one slot / bytes of its carried env state
MAX_DEFAULT_CHUNK = 4096  # slots per policy; beyond this the progress bar stalls for little gain
VALUE_TAIL = 0.01  # value diagnostic: a state counts if the cut-off tail's discount weight is at most this
VALUE_STATS = ("q_sum", "q_min_sum", "g_sum", "n_states", "q0", "q_min0", "g0", "terminated")  # per slot


# ---------------------------------------------------------------------------------- pure core
def policy_fn(trainer) -> Callable:
    """``(actor_params, obs, head) -> env action``: the trainer's deterministic action, scaled
    to the env's control range (no exploration noise)."""

    def act(params, obs, head):
        return trainer.scale_action(trainer.act(params, obs, head))

    return act


def value_fn(trainer) -> Callable:
    """``(critic_params, actor_params, obs, omega, head) -> (q_first, q_min)``: the critics'
    values of the deterministic action of ``head`` at ``obs`` (one observation, played at
    ``omega``): critic 0 (TD3's Q1) and the minimum over critics, both of the critic head
    ``head`` (the algorithm's ``Learner.value``; M2TD3's critic reads omega)."""
    return trainer.learner.value


def value_horizon(gamma: float, tol: float = VALUE_TAIL) -> Optional[int]:
    """The smallest H with gamma^H <= tol (None for gamma = 1: no finite horizon)."""
    if gamma >= 1.0:
        return None
    return int(np.ceil(np.log(tol) / np.log(gamma)))


def episode_keys(key: jax.Array, episodes: int) -> jax.Array:
    """The reset key of each episode index, shared by every grid point (common random numbers)."""
    return jax.random.split(key, episodes)


def slot_layout(omegas: jax.Array, episodes: int, key: jax.Array, chunk_size: int):
    """The (point x episode) slots, point-major, padded and cut into chunks.

    Returns ``(omegas (n_chunks, chunk_size, D), keys (n_chunks, chunk_size), n_slots)``; slot
    ``s = k * episodes + e`` plays episode e at point k. Padding repeats the last real slot.
    """
    K = omegas.shape[0]
    n = K * episodes
    n_chunks = -(-n // chunk_size)
    idx = jnp.minimum(jnp.arange(n_chunks * chunk_size), n - 1)
    point, ep = idx // episodes, idx % episodes
    keys = episode_keys(key, episodes)[ep]
    om = jnp.asarray(omegas, jnp.float32)[point]
    return (om.reshape((n_chunks, chunk_size) + om.shape[1:]), keys.reshape((n_chunks, chunk_size) + keys.shape[1:]), n)


@dataclasses.dataclass(frozen=True)
class Evaluator:
    """Pure evaluation functions of one env and one policy function (see the module docstring).

    ``rollout(params, head, omegas (S, D), keys (S,)) -> (S,)`` returns of one policy;
    ``rollout_runs`` is the same vmapped over runs (params and head with a leading R axis);
    ``returns(params, head, omegas (K, D), key, *, episodes, chunk_size) -> (K, episodes)`` is
    the whole chunked evaluation of one policy (``returns_runs``: R policies, ``(R, K, E)``).
    """

    env: Any
    act_fn: Callable
    episode_length: int
    rollout: Callable
    rollout_runs: Callable
    jit_rollout: Callable  # jax.jit(rollout): one compile per chunk shape, reused across calls
    jit_rollout_runs: Callable
    # with a value_fn: params are (actor, critic) and every output is (returns, stats) where stats
    # has VALUE_STATS on an axis before the slots: ([R,] F, S) per chunk, ([R,] F, K, E) in the end
    with_value: bool = False

    def returns(self, params, head, omegas, key, *, episodes: int, chunk_size: int):
        return self._returns(self.rollout, params, head, omegas, key, episodes, chunk_size, axis=0)

    def returns_runs(self, params, head, omegas, key, *, episodes: int, chunk_size: int):
        return self._returns(self.rollout_runs, params, head, omegas, key, episodes, chunk_size, axis=1)

    @staticmethod
    def _returns(fn, params, head, omegas, key, episodes, chunk_size, axis):
        om, ks, n = slot_layout(omegas, episodes, key, chunk_size)
        outs = jax.lax.map(lambda x: fn(params, head, x[0], x[1]), (om, ks))  # (n_chunks, [R,] [F,] C)

        def lay(out, ax):
            out = jnp.moveaxis(out, 0, ax)  # ([R,] [F,] n_chunks, C)
            out = out.reshape(out.shape[:ax] + (-1,))[..., :n]
            return out.reshape(out.shape[:-1] + (omegas.shape[0], episodes))

        if isinstance(outs, tuple):  # (returns, value stats): the stats carry one more axis
            return lay(outs[0], axis), lay(outs[1], axis + 1)
        return lay(outs, axis)


def make_evaluator(env, act_fn: Callable, episode_length: Optional[int] = None, value_fn: Optional[Callable] = None,
                   gamma: float = 0.99) -> Evaluator:
    """Evaluation functions for ``env`` and ``act_fn(params, obs, head) -> env action``.

    ``episode_length`` caps the steps per episode (default: the env's own time limit); a
    shorter cap is for cheap smoke tests, not for reported numbers. ``value_fn``
    (:func:`value_fn`) adds the value-estimation diagnostic at discount ``gamma`` (module
    docstring): params become ``(actor_params, critic_params)`` and outputs ``(returns, stats)``.
    """
    T = int(env.episode_length if episode_length is None else episode_length)
    if T < 1:
        raise ValueError(f"episode_length must be >= 1; got {T}")
    act_slots = jax.vmap(act_fn, in_axes=(None, 0, None))
    if value_fn is not None:
        return _value_evaluator(env, act_slots, act_fn, value_fn, T, float(gamma))

    def rollout(params, head, omegas, keys):
        state = jax.vmap(env.reset)(keys, omegas)
        n = omegas.shape[0]

        def cond(carry):
            t, _, _, alive = carry
            return (t < T) & jnp.any(alive)

        def body(carry):
            t, state, ret, alive = carry
            nxt = jax.vmap(env.step)(state, act_slots(params, state.obs, head))
            ret = ret + jnp.where(alive, nxt.reward, 0.0)  # where, not *: a NaN reward must not leak
            state = tree_where(alive, nxt, state)
            alive = alive & (nxt.done == 0)
            return t + 1, state, ret, alive

        carry = (jnp.zeros((), jnp.int32), state, jnp.zeros((n,), jnp.float32), jnp.ones((n,), bool))
        return jax.lax.while_loop(cond, body, carry)[2]

    rollout_runs = jax.vmap(rollout, in_axes=(0, 0, None, None))
    return Evaluator(env=env, act_fn=act_fn, episode_length=T, rollout=rollout, rollout_runs=rollout_runs,
                     jit_rollout=jax.jit(rollout), jit_rollout_runs=jax.jit(rollout_runs))


def _value_evaluator(env, act_slots, act_fn, value_fn, T: int, gamma: float) -> Evaluator:
    """make_evaluator with the value diagnostic: the same episodes (the same returns) plus
    VALUE_STATS per slot, accumulated in the loop's carry."""
    H = value_horizon(gamma)
    t_cut = 0 if H is None else max(T - H, 0)  # states t < t_cut count even if the episode is cut at T
    q_slots = jax.vmap(value_fn, in_axes=(None, None, 0, 0, None))

    def rollout(params, head, omegas, keys):
        actor_p, critic_p = params
        state = jax.vmap(env.reset)(keys, omegas)
        n = omegas.shape[0]
        z = jnp.zeros((n,), jnp.float32)

        def cond(carry):
            t, _, _, alive, _ = carry
            return (t < T) & jnp.any(alive)

        def body(carry):
            t, state, ret, alive, acc = carry
            q1, qm = q_slots(critic_p, actor_p, state.obs, state.info["omega"], head)
            nxt = jax.vmap(env.step)(state, act_slots(actor_p, state.obs, head))
            r = jnp.where(alive, nxt.reward, 0.0)  # where, not *: a NaN reward must not leak
            early = t < t_cut
            ce, cl = alive & early, alive & ~early  # counted whatever happens / only if it terminates
            e_e = gamma * acc["e_e"] + ce
            e_l = gamma * acc["e_l"] + cl
            first = t == 0
            acc = {
                "e_e": e_e, "e_l": e_l,
                "g_e": acc["g_e"] + r * e_e, "g_l": acc["g_l"] + r * e_l,
                "q_e": acc["q_e"] + jnp.where(ce, q1, 0.0), "q_l": acc["q_l"] + jnp.where(cl, q1, 0.0),
                "m_e": acc["m_e"] + jnp.where(ce, qm, 0.0), "m_l": acc["m_l"] + jnp.where(cl, qm, 0.0),
                "n_e": acc["n_e"] + ce, "n_l": acc["n_l"] + cl,
                "q0": jnp.where(first, q1, acc["q0"]), "m0": jnp.where(first, qm, acc["m0"]),
                "g0": acc["g0"] + acc["disc"] * r, "disc": acc["disc"] * gamma,
                "term": acc["term"] | (alive & (nxt.done != 0) & (nxt.info["truncation"] == 0)),
            }
            state = tree_where(alive, nxt, state)
            alive = alive & (nxt.done == 0)
            return t + 1, state, ret + r, alive, acc

        acc = {k: z for k in ("e_e", "e_l", "g_e", "g_l", "q_e", "q_l", "m_e", "m_l", "n_e", "n_l", "q0", "m0", "g0")}
        acc.update(disc=jnp.ones((n,), jnp.float32), term=jnp.zeros((n,), bool))
        carry = (jnp.zeros((), jnp.int32), state, z, jnp.ones((n,), bool), acc)
        _, _, ret, _, a = jax.lax.while_loop(cond, body, carry)
        late = a["term"].astype(jnp.float32)  # the late states count where nothing was cut
        stats = jnp.stack([a["q_e"] + late * a["q_l"], a["m_e"] + late * a["m_l"], a["g_e"] + late * a["g_l"],
                           a["n_e"] + late * a["n_l"], a["q0"], a["m0"], a["g0"], late])  # (F, S)
        return ret, stats

    rollout_runs = jax.vmap(rollout, in_axes=(0, 0, None, None))
    return Evaluator(env=env, act_fn=act_fn, episode_length=T, rollout=rollout, rollout_runs=rollout_runs,
                     jit_rollout=jax.jit(rollout), jit_rollout_runs=jax.jit(rollout_runs), with_value=True)


def critic_label(algo: str) -> str:
    """Which critic the diagnostic's Q is, by algo (eval.json's value_bias.critic): the family's
    registry entry says (``Entry.critic_labels``)."""
    from expectjax import algos as algos_lib

    return algos_lib.critic_label(algo)


def summarize_value(stats, gamma: float, episode_length: int, algo: str = "") -> dict:
    """The diagnostic of one policy at one omega from its per-episode VALUE_STATS ``(F, E)``:
    Q and G averaged over every counted state of the episodes (pooled), their difference, and
    the initial states' Q0 and G0 (mean over episodes)."""
    s = dict(zip(VALUE_STATS, np.asarray(stats, np.float64)))
    n = float(s["n_states"].sum())
    q = s["q_sum"].sum() / n if n else np.nan
    qm = s["q_min_sum"].sum() / n if n else np.nan
    g = s["g_sum"].sum() / n if n else np.nan
    H = value_horizon(gamma)
    return {
        "critic": critic_label(algo), "gamma": gamma, "horizon": H, "episode_length": int(episode_length),
        "n_states": int(n), "terminated_fraction": _num(s["terminated"].mean()),
        "q": _num(q), "q_min": _num(qm), "g": _num(g), "bias": _num(q - g), "bias_min": _num(qm - g),
        "rel_bias": _num((q - g) / abs(g)) if n and abs(g) > 1e-8 else None,
        "q0": _num(s["q0"].mean()), "q_min0": _num(s["q_min0"].mean()), "g0": _num(s["g0"].mean()),
        "bias0": _num(s["q0"].mean() - s["g0"].mean()),
    }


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


def summarize(returns: np.ndarray) -> dict:
    """Per-point mean and std over episodes, worst = min_k R_k, average = mean_k R_k, argmin.

    ``returns`` has shape ``(..., K, E)``; the leading axes (runs) are kept.
    """
    r = np.asarray(returns, np.float64)
    mean = r.mean(axis=-1)
    return {
        "mean": mean,
        "std": r.std(axis=-1),
        "worst": mean.min(axis=-1),
        "average": mean.mean(axis=-1),
        "worst_index": mean.argmin(axis=-1),
    }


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
    D = _set_dim(uset)
    ref = np.asarray(uset.reference, np.float32).reshape(1, D)
    points = ref[:0] if nominal_only or D == 0 else np.asarray(uset.grid(points_per_dim), np.float32).reshape(-1, D)
    returns, chunk = run_slots(ev, params, head, np.concatenate([points, ref], axis=0), key, episodes=episodes,
                               chunk_size=chunk_size, memory_bytes=memory_bytes, progress=progress, desc=desc, mesh=mesh)
    grid = jax.tree_util.tree_map(lambda x: x[..., :-1, :], returns)  # with_value: (returns, stats) each
    return points, grid, jax.tree_util.tree_map(lambda x: x[..., -1, :], returns), chunk


# ------------------------------------------------------------------------------ impure shell
@dataclasses.dataclass
class EvalArgs:
    run: Optional[str] = None  # a finished output folder of `python -m expectjax.run` (required)
    grid: int = 10  # points per dimension of the uncertainty set (protocol: 10)
    episodes: int = 30  # episodes per grid point and at the nominal omega (protocol: 30)
    chunk: Optional[int] = None  # slots per policy per program call (default: from a memory estimate)
    seed: int = 0  # evaluation key: episode e starts from split(key(seed), episodes)[e] at every point
    episode_length: Optional[int] = None  # cap on steps per episode (default: the env's 1000); for smoke tests
    memory_mb: Optional[int] = None  # memory budget of the default chunk (default: 1/4 of the device's, 1 GiB on CPU)
    nominal_only: bool = False  # skip the grid (what Table 1 needs)
    auto_eval: str = "best_return"  # algo=auto: best_return (every head, the best reported) | best_weight (the bandit's head only)
    engine: str = "mjx"  # mjx (eval.json) | mujoco: Gymnasium's C MuJoCo (eval_mujoco.json) | both (+ eval_engines.json)
    progress: bool = True  # tqdm bar over chunks (stderr)


EVAL_FIELDS = tuple(f.name for f in dataclasses.fields(EvalArgs))
USAGE = """usage: python -m expectjax.evaluate run=OUTPUT_FOLDER [grid=10] [episodes=30] [chunk=N] [seed=0]
(installed: expectjax-evaluate run=OUTPUT_FOLDER ...)

Evaluates every run of a finished training folder (one vmapped program) on its env's
uncertainty set: per-point mean returns R_k, worst case min_k R_k, average mean_k R_k, and the
nominal score at the reference omega. Writes eval.json and eval.csv into the folder.
engine=mujoco plays the same policies, episodes and initial states on Gymnasium's C MuJoCo
(<Env>-v4, float64, the XML's solver) and writes eval_mujoco.json / eval_mujoco.csv;
engine=both writes both and eval_engines.json (MJX and C side by side, their differences).

Keys (default):"""


def parse_args(argv: Sequence[str]) -> EvalArgs:
    from expectjax.config import parse_dotlist

    args: EvalArgs = parse_dotlist(argv, EvalArgs, error=EvalError, example="run=runs/hopper1-td3 grid=10")
    validate_args(args)
    return args


def validate_args(a: EvalArgs) -> None:
    if not a.run:
        raise EvalError("run= is required: the output folder of a finished `python -m expectjax.run`")
    check_run_folder(a.run)
    if a.grid < 2:
        raise EvalError(f"grid must be >= 2 points per dimension (protocol: 10); got {a.grid}")
    if a.episodes < 1:
        raise EvalError(f"episodes must be >= 1 (protocol: 30); got {a.episodes}")
    if a.chunk is not None and a.chunk < 1:
        raise EvalError(f"chunk must be >= 1 slots; got {a.chunk}")
    if a.episode_length is not None and a.episode_length < 1:
        raise EvalError(f"episode_length must be >= 1; got {a.episode_length}")
    if a.memory_mb is not None and a.memory_mb < 1:
        raise EvalError(f"memory_mb must be >= 1; got {a.memory_mb}")
    if a.auto_eval not in AUTO_EVAL:
        raise EvalError(f"auto_eval={a.auto_eval!r} is not known; accepted: {', '.join(AUTO_EVAL)}")
    if a.engine not in ENGINES:
        raise EvalError(f"engine={a.engine!r} is not known; accepted: {', '.join(ENGINES)}")
    if a.engine != "mjx":
        check_c_engine(RunFolder(a.run).read_config().get("env"), a.engine)


def check_c_engine(env_name, engine: str) -> None:
    """engine=mujoco / both needs an env with a Gymnasium v4 counterpart (not the toy): its
    record's capability."""
    from expectjax.envs import records
    from expectjax.mujoco_c import GYM_IDS

    try:
        ok = records.GYM_REFERENCE in records.capabilities(str(env_name))
    except KeyError:
        ok = False
    if not ok:
        raise EvalError(f"engine={engine} needs a MuJoCo env ({', '.join(GYM_IDS)} or one of their sets); "
                        f"this run's env is {env_name!r}")


def check_run_folder(folder) -> Path:
    p = Path(folder)
    if not p.is_dir():
        raise EvalError(f"run={str(folder)!r}: no such folder")
    rf = RunFolder(p)
    missing = [f.name for f in (rf.config, rf.runs) if not f.is_file()]
    if missing:
        raise EvalError(f"run={str(folder)!r} is not a training output folder: missing {', '.join(missing)}")
    absent = [str(rf.params(r["index"], r["name"]).relative_to(p)) for r in rf.read_runs()
              if not rf.params(r["index"], r["name"]).is_file()]
    if absent:
        raise EvalError(f"run={str(folder)!r} is not finished: missing {', '.join(absent[:3])}"
                        + (f" and {len(absent) - 3} more" if len(absent) > 3 else ""))
    return p


@dataclasses.dataclass
class LoadedRuns:
    config: Any
    env: Any
    trainer: Any
    runs: list  # runs.json rows
    actor: Any  # actor params stacked on a leading run axis
    head: np.ndarray  # (R,) int32
    critic: Any = None  # critic params stacked on a leading run axis (None: no value diagnostic)


def load_run_folder(folder) -> LoadedRuns:
    """Config, env, trainer and every run's actor parameters (stacked) of a training folder."""
    from flax import serialization

    from expectjax import config as config_lib
    from expectjax.envs.registry import make_env
    from expectjax.train import make_train

    rf = RunFolder(check_run_folder(folder))
    config = config_lib.from_dict(rf.read_config())
    runs = rf.read_runs()
    env = make_env(config)
    trainer = make_train(config, env)
    actors, critics, heads = [], [], []
    for r in runs:
        blob = rf.params(r["index"], r["name"]).read_bytes()
        d = serialization.msgpack_restore(blob)
        actors.append(d["actor"])
        critics.append(d["critic"])
        heads.append(int(np.asarray(d["head"])))
    stack = lambda *xs: np.stack([np.asarray(x) for x in xs])  # noqa: E731
    actor = jax.tree_util.tree_map(stack, *actors)
    critic = jax.tree_util.tree_map(stack, *critics)
    return LoadedRuns(config, env, trainer, runs, actor, np.asarray(heads, np.int32), critic)


def _set_dim(uset: UncertaintySetLike) -> int:
    return int(np.asarray(uset.reference).reshape(-1).shape[0])


def _num(x) -> Optional[float]:
    x = float(x)
    return x if np.isfinite(x) else None


def evaluate_run_folder(folder, grid: int = 10, episodes: int = 30, *, seed: int = 0, chunk: Optional[int] = None,
                        episode_length: Optional[int] = None, memory_mb: Optional[int] = None,
                        nominal_only: bool = False, progress: bool = True, write: bool = True, mesh=None,
                        auto_eval: str = "best_return", engine: str = "mjx") -> dict:
    """Evaluates every run of a finished training folder and (``write``) writes eval.json and
    eval.csv into it (atomically). Returns the eval.json dict.

    The grid and the reference omega are evaluated together: one compiled program, all runs
    vmapped. A base env with no uncertainty set (D = 0) gets the nominal evaluation only.
    ``mesh``: the slots split over its devices (:func:`run_slots`). ``auto_eval``: which heads of
    an AutoExpectRL run are evaluated (module docstring). ``engine``: see :func:`evaluate_runs`.
    """
    validate_args(EvalArgs(run=str(folder), grid=grid, episodes=episodes, chunk=chunk, seed=seed,
                           episode_length=episode_length, memory_mb=memory_mb, auto_eval=auto_eval, engine=engine))
    t0 = time.time()
    return evaluate_runs(load_run_folder(folder), folder, grid, episodes, seed=seed, chunk=chunk,
                         episode_length=episode_length, memory_mb=memory_mb, nominal_only=nominal_only,
                         progress=progress, write=write, mesh=mesh, t0=t0, auto_eval=auto_eval, engine=engine)


def evaluate_runs(loaded: LoadedRuns, folder, grid: int = 10, episodes: int = 30, *, seed: int = 0,
                  chunk: Optional[int] = None, episode_length: Optional[int] = None, memory_mb: Optional[int] = None,
                  nominal_only: bool = False, progress: bool = True, write: bool = True, mesh=None,
                  evaluator: Optional[Evaluator] = None, t0: Optional[float] = None,
                  auto_eval: str = "best_return", engine: str = "mjx", arrays: Optional[dict] = None) -> dict:
    """:func:`evaluate_run_folder` of runs held in memory: ``loaded`` carries the config, env,
    trainer, runs.json rows and the stacked actor parameters and heads (as
    :func:`load_run_folder` returns them, or as ``python -m expectjax.run eval=true`` holds them
    after training); eval.json and eval.csv go to ``folder``. ``evaluator``: one already built
    for this env and trainer (its compiled chunk programs are reused; default episode length).

    ``engine``: ``"mjx"`` (the engine's physics; eval.json / eval.csv), ``"mujoco"`` (the same
    policies, episodes and initial states on Gymnasium's C MuJoCo, :mod:`expectjax.cross_engine`;
    eval_mujoco.json / eval_mujoco.csv, no value diagnostic) or ``"both"`` (both files and
    eval_engines.json: :func:`compare_engines`; returns ``{"mjx": ..., "mujoco": ...,
    "comparison": ...}``). ``arrays``: a dict that receives the reported per-episode returns
    ``grid (R, K, E)`` and ``nominal (R, E)``.
    """
    t0 = time.time() if t0 is None else t0
    if engine == "both":
        kw = dict(grid=grid, episodes=episodes, seed=seed, chunk=chunk, episode_length=episode_length,
                  memory_mb=memory_mb, nominal_only=nominal_only, progress=progress, write=write, mesh=mesh,
                  auto_eval=auto_eval)
        am, ac = {}, {}
        res_m = evaluate_runs(loaded, folder, evaluator=evaluator, t0=t0, engine="mjx", arrays=am, **kw)
        res_c = evaluate_runs(loaded, folder, engine="mujoco", arrays=ac, **kw)
        comp = compare_engines(res_m, res_c, am, ac)
        comp["wall_s"] = round(time.time() - t0, 2)
        if write:
            write_json_atomic(RunFolder(folder).eval_engines_json, comp)
        return {"engine": "both", "mjx": res_m, "mujoco": res_c, "comparison": comp}
    if engine not in ("mjx", "mujoco"):
        raise EvalError(f"engine={engine!r} is not known; accepted: {', '.join(ENGINES)}")
    c_engine = engine == "mujoco"
    env = loaded.env
    uset: UncertaintySetLike = env.uset
    D = _set_dim(uset)
    nominal_only = nominal_only or D == 0
    names = list(uset.names)
    ref = np.asarray(uset.reference, np.float32).reshape(D)
    if D == 0 and progress:
        print(f"expectjax.evaluate: env {loaded.config.env!r} has no uncertainty set: nominal evaluation only",
              file=sys.stderr)
    gamma = float(loaded.config.gamma)
    value = loaded.critic is not None and not c_engine  # the value-estimation diagnostic (module docstring)
    if c_engine:
        ev = None
    elif evaluator is not None and episode_length is None and evaluator.with_value == value:
        ev = evaluator
    else:
        ev = make_evaluator(env, policy_fn(loaded.trainer), episode_length,
                            value_fn=value_fn(loaded.trainer) if value else None, gamma=gamma)
    R = len(loaded.runs)
    from expectjax import algos as algos_lib

    arms = algos_lib.head_alphas(loaded.config)  # a policy of bandit-chosen heads (auto): each head's alpha
    H = len(arms) if arms is not None and auto_eval == "best_return" else 1
    actor, head, critic = loaded.actor, loaded.head, loaded.critic
    if H > 1:  # every head of every run as a policy of its own: run-major, R * H policies
        rep = lambda t: jax.tree_util.tree_map(lambda x: np.repeat(np.asarray(x), H, axis=0), t)  # noqa: E731
        actor, critic = rep(actor), (rep(critic) if value else None)
        head = np.tile(np.arange(H, dtype=np.int32), R)
    if c_engine:
        points, grid_ret, nom_ret, chunk_used = c_grid_and_reference(
            loaded.trainer, env, actor, head, points_per_dim=grid, episodes=episodes, seed=seed,
            nominal_only=nominal_only, episode_length=episode_length, chunk_size=chunk, progress=progress,
            desc=f"eval {loaded.config.env} (mujoco)")
        episode_length_used = int(env.episode_length if episode_length is None else episode_length)
    else:
        points, grid_ret, nom_ret, chunk_used = grid_and_reference(  # (K, D), (R*H, K, E), (R*H, E)
            ev, (actor, critic) if value else actor, head, points_per_dim=grid, episodes=episodes,
            key=jax.random.key(seed), nominal_only=nominal_only, chunk_size=chunk,
            memory_bytes=None if memory_mb is None else memory_mb << 20, progress=progress,
            desc=f"eval {loaded.config.env}", mesh=mesh)
        episode_length_used = ev.episode_length
    if value:  # VALUE_STATS at the reference: (R*H, F, E)
        (grid_ret, _), (nom_ret, nom_stats) = grid_ret, nom_ret
    per_head = None
    if H > 1:
        grid_ret, nom_ret, per_head, best = _best_heads(grid_ret, nom_ret, R, H, nominal_only, arms)
        chosen = best
        if value:  # the diagnostic of the head that is reported
            nom_stats = np.asarray(nom_stats).reshape((R, H) + np.shape(nom_stats)[1:])[np.arange(R), best]
    else:
        chosen = loaded.head
    s = summarize(grid_ret) if not nominal_only else None
    out_runs = []
    for i, r in enumerate(loaded.runs):
        row = {"index": r["index"], "seed": r["seed"], "alpha": r.get("alpha"), "name": r["name"],
               "head": int(chosen[i]),
               "nominal": {"mean": _num(nom_ret[i].mean()), "std": _num(nom_ret[i].std()), "episodes": episodes}}
        if value:
            row["value_bias"] = summarize_value(nom_stats[i], gamma, episode_length_used, loaded.config.algo)
        if s is not None:
            row.update({
                "worst": _num(s["worst"][i]),
                "average": _num(s["average"][i]),
                "worst_point": points[s["worst_index"][i]].tolist(),
                "per_point_mean": [_num(x) for x in s["mean"][i]],
                "per_point_std": [_num(x) for x in s["std"][i]],
            })
        else:
            row.update({"worst": None, "average": None, "worst_point": None, "per_point_mean": None, "per_point_std": None})
        if arms is not None:
            row["auto_eval"] = auto_eval
            row["bandit_head"] = int(loaded.head[i])  # the bandit's highest-weight head at the end of training
            if per_head is not None:
                row["heads"] = per_head[i]
        out_runs.append(row)
    result = {
        "run_folder": str(folder),
        "env": loaded.config.env,
        "algo": loaded.config.algo,
        "dr": loaded.config.dr,
        "nominal_only": bool(nominal_only),
        "set": {"name": uset.name, "names": names, "low": np.asarray(uset.low).tolist(),
                "high": np.asarray(uset.high).tolist(), "reference": ref.tolist()},
        "eval": {"grid": None if nominal_only else grid, "episodes": episodes, "seed": seed, "chunk": chunk_used,
                 "runs_per_program": len(loaded.runs) * H, "auto_eval": auto_eval if arms is not None else None,
                 "engine": engine, "physics": C_PHYSICS if c_engine else MJX_PHYSICS.format(**_solver(env)),
                 "device": "cpu (MuJoCo C); policy on " + str(jax.devices()[0]) if c_engine else str(jax.devices()[0]),
                 "episode_length": episode_length_used, "points": int(points.shape[0]),
                 "compile_cache": compile_cache.stats(),
                 "protocol": "R_k = mean return over episodes at grid point k; worst = min_k R_k; average = mean_k R_k; "
                             "deterministic policy; episode e uses reset key split(key(seed), episodes)[e] at every point",
                 **({"value_bias": "at the reference omega: the critic's Q(s, mu(s)) averaged over the evaluation "
                                   "episodes' states against the discounted return G that followed them (states cut "
                                   "by the time limit within the discount horizon left out); q0 / g0 at the initial "
                                   "states"} if value else {})},
        "points": points.tolist(),
        "runs": out_runs,
        "wall_s": round(time.time() - t0, 2),
    }
    if arrays is not None:
        arrays.update(grid=np.asarray(grid_ret), nominal=np.asarray(nom_ret))
    if write:
        rf = RunFolder(folder)
        write_text_atomic(rf.eval_csv_of(engine), _csv_text(result, grid_ret, nom_ret))
        write_json_atomic(rf.eval_json_of(engine), result)
    return result


C_PHYSICS = "MuJoCo C through Gymnasium's <Env>-v4 (float64, the XML's solver settings)"
MJX_PHYSICS = "MJX (float32, {iterations} solver / {ls_iterations} line-search iterations)"


def _solver(env) -> dict:
    opt = getattr(getattr(env, "sys", None), "opt", None)
    return {"iterations": getattr(opt, "iterations", "no"), "ls_iterations": getattr(opt, "ls_iterations", "no")}


def c_grid_and_reference(trainer, env, actor, head, *, points_per_dim: int, episodes: int, seed: int,
                         nominal_only: bool = False, episode_length: Optional[int] = None,
                         chunk_size: Optional[int] = None, progress: bool = False, desc: str = "mujoco"):
    """:func:`grid_and_reference` on MuJoCo C (:func:`expectjax.mujoco_c.c_returns`): the
    same slots (points x episodes, the reference last), the same initial states, one jitted call
    of every stacked actor per step. Returns ``(points, grid (P, K, E), reference (P, E), chunk)``."""
    from expectjax import mujoco_c

    uset = env.uset
    D = _set_dim(uset)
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


def compare_engines(res_m: dict, res_c: dict, arrays_m: dict, arrays_c: dict) -> dict:
    """eval_engines.json: per run, MJX and MuJoCo C side by side (nominal mean, worst, average,
    per-point means) with their differences (C - MJX), and the per-episode return differences
    of the same episodes (same initial states) at the reference and over the grid."""
    from expectjax.mujoco_c import episode_differences

    runs = []
    for i, (m, c) in enumerate(zip(res_m["runs"], res_c["runs"])):
        diff = lambda a, b: None if a is None or b is None else _num(b - a)  # noqa: E731
        row = {"index": m["index"], "seed": m["seed"], "alpha": m["alpha"], "name": m["name"],
               "head": {"mjx": m["head"], "mujoco": c["head"]},
               "nominal": {"mjx": m["nominal"]["mean"], "mujoco": c["nominal"]["mean"],
                           "difference": diff(m["nominal"]["mean"], c["nominal"]["mean"])}}
        same_head = m["head"] == c["head"]
        if same_head:
            row["nominal"]["episodes"] = episode_differences(arrays_m["nominal"][i], arrays_c["nominal"][i])
        for key in ("worst", "average"):
            row[key] = {"mjx": m[key], "mujoco": c[key], "difference": diff(m[key], c[key])}
        if m["per_point_mean"] is not None:
            row["worst_point"] = {"mjx": m["worst_point"], "mujoco": c["worst_point"]}
            row["per_point_mean"] = {"mjx": m["per_point_mean"], "mujoco": c["per_point_mean"],
                                     "difference": [diff(a, b) for a, b in zip(m["per_point_mean"], c["per_point_mean"])]}
            if same_head:
                row["grid_episodes"] = episode_differences(arrays_m["grid"][i], arrays_c["grid"][i])
        runs.append(row)
    return {"run_folder": res_m["run_folder"], "env": res_m["env"], "algo": res_m["algo"], "points": res_m["points"],
            "set": res_m["set"],
            "eval": {k: res_m["eval"][k] for k in ("grid", "episodes", "seed", "episode_length", "points")},
            "physics": {"mjx": res_m["eval"]["physics"], "mujoco": res_c["eval"]["physics"]},
            "protocol": "the same deterministic policies and episodes on both engines: episode e starts from the "
                        "engine's reset state of key split(key(seed), episodes)[e] on both; difference = MuJoCo C - "
                        "MJX; episodes: per-episode differences of the reported head (where both engines report "
                        "the same head)",
            "runs": runs}


def _best_heads(grid_ret, nom_ret, R: int, H: int, nominal_only: bool, arms):
    """Per run, every head's scores and the best head's returns (module docstring).

    ``grid_ret (R*H, K, E)`` and ``nom_ret (R*H, E)`` are run-major. Returns the best heads'
    ``(grid (R, K, E), nominal (R, E))``, per run the list of every head's scores, and the best
    head of each run (ties: the lowest index).
    """
    grid_ret = np.asarray(grid_ret).reshape((R, H) + np.shape(grid_ret)[1:])
    nom_ret = np.asarray(nom_ret).reshape(R, H, -1)
    nominal = nom_ret.mean(-1)  # (R, H)
    if nominal_only:
        score = nominal
    else:
        s = summarize(grid_ret)  # (R, H) worst / average
        score = s["average"]
    best = np.argmax(np.where(np.isfinite(score), score, -np.inf), axis=1).astype(np.int32)
    per_head = []
    for i in range(R):
        rows = []
        for h in range(H):
            rows.append({"head": h, "alpha": float(arms[h]), "nominal": _num(nominal[i, h]),
                         "worst": None if nominal_only else _num(s["worst"][i, h]),
                         "average": None if nominal_only else _num(s["average"][i, h]), "best": bool(h == best[i])})
        per_head.append(rows)
    idx = np.arange(R)
    return grid_ret[idx, best], nom_ret[idx, best], per_head, best


def _csv_text(result: dict, grid_ret: np.ndarray, nom_ret: np.ndarray) -> str:
    """One row per run x grid point (the nominal point alone when there is no grid)."""
    names = result["set"]["names"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["run", "seed", "alpha", *names, "mean_return", "std_return"])
    for i, r in enumerate(result["runs"]):
        alpha = "" if r["alpha"] is None else r["alpha"]
        if result["nominal_only"]:
            w.writerow([r["index"], r["seed"], alpha, *result["set"]["reference"], nom_ret[i].mean(), nom_ret[i].std()])
            continue
        for k, pt in enumerate(result["points"]):
            w.writerow([r["index"], r["seed"], alpha, *[f"{x:.6g}" for x in pt], grid_ret[i, k].mean(), grid_ret[i, k].std()])
    return buf.getvalue()


def _help() -> str:
    lines = [USAGE]
    for f in dataclasses.fields(EvalArgs):
        lines.append(f"  {f.name}={f.default}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help", "help") for a in argv):
        print(_help())
        return 0
    try:
        a = parse_args(argv)
    except EvalError as e:
        print(f"expectjax.evaluate: error: {e}", file=sys.stderr)
        return 2
    compile_cache.enable()
    res = evaluate_run_folder(a.run, a.grid, a.episodes, seed=a.seed, chunk=a.chunk, episode_length=a.episode_length,
                              memory_mb=a.memory_mb, nominal_only=a.nominal_only, progress=a.progress,
                              auto_eval=a.auto_eval, engine=a.engine)
    rf = RunFolder(a.run)
    if a.engine == "both":
        for r in res["comparison"]["runs"]:
            msg = f"{r['name']}: nominal mjx {_fmt(r['nominal']['mjx'])} mujoco {_fmt(r['nominal']['mujoco'])}"
            for key in ("worst", "average"):
                if r[key]["mjx"] is not None:
                    msg += f", {key} mjx {_fmt(r[key]['mjx'])} mujoco {_fmt(r[key]['mujoco'])}"
            print(msg)
        print(f"wrote {rf.eval_json}, {rf.eval_json_of('mujoco').name}, {rf.eval_engines_json.name} and the csv files "
              f"({res['comparison']['wall_s']} s)", file=sys.stderr)
        return 0
    for r in res["runs"]:
        msg = f"{r['name']}: nominal {r['nominal']['mean']:.2f}"
        if r["worst"] is not None:
            msg += f", worst {r['worst']:.2f} at {r['worst_point']}, average {r['average']:.2f}"
        if r.get("heads"):
            msg += " (best head " + str(r["head"]) + " of " + ", ".join(
                f"{h['head']}: {h['average'] if h['average'] is not None else h['nominal']:.2f}" for h in r["heads"]) + ")"
        print(msg)
    print(f"wrote {rf.eval_json_of(a.engine)} and {rf.eval_csv_of(a.engine).name} ({res['wall_s']} s)", file=sys.stderr)
    return 0


def _fmt(x) -> str:
    return "nan" if x is None else f"{x:.2f}"

if __name__ == "__main__":
    sys.exit(main())
