"""Losses against numbers worked out by hand."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from expectjax import losses

pytestmark = pytest.mark.usefixtures("strict_ranks")


@pytest.fixture
def strict_ranks():
    with jax.numpy_rank_promotion("raise"):
        yield


def test_expectile_loss_hand_values():
    u = jnp.array([-2.0, -0.5, 0.0, 0.5, 2.0])
    # alpha = 0.2: weight |0.2 - 1| = 0.8 for u < 0, 0.2 for u >= 0.
    # -2 -> 0.8 * 4 = 3.2; -0.5 -> 0.8 * 0.25 = 0.2; 0 -> 0; 0.5 -> 0.2 * 0.25 = 0.05; 2 -> 0.2 * 4 = 0.8
    np.testing.assert_allclose(jax.jit(losses.expectile_loss)(u, 0.2), [3.2, 0.2, 0.0, 0.05, 0.8], rtol=1e-6)
    # alpha = 0.7: 0.3 for u < 0, 0.7 for u >= 0.
    np.testing.assert_allclose(losses.expectile_loss(u, 0.7), [1.2, 0.075, 0.0, 0.175, 2.8], rtol=1e-6)


def test_expectile_at_half_is_half_the_squared_error():
    u = jax.random.normal(jax.random.key(0), (1000,)) * 3
    np.testing.assert_array_equal(losses.expectile_loss(u, 0.5), 0.5 * u**2)
    q, y = u, jnp.zeros_like(u)
    assert float(losses.critic_loss(q, y, "expectile", 0.5)) == pytest.approx(0.5 * float(losses.critic_loss(q, y, "l2")), rel=1e-6)


def test_expectile_zero_at_zero_and_gradient():
    g = jax.grad(losses.expectile_loss)
    assert losses.expectile_loss(0.0, 0.3) == 0.0
    assert g(0.0, 0.3) == 0.0
    assert g(1.0, 0.3) == pytest.approx(2 * 0.3)  # d/du alpha u^2 at u=1
    assert g(-1.0, 0.3) == pytest.approx(-2 * 0.7)


def test_critic_converges_to_the_lower_expectile():
    """Targets y in {0, 10} with equal weight. The alpha-expectile m solves
    alpha E[(y - m)+] = (1 - alpha) E[(m - y)+]: 0.2 * 0.5 (10 - m) = 0.8 * 0.5 m  =>  m = 2.
    So with alpha = 0.2 the critic's minimiser is 2, below the mean 5: pessimism."""
    y = jnp.array([0.0, 10.0])
    grad = jax.grad(lambda q: losses.critic_loss(jnp.full(2, q), y, "expectile", 0.2))
    assert abs(grad(2.0)) < 1e-6
    assert grad(1.9) < 0 < grad(2.1)
    # and alpha = 0.5 gives the mean
    assert abs(jax.grad(lambda q: losses.critic_loss(jnp.full(2, q), y, "expectile", 0.5))(5.0)) < 1e-6


def test_td_target_bootstraps_unless_terminated():
    r, q = jnp.array([1.0, 1.0]), jnp.array([10.0, 10.0])
    term = jnp.array([0.0, 1.0])
    np.testing.assert_allclose(losses.td_target(r, term, q, 0.99), [1.0 + 9.9, 1.0], rtol=1e-6)


def test_actor_loss_and_bad_kind():
    assert losses.actor_loss(jnp.array([1.0, 3.0])) == -2.0
    with pytest.raises(ValueError, match="l2, expectile"):
        losses.critic_loss(jnp.zeros(2), jnp.zeros(2), "huber")
