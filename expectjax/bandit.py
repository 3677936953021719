"""Exponential-weights bandit over expectile arms (AutoExpectRL, paper Sec. 3.5).

p_m(d) is proportional to exp(w_m(d)). After episode m, played with arm d_m, the feedback is the
return improvement f_m = R_m - R_{m-1} and only the played arm moves:
w_{m+1}(d_m) = w_m(d_m) + eta * f_m / p_m(d_m).

The first episode has no predecessor: it only records R_1 (no update). ``p_m(d_m)`` is the
probability the arm had when it was drawn, at the start of its episode.

``rule="top"`` (opt-in, ``bandit=top``; not the paper's rule): the step of the exponential-weights
bandit of Tactical Optimism and Pessimism (Moskovitz et al., 2021), from which the paper takes
eta = 0.2. The feedback f_m = R_m - R_{m-1} joins a window of the last ``TOP_WINDOW`` feedbacks
and is standardised over it, g = (f_m - mean) / (std + 1e-4) (std = 1 while the window holds
one feedback); then w(d_m) <- TOP_DECAY w(d_m) and w(d_m) += eta g / max(exp(w(d_m)), 1e-4).
The rule is carried by the state: a bandit made with ``rule="top"`` holds the window.
"""

from __future__ import annotations

from typing import Optional

import jax
import jax.numpy as jnp
from flax import struct

from expectjax.choices import BANDIT_RULES

__all__ = ["RULES", "TOP_WINDOW", "TOP_DECAY", "Bandit", "init", "probs", "draw", "update", "update_many", "best_arm"]

RULES = BANDIT_RULES  # the rules init() accepts
TOP_WINDOW = 5  # feedbacks the "top" rule standardises over
TOP_DECAY = 0.9  # the "top" rule's decay of the played arm's weight
_TOP_EPS = 1e-4


@struct.dataclass
class Bandit:
    w: jax.Array  # (D,) log-weights
    prev_return: jax.Array  # () return of the last episode folded in
    has_prev: jax.Array  # () bool: whether prev_return holds a return yet
    n_episodes: jax.Array  # () int32: episodes folded in
    # rule "top" only (None, no leaves, for the paper's rule): the last feedbacks, newest last
    feedback: Optional[jax.Array] = None  # (TOP_WINDOW,)
    n_feedback: Optional[jax.Array] = None  # () int32: how many of the window's entries hold one


def init(n_arms: int, rule: str = "paper") -> Bandit:
    if rule not in RULES:
        raise ValueError(f"bandit rule {rule!r} is not known; accepted: {', '.join(RULES)}")
    top = rule == "top"
    return Bandit(
        w=jnp.zeros((n_arms,), jnp.float32),
        prev_return=jnp.zeros((), jnp.float32),
        has_prev=jnp.zeros((), bool),
        n_episodes=jnp.zeros((), jnp.int32),
        feedback=jnp.zeros((TOP_WINDOW,), jnp.float32) if top else None,
        n_feedback=jnp.zeros((), jnp.int32) if top else None,
    )


def probs(b: Bandit) -> jax.Array:
    return jax.nn.softmax(b.w)


def draw(b: Bandit, key) -> tuple[jax.Array, jax.Array]:
    """An arm d ~ p and its probability p(d)."""
    d = jax.random.categorical(key, b.w)
    return d, probs(b)[d]


def update(b: Bandit, arm, p_arm, episode_return, eta: float, valid=True) -> Bandit:
    """Folds one finished episode in (a no-op where ``valid`` is False), by the bandit's rule."""
    f = episode_return - b.prev_return
    common = dict(prev_return=jnp.where(valid, episode_return, b.prev_return), has_prev=b.has_prev | valid,
                  n_episodes=b.n_episodes + jnp.asarray(valid, jnp.int32))
    if b.feedback is None:  # the paper's rule
        step = jnp.where(b.has_prev, eta * f / p_arm, 0.0)
        return Bandit(w=b.w.at[arm].add(jnp.where(valid, step, 0.0)), **common)
    use = valid & b.has_prev  # TOP's rule: f joins the window, standardised over it
    buf = jnp.where(use, jnp.concatenate([b.feedback[1:], f[None]]), b.feedback)
    n = jnp.where(use, jnp.minimum(b.n_feedback + 1, TOP_WINDOW), b.n_feedback)
    held = jnp.arange(TOP_WINDOW) >= TOP_WINDOW - n
    cnt = jnp.maximum(n, 1).astype(jnp.float32)
    mean = jnp.sum(jnp.where(held, buf, 0.0)) / cnt
    std = jnp.sqrt(jnp.sum(jnp.where(held, (buf - mean) ** 2, 0.0)) / cnt)
    g = (f - mean) / (jnp.where(n > 1, std, 1.0) + _TOP_EPS)
    wd = TOP_DECAY * b.w[arm]
    new = wd + eta * g / jnp.maximum(jnp.exp(wd), _TOP_EPS)
    return Bandit(w=b.w.at[arm].set(jnp.where(use, new, b.w[arm])), feedback=buf, n_feedback=n, **common)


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
