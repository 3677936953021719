"""SAC, sac_single and expectsac: the pure pieces against numbers worked out by hand or by an
independent numpy computation, then on the shared loop (toy env) and the command line."""

import json
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from expectjax.algos import sac


def _close(a, b, **kw):
    np.testing.assert_allclose(np.asarray(a), np.asarray(b), **kw)


# ------------------------------------------------------------------ the squashed Gaussian
def test_gaussian_log_prob_matches_scipy():
    u = np.array([[0.3, -1.2], [2.0, 0.0]], np.float32)
    mean = np.array([[0.0, -1.0], [1.5, 0.5]], np.float32)
    log_std = np.array([[0.0, -0.5], [0.7, -2.0]], np.float32)
    want = stats.norm.logpdf(u, mean, np.exp(log_std)).sum(-1)
    _close(sac.gaussian_log_prob(u, mean, log_std), want, rtol=1e-5)


def test_tanh_jacobian_stable_form():
    """log(1 - tanh(u)^2) by its definition where that is accurate, and finite at |u| = 50 where
    the definition is log(0) in float32 (the exact value there is 2 log 2 - 100)."""
    u = np.linspace(-4, 4, 17)
    _close(sac.tanh_log_det_jacobian(jnp.asarray(u, jnp.float32)), np.log(1 - np.tanh(u) ** 2), atol=1e-5)
    big = sac.tanh_log_det_jacobian(jnp.array([-50.0, 50.0]))
    _close(big, [2 * math.log(2) - 100] * 2, rtol=1e-6)


def test_squashed_log_prob_change_of_variables():
    """1-D: the density of a = tanh(u), u ~ N(m, s), is N(atanh a; m, s) / (1 - a^2)."""
    m, log_s = 0.4, math.log(0.8)
    a = np.linspace(-0.99, 0.99, 41)
    u = np.arctanh(a)
    want = stats.norm.logpdf(u, m, 0.8) - np.log(1 - a**2)
    got = sac.squashed_log_prob(jnp.asarray(u[:, None], jnp.float32), jnp.float32(m), jnp.float32(log_s))
    _close(got, want, rtol=1e-4, atol=1e-4)


def test_sb3_tanh_correction_and_where_it_parts_from_the_exact_one():
    """SB3's correction log(1 - tanh(u)^2 + 1e-6) (common/distributions.py), against numpy, and
    its distance from the exact log(1 - tanh(u)^2) = 2 (log 2 - |u| - log(1 + e^-2|u|)) once tanh
    saturates: 0.27 nats per dimension at |u| = 7, 4.8 at |u| = 10, < 2e-5 for |u| <= 1."""
    u = np.array([-10.0, -7.0, -1.0, 0.0, 0.5, 7.0, 10.0], np.float32)
    a = np.abs(u.astype(np.float64))
    exact = 2 * math.log(2) - 2 * a - 2 * np.log1p(np.exp(-2 * a))
    _close(sac.tanh_log_det_jacobian_sb3(jnp.asarray(u)), np.log(1 - np.tanh(a) ** 2 + 1e-6), rtol=1e-5, atol=1e-5)
    t = np.tanh(u)  # float32 (SB3's actions are float32 tanh(u)): within 0.11 nats of it
    assert np.abs(np.asarray(sac.tanh_log_det_jacobian_sb3(jnp.asarray(u))) - np.log(1 - t * t + np.float32(1e-6))).max() < 0.11
    _close(sac.tanh_log_det_jacobian(jnp.asarray(u)), exact, rtol=1e-5, atol=1e-5)
    gap = np.asarray(sac.tanh_log_det_jacobian_sb3(jnp.asarray(u)), np.float64) - exact
    _close(gap[[1, 5]], [0.27, 0.27], atol=0.01)
    _close(gap[[0, 6]], [4.8, 4.8], atol=0.05)
    assert np.all(np.abs(gap[2:5]) < 2e-5)


@pytest.mark.parametrize("form", ["sb3", "exact"])
def test_sac_log_prob_default_is_sb3s_and_exact_is_an_option(form):
    """The SAC family's learner samples with SB3's correction by default (sac_log_prob=sb3) and
    the exact one under sac_log_prob=exact: the sampler's log-probability of a saturating actor
    (mean 7, std e^-5) is each form's, and the two differ by ~0.27 nats there (one dimension)."""
    from conftest import toy_config
    from expectjax.algos import make_learner
    from expectjax.envs.toy import PointMass

    assert toy_config(algo="sac").sac_log_prob == "sb3"
    L = make_learner(toy_config(algo="sac", **({} if form == "sb3" else {"sac_log_prob": "exact"})), PointMass())
    params = L.parts.actor.init(jax.random.key(0), jnp.zeros((2,)))
    for name, value in (("Dense_0", 7.0), ("Dense_1", -5.0)):
        head = params["params"][name]
        params["params"][name] = {"kernel": jnp.zeros_like(head["kernel"]), "bias": jnp.full_like(head["bias"], value)}
    obs, key = jnp.zeros((64, 2)), jax.random.key(1)
    _, logp = L.parts.sample(params, obs, key)
    u = 7.0 + math.exp(-5.0) * np.asarray(jax.random.normal(key, (64, 1)), np.float64)
    gauss = stats.norm.logpdf(u, 7.0, math.exp(-5.0))[:, 0]
    exact = gauss - (2 * math.log(2) - 2 * u[:, 0] - np.log1p(np.exp(-2 * u[:, 0])) * 2)
    sb3 = gauss - np.log(1 - np.tanh(u[:, 0]) ** 2 + 1e-6)  # float64
    _close(logp, sb3 if form == "sb3" else exact, rtol=1e-4, atol=2e-3)
    assert np.all(np.abs(sb3 - exact) > 0.1)


def test_squashed_density_integrates_to_one_and_matches_samples():
    """Monte-Carlo: the histogram of 200k sampled actions matches exp(log pi) on each bin (the
    density integrates to 1 over (-1, 1)); the sampler's log-probs are those of its actions."""
    mean, log_std = jnp.array([0.5]), jnp.array([math.log(1.5)])  # wide: mass near +-1
    a, logp = jax.vmap(lambda k: sac.sample_tanh_gaussian(k, mean, log_std))(jax.random.split(jax.random.key(0), 200_000))
    a, logp = np.asarray(a[:, 0], np.float64), np.asarray(logp)
    edges = np.linspace(-1, 1, 21)
    hist, _ = np.histogram(a, edges)
    # bin probability from the analytic density, by the CDF of u: P(a in [lo, hi]) = Phi(atanh hi) - Phi(atanh lo)
    with np.errstate(divide="ignore"):
        cdf = stats.norm.cdf(np.arctanh(edges), 0.5, 1.5)
    _close(hist / len(a), np.diff(cdf), atol=3e-3)
    grid = np.linspace(-1 + 1e-6, 1 - 1e-6, 200_001)
    dens = np.exp(np.asarray(sac.squashed_log_prob(jnp.asarray(np.arctanh(grid)[:, None], jnp.float32), mean, log_std)))
    assert abs(np.trapezoid(dens, grid) - 1.0) < 2e-3
    want = stats.norm.logpdf(np.arctanh(a), 0.5, 1.5) - np.log1p(-a**2)
    ok = np.abs(a) < 0.999  # float32 actions saturate to +-1 where atanh is inaccurate
    _close(logp[ok], want[ok], atol=2e-3)


def test_actor_log_std_clipped_and_deterministic_action_is_tanh_mean():
    actor = sac.GaussianActor((8,), 2)
    params = actor.init(jax.random.key(0), jnp.zeros((3,)))
    head = params["params"]["Dense_1"]  # the log-std head: raw outputs [100, -100] for every obs
    params["params"]["Dense_1"] = {"kernel": jnp.zeros_like(head["kernel"]), "bias": jnp.array([100.0, -100.0])}
    obs = jnp.array([[1.0, -2.0, 3.0], [-3.0, 2.0, 1.0]])
    mean, log_std = actor.apply(params, obs)
    _close(log_std, [[2.0, -20.0]] * 2)  # SB3's sac/policies.py: LOG_STD_MAX = 2, LOG_STD_MIN = -20
    up = sac.make_update(hidden=(8,), act_dim=2, n_critics=1, kind="l2", actor_lr=1e-3, critic_lr=1e-3,
                         temp_lr=1e-3, gamma=0.99, tau=0.005)
    _close(up.act(params, obs), jnp.tanh(mean))
    torch = sac.GaussianActor((8,), 2, "torch").init(jax.random.key(0), jnp.zeros((3,)))["params"]
    for name, fan_in in (("Dense_0", 8), ("Dense_1", 8)):  # both heads: PyTorch's U(+-1/sqrt(fan_in))
        for leaf in torch[name].values():
            assert 0.5 / math.sqrt(fan_in) < float(jnp.abs(leaf).max()) <= 1 / math.sqrt(fan_in)


# ------------------------------------------------------------------ losses, by hand
def test_soft_td_target():
    # 1 + 0.9 * (10 - 0.5 * (-2)) = 1 + 0.9 * 11 = 10.9; terminated: r only; a time-out is not terminal
    y = sac.soft_td_target(jnp.array([1.0, 1.0]), jnp.array([0.0, 1.0]), jnp.array([10.0, 10.0]),
                           jnp.array([-2.0, -2.0]), 0.5, 0.9)
    _close(y, [10.9, 1.0], rtol=1e-6)


def test_critic_loss_by_hand():
    q, y = jnp.array([1.0, 2.0]), jnp.array([2.0, 0.0])  # u = y - q = [1, -2]
    _close(sac.critic_loss(q, y, "l2"), 0.5 * (1 + 4) / 2)  # SB3: 0.5 * mse = 1.25
    # alpha 0.3: u >= 0 weighs 0.3, u < 0 weighs 0.7: (0.3 * 1 + 0.7 * 4) / 2 = 1.55
    _close(sac.critic_loss(q, y, "expectile", 0.3), 1.55, rtol=1e-6)
    _close(sac.critic_loss(q, y, "expectile", 0.5), sac.critic_loss(q, y, "l2"), rtol=0)  # factor 1
    g = jax.grad(lambda y_: sac.critic_loss(q, y_, "l2"))(y)
    _close(g, [0.0, 0.0])  # the target is not differentiated
    with pytest.raises(ValueError, match="accepted: l2, expectile"):
        sac.critic_loss(q, y, "huber")


def test_actor_loss_by_hand():
    # mean(0.5 * [-1, 1] - [2, 4]) = mean([-2.5, -3.5]) = -3
    _close(sac.actor_loss(jnp.array([-1.0, 1.0]), jnp.array([2.0, 4.0]), 0.5), -3.0)


def test_temperature_loss_and_its_gradient_by_hand():
    # -(0.2 * mean([-1, -3] + (-1))) = -(0.2 * -3) = 0.6; d/dlog_temp = 3 = entropy 2 - target (-1)
    logp, target = jnp.array([-1.0, -3.0]), -1.0
    _close(sac.temperature_loss(0.2, logp, target), 0.6, rtol=1e-6)
    _close(jax.grad(sac.temperature_loss)(0.2, logp, target), 3.0, rtol=1e-6)
    _close(jax.grad(sac.temperature_loss, argnums=1)(0.2, logp, target), [0.0, 0.0])  # logp detached


# ------------------------------------------------------------------ one gradient step
OBS, ACT, B = 3, 2, 16


def _update(**kw):
    args = dict(hidden=(16, 16), act_dim=ACT, n_critics=2, kind="l2", actor_lr=1e-3, critic_lr=1e-3,
                temp_lr=1e-2, gamma=0.99, tau=0.005)
    return sac.make_update(**{**args, **kw})


def _batch(key):
    k = jax.random.split(key, 4)
    return (jax.random.normal(k[0], (B, OBS)), jax.random.uniform(k[1], (B, ACT), minval=-1, maxval=1),
            jax.random.normal(k[2], (B,)), jax.random.normal(k[3], (B, OBS)),
            (jnp.arange(B) % 4 == 0).astype(jnp.float32))


@pytest.fixture(scope="module")
def twin():
    """sac's update (two critics, L2), its step jitted once for the tests below."""
    up = _update(tau=0.1)
    return up, jax.jit(up.step)


@pytest.mark.parametrize("log_std, direction", [(-20.0, +1), (math.log(0.9), -1)])
def test_temperature_moves_toward_the_target_entropy(twin, log_std, direction):
    """Target entropy -|A| = -2. An actor with std e^-20 has entropy ~ 2 (-20 + 1.42) ~ -37, far
    below it: the temperature must rise at every one of 20 steps. With mean 0 and std 0.9 the
    entropy of tanh(u) is ~ 0.68 per dimension (1.36, numpy Monte-Carlo of
    0.5 log(2 pi e s^2) + E log(1 - tanh(u)^2)), above it: it must fall."""
    up, step = twin
    ls = up.init(jax.random.split(jax.random.key(1)), OBS, 0.5)
    for name, value in (("Dense_0", 0.0), ("Dense_1", log_std)):  # the mean and log-std heads
        head = ls.actor["params"][name]
        ls.actor["params"][name] = {"kernel": jnp.zeros_like(head["kernel"]), "bias": jnp.full_like(head["bias"], value)}
    temps = [float(jnp.exp(ls.log_temp))]
    for i in range(20):
        ls, m = step(ls, _batch(jax.random.key(100 + i)), jax.random.key(i))
        temps.append(float(jnp.exp(ls.log_temp)))
    assert direction * (up.target_entropy - float(m.entropy)) > 1.0
    assert all(direction * (b - a) > 0 for a, b in zip(temps, temps[1:])), temps


def test_default_target_entropy_and_initial_temperature():
    up = _update()
    assert up.target_entropy == -ACT
    ls = up.init(jax.random.split(jax.random.key(0)), OBS, 0.5)
    assert float(ls.log_temp) == 0.0  # SB3's ent_coef='auto': initial value 1.0
    assert jax.tree_util.tree_leaves(ls.critic)[0].shape[0] == 2


def test_step_follows_sb3_order(twin):
    """The critic loss the step reports is the loss at the soft target built with the
    pre-update temperature and the pre-update actor; the actor loss uses the updated critics;
    the target critics are polyaked toward the updated critics; nothing else moves them."""
    up, step = twin
    ls = up.init(jax.random.split(jax.random.key(3)), OBS, 0.5)
    ls = ls.replace(log_temp=jnp.float32(math.log(0.3)))
    batch, key = _batch(jax.random.key(7)), jax.random.key(11)
    new, m = step(ls, batch, key)
    obs, a, r, next_obs, term = batch
    k_pi, k_next = jax.random.split(key)
    q_all = lambda p, o, x: jax.vmap(lambda pk: up.critic.apply(pk, o, x)[..., 0])(p)

    _close(m.temperature, 0.3, rtol=1e-6)
    assert float(new.log_temp) != float(ls.log_temp)
    a2, lp2 = up.sample(ls.actor, next_obs, k_next)
    y = sac.soft_td_target(r, term, jnp.min(q_all(ls.critic_targ, next_obs, a2), 0), lp2, 0.3, 0.99)
    q = q_all(ls.critic, obs, a)
    want_c = sum(0.5 * np.mean((np.asarray(y) - np.asarray(q[k])) ** 2) for k in range(2))
    _close(m.critic_loss, want_c, rtol=1e-5)

    a1, lp1 = up.sample(ls.actor, obs, k_pi)
    _close(m.entropy, -np.mean(np.asarray(lp1)), rtol=1e-6)
    _close(m.actor_loss, np.mean(0.3 * np.asarray(lp1) - np.min(np.asarray(q_all(new.critic, obs, a1)), 0)), rtol=1e-5)
    with pytest.raises(AssertionError):  # and not the pre-update critics'
        _close(m.actor_loss, np.mean(0.3 * np.asarray(lp1) - np.min(np.asarray(q_all(ls.critic, obs, a1)), 0)), rtol=1e-5)

    for t_new, t_old, c_new in zip(*(jax.tree_util.tree_leaves(x) for x in (new.critic_targ, ls.critic_targ, new.critic))):
        _close(t_new, 0.9 * np.asarray(t_old) + 0.1 * np.asarray(c_new), rtol=1e-5, atol=1e-7)
    assert int(new.n_updates) == 1


# ------------------------------------------------------------------ on the shared loop (toy env)
from conftest import Compiled, toy_config  # noqa: E402


def _take(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def _leaves(tree):
    keys = lambda x: jax.random.key_data(x) if jax.dtypes.issubdtype(x.dtype, jax.dtypes.prng_key) else x  # noqa: E731
    return [np.asarray(keys(x)) for x in jax.tree_util.tree_leaves(tree)]


@pytest.fixture(scope="module")
def toy_pair():
    """sac_single and expectsac on the toy, 2 seeds each, 20 iterations: 10 of warm-up (1000
    steps), then 10 x 100 gradient steps. expectsac at alpha 0.5 for seeds 0, 1; at 0.3 for 0.
    With the exact log-probability (sac_log_prob=exact): under SB3's form, whose Jacobian term
    is floored at log 1e-6, the toy's training amplifies float rounding, so the two programs
    below, equal but for rounding, part by up to 0.027 after 1,000 steps (measured, two runs
    each; 4.8e-7 with the exact form), which would hide the loss comparison of
    test_expectsac_half_trains_like_sac_single. SB3's form on the loop: test_toy_sac_learns."""
    out = {}
    for algo, seeds, alphas in (("sac_single", [0, 1], [0.5, 0.5]), ("expectsac", [0, 1, 0], [0.5, 0.5, 0.3])):
        comp = Compiled(toy_config(algo=algo, sac_log_prob="exact"))
        st = comp.start(seeds, alphas)
        out[algo + "@11"] = comp.chunk(st, 0, 11)  # warm-up + the first 100 gradient steps (same chunk program)
        st, m = comp.chunk(st, 0, 20)
        out[algo] = (comp, st, m)
    return out


def test_expectsac_half_trains_like_sac_single(toy_pair):
    """Both minimise mean(0.5 u^2) (the constant factor between the losses is 1, see
    expectjax/algos/sac.py), so the first learning iteration (100 gradient steps on the same
    warm-up data, the same keys) gives the same parameters up to float rounding; tolerance 1e-5
    on weights of size up to ~1.6. Compared there, not after the fixture's 1,000 steps: from the
    first update on, the two programs (equal but for rounding) collect with their own actors,
    and the closed loop amplifies last-bit differences (after 1,000 steps: 4e-7 on one 2-core
    machine, 1.4e-4 on another with the same packages). At alpha 0.3 the same seed goes
    elsewhere. Adam is invariant to a constant loss scale, so the parameters alone would not see
    a wrong factor: the logged critic losses of that iteration are compared too (their ratio is
    the factor), and test_critic_loss_by_hand pins the factor itself (SB3's 0.5 * mse,
    expectile(0.5) equal to it) as test_step_follows_sb3_order pins the step's loss."""
    single, m1 = toy_pair["sac_single@11"]
    expect, m2 = toy_pair["expectsac@11"]
    for i in range(2):
        for x, y in zip(_leaves(_take((single.learner.actor, single.learner.critic), i)),
                        _leaves(_take((expect.learner.actor, expect.learner.critic), i))):
            np.testing.assert_allclose(x, y, rtol=0, atol=1e-5)
    np.testing.assert_allclose(np.asarray(m1["critic_loss"]), np.asarray(m2["critic_loss"])[:2], rtol=1e-4)
    far = max(np.abs(x - y).max() for x, y in zip(_leaves(_take(toy_pair["expectsac"][1].learner.critic, 0)),
                                                   _leaves(_take(toy_pair["expectsac"][1].learner.critic, 2))))
    assert far > 1e-3, far


def test_one_gradient_step_per_transition_after_the_warmup(toy_pair):
    comp, st, m = toy_pair["expectsac"]
    np.testing.assert_array_equal(st.steps, 2000)
    np.testing.assert_array_equal(st.learner.n_updates, 1000)  # (2000 - learning_starts 1000) x UTD 1
    np.testing.assert_array_equal(st.replay.size, 2000)
    assert np.all(np.asarray(m["finite"]))
    for k in ("temperature", "entropy", "temp_loss", "critic_loss", "actor_loss", "q"):
        assert np.all(np.isfinite(np.asarray(m[k]))), k
    assert np.all(np.asarray(m["temperature"]) < 1.0)  # from SB3's 1.0, falling: entropy above -|A| = -1
    assert not any(np.allclose(x, y) for x, y in zip(_leaves(_take(st.learner.actor, 0)), _leaves(_take(st.learner.actor, 1))))


def test_batched_resets_give_sacs_training_bit_for_bit(toy_pair):
    """batched_resets=true with SAC: expectsac's 20 toy iterations (3 runs) with an iteration's
    resets computed in one batched call before its env steps end in toy_pair's state and metrics
    bit for bit. (DR's batched omega draws: the same sampler as TD3's, tested with DR in
    tests/test_update_variants.py.)"""
    _, st0, m0 = toy_pair["expectsac"]
    batched = Compiled(toy_config(algo="expectsac", batched_resets=True, sac_log_prob="exact"))
    st1, m1 = batched.chunk(batched.start([0, 1, 0], [0.5, 0.5, 0.3]), 0, 20)
    assert np.all(np.asarray(m0["episodes"]) > 20)  # episodes ended and restarted in every run
    a, b = _leaves(st0), _leaves(st1)
    assert len(a) == len(b) > 40
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x, y)
    assert set(m0) == set(m1)
    for k in m0:
        np.testing.assert_array_equal(np.asarray(m0[k]), np.asarray(m1[k]), err_msg=k)


def test_checkpoint_roundtrip_resumes_bit_exactly(tmp_path, toy_pair):
    """The whole SAC state (log-temperature and its Adam included) saves and restores exactly,
    so the continued run equals the uninterrupted one bit for bit."""
    from expectjax.checkpoint import Checkpointer

    comp, st, _ = toy_pair["sac_single"]
    ck = Checkpointer(tmp_path / "ck")
    ck.save(2000, st, {})
    step, restored, _ = ck.restore_latest(jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype), st))
    assert step == 2000
    a, _ = comp.chunk(st, 20, 2)
    b, _ = comp.chunk(restored, 20, 2)
    assert all(np.array_equal(x, y) for x, y in zip(_leaves(a), _leaves(b)))


def test_toy_sac_learns():
    """sac (twin critics) on the toy: 40 iterations (4,000 steps, 3,000 gradient steps) take the
    deterministic policy tanh(mean) from < 35 per 50-step episode (doing nothing scores ~33) to
    > 44 (the maximum is 50; measured ~47 for three seeds)."""
    comp = Compiled(toy_config(algo="sac"))
    env, tr = comp.env, comp.trainer

    def score(actor_params, key):
        def ep(key):
            s = env.reset(key)

            def step(carry, _):
                s, ret = carry
                s2 = env.step(s, tr.scale_action(tr.act(actor_params, s.obs, jnp.int32(0))))
                return (s2, ret + s2.reward * (1 - s.done)), None

            (s, ret), _ = jax.lax.scan(step, (s, 0.0), None, env.episode_length)
            return ret

        return jnp.mean(jax.vmap(ep)(jax.random.split(key, 32)))

    score = jax.jit(score)
    st = comp.start([0, 1])
    before = [float(score(_take(st.learner.actor, i), jax.random.key(9))) for i in range(2)]
    st, _ = comp.chunk(st, 0, 40)
    after = [float(score(_take(st.learner.actor, i), jax.random.key(9))) for i in range(2)]
    assert max(before) < 35, before
    assert min(after) > 44, after
    assert jax.tree_util.tree_leaves(st.learner.critic)[0].shape[:2] == (2, 2)  # runs x twin critics


# ------------------------------------------------------------------ configuration and command line
# SB3's SAC defaults (stable_baselines3/sac/sac.py, SAC.__init__): learning_rate 3e-4 (actor,
# critics and the temperature), buffer_size 1_000_000, batch_size 256, tau 0.005, gamma 0.99,
# train_freq 1, gradient_steps 1, ent_coef "auto" (initial value 1.0), target_entropy "auto"
# (-dim(A)), the MlpPolicy's net_arch [256, 256], PyTorch's nn.Linear initialisation; one env;
# rl-baselines3-zoo's MuJoCo entry (hyperparams/sac.yml, mujoco-defaults) sets learning_starts
# 10000 (SB3's own default is 100). Typed from those sources, not read from the code.
SB3_ZOO = dict(actor_lr=3e-4, critic_lr=3e-4, buffer_size=1_000_000, batch_size=256, tau=0.005, gamma=0.99,
               train_freq=1, gradient_steps=1, num_envs=1, ent_coef_init=1.0, target_entropy=None, hidden=[256, 256],
               init="torch", learning_starts=10_000, sac_log_prob="sb3")


@pytest.mark.parametrize("algo", ["sac", "sac_single", "expectsac"])
def test_sac_family_default_is_sb3_and_the_zoo(algo):
    from expectjax import config as config_lib

    c = config_lib.make(env="hopper", algo=algo)  # no preset named: the family's
    assert {k: getattr(c, k) for k in SB3_ZOO} == SB3_ZOO
    assert c.preset == "sac" and c == config_lib.make(env="hopper", algo=algo, preset="sac")
    assert config_lib.make(env="hopper", algo=algo, preset="paper").critic_lr == 3e-3  # a named preset wins
    if algo == "sac":
        assert config_lib.run_alphas(config_lib.make(env="pointmass", algo="expectsac")) == (0.3,)
        assert config_lib.run_alphas(config_lib.make(env="pointmass", algo="expectsac", alpha=[0.2, 0.5])) == (0.2, 0.5)
        assert config_lib.run_alphas(config_lib.make(env="pointmass", algo="sac")) == (None,)


def test_time_outs_bootstrap_in_the_sac_family():
    """SAC stores a time-out as not terminal (SB3's handle_timeout_termination): over 130 warm-up
    steps of 4 toy slots, term is 1 exactly where an episode ended by leaving |x| <= 1.5 and 0
    where it ended at the 50-step limit (an episode ends where the next step's observation is a
    reset, not the transition's next observation)."""
    from conftest import toy_config
    from expectjax.algos import make_learner
    from expectjax.envs.toy import PointMass
    from expectjax.train import make_train

    assert not any(make_learner(toy_config(algo=a), PointMass()).timeouts_terminal for a in ("sac", "sac_single", "expectsac"))
    tr = make_train(toy_config(algo="sac"), PointMass())

    def run(key):
        xs = (jax.random.split(jax.random.key(1), 130), jnp.ones((130,), bool))
        return jax.lax.scan(tr.collect_step, tr.init(key, {}), xs)[1][0]

    t = jax.device_get(jax.jit(run)(jax.random.key(0)))
    obs, nobs, term = np.asarray(t.obs), np.asarray(t.next_obs), np.asarray(t.term)
    ended = np.any(obs[1:] != nobs[:-1], axis=-1)  # (T - 1, N)
    left = np.abs(nobs[:-1, :, 0]) > 1.5
    np.testing.assert_array_equal(term[:-1] > 0, ended & left)
    assert (ended & ~left).sum() >= 2 and (ended & left).sum() >= 1, ((ended & ~left).sum(), (ended & left).sum())


@pytest.mark.parametrize("args, needle", [
    (["algo=sac", "alpha=0.3"], "alpha applies to algo=expectsac"),
    (["algo=sac_single", "alpha=0.3"], "alpha applies to algo=expectsac"),
    (["algo=sac", "ent_coef_init=0"], "ent_coef_init must be > 0"),
    (["algo=expectsac", "alpha=1.0"], "(0, 1)"),
])
def test_bad_sac_input_exits_2(tmp_path, capsys, args, needle):
    from expectjax import run

    out = tmp_path / "never"
    assert run.main(["env=pointmass", f"out={out}", *args]) == 2
    err = capsys.readouterr().err
    assert needle in err and len(err.strip().splitlines()) == 1, err
    assert not out.exists()


def test_cli_expectsac_dr_sweep_writes_and_evaluates_on_the_toy_set(tmp_path):
    """expectsac with dr=true, alpha=0.3,0.5 x 2 seeds in one program, evaluated in memory on the
    toy's mass set (eval=true) and again from the folder (python -m expectjax.evaluate)."""
    from cli_helpers import cli

    out = tmp_path / "esac"
    r = cli(["env=pointmass", "algo=expectsac", "alpha=0.3,0.5", "seeds=2", "dr=true", "steps=2000",
             "learning_starts=1000", "hidden=16,16", "num_envs=4", "train_freq=100", "gradient_steps=100",
             "chunk_steps=1000", "buffer_size=5000",
             "batch_size=32", "progress=false", "tensorboard=false", "eval=true", "eval_grid=3",
             "eval_episodes=2", f"out={out}"])
    assert r.returncode == 0, r.stderr[-2000:]
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["algo"] == "expectsac" and cfg["dr"] is True
    rows = [json.loads(l) for l in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 2 * 4 and {"temperature", "entropy", "temp_loss"} <= set(rows[-1])
    assert rows[-1]["temperature"] is not None and rows[0]["temperature"] is None  # no update in the warm-up
    from flax import serialization

    names = sorted(p.name for p in (out / "params").iterdir())
    assert names[0] == "run0_seed0_alpha0.3.msgpack" and len(names) == 4
    blob = serialization.msgpack_restore((out / "params" / names[0]).read_bytes())
    assert {"actor", "critic", "head", "log_temp"} <= set(blob)
    ev = json.loads((out / "eval.json").read_text())
    assert len(ev["runs"]) == 4 and len(ev["points"]) == 3
    assert all(x["worst"] <= x["average"] for x in ev["runs"])
    r = cli([f"run={out}", "grid=3", "episodes=2", "progress=false"], module="expectjax.evaluate")
    assert r.returncode == 0, r.stderr[-2000:]
    again = json.loads((out / "eval.json").read_text())
    assert [x["worst"] for x in again["runs"]] == [x["worst"] for x in ev["runs"]]


@pytest.mark.slow
def test_cli_hopper_sac_smoke_trains_and_writes_its_folder(tmp_path):
    """The one MJX test: ``env=hopper algo=sac preset=smoke``, its budget cut to 1,000 steps (500
    of warm-up) so it runs in the suite; the MJX program compiles at XLA's default level."""
    from cli_helpers import cli

    out = tmp_path / "hopper_sac"
    r = cli(["env=hopper", "algo=sac", "preset=smoke", "steps=1000", "learning_starts=500", "chunk_steps=500",
             "tensorboard=false", "progress=false", f"out={out}"],
            {"XLA_FLAGS": "--xla_cpu_multi_thread_eigen=true"}, timeout=1800)
    assert r.returncode == 0, r.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 1 and summary["steps_per_run"] == 1000
    rows = [json.loads(l) for l in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r_["step"] for r_ in rows] == [500, 1000] and np.isfinite(rows[-1]["critic_loss"])
    assert np.isfinite(rows[-1]["temperature"]) and np.isfinite(rows[-1]["entropy"])
    assert sorted(p.name for p in (out / "params").iterdir()) == ["run0_seed0.msgpack"]


def test_table_sac_dry_run_prints_the_protocol_commands(capsys):
    from experiments import common, table_sac

    assert table_sac.run(["dry_run=true", "out=/tmp/never"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 5 * 3 and all("preset=sac" in x and "steps=3000000" in x and "seeds=10" in x for x in lines)
    assert sum("algo=expectsac" in x and "alpha=0.2,0.3,0.4,0.5" in x for x in lines) == 5
    assert table_sac.run(["dry_run=true", "budget=reduced", "envs=hopper", "run.preset=smoke", "out=/tmp/never"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3 and all("steps=500000" in x and "seeds=3" in x and "preset=smoke" in x and "preset=sac" not in x
                                   for x in lines)
    assert common.main_guard(table_sac.run, ["budget=huge", "dry_run=true"]) == 2
    assert not Path("/tmp/never").exists()


def test_value_diagnostic_names_sacs_twin_critics():
    """eval.json's value_bias.critic for algo=sac names its twin critics (Q1 and their minimum),
    not the one-critic label of sac_single and expectsac."""
    from expectjax.algos import critic_column, critic_label

    assert critic_label("sac").startswith("Q1") and "twin" in critic_label("sac") and critic_column("sac") == "Q1"
    assert critic_label("sac_single") == critic_label("expectsac") == "the one critic"
