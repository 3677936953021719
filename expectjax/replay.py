"""On-device circular replay buffer as a pytree, with pure insert and sample."""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp
from flax import struct

__all__ = ["Replay", "init", "insert", "sample", "nbytes"]


@struct.dataclass
class Replay:
    obs: jax.Array  # (capacity, obs_dim)
    act: jax.Array  # (capacity, act_dim), the policy's action in [-1, 1]
    rew: jax.Array  # (capacity,)
    next_obs: jax.Array  # (capacity, obs_dim): the true next observation, also at episode ends
    term: jax.Array  # (capacity,): 1.0 at true terminations only; time-outs bootstrap
    ptr: jax.Array  # () int32: next write position
    size: jax.Array  # () int32: filled entries, <= capacity


def init(capacity: int, obs_dim: int, act_dim: int) -> Replay:
    f = jnp.float32
    return Replay(
        obs=jnp.zeros((capacity, obs_dim), f),
        act=jnp.zeros((capacity, act_dim), f),
        rew=jnp.zeros((capacity,), f),
        next_obs=jnp.zeros((capacity, obs_dim), f),
        term=jnp.zeros((capacity,), f),
        ptr=jnp.zeros((), jnp.int32),
        size=jnp.zeros((), jnp.int32),
    )


def nbytes(capacity: int, obs_dim: int, act_dim: int) -> int:
    """Bytes of one buffer (float32), for memory planning before allocation."""
    return 4 * capacity * (2 * obs_dim + act_dim + 2)


def insert(buf: Replay, obs, act, rew, next_obs, term) -> Replay:
    """Writes a batch of n transitions (leading axis n) at ptr, wrapping around."""
    n = rew.shape[0]
    capacity = buf.rew.shape[0]
    chex.assert_equal(n <= capacity, True)
    idx = (buf.ptr + jnp.arange(n, dtype=jnp.int32)) % capacity
    return buf.replace(
        obs=buf.obs.at[idx].set(obs),
        act=buf.act.at[idx].set(act),
        rew=buf.rew.at[idx].set(rew),
        next_obs=buf.next_obs.at[idx].set(next_obs),
        term=buf.term.at[idx].set(term),
        ptr=(buf.ptr + n) % capacity,
        size=jnp.minimum(buf.size + n, capacity),
    )


def sample(buf: Replay, key, batch_size: int):
    """Uniform sample with replacement over the filled entries: (obs, act, rew, next_obs, term)."""
    idx = jax.random.randint(key, (batch_size,), 0, jnp.maximum(buf.size, 1))
    return buf.obs[idx], buf.act[idx], buf.rew[idx], buf.next_obs[idx], buf.term[idx]
