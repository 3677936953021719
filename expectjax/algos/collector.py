"""The shared collector: env slots, auto-reset, the transition record.

Every algorithm collects the same way; what differs is asked of its :class:`Learner`:
the acting policy (``explore``), what an ended episode does to the learner and the slot's next
episode (``end_episodes``), and the omega each new episode plays at (``sample_omega``). During
the warm-up (``warmup`` True: fewer than ``learning_starts`` steps taken) actions are uniform
over [-1, 1] for every algorithm.

One batched env step of ``num_envs`` slots (keys split as ``noise, random, reset, learner``):

1. ``a = explore(obs)``, replaced by uniform actions in the warm-up; ``env.step`` on every slot;
2. ``end_episodes`` folds the slots that are done, in slot order, into the learner;
3. done slots restart: ``env.reset`` at ``sample_omega``'s omega (from the learner state after
   step 2), the others carry on; returns and lengths restart at 0;
4. the :class:`~expectjax.replay.Transition` of the step is returned for the replay (omega only
   where the learner stores it; ``term`` counts time-outs as terminal only where the learner
   says so).
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from expectjax.algos.base import Learner
from expectjax.replay import Transition

__all__ = ["Collector", "make_collector", "tree_where"]


def tree_where(cond, a, b):
    """Per env slot: a where cond else b (cond has the slot axis only)."""

    def pick(x, y):
        c = cond.reshape(cond.shape + (1,) * (x.ndim - cond.ndim))
        return jnp.where(c, x, y)

    return jax.tree_util.tree_map(pick, a, b)


@dataclasses.dataclass(frozen=True)
class Collector:
    reset_slots: Callable  # (ls, slots, key, warmup, reset_key) -> env states of every slot, at fresh omegas
    step: Callable  # (ts, key, warmup[, resets]) -> (ts, (transition, return_sum, n_done)): one batched env step
    scale_action: Callable  # [-1, 1] -> the env's control range
    reset_key: Callable  # step key -> the key step's reset_slots uses


def action_scaler(ctrlrange, xp=jnp) -> Callable:
    """The map from a policy's action in [-1, 1] to the control range ``ctrlrange`` ((A, 2), the
    env's ``actuator_ctrlrange``), ``lo + (a + 1) / 2 (hi - lo)`` in float32, in the array module
    ``xp`` (``jax.numpy`` inside programs, NumPy for MuJoCo C): the one scaling of the engine, the
    cross-engine evaluation and M2TD3's raw critic action."""
    ctrl = xp.asarray(np.asarray(ctrlrange, np.float32))
    lo, hi = ctrl[:, 0], ctrl[:, 1]

    def scale_action(a):
        return lo + (a + 1.0) * 0.5 * (hi - lo)

    return scale_action


def make_collector(env, learner: Learner, num_envs: int) -> Collector:
    N = num_envs
    scale_action = action_scaler(env.sys.actuator_ctrlrange)

    def _split(key):  # a step's keys: noise, random actions, reset, learner
        return jax.random.split(key, 4)

    def reset_slots(ls, slots, key, warmup, reset_key=None):
        k_omega, k_reset = jax.random.split(key)
        omegas = learner.sample_omega(ls, slots, k_omega, N, warmup)
        keys = jax.random.split(k_reset, N)
        if reset_key is not None:  # one initial state per run (learner.fixed_reset)
            keys = jnp.broadcast_to(reset_key, (N,))
        return jax.vmap(env.reset)(keys, omegas)

    def step(ts, key, warmup, resets=None):
        """One batched env step of a run's TrainState ``ts`` (its env_state, ep_return,
        ep_length, learner, slots and reset_key fields): ``(ts, (transition, return_sum, n_done))``.
        ``resets``: the fresh env states of this step, computed ahead (``batched_resets``:
        ``reset_slots`` at this step's reset key), else computed here."""
        k_noise, k_rand, k_reset, k_learner = _split(key)
        obs = ts.env_state.obs
        a = learner.explore(ts.learner, ts.slots, obs, k_noise)
        a = jnp.where(warmup, jax.random.uniform(k_rand, a.shape, minval=-1.0, maxval=1.0), a)
        nxt = jax.vmap(env.step)(ts.env_state, scale_action(a))
        done = nxt.done > 0
        term = nxt.done if learner.timeouts_terminal else nxt.done * (1.0 - nxt.info["truncation"])
        ep_return = ts.ep_return + nxt.reward
        ep_length = ts.ep_length + 1
        ls, slots = learner.end_episodes(ts.learner, ts.slots, done, ep_return, ep_length, warmup, k_learner)
        transition = Transition(obs, a, nxt.reward, nxt.obs, term, ts.env_state.info["omega"] if learner.store_omega else None)
        ts = ts.replace(
            env_state=tree_where(done, reset_slots(ls, slots, k_reset, warmup, ts.reset_key) if resets is None else resets, nxt),
            ep_return=jnp.where(done, 0.0, ep_return),
            ep_length=jnp.where(done, 0, ep_length),
            learner=ls,
            slots=slots,
        )
        return ts, (transition, jnp.sum(jnp.where(done, ep_return, 0.0)), jnp.sum(done))

    def reset_key(key):
        """The reset key ``step`` derives from its key."""
        return _split(key)[2]

    return Collector(reset_slots=reset_slots, step=step, scale_action=scale_action, reset_key=reset_key)
