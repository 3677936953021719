"""SAC's pure pieces against numbers worked out by hand or by an independent numpy computation."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from expectjax import sac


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
    _close(log_std, [[sac.LOG_STD_MAX, sac.LOG_STD_MIN]] * 2)
    up = sac.make_update(hidden=(8,), act_dim=2, n_critics=1, kind="l2", actor_lr=1e-3, critic_lr=1e-3,
                         temp_lr=1e-3, gamma=0.99, tau=0.005)
    _close(up.act(params, obs), jnp.tanh(mean))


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
    ls = up.init(jax.random.key(1), OBS, 0.5)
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
    ls = up.init(jax.random.key(0), OBS, 0.5)
    assert float(ls.log_temp) == 0.0  # SB3's ent_coef='auto': initial value 1.0
    assert jax.tree_util.tree_leaves(ls.critic)[0].shape[0] == 2


def test_step_follows_sb3_order(twin):
    """The critic loss the step reports is the loss at the soft target built with the
    pre-update temperature and the pre-update actor; the actor loss uses the updated critics;
    the target critics are polyaked toward the updated critics; nothing else moves them."""
    up, step = twin
    ls = up.init(jax.random.key(3), OBS, 0.5)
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


def test_expectsac_half_equals_sac_single_step():
    """kind=expectile at alpha 0.5 and kind=l2 with one critic minimise the same loss (factor 1):
    ten steps from the same state give the same parameters to float rounding."""
    def train(up, step, alpha):
        ls = up.init(jax.random.key(5), OBS, alpha)
        for i in range(10):
            ls, _ = step(ls, _batch(jax.random.key(200 + i)), jax.random.key(i))
        return ls

    ups = [_update(n_critics=1, kind=kind) for kind in ("l2", "expectile")]
    steps = [jax.jit(up.step) for up in ups]
    outs = [train(ups[0], steps[0], 0.5), train(ups[1], steps[1], 0.5)]
    for x, y in zip(jax.tree_util.tree_leaves((outs[0].actor, outs[0].critic)),
                    jax.tree_util.tree_leaves((outs[1].actor, outs[1].critic))):
        _close(x, y, rtol=1e-6, atol=1e-7)
    ls = train(ups[1], steps[1], 0.3)  # and alpha matters: at 0.3 the critic goes elsewhere
    assert not all(np.allclose(x, y, rtol=1e-3) for x, y in zip(jax.tree_util.tree_leaves(ls.critic),
                                                                jax.tree_util.tree_leaves(outs[0].critic)))
