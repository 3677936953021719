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


class _TopExpWeights:
    """TOP's exponential-weights bandit (Moskovitz et al., 2021) as plain Python: the reference
    the ``rule="top"`` step is checked against."""

    def __init__(self, n_arms, lr, window=5, decay=0.9):
        self.w, self.lr, self.window, self.decay, self.buf = [0.0] * n_arms, lr, window, decay, []

    def update(self, arm, feedback):
        self.buf = (self.buf + [feedback])[-self.window:]
        g = feedback - np.mean(self.buf)
        g /= (np.std(self.buf) if len(self.buf) > 1 else 1.0) + 1e-4
        self.w[arm] *= self.decay
        self.w[arm] += self.lr * g / max(np.exp(self.w[arm]), 1e-4)


def test_top_rule_matches_a_plain_replay():
    """``rule="top"``: 40 episodes of drawn arms and random returns give the weights of the plain
    replay (feedback R_m - R_{m-1} from the second episode on, window of 5, decay 0.9)."""
    rng = np.random.default_rng(0)
    returns = np.cumsum(rng.normal(0.0, 50.0, 40)).astype(np.float32)
    arms = rng.integers(0, 4, 40)
    b, ref = bandit.init(4, "top"), _TopExpWeights(4, ETA)
    for m, (d, r) in enumerate(zip(arms, returns)):
        b = bandit.update(b, int(d), 0.25, float(r), ETA)
        if m:
            ref.update(int(d), float(r - returns[m - 1]))
    np.testing.assert_allclose(b.w, ref.w, rtol=1e-4, atol=1e-5)
    assert int(b.n_feedback) == bandit.TOP_WINDOW and int(b.n_episodes) == 40
    # standardised feedback keeps the weights of the order of eta, where the paper's rule on the
    # same returns moves them by hundreds
    paper = bandit.init(4)
    for d, r in zip(arms, returns):
        paper = bandit.update(paper, int(d), 0.25, float(r), ETA)
    assert np.abs(b.w).max() < 3.0 < np.abs(paper.w).max()


def test_top_rule_masks_and_keeps_the_papers_state_shape():
    b0 = bandit.update(bandit.init(3, "top"), 0, 1 / 3, 5.0, ETA)
    b = bandit.update_many(b0, jnp.array([1, 0, 2]), jnp.array([0.5, 0.5, 0.25]), jnp.array([7.0, 100.0, 6.0]),
                           jnp.array([True, False, True]), ETA)
    ref = bandit.update(bandit.update(b0, 1, 0.5, 7.0, ETA), 2, 0.25, 6.0, ETA)
    np.testing.assert_array_equal(b.w, ref.w)
    np.testing.assert_array_equal(b.feedback, ref.feedback)
    assert int(b.n_feedback) == 2
    # the paper's rule holds no window: its state's leaves are the four it always had
    assert len(jax.tree_util.tree_leaves(bandit.init(3))) == 4
