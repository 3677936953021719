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


TRACES_OF_TRAINED = []  # how many times the fixture's two chunk calls traced the chunk


@pytest.fixture(scope="module")
def trained(toy_expectrl):
    """Two runs with the same seed (0, 0) and one with another (1), 20 iterations (learning on)."""
    before = toy_expectrl.traces  # the session fixture may have traced other shapes already
    st = toy_expectrl.start([0, 0, 1], [0.3, 0.3, 0.3])
    st, _ = toy_expectrl.chunk(st, 0, 12)
    st, m = toy_expectrl.chunk(st, 12, 8)
    TRACES_OF_TRAINED.append(toy_expectrl.traces - before)
    return st, m


def test_same_seed_identical_different_seed_differs(trained):
    st, _ = trained
    a, b, c = take(st.learner.actor, 0), take(st.learner.actor, 1), take(st.learner.actor, 2)
    assert tree_equal(a, b), "one seed must reproduce exactly"
    assert not any(np.allclose(x, y) for x, y in zip(leaves(a), leaves(c))), "vmapped seeds must differ"
    assert tree_equal(take(st.learner.critic, 0), take(st.learner.critic, 1))


def test_reproduces_across_calls(toy_expectrl, trained):
    """The same program run again from the same seeds gives bit-identical parameters.
    (Another batch of runs is another XLA program, equal only up to float reassociation.)"""
    st, _ = trained
    again = toy_expectrl.start([0, 0, 1], [0.3, 0.3, 0.3])
    again, _ = toy_expectrl.chunk(again, 0, 12)
    again, _ = toy_expectrl.chunk(again, 12, 8)
    assert tree_equal(st.learner.actor, again.learner.actor) and tree_equal(st.learner.critic, again.learner.critic)


def test_chunk_compiles_once(toy_expectrl, trained):
    st, _ = trained
    before = toy_expectrl.traces
    for it0, n in [(20, 1), (21, 3), (24, 2)]:  # other starts and lengths: same program
        st, _ = toy_expectrl.chunk(st, it0, n)
    assert toy_expectrl.traces == before  # other starts and lengths: no new trace
    assert TRACES_OF_TRAINED[0] <= 1  # 12 then 8 iterations: one program (0: already traced)


def test_schedule_counts(trained):
    """learning_starts=1000, train_freq=100: iterations 0..9 collect only ((it+1)*100 > 1000 first
    at it=10); 20 iterations -> 10 learning iterations x 100 gradient steps, delay 2."""
    st, _ = trained
    np.testing.assert_array_equal(st.steps, 2000)
    np.testing.assert_array_equal(st.learner.n_updates, 1000)
    np.testing.assert_array_equal(st.learner.n_actor_updates, 500)
    np.testing.assert_array_equal(st.replay.size, 2000)


def test_no_update_during_warmup(toy_expectrl):
    st = toy_expectrl.start([3])
    st2, m = toy_expectrl.chunk(st, 0, 10)
    assert int(st2.learner.n_updates[0]) == 0
    assert tree_equal(st.learner.actor, st2.learner.actor) and tree_equal(st.learner.critic_targ, st2.learner.critic_targ)
    assert np.isnan(np.asarray(m["critic_loss"])).all()


def test_policy_delay_and_polyak(toy_expectrl, trained):
    """A critic step leaves actor and targets alone; the delayed step moves the actor and
    polyaks both targets: targ' = (1 - tau) targ + tau online."""
    tr, tau = toy_expectrl.trainer, toy_expectrl.config.tau
    st = take(trained[0], 0)
    batch = replay.sample(st.replay, jax.random.key(5), 64)
    s1, _ = jax.jit(tr.learner.parts.critic_step)(st.learner, batch, jax.random.key(6))
    assert not tree_equal(s1.critic, st.learner.critic)
    assert tree_equal(s1.actor, st.learner.actor) and tree_equal(s1.actor_targ, st.learner.actor_targ) and tree_equal(s1.critic_targ, st.learner.critic_targ)
    s2, _ = jax.jit(tr.learner.parts.actor_step)(s1, batch)
    assert not tree_equal(s2.actor, s1.actor)
    assert tree_equal(s2.critic, s1.critic)
    for new, old, online in [(s2.actor_targ, s1.actor_targ, s2.actor), (s2.critic_targ, s1.critic_targ, s2.critic)]:
        for n, o, p in zip(leaves(new), leaves(old), leaves(online)):
            np.testing.assert_allclose(n, (1 - tau) * o + tau * p, rtol=1e-6, atol=1e-7)
    # one update group = policy_delay critic steps + one actor step
    s3, _ = jax.jit(tr.learner.parts.update_group)(st.learner, st.replay, jax.random.key(7))
    assert int(s3.n_updates - st.learner.n_updates) == 2 and int(s3.n_actor_updates - st.learner.n_actor_updates) == 1


def _manual_q(critic, params, obs, act):
    return critic.apply(params, obs, act)


@pytest.mark.parametrize("fixture", ["toy_td3", "toy_expectrl", "toy_auto"])
def test_targets_per_critic_kind(fixture, request):
    comp: Compiled = request.getfixturevalue(fixture)
    tr, c = comp.trainer, comp.config
    st = take(comp.start([0], [0.3]), 0)
    # make the target networks differ from the online ones, and twin critics differ from each other
    st = st.replace(learner=st.learner.replace(critic_targ=jax.tree_util.tree_map(lambda x: x * 1.5 + 0.01, st.learner.critic_targ)))
    k = jax.random.key(11)
    obs = jax.random.normal(jax.random.key(1), (8, 2))
    r = jnp.arange(8.0)
    term = jnp.array([0, 1, 0, 0, 1, 0, 0, 0], jnp.float32)
    y = tr.learner.parts.targets(st.learner, r, obs, term, k)
    # by hand: smoothed target action per head, each target critic, min over critics
    a_next = tr.actor.apply(st.learner.actor_targ, obs)  # (B, H, A)
    noise = jnp.clip(c.target_noise * jax.random.normal(k, a_next.shape), -c.target_noise_clip, c.target_noise_clip)
    a_next = jnp.clip(a_next + noise, -1, 1)
    H = a_next.shape[1]
    n_crit = jax.tree_util.tree_leaves(st.learner.critic_targ)[0].shape[0]
    assert n_crit == (2 if c.algo == "td3" else 1)
    assert H == (4 if c.algo == "auto" else 1)
    q = np.stack([
        np.stack([np.asarray(tr.learner.parts.critic.apply(take(st.learner.critic_targ, i), obs, a_next[:, d]))[:, d] for d in range(H)], axis=1)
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
    _, (loss, _) = tr.learner.parts.critic_step(st.learner, batch, k)
    obs, a, r, nobs, term, _ = batch
    y = tr.learner.parts.targets(st.learner, r, nobs, term, k)
    q = tr.learner.parts.critic.apply(take(st.learner.critic, 0), obs, a)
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


def policy_score(compiled, actor_params, key):
    """Mean return of the deterministic policy over 32 toy episodes of 50 steps (maximum 50)."""
    env, tr = compiled.env, compiled.trainer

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


def test_short_run_learns(toy_expectrl):
    """60 iterations (6000 steps): the learned deterministic policy scores > 44 per 50-step
    episode (the maximum is 50); the untrained ones score < 35."""
    st = toy_expectrl.start([0, 1], [0.3, 0.3])
    before = [float(policy_score(toy_expectrl, take(st.learner.actor, i), jax.random.key(9))) for i in range(2)]
    st, _ = toy_expectrl.chunk(st, 0, 30)
    st, m = toy_expectrl.chunk(st, 30, 30)
    after = [float(policy_score(toy_expectrl, take(st.learner.actor, i), jax.random.key(9))) for i in range(2)]
    assert max(before) < 35, before  # doing nothing scores ~33: 1 - E[x^2] = 2/3 per step
    assert min(after) > 44, after


def test_bfloat16_compute_learns():
    """compute_dtype=bfloat16 (bfloat16 matmuls, float32 master weights): the run of
    test_short_run_learns stays finite, keeps float32 parameters and optimiser state, and its
    policies pass the same bar (> 44 of 50)."""
    from conftest import toy_config

    compiled = Compiled(toy_config(algo="expectrl", compute_dtype="bfloat16"))
    st = compiled.start([0, 1], [0.3, 0.3])
    st, m = compiled.chunk(st, 0, 60)
    assert bool(np.all(m["finite"]))
    ls = st.learner
    assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves((ls.actor, ls.critic, ls.actor_targ, ls.critic_targ))
               if jnp.issubdtype(x.dtype, jnp.floating))
    assert all(x.dtype == jnp.float32 for x in jax.tree_util.tree_leaves((ls.actor_opt, ls.critic_opt))
               if jnp.issubdtype(x.dtype, jnp.floating))
    after = [float(policy_score(compiled, take(ls.actor, i), jax.random.key(9))) for i in range(2)]
    assert min(after) > 44, after


def test_learning_starts_inside_an_iteration_follows_sb3():
    """learning_starts=1050 with train_freq=100 over 4 slots (25 batched steps an iteration):
    as SB3's ``_sample_action`` (random while ``num_timesteps < learning_starts``, counted before
    each batched step) iteration 10 takes random actions at its steps 1000, 1004, ..., 1048 and
    the policy's from 1052 on; it learns after it (1100 > 1050, SB3's ``learn``), iteration 9 not."""
    from conftest import toy_config
    from expectjax.envs.toy import PointMass
    from expectjax.train import make_train

    tr = make_train(toy_config(learning_starts=1050, expl_noise=0.0), PointMass())
    ts = tr.init(jax.random.key(0), {"alpha": jnp.float32(0.5)})
    iteration = jax.jit(tr.iteration)
    for it, n_random, learns in [(9, 100, 0.0), (10, 13 * 4, 1.0)]:
        after, m = iteration(ts, it)
        r = after.replay
        obs, act = np.asarray(r.obs[:100]), np.asarray(r.act[:100])  # row = batched step * 4 + slot
        policy = np.asarray(tr.act(ts.learner.actor, jnp.asarray(obs), jnp.zeros((100,), jnp.int32)))
        gap = np.abs(act - policy).max(axis=1)
        assert np.all(gap[:n_random] > 1e-3), it  # uniform draws, not the policy's
        np.testing.assert_allclose(act[n_random:], policy[n_random:], atol=1e-6)  # expl_noise=0
        assert float(m["learn_iters"]) == learns
        assert int(after.learner.n_updates) == (100 if learns else 0)


def test_target_noise_distribution_and_clipping(toy_expectrl):
    """Target policy smoothing seen through the targets alone: with a constant target actor
    a = tanh(b) and a target critic Q(s, a) = a exactly (hand-set weights, ReLUs in their linear
    range), y / gamma is the smoothed target action clip(a + clip(N(0, 0.2^2), +-0.5), +-1).
    Checked: its spread, the share of noise draws clipped at +-0.5 (P(|N| > 2.5 sd) = 1.24%),
    and at a = 0.9 the share clipped at the action bound 1 (P(N > 0.5 sd) = 30.9%)."""
    from scipy import stats

    tr, c = toy_expectrl.trainer, toy_expectrl.config
    st = take(toy_expectrl.start([0]), 0).learner
    B = 40_000

    def critic_reads_action(params):
        p = jax.tree_util.tree_map(jnp.zeros_like, params)["params"]
        k0 = p["_Body_0"]["Dense_0"]["kernel"].at[:, -1, 0].set(1.0)  # unit 0 <- the action (last input)
        b0 = p["_Body_0"]["Dense_0"]["bias"].at[:, 0].set(10.0)  # stays positive: ReLU is the identity
        k1 = p["_Body_0"]["Dense_1"]["kernel"].at[:, 0, 0].set(1.0)
        kh = p["Dense_0"]["kernel"].at[:, 0, :].set(1.0)
        bh = p["Dense_0"]["bias"] - 10.0
        return {"params": {"_Body_0": {"Dense_0": {"kernel": k0, "bias": b0},
                                       "Dense_1": {"kernel": k1, "bias": p["_Body_0"]["Dense_1"]["bias"]}},
                           "Dense_0": {"kernel": kh, "bias": bh}}}

    def constant_actor(params, a):
        p = jax.tree_util.tree_map(jnp.zeros_like, params)
        return {"params": {**p["params"], "Dense_0": {"kernel": p["params"]["Dense_0"]["kernel"],
                                                      "bias": jnp.full_like(p["params"]["Dense_0"]["bias"], np.arctanh(a))}}}

    assert st.actor_targ["params"]["Dense_0"]["bias"].shape == (1,)  # one action dimension
    obs = jax.random.normal(jax.random.key(2), (B, 2))
    zeros = jnp.zeros((B,))
    targets = jax.jit(tr.learner.parts.targets)
    for a in (0.0, 0.9):
        s2 = st.replace(actor_targ=constant_actor(st.actor_targ, a), critic_targ=critic_reads_action(st.critic_targ))
        a_next = np.asarray(targets(s2, zeros, obs, zeros, jax.random.key(3)))[:, 0] / c.gamma
        assert a_next.min() >= -1.0 and a_next.max() <= 1.0 + 1e-6
        noise = a_next - a
        clip = c.target_noise_clip
        at_clip = np.mean(np.abs(np.abs(noise) - clip) < 1e-5)
        if a == 0.0:
            assert np.abs(noise).max() <= clip + 1e-5
            expected = 2 * stats.norm.sf(clip / c.target_noise)  # 1.24%
            assert abs(at_clip - expected) < 4 * np.sqrt(expected / B)
            inside = noise[np.abs(noise) < clip - 1e-5]  # the unclipped draws: a normal of sd 0.2 truncated at 2.5 sd
            sd = stats.truncnorm(-clip / c.target_noise, clip / c.target_noise, scale=c.target_noise).std()
            np.testing.assert_allclose(inside.std(), sd, rtol=0.02)
            assert abs(inside.mean()) < 4 * sd / np.sqrt(inside.size)
            assert stats.kstest(inside, stats.truncnorm(-clip / c.target_noise, clip / c.target_noise,
                                                        scale=c.target_noise).cdf).pvalue > 1e-3
        else:
            at_bound = np.mean(a_next > 1.0 - 1e-6)
            expected = stats.norm.sf((1.0 - a) / c.target_noise)  # 30.9%
            assert abs(at_bound - expected) < 4 * np.sqrt(expected * (1 - expected) / B)
