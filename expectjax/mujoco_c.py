"""Episodes on MuJoCo's C engine: Gymnasium's ``<Env>-v4`` envs stepped in a Python loop, one
batched policy call per step for every episode slot (the C side of :mod:`expectjax.cross_engine`,
which describes the protocol; :mod:`expectjax.evaluate` uses it for ``engine=mujoco``).

Each slot is Gymnasium's unwrapped ``<Env>-v4`` env (its XML from the installed wheel, its
observation, reward and termination code, float64, the XML's own solver settings), with omega
written by :meth:`UncertaintySet.apply_mujoco` and the engine's reset state written with
``set_state``. Imports neither MJX nor torch at module level (Gymnasium when a slot is built).
"""

from __future__ import annotations

import functools
import warnings
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from expectjax.algos.collector import action_scaler
from expectjax.envs.records import RECORDS

__all__ = ["GYM_IDS", "DEFAULT_CHUNK", "CEngine", "c_engine", "initial_states", "c_returns", "run_policy",
           "episode_differences"]

GYM_IDS = {r.name: r.gym_id for r in RECORDS}  # engine base env -> Gymnasium id
DEFAULT_CHUNK = 512  # C episode slots stepped together (each a Gymnasium env of its own)


def _mjx_env(env, **overrides):
    """An engine env from a name (``envs.make``, one object per name and overrides) or an env
    object as it is."""
    if isinstance(env, str):
        return _make_env(env, tuple(sorted(overrides.items())))
    return env


@functools.lru_cache(maxsize=16)
def _make_env(name: str, overrides: tuple):
    from expectjax import envs

    return envs.make(name, **dict(overrides))


def _base_name(env) -> str:
    base = env.uset.env
    if base not in GYM_IDS:
        raise ValueError(f"env {env.uset.name!r} has no MuJoCo C counterpart (Gymnasium v4 envs: "
                         f"{', '.join(GYM_IDS)} and their sets)")
    return base


class CEngine:
    """Gymnasium ``<Env>-v4`` envs (unwrapped, C MuJoCo) for the slots of one engine env.

    ``envs(n)`` hands out ``n`` of them, built once and reused (an omega is written in full at
    every episode start, so a reused env carries nothing over).
    """

    def __init__(self, env):
        self.env = env
        self.base = _base_name(env)
        self.uset = env.uset
        self.kwargs = {}
        if self.base == "ant":
            self.kwargs["use_contact_forces"] = bool(getattr(env, "use_contact_forces", False))
        self._pool: list = []

    def make(self):
        import gymnasium

        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            g = gymnasium.make(GYM_IDS[self.base], **self.kwargs).unwrapped
            g.reset(seed=0)  # seeds its np_random; the state is replaced at every episode start
        return g

    def envs(self, n: int) -> list:
        while len(self._pool) < n:
            self._pool.append(self.make())
        return self._pool[:n]

    @property
    def ctrlrange(self) -> np.ndarray:
        return np.asarray(self.envs(1)[0].model.actuator_ctrlrange, np.float32)


def c_engine(env, **overrides) -> CEngine:
    """The C engine of an engine env (name or object; one per env object, its Gymnasium envs reused)."""
    return _c_engine(_mjx_env(env, **overrides))


@functools.lru_cache(maxsize=8)
def _c_engine(env) -> CEngine:
    return CEngine(env)


def initial_states(env, keys) -> tuple[np.ndarray, np.ndarray]:
    """``(qpos (S, nq), qvel (S, nv))`` float32: the engine's reset noise for each reset key, the
    very qpos / qvel ``env.reset(key, omega)`` starts from (it splits the key the same way)."""

    def one(key):
        rng_q, rng_v = jax.random.split(key)
        return env._reset_qpos_qvel(rng_q, rng_v)

    qpos, qvel = jax.jit(jax.vmap(one))(keys)
    return np.asarray(qpos, np.float32), np.asarray(qvel, np.float32)


def c_returns(policy: Callable, engine: CEngine, omegas, episodes: int, seed: int, *, max_steps: int = 1000,
              n_policies: int = 1, chunk: Optional[int] = None, progress: bool = False,
              desc: str = "mujoco") -> np.ndarray:
    """Per-episode returns ``(n_policies, K, episodes)`` float64 of ``n_policies`` policies on C MuJoCo.

    ``policy(obs (P, N, obs_dim) float32) -> actions (P, N, act_dim)`` in [-1, 1], P =
    ``n_policies``: one call per step for the N slots of a chunk of every policy. ``omegas (K, D)``;
    slot ``s = k * episodes + e`` plays episode e at point k (point-major, as the MJX
    evaluation). ``chunk``: slots per policy stepped together (default: all, at most
    DEFAULT_CHUNK // n_policies).
    """
    from tqdm.auto import tqdm

    omegas = np.asarray(omegas, np.float32)
    omegas = omegas.reshape(omegas.shape[0], engine.uset.dim)  # (K, D), D = 0 for a base env
    K, P, T = omegas.shape[0], int(n_policies), int(max_steps)
    if T < 1 or episodes < 1 or P < 1:
        raise ValueError(f"max_steps, episodes and n_policies must be >= 1; got {T}, {episodes}, {P}")
    n = K * episodes
    qpos0, qvel0 = initial_states(engine.env, jax.random.split(jax.random.key(seed), episodes))
    C = int(chunk) if chunk is not None else max(1, min(n, DEFAULT_CHUNK // P))
    scale_action = action_scaler(engine.ctrlrange, np)  # the engine's, in float32
    out = np.zeros((P, n), np.float64)
    n_chunks = -(-n // C)
    for c in tqdm(range(n_chunks), desc=desc, unit="chunk", disable=not progress, dynamic_ncols=True):
        slots = np.arange(c * C, min(n, (c + 1) * C))
        m = len(slots)
        gyms = engine.envs(P * m)  # sim i plays policy i // m, slot slots[i % m]
        obs = []
        for i, g in enumerate(gyms):
            s = slots[i % m]
            k, e = divmod(int(s), episodes)
            engine.uset.apply_mujoco(g.model, omegas[k])
            g.set_state(qpos0[e].astype(np.float64), qvel0[e].astype(np.float64))
            obs.append(g._get_obs())
        obs = np.asarray(obs, np.float32)
        ret = np.zeros(P * m, np.float64)
        alive = np.ones(P * m, bool)
        for _ in range(T):
            if not alive.any():
                break
            a = np.asarray(policy(obs.reshape(P, m, -1)), np.float32).reshape(P * m, -1)
            a = scale_action(a)
            for i in np.flatnonzero(alive):
                o, r, terminated, _, _ = gyms[i].step(a[i].astype(np.float64))
                ret[i] += r
                obs[i] = o
                if terminated:
                    alive[i] = False
        out[:, slots] = ret.reshape(P, m)
    return out.reshape(P, K, episodes)


def _point(env, omega) -> np.ndarray:
    D = env.uset.dim
    omega = env.uset.reference if omega is None else omega
    omega = np.asarray(omega, np.float32).reshape(-1)
    if omega.shape != (D,):
        raise ValueError(f"omega must have {D} values for env {env.uset.name!r} ({', '.join(env.uset.names) or 'no set'});"
                         f" got {omega.shape[0]}")
    return omega[None]


def run_policy(trainer, actor, head) -> Callable:
    """The C-engine policy of a run folder's stacked actors: ``obs (P, N, obs_dim) -> actions``
    in [-1, 1] of the P actors ``actor`` (leading axis P) with heads ``head (P,)``, one jitted
    call (vmapped over policies and slots)."""
    per_slot = jax.vmap(trainer.act, in_axes=(None, 0, None))
    fn = jax.jit(jax.vmap(per_slot, in_axes=(0, 0, 0)))
    actor = jax.tree_util.tree_map(jnp.asarray, actor)
    head = jnp.asarray(head, jnp.int32)
    return lambda obs: fn(actor, jnp.asarray(obs, jnp.float32), head)


def episode_differences(mjx: np.ndarray, c: np.ndarray) -> dict:
    """Summary of per-episode return differences ``c - mjx`` (same episodes, same starts)."""
    d = np.asarray(c, np.float64) - np.asarray(mjx, np.float64)
    return {"mean": float(d.mean()), "mean_abs": float(np.abs(d).mean()), "max_abs": float(np.abs(d).max()),
            "rel_mean_abs": float(np.abs(d).mean() / max(1.0, float(np.abs(np.asarray(mjx, np.float64)).mean())))}
