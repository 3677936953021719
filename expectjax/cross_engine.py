"""The same policies on MJX and on MuJoCo's C engine (Gymnasium's ``<Env>-v4``), same protocol.

The engine trains on MJX in float32 with capped solver iterations (``envs.SOLVER_DEFAULTS``);
the paper's baselines ran on C MuJoCo through Gymnasium. This module plays a policy on both
with the evaluation protocol of :mod:`expectjax.evaluate`:

* deterministic policy; episode ``e`` starts from the reset key ``split(key(seed), episodes)[e]``
  at every omega (common random numbers), and on BOTH engines from the same initial state: the
  engine's reset noise (:func:`initial_states`, float32) is written into Gymnasium's ``MjData``
  with ``set_state`` (which runs ``mj_forward``), so an episode differs between the engines
  only by their physics;
* an episode counts until its first termination (the v4 env's rule: Gymnasium's own
  ``terminated``) or ``max_steps`` steps (the 1000-step limit);
* omega is written into the C model as the benchmark does (:meth:`UncertaintySet.apply_mujoco`:
  ``model.body_mass[i]`` / ``model.geom_friction[i, 0]``, absolute values, derived constants
  left at their compiled values), the MJX model by :meth:`UncertaintySet.apply`.

The C side is Gymnasium's unwrapped ``<Env>-v4`` env (its XML from the installed wheel, its
observation, reward and termination code, float64, the XML's own solver: Newton with 100
iterations and 50 line-search iterations, HumanoidStandup's PGS), one env per episode slot,
stepped in a Python loop; ONE policy call per step serves every slot (every episode at every
omega, and every policy of a run folder). Ant's ``use_contact_forces`` follows the engine env
(on for ant1..3, off for ant).

Action convention (the engine's): a policy returns actions in [-1, 1]; they are mapped to the
actuators' control range with ``low + (a + 1) / 2 * (high - low)`` (``actuator_ctrlrange``,
the same XML on both engines) in float32, and MuJoCo clamps ``ctrl`` to that range itself.
For every env of the benchmark but HumanoidStandup ([-0.4, 0.4]) the range is [-1, 1], so the
mapping is the identity.

No torch here: a policy from another library is passed in as a function (``numpy -> numpy``
for :func:`mujoco_returns`, JAX-traceable for :func:`mjx_returns`).
"""

from __future__ import annotations

import functools
import warnings
from typing import Any, Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "ENGINES",
    "GYM_IDS",
    "CEngine",
    "c_engine",
    "initial_states",
    "c_returns",
    "mujoco_returns",
    "mujoco_grid_returns",
    "mjx_returns",
    "mjx_grid_returns",
    "run_policy",
    "episode_differences",
]

ENGINES = ("mjx", "mujoco", "both")  # expectjax.evaluate's engine= values
GYM_IDS = {"ant": "Ant-v4", "halfcheetah": "HalfCheetah-v4", "hopper": "Hopper-v4",
           "walker2d": "Walker2d-v4", "humanoidstandup": "HumanoidStandup-v4"}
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


@functools.lru_cache(maxsize=8)
def _mjx_evaluator(policy: Callable, env, max_steps: int):
    """The MJX evaluator of a policy function on an env (one per policy object, env object and
    cap, so repeated calls reuse its compiled chunk program)."""
    from expectjax.evaluate import make_evaluator

    ctrl = jnp.asarray(env.sys.actuator_ctrlrange, jnp.float32)
    lo, hi = ctrl[:, 0], ctrl[:, 1]

    def act(params, obs, head):  # one observation; vmapped over slots by the evaluator
        a = jnp.asarray(policy(obs[None]), jnp.float32)[0]
        return lo + (a + 1.0) * 0.5 * (hi - lo)

    return make_evaluator(env, act, max_steps)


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

    omegas = np.asarray(omegas, np.float32).reshape(-1, engine.uset.dim)
    K, P, T = omegas.shape[0], int(n_policies), int(max_steps)
    if T < 1 or episodes < 1 or P < 1:
        raise ValueError(f"max_steps, episodes and n_policies must be >= 1; got {T}, {episodes}, {P}")
    n = K * episodes
    qpos0, qvel0 = initial_states(engine.env, jax.random.split(jax.random.key(seed), episodes))
    C = int(chunk) if chunk is not None else max(1, min(n, DEFAULT_CHUNK // P))
    lo, hi = engine.ctrlrange[:, 0], engine.ctrlrange[:, 1]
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
            a = lo + (a + 1.0) * np.float32(0.5) * (hi - lo)  # the engine's scale_action, float32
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


def mujoco_grid_returns(policy: Callable, env, omegas, episodes: int, seed: int, max_steps: int = 1000, *,
                        chunk: Optional[int] = None, progress: bool = False) -> np.ndarray:
    """:func:`mujoco_returns` at every point of ``omegas (K, D)``: returns ``(K, episodes)``, one
    policy call per step for the slots of a chunk (all of them by default, up to DEFAULT_CHUNK)."""
    engine = env if isinstance(env, CEngine) else c_engine(env)
    batched = lambda obs: np.asarray(policy(np.asarray(obs[0])))[None]  # noqa: E731
    return c_returns(batched, engine, omegas, episodes, seed, max_steps=max_steps, chunk=chunk, progress=progress)[0]


def mujoco_returns(policy: Callable, env, episodes: int, seed: int, omega=None, max_steps: int = 1000, *,
                   chunk: Optional[int] = None) -> np.ndarray:
    """One return per episode (``(episodes,)`` float64) of ``policy`` on C MuJoCo (Gymnasium's
    ``<Env>-v4``, float64, the XML's solver settings).

    ``policy(obs: np.ndarray[E, obs_dim] float32) -> np.ndarray[E, act_dim]`` gives deterministic
    actions in [-1, 1], mapped to the control range inside (module docstring); it is called once
    per step for every episode together (E = ``episodes``, or ``chunk``). ``env``: an engine env
    name (``hopper``, ``walker2d``, ..., or a set such as ``hopper1``) or an engine env object;
    ``omega``: a parameter vector of that set (default: its reference; a base env has none).
    Episode e starts from the engine's reset state of key ``split(key(seed), episodes)[e]``:
    the same initial states as :func:`mjx_returns` and ``python -m expectjax.evaluate``.
    """
    e = env.env if isinstance(env, CEngine) else _mjx_env(env)
    return mujoco_grid_returns(policy, env if isinstance(env, CEngine) else e, _point(e, omega), episodes, seed,
                               max_steps, chunk=chunk)[0]


def mjx_grid_returns(policy: Callable, env, omegas, episodes: int, seed: int, max_steps: int = 1000, *,
                     chunk: Optional[int] = None, progress: bool = False) -> np.ndarray:
    """:func:`mjx_returns` at every point of ``omegas (K, D)``: ``(K, episodes)`` float32."""
    from expectjax.evaluate import run_slots

    env = _mjx_env(env)
    ev = _mjx_evaluator(policy, env, int(max_steps))
    omegas = np.asarray(omegas, np.float32).reshape(-1, env.uset.dim)
    returns, _ = run_slots(ev, jnp.zeros(()), 0, omegas, jax.random.key(seed), episodes=episodes,
                           chunk_size=chunk, progress=progress, desc="mjx")
    return np.asarray(returns)


def mjx_returns(policy: Callable, env, episodes: int, seed: int, omega=None, max_steps: int = 1000, *,
                chunk: Optional[int] = None, **overrides) -> np.ndarray:
    """One return per episode (``(episodes,)`` float32) of ``policy`` on the engine's MJX env.

    ``policy``: a JAX-traceable function ``obs[E, obs_dim] -> action[E, act_dim]`` in [-1, 1]
    (mapped to the control range as by :func:`mujoco_returns`); ``env``: an engine env name or
    object; ``overrides`` go to ``envs.make`` (``solver_iterations``, ``ls_iterations``; default
    the engine's capped solver, ``envs.SOLVER_DEFAULTS``). Same protocol and initial states as
    :func:`mujoco_returns`; with the engine's own actor these are the returns
    ``python -m expectjax.evaluate`` reports. Each call compiles one rollout program.
    """
    env = _mjx_env(env, **overrides)
    return mjx_grid_returns(policy, env, _point(env, omega), episodes, seed, max_steps, chunk=chunk)[0]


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

