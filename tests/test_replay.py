import jax
import jax.numpy as jnp
import numpy as np

from expectjax import replay


def _batch(start, n):
    x = jnp.arange(start, start + n, dtype=jnp.float32)
    return x[:, None], x[:, None], x, x[:, None] + 0.5, jnp.zeros(n)


def test_insert_wraps_around():
    buf = replay.init(5, 1, 1)
    buf = replay.insert(buf, *_batch(0, 3))  # positions 0, 1, 2
    assert int(buf.ptr) == 3 and int(buf.size) == 3
    buf = jax.jit(replay.insert)(buf, *_batch(10, 4))  # 10, 11 -> 3, 4; 12, 13 wrap to 0, 1
    assert int(buf.ptr) == 2 and int(buf.size) == 5
    np.testing.assert_array_equal(buf.rew, [12, 13, 2, 10, 11])
    np.testing.assert_array_equal(buf.next_obs[:, 0], np.array([12, 13, 2, 10, 11]) + 0.5)


def test_sample_only_filled_entries():
    buf = replay.insert(replay.init(100, 1, 1), *_batch(1, 7))
    rew = replay.sample(buf, jax.random.key(0), 1000).rew
    assert set(np.asarray(rew).astype(int)) == set(range(1, 8))


def test_nbytes():
    assert replay.nbytes(300_000, 11, 3) == 4 * 300_000 * (22 + 3 + 2)
