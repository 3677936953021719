"""M2TD3's update against a small independent numpy reference on fixed batches, its restart rules
on hand-built cases, the slot-order fold, and a short learning run (toy env, seconds to compile)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import Compiled, toy_config
from expectjax.envs.toy import PointMass
from expectjax import replay
from expectjax.algos import m2td3

N = 5


def take(tree, i):
    return jax.tree_util.tree_map(lambda x: x[i], tree)


def leaves(tree):
    return [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]


def same(a, b):
    return all(np.array_equal(x, y) for x, y in zip(leaves(a), leaves(b)))


# --------------------------------------------------------------------- numpy reference networks
def np_mlp(params, x):
    """flax Dense stack with ReLU between layers: x @ kernel + bias."""
    layers = params["params"]
    body = layers["_Body_0"]
    names = sorted(body, key=lambda n: int(n.split("_")[1]))
    for n in names:
        x = np.maximum(x @ np.asarray(body[n]["kernel"], np.float64) + np.asarray(body[n]["bias"], np.float64), 0.0)
    last = layers["Dense_0"]
    return x @ np.asarray(last["kernel"], np.float64) + np.asarray(last["bias"], np.float64)


def np_q(critic_params, i, obs, act, omega):
    return np_mlp(take(critic_params, i), np.concatenate([obs, act, omega], -1))[:, 0]


def np_mu(actor_params, obs):
    return np.tanh(np_mlp(actor_params, obs))


def np_omega_hat(logits, lo, hi):
    return lo + (hi - lo) / (1.0 + np.exp(-np.asarray(logits, np.float64)))


@pytest.fixture(scope="module")
def toy_m2td3():
    return Compiled(toy_config(algo="m2td3", learning_starts=500, m2td3_fixed_reset=False))


@pytest.fixture(scope="module")
def trained(toy_m2td3):
    """Two runs, 8 iterations: 5 warm-up, 3 learning (300 gradient steps)."""
    st = toy_m2td3.start([0, 1])
    st, m = toy_m2td3.chunk(st, 0, 8)
    return jax.device_get(st), jax.device_get(m)


def _batch(st, key=5, size=64):
    return replay.sample(st.replay, jax.random.key(key), size)


def test_critic_target_with_omega_smoothing(toy_m2td3, trained):
    """y = r + gamma (1 - done) min_i Q'_i(s', clip(mu'(s') + eps_a), clip(omega + eps_w, lo, hi)),
    eps_a ~ clip(N(0, 0.2^2), +-0.5), eps_w ~ clip(N(0, (0.2 D/2)^2), +-0.5 D/2)."""
    c, parts = toy_m2td3.config, toy_m2td3.trainer.learner.parts
    st = take(trained[0], 0)
    ls = st.learner.replace(critic_targ=jax.tree_util.tree_map(lambda x: x * 1.3 + 0.01, st.learner.critic_targ))
    b = _batch(st)
    term = np.zeros(64, np.float32)
    term[::7] = 1.0
    key = jax.random.key(11)
    y = np.asarray(parts.targets(ls, b.rew, b.next_obs, jnp.asarray(term), b.omega, key))
    # the same draws, by hand
    k_a, k_w = jax.random.split(key)
    lo, hi = np.asarray(parts.lo, np.float64), np.asarray(parts.hi, np.float64)
    half = (hi - lo) / 2
    eps_a = np.clip(0.2 * np.asarray(jax.random.normal(k_a, (64, 1))), -0.5, 0.5)
    eps_w = np.clip(0.2 * half * np.asarray(jax.random.normal(k_w, (64, 1))), -0.5 * half, 0.5 * half)
    nobs, om = np.asarray(b.next_obs, np.float64), np.asarray(b.omega, np.float64)
    a2 = np.clip(np_mu(ls.actor_targ, nobs) + eps_a, -1, 1)
    om2 = np.clip(om + eps_w, lo, hi)
    assert (om2 != om).mean() > 0.9 and ((om2 == lo) | (om2 == hi)).any()  # the smoothing's clip to the set acts
    q = np.minimum(np_q(ls.critic_targ, 0, nobs, a2, om2), np_q(ls.critic_targ, 1, nobs, a2, om2))
    expect = np.asarray(b.rew) + c.gamma * (1 - term) * q
    np.testing.assert_allclose(y, expect, rtol=2e-5, atol=2e-5)
    # the critic sees omega: another omega in the batch gives other targets
    y_other = np.asarray(parts.targets(ls, b.rew, b.next_obs, jnp.asarray(term), b.omega * 0 + parts.lo, key))
    assert not np.allclose(y_other, y)


def test_argmin_ties_go_to_the_largest_index():
    assert int(m2td3.argmin_last(jnp.array([3.0, 1.0, 2.0, 1.0, 5.0]))) == 3
    assert int(m2td3.argmin_last(jnp.array([0.0, 0.0, 0.0]))) == 2
    assert int(m2td3.argmin_last(jnp.array([2.0, -1.0, 0.0]))) == 1


def test_actor_step_moves_the_right_parameters(toy_m2td3, trained):
    """From one state: k* = argmin_k mean_b Q1(s, mu(s), omega_hat_k) (numpy); the actor moves by
    Adam on -J_{k*} and W_{k*} by its own Adam on mean_b Q1(s, sg(mu(s)), omega_hat_{k*}), both
    from the pre-update state; the other W rows and their Adam states stay; the critic stays;
    p <- (1 - c) p + c onehot(k*); both targets are polyak-averaged."""
    c, parts = toy_m2td3.config, toy_m2td3.trainer.learner.parts
    st = take(trained[0], 0)
    ls = st.learner
    b = _batch(st, 7)
    new, (aloss, k_star, j) = jax.jit(parts.actor_step)(ls, b)
    lo, hi = np.asarray(parts.lo, np.float64), np.asarray(parts.hi, np.float64)
    obs = np.asarray(b.obs, np.float64)
    om = np_omega_hat(ls.logits, lo, hi)
    a = np_mu(ls.actor, obs)
    J = np.array([np_q(ls.critic, 0, obs, a, np.broadcast_to(om[k], (64, 1))).mean() for k in range(N)])
    np.testing.assert_allclose(j, J, rtol=1e-5, atol=1e-5)
    k = int(N - 1 - np.argmin(J[::-1]))
    assert int(k_star) == k
    assert float(aloss) == pytest.approx(-J[k], rel=1e-5, abs=1e-5)
    # the omega-hat step: only row k* (logits and its Adam moments and count)
    moved = np.any(np.asarray(new.logits) != np.asarray(ls.logits), axis=-1)
    np.testing.assert_array_equal(moved, np.arange(N) == k)
    for x_new, x_old in zip(leaves(new.logits_opt), leaves(ls.logits_opt)):
        rows = x_new.reshape(N, -1) != x_old.reshape(N, -1)
        assert not rows[np.arange(N) != k].any()
    # it descends Q1 in omega: omega_hat_{k*} moves against dQ1/domega (finite difference, numpy)
    h = 1e-3
    dq = (np_q(ls.critic, 0, obs, a, np.full((64, 1), om[k, 0] + h)).mean()
          - np_q(ls.critic, 0, obs, a, np.full((64, 1), om[k, 0] - h)).mean()) / (2 * h)
    step = np_omega_hat(new.logits, lo, hi)[k, 0] - om[k, 0]
    assert np.sign(step) == -np.sign(dq)
    # ... by Adam at m2td3_omega_lr (3e-4 here, the actor's 1e-3: a mix-up fails) from W_{k*}'s own moments
    import optax
    assert c.m2td3_omega_lr != c.actor_lr
    a_sg = jnp.asarray(a, jnp.float32)
    g_w = jax.grad(lambda w: jnp.mean(parts.critic.apply(take(ls.critic, 0), b.obs, a_sg, jnp.broadcast_to(
        m2td3.omega_hat(w, parts.lo, parts.hi), (64, 1)))[:, 0]))(ls.logits[k])
    upd_w, _ = optax.adam(c.m2td3_omega_lr).update(g_w, take(ls.logits_opt, k), ls.logits[k])
    np.testing.assert_allclose(new.logits[k], ls.logits[k] + upd_w, rtol=1e-5, atol=1e-7)
    # simultaneous: the actor's step is Adam's first step on the gradient at the pre-update omega-hat
    assert same(new.critic, ls.critic)
    assert not same(new.actor, ls.actor)
    w_pre = jnp.asarray(m2td3.omega_hat(ls.logits, parts.lo, parts.hi)[k])
    g = jax.grad(lambda prm: -jnp.mean(parts.critic.apply(take(ls.critic, 0), b.obs,
                                                          toy_m2td3.trainer.act(prm, b.obs, 0),
                                                          jnp.broadcast_to(w_pre, (64, 1)))[:, 0]))(ls.actor)
    tx = optax.adam(c.actor_lr)
    upd, _ = tx.update(g, ls.actor_opt, ls.actor)
    for x, y in zip(leaves(new.actor), leaves(optax.apply_updates(ls.actor, upd))):
        np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-6)
    # p and the targets
    cc = 1.0 / float(ls.last_length)
    np.testing.assert_allclose(new.p, (1 - cc) * np.asarray(ls.p) + cc * (np.arange(N) == k), rtol=1e-6)
    for n_, o, p in zip(leaves(new.critic_targ), leaves(ls.critic_targ), leaves(new.critic)):
        np.testing.assert_allclose(n_, (1 - c.tau) * o + c.tau * p, rtol=1e-6, atol=1e-7)
    for n_, o, p in zip(leaves(new.actor_targ), leaves(ls.actor_targ), leaves(new.actor)):
        np.testing.assert_allclose(n_, (1 - c.tau) * o + c.tau * p, rtol=1e-6, atol=1e-7)


def test_ties_in_the_loop_pick_the_last_omega_hat(toy_m2td3, trained):
    """A critic blind to omega (its omega weights zeroed) gives every J_k the same value: k* = N-1."""
    parts = toy_m2td3.trainer.learner.parts
    st = take(trained[0], 0)
    ls = st.learner
    kern = ls.critic["params"]["_Body_0"]["Dense_0"]["kernel"]  # (2, obs + act + omega, width)
    kern = jnp.asarray(kern).at[:, -1, :].set(0.0)
    critic = jax.tree_util.tree_map(lambda x: x, ls.critic)
    critic["params"]["_Body_0"]["Dense_0"]["kernel"] = kern
    _, (_, k_star, j) = jax.jit(parts.actor_step)(ls.replace(critic=critic), _batch(st, 8))
    assert np.all(np.asarray(j) == np.asarray(j)[0])
    assert int(k_star) == N - 1


def test_critic_step_moves_the_critic_only(toy_m2td3, trained):
    parts = toy_m2td3.trainer.learner.parts
    ls = take(trained[0], 0).learner
    new, _ = jax.jit(parts.critic_step)(ls, _batch(take(trained[0], 0), 9), jax.random.key(3))
    assert not same(new.critic, ls.critic)
    for f in ("actor", "actor_targ", "critic_targ", "logits", "logits_opt", "p"):
        assert same(getattr(new, f), getattr(ls, f)), f


def fake_env(act_dim=3, bound=1.0):
    """What m2td3.make reads of an env, for the learner's pure parts without an env program:
    two observations, ``act_dim`` actions with control range [-bound, bound], the toy's mass set."""
    from types import SimpleNamespace

    from expectjax.envs.toy import toy_set

    ctrl = np.tile(np.array([[-bound, bound]], np.float32), (act_dim, 1))
    return SimpleNamespace(observation_size=2, action_size=act_dim, uset=toy_set(1), episode_length=50,
                           sys=SimpleNamespace(actuator_ctrlrange=ctrl))


def _learner(env, **kw):
    from expectjax.algos import make_learner

    L = make_learner(toy_config(algo=kw.pop("algo", "m2td3"), **kw), env)
    return L, L.init(jax.random.split(jax.random.key(0)), {})


def test_exploration_noise_is_one_scalar_per_step_added_to_every_dimension():
    """The reference's get_action adds ONE draw N(0, 0.1^2) to all action dimensions
    (m2td3_expl_noise=shared, the default); per_dim draws each dimension (TD3's form)."""
    assert toy_config(algo="m2td3").m2td3_expl_noise == "shared"
    obs = jax.random.normal(jax.random.key(1), (500, 2))
    key = jax.random.key(2)
    for form, shape in (("shared", (500, 1)), ("per_dim", (500, 3))):
        L, ls = _learner(fake_env(3), m2td3_expl_noise=form)
        noise = np.asarray(L.explore(ls, None, obs, key)) - np.asarray(L.act(ls.actor, obs, 0))
        want = np.broadcast_to(0.1 * np.asarray(jax.random.normal(key, shape)), (500, 3))
        np.testing.assert_allclose(noise, want, atol=1e-6)
        assert (np.ptp(noise, axis=1).max() < 1e-6) == (form == "shared")
        assert 0.09 < noise.std() < 0.11


def _np_critic_loss(L, ls, b, key, scale, heads=(0, 1), online_omega="stored"):
    """sum_i mean_b (Q_i(s, scale a, omega) - y)^2, y from the target critics at
    (s', scale clip(mu'(s') + eps_a), clip(omega + eps_w)), all in numpy from the same draws.
    ``heads`` and ``online_omega="smoothed"`` (omega' in the online Q) give wrong variants."""
    lo, hi = np.asarray(L.parts.lo, np.float64), np.asarray(L.parts.hi, np.float64)
    half = (hi - lo) / 2
    B, A = b.act.shape
    k_a, k_w = jax.random.split(key)
    eps_a = np.clip(0.2 * np.asarray(jax.random.normal(k_a, (B, A))), -0.5, 0.5)
    eps_w = np.clip(0.2 * half * np.asarray(jax.random.normal(k_w, (B, 1))), -0.5 * half, 0.5 * half)
    obs, nobs = np.asarray(b.obs, np.float64), np.asarray(b.next_obs, np.float64)
    om = np.asarray(b.omega, np.float64)
    a2 = scale * np.clip(np_mu(ls.actor_targ, nobs) + eps_a, -1, 1)
    om2 = np.clip(om + eps_w, lo, hi)
    q_next = np.minimum(np_q(ls.critic_targ, 0, nobs, a2, om2), np_q(ls.critic_targ, 1, nobs, a2, om2))
    y = np.asarray(b.rew) + 0.99 * (1 - np.asarray(b.term)) * q_next
    a = scale * np.asarray(b.act, np.float64)
    om_q = om if online_omega == "stored" else om2
    return sum(np.mean((np_q(ls.critic, i, obs, a, om_q) - y) ** 2) for i in heads)


def test_critic_loss_sees_the_raw_action_and_the_stored_omega():
    """The critic loss by numpy, on an env whose control range is [-0.4, 0.4] (humanoidstandup's):
    L_Q = sum over both heads of mean_b (Q_i(s, 0.4 a, omega) - y)^2 with the transition's own
    omega in the online Q (the smoothed omega' only in the target), the reference's raw action
    (m2td3_critic_action=raw, the default); m2td3_critic_action=unit feeds a itself."""
    ks = jax.random.split(jax.random.key(3), 6)
    B = 32
    b = replay.Transition(
        obs=jax.random.normal(ks[0], (B, 2)), act=jax.random.uniform(ks[1], (B, 3), minval=-1, maxval=1),
        rew=jax.random.normal(ks[2], (B,)), next_obs=jax.random.normal(ks[3], (B, 2)),
        term=(jax.random.uniform(ks[4], (B,)) < 0.2).astype(jnp.float32),
        omega=jax.random.uniform(ks[5], (B, 1), minval=0.5, maxval=3.0))
    key = jax.random.key(4)
    assert toy_config(algo="m2td3").m2td3_critic_action == "raw"
    losses_ = {}
    for form, scale in (("raw", 0.4), ("unit", 1.0)):
        L, ls = _learner(fake_env(3, bound=0.4), m2td3_critic_action=form)
        ls = ls.replace(critic_targ=jax.tree_util.tree_map(lambda x: x * 1.1, ls.critic_targ))  # targets != online
        _, (loss, _) = L.parts.critic_step(ls, b, key)
        np.testing.assert_allclose(float(loss), _np_critic_loss(L, ls, b, key, scale), rtol=2e-5)
        losses_[form] = float(loss)
        # the online Q at omega' instead of omega, or one head's loss, would not match
        for wrong in (dict(online_omega="smoothed"), dict(heads=(0,)), dict(heads=(1,))):
            assert abs(float(loss) - _np_critic_loss(L, ls, b, key, scale, **wrong)) > 1e-3 * float(loss)
    assert abs(losses_["raw"] - losses_["unit"]) > 1e-3 * losses_["raw"]
    # every env but humanoidstandup has the range [-1, 1]: there the raw action is the policy's
    assert m2td3.critic_action(np.tile([[-1.0, 1.0]], (3, 1)))(jnp.float32(0.3)) == jnp.float32(0.3)


def test_omega_std_decays_linearly_for_soft_m2td3_only():
    """sigma = m2td3_omega_std D/2 (1 - 0.9 min(n / (steps/2), 1)) after n critic steps for
    soft_m2td3 (the reference's linear decay to 0.1 of itself over half the run), constant for
    m2td3 unless m2td3_omega_std_decay=true."""
    centre, n = 1.75, 4000  # far enough from [0.5, 3] that sigma is read off unclipped draws
    slots = m2td3.Slots(centre=jnp.full((n, 1), centre), k=jnp.zeros((n,), jnp.int32))
    key = jax.random.key(6)
    z = np.asarray(jax.random.normal(jax.random.split(key)[1], (n, 1)))[:, 0]
    for algo, decay, factors in (("soft_m2td3", None, [1.0, 0.55, 0.1, 0.1]), ("m2td3", None, [1.0] * 4),
                                 ("m2td3", True, [1.0, 0.55, 0.1, 0.1])):
        L, ls = _learner(fake_env(1), algo=algo, steps=1000, m2td3_omega_std_decay=decay)
        for updates, f in zip((0, 250, 500, 1000), factors):
            om = np.asarray(L.sample_omega(ls.replace(n_updates=jnp.int32(updates)), slots, key, n, jnp.bool_(False)))[:, 0]
            np.testing.assert_allclose(om, np.clip(centre + f * 1.25 * z, 0.5, 3.0), rtol=1e-5, err_msg=f"{algo} {updates}")


def _collect(config, n_steps=130):
    """n_steps warm-up env steps of the toy from two seeds: (the initial observations (runs, N, 2),
    the transitions (runs, T, N, ...))."""
    from expectjax.train import make_train

    tr = make_train(config, PointMass())

    def run(key):
        ts = tr.init(key, {})
        xs = (jax.random.split(jax.random.key(1), n_steps), jnp.ones((n_steps,), bool))
        return ts.env_state.obs, jax.lax.scan(tr.collect_step, ts, xs)[1][0]

    return jax.device_get(jax.jit(jax.vmap(run))(jnp.stack([jax.random.key(0), jax.random.key(1)])))


def test_fixed_reset_starts_every_episode_of_a_run_from_one_state():
    """m2td3_fixed_reset=true (the reference re-seeds every training episode with the run seed):
    every episode of a run, in every slot, starts from one state, and another seed's from
    another; with false each episode draws its own."""
    for fixed in (True, False):
        first, tr = _collect(toy_config(algo="m2td3", num_envs=4, m2td3_fixed_reset=fixed))
        done = np.asarray(tr.term) > 0  # time-outs are terminal here: every episode end
        for r in range(2):
            starts = np.concatenate([first[r], np.asarray(tr.obs)[r, 1:][done[r, :-1]]])
            assert len(starts) >= 4 + 8  # 50-step episodes over 130 steps, or sooner
            assert (len(np.unique(starts, axis=0)) == 1) == fixed, (fixed, starts[:5])
        assert not np.array_equal(first[0, 0], first[1, 0])


# --------------------------------------------------------------------- restarts, hand-built
LO, HI = jnp.array([0.5]), jnp.array([3.0])


def _logits_for(omegas):
    y = (np.asarray(omegas, np.float64) - 0.5) / 2.5
    return jnp.asarray(np.log(y / (1 - y)), jnp.float32)[:, None]


def _fresh():
    import optax
    return jax.vmap(optax.adam(3e-4).init)(jnp.zeros((N, 1)))


def _np_restart_p(p, order):
    p = list(map(float, p))
    for k in order:
        p[k] = (sum(p) - p[k]) / (N - 1)
    return np.array(p)


def test_distance_restarts_in_combinations_order_with_duplicates():
    """omega_hat = [1.0, 1.05, 1.08, 2.0, 2.9]: pairs (0,1), (0,2), (1,2) are within 0.1 (L1), so
    the list is [0, 0, 1]: omega_hat_0 is restarted twice, 1 once, and p follows the rule in
    sequence; the probability rule is off here."""
    logits = _logits_for([1.0, 1.05, 1.08, 2.0, 2.9])
    p = jnp.array([0.3, 0.1, 0.2, 0.25, 0.15])
    opt = jax.tree_util.tree_map(lambda x: x + 1, _fresh())  # "used" Adam states
    new_l, new_opt, new_p, counts = m2td3.restarts(logits, opt, p, jax.random.key(0), LO, HI, _fresh(),
                                                   distance=True, probability=False, threshold=0.1, p_min=0.05)
    np.testing.assert_array_equal(counts, [3, 0])
    np.testing.assert_allclose(new_p, _np_restart_p(p, [0, 0, 1]), rtol=1e-6)
    changed = np.asarray(new_l[:, 0] != logits[:, 0])
    np.testing.assert_array_equal(changed, [True, True, False, False, False])
    for x_new, x_old, x_fresh in zip(leaves(new_opt), leaves(opt), leaves(_fresh())):
        np.testing.assert_array_equal(x_new[:2], x_fresh[:2])
        np.testing.assert_array_equal(x_new[2:], x_old[2:])
    om = np.asarray(m2td3.omega_hat(new_l, LO, HI))
    assert (om >= 0.5).all() and (om <= 3.0).all()


def test_probability_restarts_after_distance_in_ascending_order():
    """p = [0.5, 0.02, 0.3, 0.04, 0.14], omega-hats far apart: 1 and 3 restart (p < 0.05), in that
    order: p_1 = (0.5 + 0.3 + 0.04 + 0.14) / 4, then p_3 from the updated p."""
    logits = _logits_for([0.7, 1.2, 1.8, 2.4, 2.9])
    p = jnp.array([0.5, 0.02, 0.3, 0.04, 0.14])
    new_l, _, new_p, counts = m2td3.restarts(logits, _fresh(), p, jax.random.key(1), LO, HI, _fresh(),
                                             distance=True, probability=True, threshold=0.1, p_min=0.05)
    np.testing.assert_array_equal(counts, [0, 2])
    np.testing.assert_allclose(new_p, _np_restart_p(p, [1, 3]), rtol=1e-6)
    np.testing.assert_allclose(new_p[1], 0.245, rtol=1e-6)
    np.testing.assert_array_equal(np.asarray(new_l[:, 0] != logits[:, 0]), [False, True, False, True, False])


def test_probability_list_is_built_after_the_distance_restarts():
    """omega_hat_0 and _1 coincide and p_0 = 0.01: the distance rule restarts 0 first (p_0 becomes
    the mean of the others, >= 0.05), so the probability rule, listing after it, leaves 0 alone."""
    logits = _logits_for([1.0, 1.0, 1.8, 2.4, 2.9])
    p = jnp.array([0.01, 0.3, 0.3, 0.2, 0.19])
    _, _, new_p, counts = m2td3.restarts(logits, _fresh(), p, jax.random.key(2), LO, HI, _fresh(),
                                         distance=True, probability=True, threshold=0.1, p_min=0.05)
    np.testing.assert_array_equal(counts, [1, 0])
    np.testing.assert_allclose(new_p, _np_restart_p(p, [0]), rtol=1e-6)


def test_init_rule_matches_the_reference():
    key = jax.random.key(4)
    w = m2td3.init_logits(key, LO, HI, (N,))
    u = np.asarray(jax.random.uniform(key, (N, 1), minval=LO, maxval=HI), np.float64)
    y = (u - 0.5) / 2.5
    np.testing.assert_allclose(w, np.log(np.maximum(y / (1 - y), 1e-5)), rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(m2td3.omega_hat(w, LO, HI), u, rtol=1e-5)


# --------------------------------------------------------------------- episodes in the loop
def test_episodes_fold_in_slot_order(toy_m2td3, trained):
    """Three slots, slots 0 and 2 done at one step: the same as folding slot 0's episode, then
    slot 2's, each with its own key (its length for c, the restarts, its k ~ p)."""
    L, parts = toy_m2td3.trainer.learner, toy_m2td3.trainer.learner.parts
    ls = take(trained[0], 0).learner.replace(p=jnp.array([0.5, 0.02, 0.3, 0.04, 0.14]))
    slots = m2td3.Slots(centre=jnp.zeros((3, 1)), k=jnp.full((3,), -1, jnp.int32))
    done = jnp.array([True, False, True])
    lengths = jnp.array([17, 4, 50])
    key = jax.random.key(5)
    got, gslots = L.end_episodes(ls, slots, done, jnp.zeros(3), lengths, jnp.bool_(False), key)
    keys = jax.random.split(key, 3)
    want, c0, k0 = parts.end_episode(ls, lengths[0], jnp.bool_(False), keys[0])
    want, c2, k2 = parts.end_episode(want, lengths[2], jnp.bool_(False), keys[2])
    assert same(got, want)
    np.testing.assert_array_equal(gslots.k, [int(k0), -1, int(k2)])
    np.testing.assert_array_equal(gslots.centre[:, 0], [float(c0[0]), 0.0, float(c2[0])])
    assert float(got.last_length) == 50.0
    np.testing.assert_allclose(np.sum(got.p), 1.0, rtol=1e-6)  # renormalised
    # in the warm-up: no restart, p untouched, the length still recorded
    warm, wslots = L.end_episodes(ls, slots, done, jnp.zeros(3), lengths, jnp.bool_(True), key)
    assert same(warm.p, ls.p) and same(warm.logits, ls.logits) and float(warm.last_length) == 50.0
    np.testing.assert_array_equal(wslots.k, [-1, -1, -1])


def test_omega_of_each_episode(toy_m2td3, trained):
    """Warm-up: omega ~ U(set); afterwards clip(omega_hat_k + N(0, (D/2)^2), lo, hi) around the
    slot's drawn omega-hat; the replay stores each transition's omega; time-outs are terminal."""
    L = toy_m2td3.trainer.learner
    ls = take(trained[0], 0).learner
    slots = m2td3.Slots(centre=jnp.full((4000, 1), 2.0), k=jnp.zeros((4000,), jnp.int32))
    key = jax.random.key(6)
    om = np.asarray(L.sample_omega(ls, slots, key, 4000, jnp.bool_(False)))[:, 0]
    z = np.asarray(jax.random.normal(jax.random.split(key)[1], (4000, 1)))[:, 0]
    np.testing.assert_allclose(om, np.clip(2.0 + 1.25 * z, 0.5, 3.0), rtol=1e-6)
    warm = np.asarray(L.sample_omega(ls, slots, key, 4000, jnp.bool_(True)))[:, 0]
    assert 0.5 <= warm.min() < 0.6 and 2.9 < warm.max() <= 3.0
    rb = take(trained[0], 0).replay
    n = int(rb.size)
    assert rb.omega.shape[-1] == 1 and len(np.unique(np.asarray(rb.omega[:n]))) > 10
    # time-outs stored as terminal (the reference's quirk, the default): every 50th step of a slot ends
    assert float(np.asarray(rb.term[:n]).sum()) >= (n // 4) // 50


def test_m2td3_trains_and_logs(trained):
    st, m = trained
    assert np.isfinite(m["critic_loss"]).all() and m["finite"].all()
    assert m["omega_hat"].shape == (2, N, 1) and m["omega_hat_p"].shape == (2, N)
    np.testing.assert_allclose(np.sum(m["omega_hat_p"], -1), 1.0, rtol=1e-5)
    assert int(st.learner.n_actor_updates[0]) == 150
    assert (np.asarray(st.learner.worst_count).sum(-1) == 150).all()
    assert not np.allclose(st.learner.logits[0], st.learner.logits[1])  # the seeds differ


def test_soft_m2td3_policy_loss_weights_every_omega_hat_by_p():
    """SoftM2TD3: L_pi = -sum_k sg(p_k) J_k (k* still drives the omega-hat step and p)."""
    comp = Compiled(toy_config(algo="soft_m2td3", learning_starts=500, steps=1000))
    st = take(jax.device_get(comp.chunk(comp.start([0]), 0, 6)[0]), 0)
    parts = comp.trainer.learner.parts
    ls = st.learner.replace(p=jnp.array([0.1, 0.4, 0.2, 0.2, 0.1]))
    new, (aloss, k_star, j) = jax.jit(parts.actor_step)(ls, _batch(st, 10))
    np.testing.assert_allclose(float(aloss), -float(np.sum(np.asarray(ls.p) * np.asarray(j))), rtol=1e-5)
    moved = np.any(np.asarray(new.logits) != np.asarray(ls.logits), axis=-1)
    np.testing.assert_array_equal(moved, np.arange(N) == int(k_star))


# --------------------------------------------------------------------- learning on the toy's 1-D set
def _grid_scores(env, policy, omegas, n=32):
    """Mean return of ``policy`` (obs -> action) over ``n`` episodes at each omega (fixed starts)."""
    keys = jax.random.split(jax.random.key(9), n)

    def ep(omega, key):
        def step(carry, _):
            s, ret = carry
            s2 = env.step(s, policy(s.obs))
            return (s2, ret + s2.reward * (1 - s.done)), None

        (_, ret), _ = jax.lax.scan(step, (env.reset(key, omega), 0.0), None, env.episode_length)
        return ret

    return jax.vmap(lambda o: jnp.mean(jax.vmap(lambda k: ep(o, k))(keys)))(omegas)


def _learned_grid_scores(comp, st):
    tr = comp.trainer
    out = []
    for i in range(int(st.steps.shape[0])):
        sti = take(st, i)
        p, h = tr.policy_params(sti), tr.policy_head(sti)
        out.append(np.asarray(jax.jit(lambda: _grid_scores(comp.env, lambda o: tr.scale_action(tr.act(p, o, h)),
                                                           comp.env.uset.grid(10)))()))
    return np.array(out)


def test_toy_leaves_m2td3_no_worst_case_to_gain_over_td3(toy_td3, toy_m2td3):
    """Why M2TD3 cannot beat TD3's worst case on the toy's 1-D set: there is nothing to gain.

    The worst case over the mass grid is at the heaviest mass, and the best linear feedback
    ``a = clip(-k1 x - k2 v)`` tuned for that mass alone (a grid search over k1, k2) bounds from
    above the worst case any linear feedback policy can reach over the grid (~45.1 per 50-step
    episode). TD3 trained at the reference mass alone, in 6,000 steps, is already within 1.5 of
    that bound at its own worst point (measured: 44.3-44.8 over three seeds), so a robust method
    has at most that to gain here. M2TD3 (with fresh initial states per episode) learns on the
    same budget: its worst case rises from the untrained ~33 to ~42-43 (measured), below TD3's.
    With the reference's one initial state per run (``m2td3_fixed_reset=true``) it scored 18-37
    on the grid: a policy trained from one start does not generalise over starts on this env.
    """
    env = toy_td3.env
    td3 = toy_td3.start([0, 1])
    untrained = _learned_grid_scores(toy_td3, td3)
    td3, _ = toy_td3.chunk(td3, 0, 60)
    m2 = toy_m2td3.start([0, 1])
    m2, _ = toy_m2td3.chunk(m2, 0, 60)
    td3_scores, m2_scores = _learned_grid_scores(toy_td3, td3), _learned_grid_scores(toy_m2td3, m2)

    # the bound: min over the grid of the best linear feedback at each mass (>= the best worst
    # case of any single linear policy); checked at the grid's two ends, where it is smallest
    ks = jnp.linspace(0.0, 6.0, 25)
    k1, k2 = (x.ravel() for x in jnp.meshgrid(ks, ks, indexing="ij"))
    ends = env.uset.grid(10)[jnp.array([0, 9])]
    linear = jax.jit(jax.vmap(lambda a, b: _grid_scores(env, lambda o: jnp.clip(-(a * o[0] + b * o[1]), -1, 1)[None], ends)))
    best = np.asarray(linear(k1, k2)).max(0)
    bound = float(best.min())
    assert 43.0 < bound < 47.0, best
    assert np.all(untrained.min(1) < 36), untrained.min(1)
    assert np.all(td3_scores.min(1) > bound - 1.5), (td3_scores.min(1), bound)  # TD3: within 1.5 of the bound
    assert np.all(m2_scores.min(1) > 39.0), m2_scores.min(1)  # M2TD3 learns
    assert np.all(np.argmin(td3_scores, 1) == 9)  # the worst point is the heaviest mass


# --------------------------------------------------------------------- the CLI: train, kill, resume, evaluate
TOY_CLI = ["env=pointmass", "algo=m2td3", "steps=1500", "learning_starts=500", "hidden=16,16", "num_envs=4",
           "chunk_steps=500", "ckpt_every=500", "buffer_size=5000", "batch_size=32", "progress=false", "seeds=2"]


def test_cli_trains_resumes_bit_exactly_and_evaluates(tmp_path):
    import json

    from cli_helpers import cli, param_bytes

    whole = tmp_path / "whole"
    r = cli(TOY_CLI + [f"out={whole}", "eval=true", "eval_grid=3", "eval_episodes=2", "tensorboard=true"])
    assert r.returncode == 0, r.stderr[-2000:]
    rows = [json.loads(line) for line in (whole / "metrics.jsonl").read_text().splitlines()]
    assert len(rows[-1]["omega_hat"]) == N and len(rows[-1]["omega_hat_p"]) == N
    assert any(p.name.startswith("events") for p in (whole / "tb").iterdir())
    ev = json.loads((whole / "eval.json").read_text())
    assert all(r_["worst"] <= r_["average"] for r_ in ev["runs"]), ev["runs"]
    killed = tmp_path / "killed"
    r = cli(TOY_CLI + [f"out={killed}", "tensorboard=false"], kill_after=2)
    assert r.returncode == -9, (r.returncode, r.stderr[-2000:])
    r = cli([f"resume={killed}"])
    assert r.returncode == 0, r.stderr[-2000:]
    assert "from step 1000" in r.stderr
    assert param_bytes(killed) == param_bytes(whole)  # actor, critic, omega-hat and p of both runs
    r = cli([f"run={whole}", "grid=3", "episodes=2", "progress=false"], module="expectjax.evaluate")
    assert r.returncode == 0, r.stderr[-2000:]
    again = json.loads((whole / "eval.json").read_text())
    assert [x["worst"] for x in again["runs"]] == [x["worst"] for x in ev["runs"]]


@pytest.mark.slow
def test_cli_hopper1_m2td3_smoke_trains_and_evaluate_reports_worst_and_average(tmp_path):
    """The one MJX test of M2TD3: preset=smoke on hopper1 cut to two iterations, with ten env
    slots (the smoke's one slot steps an iteration's 100 transitions one after another: 525 s
    for this test against 229 s with ten, measured on the shared 2-core CPU), then
    python -m expectjax.evaluate on its folder (2 friction points, 2 episodes of <= 30 steps).
    It is also the suite's test of the evaluation protocol on an MJX set: the grid's points are
    the set's bounds, the returns are finite hopper returns, worst and average their min and
    mean over the points."""
    import json

    from cli_helpers import cli

    out = tmp_path / "hopper1"
    r = cli(["env=hopper1", "algo=m2td3", "preset=smoke", "num_envs=10", "steps=200", "learning_starts=100", "chunk_steps=100",
             "gradient_steps=10", "batch_size=16", "buffer_size=1000", "hidden=16,16", "progress=false",
             "tensorboard=false", f"out={out}"])
    assert r.returncode == 0, r.stderr[-3000:]
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["critic_loss"] is not None and len(rows[-1]["omega_hat"]) == N
    r = cli([f"run={out}", "grid=2", "episodes=2", "episode_length=30", "progress=false"], module="expectjax.evaluate")
    assert r.returncode == 0, r.stderr[-3000:]
    full = json.loads((out / "eval.json").read_text())
    np.testing.assert_allclose(np.asarray(full["points"])[:, 0], [0.1, 3.0])  # hopper1's friction bounds
    assert full["eval"]["episodes"] == 2 and full["eval"]["episode_length"] == 30
    ev = full["runs"][0]
    means = np.asarray(ev["per_point_mean"])
    assert means.shape == (2,) and np.all(np.isfinite(means))
    assert np.all(means > 0) and np.all(means <= 30 * 4)  # healthy reward 1 + small terms per step
    assert ev["worst"] == pytest.approx(means.min()) and ev["average"] == pytest.approx(means.mean())


@pytest.mark.parametrize("env,algo", [("pointmass2", "m2td3"), ("pointmass3", "soft_m2td3")])
def test_cli_2d_and_3d_sets_train_and_evaluate_reports_worst_and_average(tmp_path, env, algo):
    """A set of each further dimension (the toy's 2-D and 3-D sets; hopper1 above is the MJX
    1-D one), and soft_m2td3: the CLI trains and writes its folder, omega-hat has the set's
    dimension and stays in the box, and the evaluation reports worst and average over the
    product grid. It runs in the training process (eval=true), which writes the eval.json that
    ``python -m expectjax.evaluate`` writes (the test above checks that on the 1-D set), in one
    process instead of two."""
    import json

    from cli_helpers import cli
    from expectjax import envs

    u = envs.make(env).uset
    out = tmp_path / env
    r = cli([f"env={env}", f"algo={algo}", "steps=1000", "learning_starts=500", "hidden=16,16", "num_envs=4",
             "chunk_steps=500", "buffer_size=5000", "batch_size=32", "progress=false", "tensorboard=false",
             "seeds=2", "eval=true", "eval_grid=2", "eval_episodes=2", f"out={out}"])
    assert r.returncode == 0, r.stderr[-3000:]
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    last = [x for x in rows if x["step"] == 1000]
    assert len(last) == 2 and np.isfinite(last[0]["critic_loss"])
    hats = np.asarray(last[0]["omega_hat"])
    assert hats.shape == (N, u.dim) and np.all(hats >= u.low - 1e-6) and np.all(hats <= u.high + 1e-6)
    ev = json.loads((out / "eval.json").read_text())
    assert ev["eval"]["grid"] == 2 and ev["eval"]["episodes"] == 2
    assert ev["set"]["names"] == list(u.names)
    for run in ev["runs"]:
        assert len(run["per_point_mean"]) == 2 ** u.dim
        assert run["worst"] == pytest.approx(min(run["per_point_mean"])) and run["worst"] <= run["average"]
