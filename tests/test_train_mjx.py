"""The training loop on an MJX env, where results are made: hopper (control range +-1,
terminates). HumanoidStandup (control range +-0.4, 17 actuators) is written in CASES but not
enabled: its program did not finish compiling on the shared 2-core CPU when this was added, so
it is unverified; enable it by adding it to ENABLED.

One compile of the vmapped init and chunk per env (module-scoped), tiny networks, a few
iterations: 2 warm-up iterations of 20 transitions (2 slots x 10 steps) with uniform random
actions, then 2 learning iterations of 2 gradient steps.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from conftest import Compiled
from expectjax import config as config_lib

pytestmark = pytest.mark.slow

CASES = {"hopper": dict(algo="td3", ctrl=1.0), "humanoidstandup": dict(algo="expectrl", ctrl=0.4)}
SMALL = dict(num_envs=2, train_freq=20, gradient_steps=2, learning_starts=40, batch_size=8, buffer_size=128,
             hidden=[8], chunk_steps=20, steps=200, init="torch")


ENABLED = ("hopper",)


@pytest.fixture(scope="module", params=list(ENABLED))
def trained(request):
    from expectjax import envs

    name = request.param
    env = envs.make(name)
    comp = Compiled(config_lib.make(env=name, algo=CASES[name]["algo"], **SMALL), env)
    st0 = comp.start([0], [0.3])
    st1, m1 = comp.chunk(st0, 0, 2)  # warm-up: steps 0..39
    st2, m2 = comp.chunk(st1, 2, 2)  # learning: (2 + 1) * 20 > 40
    return name, comp, jax.device_get((st0, st1, st2, m1, m2))


def leaves(t):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(t)]


def test_actions_are_scaled_to_the_control_range(trained):
    name, comp, (_, st1, _, _, _) = trained
    env, tr = comp.env, comp.trainer
    lo, hi = (np.asarray(x) for x in np.asarray(env.sys.actuator_ctrlrange).T)
    np.testing.assert_allclose(hi, CASES[name]["ctrl"])
    np.testing.assert_allclose(lo, -CASES[name]["ctrl"])
    A = env.action_size
    np.testing.assert_allclose(tr.scale_action(jnp.ones(A)), hi, rtol=1e-6)
    np.testing.assert_allclose(tr.scale_action(-jnp.ones(A)), lo, rtol=1e-6)
    # the env was driven by the scaled action: each slot's ctrl after the last step of the chunk
    # is the scaled last action stored for it (rows: batched step * num_envs + slot)
    rb = st1.replay
    size = int(rb.size[0])
    last = np.asarray(rb.act[0, size - 2:size])  # slots 0, 1
    ctrl = np.asarray(st1.env_state.pipeline_state.ctrl[0])
    live = np.asarray(st1.ep_length[0]) > 0  # a slot reset at that step starts from ctrl = 0
    assert live.any()
    np.testing.assert_allclose(ctrl[live], np.asarray(tr.scale_action(jnp.asarray(last)))[live], rtol=1e-5, atol=1e-6)
    assert np.all(np.abs(ctrl) <= CASES[name]["ctrl"] + 1e-6)


def test_warmup_actions_are_uniform_over_the_range(trained):
    name, comp, (_, st1, _, m1, _) = trained
    a = np.asarray(st1.replay.act[0, :40]).ravel()  # the 40 warm-up transitions, in [-1, 1] before scaling
    assert int(st1.replay.size[0]) == 40 and np.isnan(np.asarray(m1["critic_loss"])[0])  # no learning yet
    assert a.min() >= -1.0 and a.max() <= 1.0
    assert stats.kstest(a, stats.uniform(-1, 2).cdf).pvalue > 1e-3, name
    scaled = np.asarray(comp.trainer.scale_action(jnp.asarray(a.reshape(40, -1)))).ravel()
    c = CASES[name]["ctrl"]
    assert stats.kstest(scaled, stats.uniform(-c, 2 * c).cdf).pvalue > 1e-3  # uniform over the env's range


def test_learning_moves_parameters_and_stays_finite(trained):
    name, comp, (st0, st1, st2, _, m2) = trained
    assert bool(np.asarray(m2["finite"])[0])
    ls = st2.learner
    for x in leaves((ls.actor, ls.critic, ls.actor_targ, ls.critic_targ)):
        assert np.all(np.isfinite(x))
    assert all(np.array_equal(x, y) for x, y in zip(leaves(st0.learner.actor), leaves(st1.learner.actor)))  # warm-up: no update
    assert not all(np.array_equal(x, y) for x, y in zip(leaves(st1.learner.actor), leaves(st2.learner.actor)))
    assert not all(np.array_equal(x, y) for x, y in zip(leaves(st1.learner.critic), leaves(st2.learner.critic)))
    assert int(ls.n_updates[0]) == 4 and int(ls.n_actor_updates[0]) == 2 and int(st2.steps[0]) == 80
    assert np.isfinite(np.asarray(m2["critic_loss"])[0]) and np.isfinite(np.asarray(m2["q"])[0])
    assert comp.traces == 1
