"""On-device circular replay buffer as a pytree, with pure insert and sample.

A stored transition is a :class:`Transition`: the algorithm-agnostic record the collector
builds at every env step (``expectjax/algos/collector.py``). ``omega``, the physics parameter
the transition was collected under, is stored only by algorithms that read it (M2TD3's
omega-conditioned critic); elsewhere it is ``None`` and costs nothing.
"""

from __future__ import annotations

from typing import NamedTuple, Optional

import chex
import jax
import jax.numpy as jnp
from flax import struct

__all__ = ["Replay", "Transition", "init", "insert", "sample", "nbytes"]


class Transition(NamedTuple):
    obs: jax.Array  # (..., obs_dim)
    act: jax.Array  # (..., act_dim): the action the policy chose (in [-1, 1] for the TD3 family)
    rew: jax.Array  # (...,)
    next_obs: jax.Array  # (..., obs_dim): the true next observation, also at episode ends
    term: jax.Array  # (...,): 1.0 at terminal transitions (true terminations; time-outs too where the algorithm says so)
    omega: Optional[jax.Array] = None  # (..., d): the physics parameter of the slot, where stored


@struct.dataclass
class Replay:
    obs: jax.Array  # (capacity, obs_dim)
    act: jax.Array  # (capacity, act_dim), the policy's action in [-1, 1]
    rew: jax.Array  # (capacity,)
    next_obs: jax.Array  # (capacity, obs_dim): the true next observation, also at episode ends
    term: jax.Array  # (capacity,): 1.0 at true terminations only; time-outs bootstrap
    ptr: jax.Array  # () int32: next write position
    size: jax.Array  # () int32: filled entries, <= capacity
    omega: Optional[jax.Array] = None  # (capacity, d) or None (not stored)


def init(capacity: int, obs_dim: int, act_dim: int, omega_dim: int = 0) -> Replay:
    f = jnp.float32
    return Replay(
        obs=jnp.zeros((capacity, obs_dim), f),
        act=jnp.zeros((capacity, act_dim), f),
        rew=jnp.zeros((capacity,), f),
        next_obs=jnp.zeros((capacity, obs_dim), f),
        term=jnp.zeros((capacity,), f),
        ptr=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
        omega=jnp.zeros((capacity, omega_dim), f) if omega_dim else None,
    )


def nbytes(capacity: int, obs_dim: int, act_dim: int, omega_dim: int = 0) -> int:
    """Bytes of one buffer (float32), for memory planning before allocation."""
    return 4 * capacity * (2 * obs_dim + act_dim + 2 + omega_dim)


def insert(buf: Replay, obs, act, rew, next_obs, term, omega=None) -> Replay:
    """Writes a batch of n transitions (leading axis n) at ptr, wrapping around."""
    n = rew.shape[0]
    capacity = buf.rew.shape[0]
    chex.assert_equal(n <= capacity, True)
    chex.assert_equal(omega is None, buf.omega is None)
    idx = (buf.ptr + jnp.arange(n, dtype=jnp.int32)) % capacity
    return buf.replace(
        obs=buf.obs.at[idx].set(obs),
        act=buf.act.at[idx].set(act),
        rew=buf.rew.at[idx].set(rew),
        next_obs=buf.next_obs.at[idx].set(next_obs),
        term=buf.term.at[idx].set(term),
        ptr=(buf.ptr + n) % capacity,
        size=jnp.minimum(buf.size + n, capacity),
        omega=None if omega is None else buf.omega.at[idx].set(omega),
    )


def sample(buf: Replay, key, batch_size: int) -> Transition:
    """Uniform sample with replacement over the filled entries."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buf.size, 1))
    return Transition(buf.obs[idx], buf.act[idx], buf.rew[idx], buf.next_obs[idx], buf.term[idx],
                      None if buf.omega is None else buf.omega[idx])
