"""Small, pure, unbatched losses of the TD3 family (vmapped or averaged by the caller).

Notation follows rlax: ``q_tm1`` is Q(s_t, a_t), ``y`` the bootstrapped target.
"""

from __future__ import annotations

import chex
import jax
import jax.numpy as jnp

__all__ = ["expectile_loss", "l2_loss", "td_target", "critic_loss", "actor_loss"]


def expectile_loss(u: chex.Array, alpha: chex.Numeric) -> chex.Array:
    """Elementwise expectile loss ``L_2^alpha(u) = |alpha - 1{u < 0}| * u**2`` (paper, Sec. 3.1).

    The paper defines the alpha-expectile as ``m_alpha(X) = argmin_m E[L_2^alpha(X - m)]``: here
    ``u`` is *sample minus estimate*. For the critic the sample is the target y and the estimate
    Q(s, a), so callers pass ``u = y - Q(s, a)`` (see :func:`critic_loss`). At alpha = 1/2 the loss
    is exactly ``0.5 * u**2``.
    """
    u = jnp.asarray(u)
    weight = jnp.abs(alpha - (u < 0).astype(u.dtype))
    return weight * jnp.square(u)


def l2_loss(u: chex.Array) -> chex.Array:
    """Elementwise squared error ``u**2`` (TD3 / SB3's ``F.mse_loss`` before the mean)."""
    return jnp.square(u)


def td_target(
    r_t: chex.Array, terminated_t: chex.Array, q_t: chex.Array, gamma: chex.Numeric
) -> chex.Array:
    """``r + gamma * (1 - terminated) * q_t``; time-outs are not terminations and bootstrap.

    ``q_t`` is the target critic's value at (s', a'~pi'(s') + clipped noise), already reduced
    over twin critics by the caller (min for TD3).
    """
    return r_t + gamma * (1.0 - terminated_t) * q_t


def critic_loss(q_tm1: chex.Array, y: chex.Array, kind: str, alpha: chex.Numeric = 0.5) -> chex.Array:
    """Mean loss of one critic head over the batch: ``kind`` is ``"l2"`` or ``"expectile"``.

    Sign convention. The paper's Eq. (3) writes ``L_2^alpha(Q - y)``, but its expectile is
    defined with ``L_2^alpha(x - m)`` (sample minus estimate). Taken literally, ``L_2^alpha(Q - y)``
    weighs over-estimation (Q > y) by alpha, so alpha < 1/2 would make the critic converge to the
    (1 - alpha)-expectile of the target: optimism, the opposite of what the paper's theory,
    text and results describe. We follow the definition: ``u = y - Q``, so the critic's fixed
    point is the alpha-expectile of the target and alpha < 1/2 is pessimistic (over-estimation
    weighs 1 - alpha). ``tests/test_losses.py`` checks the direction.

    Scaling: ``l2`` is the mean squared error (TD3, SB3's ``F.mse_loss``); ``expectile`` is the mean
    expectile loss, so at alpha = 0.5 it is exactly half the ``l2`` loss. Adam is invariant to a
    constant scale of the loss (up to its epsilon), so expectrl at alpha = 0.5 trains like
    td3_single at the same learning rates; we do not rescale, to keep the paper's loss as written.
    """
    u = jax.lax.stop_gradient(y) - q_tm1
    if kind == "l2":
        return jnp.mean(l2_loss(u))
    if kind == "expectile":
        return jnp.mean(expectile_loss(u, alpha))
    raise ValueError(f"unknown critic loss kind {kind!r}; accepted: l2, expectile")


def actor_loss(q_pi: chex.Array) -> chex.Array:
    """TD3's deterministic policy loss ``-mean Q(s, pi(s))`` of one head."""
    return -jnp.mean(q_pi)
