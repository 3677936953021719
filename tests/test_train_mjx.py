"""The training loop on an MJX env, where results are made: hopper1 (control range +-1,
terminates, omega drawn per episode with DR), on the suite's one small MJX training program
(conftest.HOPPER1_DR, shared with the algorithm digest). HumanoidStandup (control range +-0.4,
17 actuators) is written in CASES and passes (verified: its program compiles in ~6 min on a
2-core CPU, the tests then take seconds), but is not enabled for that cost; enable it with
``EXPECTJAX_TRAIN_MJX_ENVS=hopper1,humanoidstandup``.

A few iterations: the warm-up iterations (``learning_starts`` transitions of uniform random
actions), then 2 learning iterations.
"""

import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from conftest import HOPPER1_RUNS, Compiled
from expectjax import config as config_lib

pytestmark = pytest.mark.slow

CASES = {"hopper1": dict(ctrl=1.0), "humanoidstandup": dict(algo="expectrl", ctrl=0.4)}
SMALL = dict(num_envs=2, train_freq=20, gradient_steps=2, learning_starts=40, batch_size=8, buffer_size=128,
             hidden=[8], chunk_steps=20, steps=200, init="torch")


# EXPECTJAX_TRAIN_MJX_ENVS=hopper1,humanoidstandup runs the cases named (default: hopper1 only)
ENABLED = tuple(os.environ.get("EXPECTJAX_TRAIN_MJX_ENVS", "hopper1").split(","))
_unknown = [n for n in ENABLED if n not in CASES]
if _unknown:
    raise ValueError(f"EXPECTJAX_TRAIN_MJX_ENVS names {_unknown}; accepted: {', '.join(CASES)}")


@pytest.fixture(scope="module", params=list(ENABLED))
def trained(request):
    from expectjax import envs

    name = request.param
    if name == "hopper1":
        comp = request.getfixturevalue("hopper1_expectrl_dr")
    else:
        comp = Compiled(config_lib.make(env=name, algo=CASES[name]["algo"], **SMALL), envs.make(name))
    c = comp.config
    warm = c.learning_starts // c.train_freq  # iterations that end at or before learning_starts
    st0 = comp.start(*HOPPER1_RUNS)
    st1, m1 = comp.chunk(st0, 0, warm)  # warm-up
    st2, m2 = comp.chunk(st1, warm, 2)  # learning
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
    n = comp.config.learning_starts
    a = np.asarray(st1.replay.act[:, :n]).ravel()  # both runs' warm-up transitions, in [-1, 1] before scaling
    assert int(st1.replay.size[0]) == n and np.isnan(np.asarray(m1["critic_loss"])[0])  # no learning yet
    assert a.min() >= -1.0 and a.max() <= 1.0
    assert stats.kstest(a, stats.uniform(-1, 2).cdf).pvalue > 1e-3, name
    scaled = np.asarray(comp.trainer.scale_action(jnp.asarray(a.reshape(-1, comp.env.action_size)))).ravel()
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
    c = comp.config
    warm = c.learning_starts // c.train_freq
    assert int(ls.n_updates[0]) == 2 * c.gradient_steps and int(ls.n_actor_updates[0]) == c.gradient_steps // c.policy_delay * 2
    assert int(st2.steps[0]) == (warm + 2) * c.train_freq
    assert np.isfinite(np.asarray(m2["critic_loss"])[0]) and np.isfinite(np.asarray(m2["q"])[0])
    assert comp.traces == 1
