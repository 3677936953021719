"""Exponential-weights bandit over expectile arms (AutoExpectRL, paper Sec. 3.5).

p_m(d) is proportional to exp(w_m(d)). After episode m, played with arm d_m, the feedback is the
return improvement f_m = R_m - R_{m-1} and only the played arm moves:
w_{m+1}(d_m) = w_m(d_m) + eta * f_m / p_m(d_m).

The first episode has no predecessor: it only records R_1 (no update). ``p_m(d_m)`` is the
probability the arm had when it was drawn, at the start of its episode.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

__all__ = ["Bandit", "init", "probs", "draw", "update", "update_many", "best_arm"]


@struct.dataclass
class Bandit:
    w: jax.Array  # (D,) log-weights
    prev_return: jax.Array  # () return of the last episode folded in
    has_prev: jax.Array  # () bool: whether prev_return holds a return yet
    n_episodes: jax.Array  # () int32: episodes folded in


def init(n_arms: int) -> Bandit:
    return Bandit(
        w=jnp.zeros((n_arms,), jnp.float32),
        prev_return=jnp.zeros((), jnp.float32),
        has_prev=jnp.zeros((), bool),
        n_episodes=jnp.zeros((), jnp.int32),
    )


def probs(b: Bandit) -> jax.Array:
    return jax.nn.softmax(b.w)


def draw(b: Bandit, key) -> tuple[jax.Array, jax.Array]:
    """An arm d ~ p and its probability p(d)."""
    d = jax.random.categorical(key, b.w)
    return d, probs(b)[d]


def update(b: Bandit, arm, p_arm, episode_return, eta: float, valid=True) -> Bandit:
    """Folds one finished episode in (a no-op where ``valid`` is False)."""
    f = episode_return - b.prev_return
    step = jnp.where(b.has_prev, eta * f / p_arm, 0.0)
    w = b.w.at[arm].add(jnp.where(valid, step, 0.0))
    return Bandit(
        w=w,
        prev_return=jnp.where(valid, episode_return, b.prev_return),
        has_prev=b.has_prev | valid,
        n_episodes=b.n_episodes + jnp.asarray(valid, jnp.int32),
    )


def update_many(b: Bandit, arms, p_arms, returns, done, eta: float) -> Bandit:
    """Several env slots at one step: finished episodes are folded in in slot order, each
    against its predecessor (the previous finished episode, in this step or an earlier one).
    With one slot this is exactly :func:`update`."""

    def body(b, x):
        arm, p, r, d = x
        return update(b, arm, p, r, eta, d), None

    b, _ = jax.lax.scan(body, b, (arms, p_arms, returns, done))
    return b


def best_arm(b: Bandit) -> jax.Array:
    """The most probable arm: the head used at test time."""
    return jnp.argmax(b.w)
