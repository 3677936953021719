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
from typing import Callable, Optional

import jax
import jax.numpy as jnp
import numpy as np

from expectjax.algos.collector import action_scaler
from expectjax.mujoco_c import (GYM_IDS, CEngine, _mjx_env, _point, c_engine, c_returns, episode_differences,
                                initial_states)

__all__ = [
    "GYM_IDS",
    "CEngine",
    "c_engine",
    "initial_states",
    "c_returns",
    "episode_differences",
    "mujoco_returns",
    "mujoco_grid_returns",
    "mjx_returns",
    "mjx_grid_returns",
]


@functools.lru_cache(maxsize=8)
def _mjx_evaluator(policy: Callable, env, max_steps: int):
    """The MJX evaluator of a policy function on an env (one per policy object, env object and
    cap, so repeated calls reuse its compiled chunk program)."""
    from expectjax.evaluation.core import make_evaluator

    scale_action = action_scaler(env.sys.actuator_ctrlrange)

    def act(params, obs, head):  # one observation; vmapped over slots by the evaluator
        return scale_action(jnp.asarray(policy(obs[None]), jnp.float32)[0])

    return make_evaluator(env, act, max_steps)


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
    from expectjax.evaluation.runner import run_slots

    env = _mjx_env(env)
    ev = _mjx_evaluator(policy, env, int(max_steps))
    omegas = np.asarray(omegas, np.float32)
    omegas = omegas.reshape(omegas.shape[0], env.uset.dim)  # (K, D), D = 0 for a base env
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
