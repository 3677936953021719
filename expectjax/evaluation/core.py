"""The pure core of the robust grid evaluation (the M2TD3 protocol): jax and numpy only, no I/O.

Protocol (the paper's Section 6, M2TD3's evaluation): the grid is
``linspace(low, high, 10)`` per dimension (K = 10, 100, 1000 points); at every point k the
deterministic policy plays ``episodes`` (30) episodes of up to ``episode_length`` (1000) steps;
``R_k`` is the mean return at point k, the worst case is ``min_k R_k`` and the average is
``mean_k R_k``. The nominal score (paper Table 1) is the mean of 30 episodes at the set's
reference omega.

:func:`make_evaluator` returns an :class:`Evaluator` whose ``rollout`` plays a batch of
(omega, key) slots in one ``lax.while_loop`` (``jax.vmap`` over slots inside; vmappable over
runs' parameters) and whose ``returns`` lays the (point x episode) slots out in fixed-size
chunks and maps over them (``lax.map``), so the whole evaluation is one jittable program of
bounded memory. :func:`summarize` and :func:`summarize_value` turn the per-episode outputs
into the reported scores. The chunked runner that calls the chunk programs from a Python loop
is :mod:`expectjax.evaluation.runner`; the command line and the run folder's files,
:mod:`expectjax.evaluate`.

Choices worth knowing:

* Episode ``e`` starts from the reset key ``jax.random.split(key, episodes)[e]`` at every
  grid point (common random numbers): the points differ in physics only, not in initial
  states, and the same holds across the runs evaluated together.
* An episode stops counting at its first ``done`` (termination or the env's time limit) or
  after ``episode_length`` steps; its state is then frozen, so a finished slot never feeds a
  fallen robot's state back into the physics. The loop exits as soon as every slot of the
  chunk is done (terminating envs such as Hopper at hard omegas finish early).
* Chunks: ``chunk_size`` slots per policy per program call; the last chunk is padded by
  repeating the last real slot and the padding is dropped (:func:`slot_layout`).
* ``std`` is the per-point standard deviation over episodes (ddof = 0).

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

import dataclasses
from typing import Any, Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from expectjax.algos.collector import tree_where

__all__ = [
    "VALUE_TAIL",
    "VALUE_STATS",
    "Evaluator",
    "make_evaluator",
    "policy_fn",
    "value_fn",
    "value_horizon",
    "episode_keys",
    "slot_layout",
    "critic_label",
    "summarize_value",
    "summarize",
    "set_dim",
    "json_float",
]

VALUE_TAIL = 0.01  # value diagnostic: a state counts if the cut-off tail's discount weight is at most this
VALUE_STATS = ("q_sum", "q_min_sum", "g_sum", "n_states", "q0", "q_min0", "g0", "terminated")  # per slot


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
        "n_states": int(n), "terminated_fraction": json_float(s["terminated"].mean()),
        "q": json_float(q), "q_min": json_float(qm), "g": json_float(g), "bias": json_float(q - g),
        "bias_min": json_float(qm - g),
        "rel_bias": json_float((q - g) / abs(g)) if n and abs(g) > 1e-8 else None,
        "q0": json_float(s["q0"].mean()), "q_min0": json_float(s["q_min0"].mean()), "g0": json_float(s["g0"].mean()),
        "bias0": json_float(s["q0"].mean() - s["g0"].mean()),
    }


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


def set_dim(uset) -> int:
    """The dimension D of an uncertainty set (0: a base env without one)."""
    return int(np.asarray(uset.reference).reshape(-1).shape[0])


def json_float(x) -> Optional[float]:
    """``float(x)``, or None where it is not finite (eval.json holds no NaN)."""
    x = float(x)
    return x if np.isfinite(x) else None
