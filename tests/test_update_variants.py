"""The speed options of the update program compute the same thing as the plain program."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import Compiled, toy_config

ITERS = 14  # learning_starts 1000 / train_freq 100: 4 learning iterations of 100 gradient steps


def _train(compiled, seeds=(0, 1)):
    st = compiled.start(list(seeds), [0.3] * len(seeds))
    st, m = compiled.chunk(st, 0, ITERS)
    return jax.device_get(st), jax.device_get(m)


@pytest.fixture(scope="module")
def plain_run(toy_expectrl):
    return _train(toy_expectrl)


@pytest.mark.parametrize("variant", [dict(update_unroll=5), dict(fused_adam=True), dict(update_unroll=2, fused_adam=True)])
def test_variant_equals_plain_program(plain_run, variant):
    st0, m0 = plain_run
    st1, m1 = _train(Compiled(toy_config(algo="expectrl", **variant)))
    assert int(st1.n_updates[0]) == int(st0.n_updates[0]) == 400
    assert int(st1.n_actor_updates[0]) == 200
    flat0 = jax.tree_util.tree_leaves((st0.actor, st0.critic, st0.actor_targ, st0.critic_targ))
    flat1 = jax.tree_util.tree_leaves((st1.actor, st1.critic, st1.actor_targ, st1.critic_targ))
    diff = max(float(np.max(np.abs(a - b))) for a, b in zip(flat0, flat1))
    moved = max(float(np.max(np.abs(a - b))) for a, b in zip(flat0, jax.tree_util.tree_leaves(
        jax.device_get(Compiled(toy_config(algo="expectrl")).trainer.init(jax.random.key(0), jnp.float32(0.3))).actor)))
    assert moved > 1e-3  # training moved the parameters, so equality below is not vacuous
    # floating-point reassociation only (XLA may fuse a flattened / unrolled program differently)
    assert diff <= 1e-5, f"{variant}: max |param difference| {diff}"
    np.testing.assert_allclose(m1["critic_loss"], m0["critic_loss"], rtol=1e-4)
