"""The speed options of the update program compute the same thing as the plain program."""

import jax
import numpy as np
import pytest

from conftest import Compiled, toy_config

ITERS = 14  # learning_starts 1000 / train_freq 100: 4 learning iterations of 100 gradient steps
SEEDS, ALPHAS = [0, 1], [0.3, 0.3]


def _train(compiled):
    st = compiled.start(SEEDS, ALPHAS)
    st, m = compiled.chunk(st, 0, ITERS)
    return jax.device_get(st), jax.device_get(m)


def _params(st):
    return jax.tree_util.tree_leaves((st.learner.actor, st.learner.critic, st.learner.actor_targ, st.learner.critic_targ))


@pytest.fixture(scope="module")
def plain_run(toy_expectrl):
    return _train(toy_expectrl)


@pytest.mark.parametrize("variant", [dict(update_unroll=5), dict(fused_adam=True), dict(update_unroll=2, fused_adam=True)])
def test_variant_equals_plain_program(toy_expectrl, plain_run, variant):
    st0, m0 = plain_run
    compiled = Compiled(toy_config(algo="expectrl", **variant))
    # the option is in effect: another program (unroll), a flat optimiser state (fused Adam)
    start = compiled.start(SEEDS, ALPHAS)
    plain_start = toy_expectrl.start(SEEDS, ALPHAS)
    assert compiled.chunk.lower(start, 0, ITERS).as_text() != toy_expectrl.chunk.lower(plain_start, 0, ITERS).as_text()
    flat_opt = all(x.ndim <= 2 for x in jax.tree_util.tree_leaves(start.learner.critic_opt))  # (runs, n_params) vectors
    assert flat_opt == variant.get("fused_adam", False)
    st1, m1 = _train(compiled)
    assert int(st1.learner.n_updates[0]) == int(st0.learner.n_updates[0]) == 400
    assert int(st1.learner.n_actor_updates[0]) == 200
    moved = max(float(np.max(np.abs(a - b))) for a, b in zip(_params(st0), _params(jax.device_get(plain_start))))
    assert moved > 1e-3  # training moved the parameters, so the equality below is not vacuous
    diff = max(float(np.max(np.abs(a - b))) for a, b in zip(_params(st0), _params(st1)))
    # floating-point reassociation only (XLA may fuse a flattened / unrolled program differently)
    assert diff <= 1e-5, f"{variant}: max |param difference| {diff}"
    np.testing.assert_allclose(m1["critic_loss"], m0["critic_loss"], rtol=1e-4)
