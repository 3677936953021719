"""Actor and critic networks: plain flax modules with ``n_heads`` outputs.

One head is TD3 / ExpectRL; several heads over a shared body are AutoExpectRL (paper, App. C:
a shared [400, 300] body and one final layer per alpha). Twin critics are two independent
parameter sets of the same module, stacked on a leading axis and applied with ``vmap``.
"""

from __future__ import annotations

from typing import Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

__all__ = ["Actor", "Critic", "init_critics", "apply_critics", "q_per_head"]


class _Body(nn.Module):
    hidden: Sequence[int]

    @nn.compact
    def __call__(self, x):
        for width in self.hidden:
            x = nn.relu(nn.Dense(width)(x))
        return x


class Actor(nn.Module):
    """Deterministic policy: obs (..., obs_dim) -> actions (..., n_heads, act_dim) in [-1, 1]."""

    hidden: Sequence[int]
    act_dim: int
    n_heads: int = 1

    @nn.compact
    def __call__(self, obs):
        h = _Body(self.hidden)(obs)
        out = nn.Dense(self.n_heads * self.act_dim)(h)
        return jnp.tanh(out.reshape(out.shape[:-1] + (self.n_heads, self.act_dim)))


class Critic(nn.Module):
    """Q-network: (obs (..., obs_dim), act (..., act_dim)) -> values (..., n_heads)."""

    hidden: Sequence[int]
    n_heads: int = 1

    @nn.compact
    def __call__(self, obs, act):
        h = _Body(self.hidden)(jnp.concatenate([obs, act], axis=-1))
        return nn.Dense(self.n_heads)(h)


def init_critics(critic: Critic, key, n_critics: int, obs, act):
    """``n_critics`` independent parameter sets stacked on axis 0."""
    keys = jax.random.split(key, n_critics)
    return jax.vmap(lambda k: critic.init(k, obs, act))(keys)


def apply_critics(critic: Critic, params, obs, act):
    """Values of every critic: (n_critics, ..., n_heads)."""
    return jax.vmap(lambda p: critic.apply(p, obs, act))(params)


def q_per_head(critic: Critic, params, obs, acts):
    """Q_d(s, a_d) for head d and its own action: acts (..., n_heads, act_dim) -> (..., n_heads).

    One body pass per head: the heads share the body but not the action input.
    """
    q = jax.vmap(lambda a: critic.apply(params, obs, a), in_axes=-2, out_axes=-2)(acts)  # (..., H, H)
    return jnp.diagonal(q, axis1=-2, axis2=-1)
