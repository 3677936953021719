"""The exponential-weights bandit on a hand-worked sequence of returns."""

import jax
import jax.numpy as jnp
import numpy as np

from expectjax import bandit

ETA = 0.2


def test_hand_worked_sequence():
    b = bandit.init(4)
    # episode 1 (arm 0, p = 1/4): no predecessor, only recorded
    b = bandit.update(b, 0, 0.25, 10.0, ETA)
    np.testing.assert_array_equal(b.w, [0, 0, 0, 0])
    # episode 2 (arm 2, p = 1/4), R = 12: f = 2, w[2] += 0.2 * 2 / 0.25 = 1.6
    b = bandit.update(b, 2, 0.25, 12.0, ETA)
    np.testing.assert_allclose(b.w, [0, 0, 1.6, 0], rtol=1e-6)
    p = np.exp([0, 0, 1.6, 0]) / np.exp([0, 0, 1.6, 0]).sum()  # [0.1351, 0.1351, 0.5946, 0.1351]
    np.testing.assert_allclose(bandit.probs(b), p, rtol=1e-6)
    # episode 3 (arm 1, drawn with p[1]), R = 11: f = -1, w[1] += 0.2 * (-1) / p[1]
    b = bandit.update(b, 1, p[1], 11.0, ETA)
    np.testing.assert_allclose(b.w, [0, -0.2 / p[1], 1.6, 0], rtol=1e-5)
    assert int(b.n_episodes) == 3


def test_update_many_is_sequential_and_masks():
    b0 = bandit.init(3)
    b0 = bandit.update(b0, 0, 1 / 3, 5.0, ETA)
    # slots 0 and 2 finish (slot 1 does not): fold slot 0 (arm 1, R=7) then slot 2 (arm 2, R=6)
    b = bandit.update_many(b0, jnp.array([1, 0, 2]), jnp.array([0.5, 0.5, 0.25]), jnp.array([7.0, 100.0, 6.0]), jnp.array([True, False, True]), ETA)
    # w[1] += 0.2 * (7 - 5) / 0.5 = 0.8; w[2] += 0.2 * (6 - 7) / 0.25 = -0.8
    np.testing.assert_allclose(b.w, [0.0, 0.8, -0.8], rtol=1e-6)
    assert float(b.prev_return) == 6.0
    # one slot: exactly update()
    one = bandit.update_many(b0, jnp.array([2]), jnp.array([0.3]), jnp.array([9.0]), jnp.array([True]), ETA)
    ref = bandit.update(b0, 2, 0.3, 9.0, ETA)
    np.testing.assert_array_equal(one.w, ref.w)


def test_concentrates_on_the_arm_that_improves():
    """Arm 2 always improves the return by 1, every other arm loses 1."""

    def episode(carry, key):
        b, r = carry
        d, p = bandit.draw(b, key)
        r = r + jnp.where(d == 2, 1.0, -1.0)
        return (bandit.update(b, d, p, r, ETA), r), None

    (b, _), _ = jax.lax.scan(episode, (bandit.init(4), jnp.float32(0)), jax.random.split(jax.random.key(1), 300))
    assert bandit.probs(b)[2] > 0.99
    assert int(bandit.best_arm(b)) == 2
