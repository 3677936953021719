"""What silently breaks RL code, on the seconds-to-compile toy env."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import Compiled
from expectjax import replay


def leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def tree_equal(a, b):
    return all(np.array_equal(x, y) for x, y in zip(leaves(a), leaves(b)))


def take(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


@pytest.fixture(scope="module")
def trained(toy_expectrl):
    """Two runs with the same seed (0, 0) and one with another (1), 20 iterations (learning on)."""
    st = toy_expectrl.start([0, 0, 1], [0.3, 0.3, 0.3])
    st, _ = toy_expectrl.chunk(st, 0, 12)
    st, m = toy_expectrl.chunk(st, 12, 8)
    return st, m


def test_same_seed_identical_different_seed_differs(trained):
    st, _ = trained
    a, b, c = take(st.actor, 0), take(st.actor, 1), take(st.actor, 2)
    assert tree_equal(a, b), "one seed must reproduce exactly"
    assert not any(np.allclose(x, y) for x, y in zip(leaves(a), leaves(c))), "vmapped seeds must differ"
    assert tree_equal(take(st.critic, 0), take(st.critic, 1))


def test_reproduces_across_calls(toy_expectrl, trained):
    """The same program run again from the same seeds gives bit-identical parameters.
    (Another batch of runs is another XLA program, equal only up to float reassociation.)"""
    st, _ = trained
    again = toy_expectrl.start([0, 0, 1], [0.3, 0.3, 0.3])
    again, _ = toy_expectrl.chunk(again, 0, 12)
    again, _ = toy_expectrl.chunk(again, 12, 8)
    assert tree_equal(st.actor, again.actor) and tree_equal(st.critic, again.critic)


def test_chunk_compiles_once(toy_expectrl, trained):
    st, _ = trained
    before = toy_expectrl.traces
    for it0, n in [(20, 1), (21, 3), (24, 2)]:  # other starts and lengths: same program
        st, _ = toy_expectrl.chunk(st, it0, n)
    assert toy_expectrl.traces == before <= 1


def test_schedule_counts(trained):
    """learning_starts=1000, train_freq=100: iterations 0..9 collect only ((it+1)*100 > 1000 first
    at it=10); 20 iterations -> 10 learning iterations x 100 gradient steps, delay 2."""
    st, _ = trained
    np.testing.assert_array_equal(st.steps, 2000)
    np.testing.assert_array_equal(st.n_updates, 1000)
    np.testing.assert_array_equal(st.n_actor_updates, 500)
    np.testing.assert_array_equal(st.replay.size, 2000)


def test_no_update_during_warmup(toy_expectrl):
    st = toy_expectrl.start([3])
    st2, m = toy_expectrl.chunk(st, 0, 10)
    assert int(st2.n_updates[0]) == 0
    assert tree_equal(st.actor, st2.actor) and tree_equal(st.critic_targ, st2.critic_targ)
    assert np.isnan(np.asarray(m["critic_loss"])).all()


def test_policy_delay_and_polyak(toy_expectrl, trained):
    """A critic step leaves actor and targets alone; the delayed step moves the actor and
    polyaks both targets: targ' = (1 - tau) targ + tau online."""
    tr, tau = toy_expectrl.trainer, toy_expectrl.config.tau
    st = take(trained[0], 0)
    batch = replay.sample(st.replay, jax.random.key(5), 64)
    s1, _ = jax.jit(tr.critic_step)(st, batch, jax.random.key(6))
    assert not tree_equal(s1.critic, st.critic)
    assert tree_equal(s1.actor, st.actor) and tree_equal(s1.actor_targ, st.actor_targ) and tree_equal(s1.critic_targ, st.critic_targ)
    s2, _ = jax.jit(tr.actor_step)(s1, batch)
    assert not tree_equal(s2.actor, s1.actor)
    assert tree_equal(s2.critic, s1.critic)
    for new, old, online in [(s2.actor_targ, s1.actor_targ, s2.actor), (s2.critic_targ, s1.critic_targ, s2.critic)]:
        for n, o, p in zip(leaves(new), leaves(old), leaves(online)):
            np.testing.assert_allclose(n, (1 - tau) * o + tau * p, rtol=1e-6, atol=1e-7)
    # one update group = policy_delay critic steps + one actor step
    s3, _ = jax.jit(tr.update_group)(st, jax.random.key(7))
    assert int(s3.n_updates - st.n_updates) == 2 and int(s3.n_actor_updates - st.n_actor_updates) == 1


def _manual_q(critic, params, obs, act):
    return critic.apply(params, obs, act)


@pytest.mark.parametrize("fixture", ["toy_td3", "toy_expectrl", "toy_auto"])
def test_targets_per_critic_kind(fixture, request):
    comp: Compiled = request.getfixturevalue(fixture)
    tr, c = comp.trainer, comp.config
    st = take(comp.start([0], [0.3]), 0)
    # make the target networks differ from the online ones, and twin critics differ from each other
    st = st.replace(critic_targ=jax.tree_util.tree_map(lambda x: x * 1.5 + 0.01, st.critic_targ))
    k = jax.random.key(11)
    obs = jax.random.normal(jax.random.key(1), (8, 2))
    r = jnp.arange(8.0)
    term = jnp.array([0, 1, 0, 0, 1, 0, 0, 0], jnp.float32)
    y = tr.targets(st, r, obs, term, k)
    # by hand: smoothed target action per head, each target critic, min over critics
    a_next = tr.actor.apply(st.actor_targ, obs)  # (B, H, A)
    noise = jnp.clip(c.target_noise * jax.random.normal(k, a_next.shape), -c.target_noise_clip, c.target_noise_clip)
    a_next = jnp.clip(a_next + noise, -1, 1)
    H = a_next.shape[1]
    n_crit = jax.tree_util.tree_leaves(st.critic_targ)[0].shape[0]
    assert n_crit == (2 if c.algo == "td3" else 1)
    assert H == (4 if c.algo == "auto" else 1)
    q = np.stack([
        np.stack([np.asarray(tr.critic.apply(take(st.critic_targ, i), obs, a_next[:, d]))[:, d] for d in range(H)], axis=1)
        for i in range(n_crit)
    ])  # (C, B, H)
    expect = np.asarray(r)[:, None] + c.gamma * (1 - np.asarray(term))[:, None] * q.min(axis=0)
    np.testing.assert_allclose(y, expect, rtol=1e-5, atol=1e-5)
    if n_crit == 2:
        assert not np.allclose(q[0], q[1])


def test_auto_critic_loss_is_sum_of_head_losses(toy_auto):
    """The 4-head critic loss equals the sum of four single-head expectile losses on one batch."""
    from expectjax import losses

    tr = toy_auto.trainer
    st = take(toy_auto.chunk(toy_auto.start([0]), 0, 11)[0], 0)
    batch = replay.sample(st.replay, jax.random.key(2), 64)
    k = jax.random.key(3)
    _, (loss, _) = tr.critic_step(st, batch, k)
    obs, a, r, nobs, term = batch
    y = tr.targets(st, r, nobs, term, k)
    q = tr.critic.apply(take(st.critic, 0), obs, a)
    expect = sum(float(losses.critic_loss(q[:, d], y[:, d], "expectile", al)) for d, al in enumerate([0.2, 0.3, 0.4, 0.5]))
    assert float(loss) == pytest.approx(expect, rel=1e-5)


def test_time_outs_bootstrap_terminations_do_not(toy_expectrl):
    """The replay's term flag is 1 exactly at true terminations (|x| > 1.5), never at time-outs."""
    st, _ = toy_expectrl.chunk(toy_expectrl.start([4]), 0, 10)
    rb = take(st.replay, 0)
    n = int(rb.size)
    term = np.asarray(rb.term[:n])
    np.testing.assert_array_equal(term, (np.abs(np.asarray(rb.next_obs[:n, 0])) > 1.5).astype(np.float32))
    assert term.sum() > 0  # random actions do leave the track sometimes...
    assert (term == 0).sum() > term.sum()


def test_short_run_learns(toy_expectrl):
    """60 iterations (6000 steps): the learned deterministic policy scores > 44 per 50-step
    episode (the maximum is 50); the untrained ones score < 35."""
    env, tr = toy_expectrl.env, toy_expectrl.trainer

    def score(actor_params, key):
        def ep(key):
            s = env.reset(key)

            def step(carry, _):
                s, ret = carry
                a = tr.scale_action(tr.act(actor_params, s.obs, jnp.int32(0)))
                s2 = env.step(s, a)
                return (s2, ret + s2.reward * (1 - s.done)), None

            (s, ret), _ = jax.lax.scan(step, (s, 0.0), None, env.episode_length)
            return ret

        return jnp.mean(jax.vmap(ep)(jax.random.split(key, 32)))

    st = toy_expectrl.start([0, 1], [0.3, 0.3])
    before = [float(score(take(st.actor, i), jax.random.key(9))) for i in range(2)]
    st, _ = toy_expectrl.chunk(st, 0, 30)
    st, m = toy_expectrl.chunk(st, 30, 30)
    after = [float(score(take(st.actor, i), jax.random.key(9))) for i in range(2)]
    assert max(before) < 35, before  # doing nothing scores ~33: 1 - E[x^2] = 2/3 per step
    assert min(after) > 44, after
