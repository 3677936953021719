"""M2TD3 and SoftM2TD3 (Tanabe et al., NeurIPS 2022): max-min TD3 over an uncertainty set.

Written from the description of the reference implementation (akimotolab/M2TD3 at a650b10) in
the project's design notes; section numbers below (§) are that description's.

Objects (§1): a deterministic actor mu(s); an omega-conditioned twin critic Q_i(s, a, omega)
(omega enters raw, not normalised); N logit vectors W_k, each giving omega_hat_k = lo + D *
sigmoid(W_k) (D = hi - lo) and each with its own Adam; a probability vector p over them.

Update (§3), one delay cycle: ``policy_delay`` critic steps, each with target action smoothing
and omega target smoothing (omega' = clip(omega + clip(N(0, (0.2 D/2)^2), +-0.5 D/2), lo, hi))
and the twin min; then, from the same pre-update state,

* J_k = mean_b Q1(s, mu(s), sg(omega_hat_k)); k* = argmin_k J_k, ties to the largest k;
* the actor step on -J_{k*} (SoftM2TD3: -sum_k sg(p_k) J_k);
* the omega-hat step on mean_b Q1(s, sg(mu(s)), omega_hat_{k*}) with Adam_{k*}: only W_{k*} moves;
* p <- (1 - c) p + c onehot(k*), c = 1 / (length of the last finished episode);
* the polyak update of both targets (omega-hat has none).

Episodes (§2, §4): in the warm-up omega ~ U(set); afterwards, at each episode start, the
distance restarts (pairs i < j in combinations order with ||omega_hat_i - omega_hat_j||_1 <=
0.1: restart i, duplicates included), then the probability restarts (every k with p_k < 0.05,
listed once after the distance restarts, in ascending order), then p is renormalised,
k ~ Categorical(p) and omega = clip(omega_hat_k + N(0, sigma^2), lo, hi), sigma = D/2 (SoftM2TD3:
decaying linearly to 0.1 D/2 over half the run's gradient steps). A restart draws W_k afresh
from the init rule, zeroes Adam_k and sets p_k to the mean of the others.

With ``num_envs > 1`` the episodes that end at one env step are folded in slot order: each sets
the episode length c uses, runs the restarts and draws its own k from the p so far, as if the
episodes had ended one after another. ``num_envs = 1`` follows the reference's sequencing.

The reference's quirks (§2, §8), with the option that controls each (default: the reference):
time-outs stored as terminal (``m2td3_timeouts_terminal``), every training episode starting from
one initial state per run (``m2td3_fixed_reset``), exploration actions not clipped to [-1, 1]
(``m2td3_clip_actions=false``; the physics clamps the control), sigma never decaying in M2TD3
(``m2td3_omega_std_decay``, which SoftM2TD3 turns on), the exploration noise one scalar
N(0, expl_noise^2) per env step added to every action dimension (§5, ``get_action``;
``m2td3_expl_noise=shared``, ``per_dim`` draws each dimension as TD3 does), and the critic fed
the raw action, the env's control (§1; ``m2td3_critic_action=raw``: 0.4 times the policy's
[-1, 1] action on humanoidstandup, whose control range is [-0.4, 0.4], the identity on the
other envs, whose ranges are [-1, 1]; the policy, its noise and the replay stay in [-1, 1],
which is the reference's arithmetic divided by a_max). Not reproduced: the reference never
samples the newest replay entry (its sampler's exclusive bound), and SoftM2TD3 draws omega-hat
from an unseeded global RNG; here every draw comes from the run's key.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
from flax import struct

from expectjax import losses, networks, replay
from expectjax.algos.base import Learner, all_finite, delay_cycle
from expectjax.algos.collector import action_scaler

__all__ = ["LearnerState", "Slots", "make", "omega_hat", "init_logits", "argmin_last", "distance_pairs",
           "restart", "restarts", "p_update", "critic_action"]


@struct.dataclass
class LearnerState:
    actor: Any
    critic: Any  # twin parameter sets stacked on axis 0: Q_i(s, a, omega)
    actor_targ: Any
    critic_targ: Any
    actor_opt: Any
    critic_opt: Any
    logits: jax.Array  # (N, d) W_k: omega_hat_k = lo + D * sigmoid(W_k)
    logits_opt: Any  # Adam state of every W_k, leading axis N (count (N,), moments (N, d))
    p: jax.Array  # (N,) probability of each omega_hat
    last_length: jax.Array  # () float32: length of the last finished episode (c = 1 / last_length)
    n_updates: jax.Array  # () critic gradient steps
    n_actor_updates: jax.Array  # () actor / omega-hat steps = target updates
    n_restarts: jax.Array  # (2,) int32: distance and probability restarts so far
    worst_count: jax.Array  # (N,) int32: how often each k was k*


@struct.dataclass
class Slots:
    centre: jax.Array  # (num_envs, d): omega_hat_k of the k drawn for the slot's next episode
    k: jax.Array  # (num_envs,) int32: that k (-1: a warm-up episode, omega ~ U(set))


@dataclasses.dataclass(frozen=True)
class Parts:
    """M2TD3's own pure functions, for the tests (one run's learner state)."""

    critic: networks.Critic
    lo: jax.Array
    hi: jax.Array
    targets: Callable  # (ls, r, next_obs, term, omega, key) -> (B,) TD targets
    critic_step: Callable  # (ls, batch, key) -> (ls, (loss, q))
    actor_step: Callable  # (ls, batch) -> (ls, (actor_loss, k_star, J))
    end_episode: Callable  # (ls, length, warmup, key) -> (ls, centre, k): one finished episode


# ------------------------------------------------------------------------------ pure pieces
def omega_hat(logits, lo, hi):
    """omega_hat_k = lo + D * sigmoid(W_k) (§1)."""
    return lo + (hi - lo) * jax.nn.sigmoid(logits)


def init_logits(key, lo, hi, shape=()):
    """The reference's init: u ~ U(lo, hi), y = (u - lo) / max(D, 1e-5),
    W = log(max(y / (1 - y), 1e-5))."""
    u = jax.random.uniform(key, shape + lo.shape, minval=lo, maxval=hi)
    y = (u - lo) / jnp.maximum(hi - lo, 1e-5)
    return jnp.log(jnp.maximum(y / (1.0 - y), 1e-5))


def argmin_last(j):
    """argmin with ties going to the largest index (the reference compares with ``>=``)."""
    n = j.shape[0]
    return (n - 1 - jnp.argmin(j[::-1])).astype(jnp.int32)


def distance_pairs(n: int):
    """The (i, j), i < j, in ``itertools.combinations`` order."""
    return [(i, j) for i in range(n) for j in range(i + 1, n)]


def restart(logits, opt, p, k, key, lo, hi, fresh_opt, valid=True):
    """Restart omega_hat_k where ``valid``: fresh logits, fresh Adam state, p_k <- mean of the others."""
    n = p.shape[0]
    hit = (jnp.arange(n) == k) & valid
    logits = jnp.where(hit[:, None], init_logits(key, lo, hi)[None, :], logits)
    opt = jax.tree_util.tree_map(lambda new, old: jnp.where(hit.reshape((n,) + (1,) * (old.ndim - 1)), new, old), fresh_opt, opt)
    p = jnp.where(hit, (jnp.sum(p) - p[k]) / (n - 1), p)
    return logits, opt, p


def restarts(logits, opt, p, key, lo, hi, fresh_opt, *, distance: bool, probability: bool, threshold: float,
             p_min: float):
    """The two restart rules of §4, in the reference's order; returns (logits, opt, p, counts (2,))."""
    n = p.shape[0]
    pairs = distance_pairs(n)
    k_dist, k_prob = jax.random.split(key)
    n_dist = jnp.zeros((), jnp.int32)
    if distance and pairs:
        om = omega_hat(logits, lo, hi)
        ii = jnp.asarray([i for i, _ in pairs])
        jj = jnp.asarray([j for _, j in pairs])
        close = jnp.sum(jnp.abs(om[ii] - om[jj]), axis=-1) <= threshold  # listed before any restart

        def body(t, carry):
            logits, opt, p = carry
            return restart(logits, opt, p, ii[t], jax.random.fold_in(k_dist, t), lo, hi, fresh_opt, close[t])

        logits, opt, p = jax.lax.fori_loop(0, len(pairs), body, (logits, opt, p))
        n_dist = jnp.sum(close).astype(jnp.int32)
    n_prob = jnp.zeros((), jnp.int32)
    if probability:
        low = p < p_min  # listed once, after the distance restarts, before renormalising

        def body(k, carry):
            logits, opt, p = carry
            return restart(logits, opt, p, k, jax.random.fold_in(k_prob, k), lo, hi, fresh_opt, low[k])

        logits, opt, p = jax.lax.fori_loop(0, n, body, (logits, opt, p))
        n_prob = jnp.sum(low).astype(jnp.int32)
    return logits, opt, p, jnp.stack([n_dist, n_prob])


def critic_action(ctrlrange, form: str = "raw") -> Callable:
    """The map from the policy's action in [-1, 1] to the critic's action input (§1: the
    reference's critic sees the raw action, ``a_max * tanh(.)``; its action noise scales are
    fractions of a_max, which the [-1, 1] action's fixed scales are). ``raw``: the env's control
    (``ctrlrange``, (A, 2)) as the collector scales it (``collector.action_scaler``), the identity
    where every range is [-1, 1] (ant, halfcheetah, hopper, walker2d, the toy; humanoidstandup's
    is [-0.4, 0.4]); ``unit``: the identity."""
    r = np.asarray(ctrlrange, np.float32)
    if form == "unit" or np.all(r == np.array([-1.0, 1.0], np.float32)):
        return lambda a: a
    return action_scaler(r)


def p_update(p, k_star, last_length):
    """p <- (1 - c) p + c onehot(k*), c = 1 / (length of the last finished episode) (§3)."""
    c = 1.0 / last_length
    return (1.0 - c) * p + c * jax.nn.one_hot(k_star, p.shape[0], dtype=p.dtype)


# ------------------------------------------------------------------------------ the learner
def make(config, env) -> Learner:
    c = config
    soft = c.algo == "soft_m2td3"
    N = c.m2td3_omega_hats
    uset = env.uset
    lo = jnp.asarray(uset.low, jnp.float32)
    hi = jnp.asarray(uset.high, jnp.float32)
    half = (hi - lo) / 2.0
    d = lo.shape[0]
    obs_dim, act_dim = env.observation_size, env.action_size
    actor = networks.Actor(tuple(c.hidden), act_dim, 1, weight_init=c.init)
    critic = networks.Critic(tuple(c.hidden), 1, weight_init=c.init)
    actor_tx = optax.adam(c.actor_lr)
    critic_tx = optax.adam(c.critic_lr)
    omega_tx = optax.adam(c.m2td3_omega_lr)
    n_groups = c.gradient_steps // c.policy_delay
    first_length = float(getattr(env, "episode_length", 1000))
    decay = soft if c.m2td3_omega_std_decay is None else c.m2td3_omega_std_decay
    decay_updates = max(1, c.steps // 2)  # SoftM2TD3: over half the run's gradient steps (update-to-data 1)
    fresh_opt = jax.vmap(omega_tx.init)(jnp.zeros((N, d), jnp.float32))

    to_critic = critic_action(env.sys.actuator_ctrlrange, c.m2td3_critic_action)

    def act(actor_params, obs, head):
        return actor.apply(actor_params, obs)[..., 0, :]

    def q(critic_params, obs, a, omega):
        """Q_i(s, a, omega) of one head's parameters at the policy's action ``a`` in [-1, 1]."""
        return critic.apply(critic_params, obs, to_critic(a), omega)[..., 0]

    def q1(critic_params, obs, a, omega):
        return q(jax.tree_util.tree_map(lambda x: x[0], critic_params), obs, a, omega)

    def init(keys, hyper) -> LearnerState:  # no sweep: hyper is {}
        k_actor, k_critic = keys[0], keys[1]
        k_critic, k_logits = jax.random.split(k_critic)
        dummy_obs = jnp.zeros((obs_dim,), jnp.float32)
        dummy_act = jnp.zeros((act_dim,), jnp.float32)
        actor_params = actor.init(k_actor, dummy_obs)
        critic_params = networks.init_critics(critic, k_critic, 2, dummy_obs, dummy_act, jnp.zeros((d,), jnp.float32))
        logits = init_logits(k_logits, lo, hi, (N,))
        return LearnerState(
            actor=actor_params, critic=critic_params, actor_targ=actor_params, critic_targ=critic_params,
            actor_opt=actor_tx.init(actor_params), critic_opt=critic_tx.init(critic_params),
            logits=logits, logits_opt=jax.vmap(omega_tx.init)(logits),
            p=jnp.full((N,), 1.0 / N, jnp.float32), last_length=jnp.asarray(first_length, jnp.float32),
            n_updates=jnp.zeros((), jnp.int32), n_actor_updates=jnp.zeros((), jnp.int32),
            n_restarts=jnp.zeros((2,), jnp.int32), worst_count=jnp.zeros((N,), jnp.int32),
        )

    def init_slots(ls, key, n) -> Slots:
        return Slots(centre=jnp.broadcast_to(omega_hat(ls.logits, lo, hi)[0], (n, d)), k=jnp.full((n,), -1, jnp.int32))

    # ---------------------------------------------------------------- acting
    def explore(ls, slots, obs, key):
        a = act(ls.actor, obs, 0)
        shape = a.shape[:-1] + (1,) if c.m2td3_expl_noise == "shared" else a.shape  # one scalar per slot, or per dimension
        a = a + c.expl_noise * jax.random.normal(key, shape)
        return jnp.clip(a, -1.0, 1.0) if c.m2td3_clip_actions else a

    def end_episode(ls: LearnerState, length, warmup, key):
        """One finished episode: its length for c; after the warm-up, the restarts, p renormalised
        and the next episode's k ~ p. Returns (ls, centre omega_hat_k, k)."""
        ls = ls.replace(last_length=length.astype(jnp.float32))
        k_restart, k_draw = jax.random.split(key)
        logits, opt, p, counts = restarts(
            ls.logits, ls.logits_opt, ls.p, k_restart, lo, hi, fresh_opt, distance=c.m2td3_restart_distance,
            probability=c.m2td3_restart_probability, threshold=c.m2td3_distance, p_min=c.m2td3_p_min)
        p = p / jnp.sum(p)
        k = jax.random.categorical(k_draw, jnp.log(p)).astype(jnp.int32)
        learned = ls.replace(logits=logits, logits_opt=opt, p=p, n_restarts=ls.n_restarts + counts)
        ls = jax.tree_util.tree_map(lambda a, b: jnp.where(warmup, a, b), ls, learned)
        return ls, omega_hat(ls.logits, lo, hi)[k], jnp.where(warmup, -1, k)

    def end_episodes(ls, slots: Slots, done, ep_return, ep_length, warmup, key):
        def body(ls, x):
            done_i, length_i, key_i, centre_i, k_i = x
            new, centre, k = end_episode(ls, length_i, warmup, key_i)
            ls = jax.tree_util.tree_map(lambda a, b: jnp.where(done_i, a, b), new, ls)
            return ls, (jnp.where(done_i, centre, centre_i), jnp.where(done_i, k, k_i))

        keys = jax.random.split(key, done.shape[0])
        ls, (centre, k) = jax.lax.scan(body, ls, (done, ep_length, keys, slots.centre, slots.k))
        return ls, Slots(centre=centre, k=k)

    def omega_std(ls):
        if not decay:
            return c.m2td3_omega_std * half
        frac = jnp.minimum(ls.n_updates.astype(jnp.float32) / decay_updates, 1.0)
        return c.m2td3_omega_std * half * (1.0 - 0.9 * frac)

    def sample_omega(ls, slots: Slots, key, n, warmup):
        k_u, k_z = jax.random.split(key)
        uniform = uset.sample(k_u, n)
        around = jnp.clip(slots.centre + omega_std(ls) * jax.random.normal(k_z, (n, d)), lo, hi)
        return jnp.where(warmup, uniform, around)

    # ---------------------------------------------------------------- updates
    def targets(ls, r, next_obs, term, omega, key):
        k_a, k_w = jax.random.split(key)
        a_next = actor.apply(ls.actor_targ, next_obs)[..., 0, :]
        noise = jnp.clip(c.target_noise * jax.random.normal(k_a, a_next.shape), -c.target_noise_clip, c.target_noise_clip)
        a_next = jnp.clip(a_next + noise, -1.0, 1.0)
        w_noise = jnp.clip(c.m2td3_omega_target_noise * half * jax.random.normal(k_w, omega.shape),
                           -c.m2td3_omega_target_clip * half, c.m2td3_omega_target_clip * half)
        omega_next = jnp.clip(omega + w_noise, lo, hi)
        q_next = jax.vmap(lambda p: q(p, next_obs, a_next, omega_next))(ls.critic_targ)  # (2, B)
        return losses.td_target(r, term, jnp.min(q_next, axis=0), c.gamma)

    def critic_step(ls: LearnerState, batch: replay.Transition, key):
        y = targets(ls, batch.rew, batch.next_obs, batch.term, batch.omega, key)

        def loss_fn(params):
            qs = jax.vmap(lambda p: q(p, batch.obs, batch.act, batch.omega))(params)  # (2, B)
            return jnp.sum(jax.vmap(lambda qi: losses.critic_loss(qi, y, "l2"))(qs)), jnp.mean(qs)

        (loss, q_mean), grads = jax.value_and_grad(loss_fn, has_aux=True)(ls.critic)
        updates, opt = critic_tx.update(grads, ls.critic_opt, ls.critic)
        return ls.replace(critic=optax.apply_updates(ls.critic, updates), critic_opt=opt, n_updates=ls.n_updates + 1), (loss, q_mean)

    def actor_step(ls: LearnerState, batch: replay.Transition):
        """The simultaneous actor and omega-hat_{k*} steps, p's update and the targets (§3)."""
        obs = batch.obs
        B = obs.shape[0]
        om = omega_hat(ls.logits, lo, hi)  # (N, d)

        def objective(actor_params):  # J_k for every k at sg(omega_hat_k)
            a = act(actor_params, obs, 0)
            return jax.vmap(lambda w: jnp.mean(q1(ls.critic, obs, a, jnp.broadcast_to(w, (B, d)))))(jax.lax.stop_gradient(om))

        j = objective(ls.actor)
        k_star = argmin_last(j)
        if soft:
            actor_loss_fn = lambda prm: -jnp.sum(jax.lax.stop_gradient(ls.p) * objective(prm))  # noqa: E731
        else:
            actor_loss_fn = lambda prm: -objective(prm)[k_star]  # noqa: E731
        a_loss, a_grads = jax.value_and_grad(actor_loss_fn)(ls.actor)
        a_pi = jax.lax.stop_gradient(act(ls.actor, obs, 0))

        def omega_loss(logits):
            w = omega_hat(logits[k_star], lo, hi)
            return jnp.mean(q1(ls.critic, obs, a_pi, jnp.broadcast_to(w, (B, d))))

        w_grads = jax.grad(omega_loss)(ls.logits)  # rows other than k* are zero
        updates, actor_opt = actor_tx.update(a_grads, ls.actor_opt, ls.actor)
        actor_params = optax.apply_updates(ls.actor, updates)
        w_upd, w_opt = jax.vmap(omega_tx.update)(w_grads, ls.logits_opt, ls.logits)
        hit = jnp.arange(N) == k_star
        logits = jnp.where(hit[:, None], ls.logits + w_upd, ls.logits)
        w_opt = jax.tree_util.tree_map(lambda new, old: jnp.where(hit.reshape((N,) + (1,) * (old.ndim - 1)), new, old),
                                       w_opt, ls.logits_opt)
        ls = ls.replace(
            actor=actor_params, actor_opt=actor_opt, logits=logits, logits_opt=w_opt,
            p=p_update(ls.p, k_star, ls.last_length),
            actor_targ=optax.incremental_update(actor_params, ls.actor_targ, c.tau),
            critic_targ=optax.incremental_update(ls.critic, ls.critic_targ, c.tau),
            n_actor_updates=ls.n_actor_updates + 1, worst_count=ls.worst_count + hit.astype(jnp.int32),
        )
        return ls, (a_loss, k_star, j)

    def update_group(ls, rb, key):
        ls, (closs, (aloss, _, j), q) = delay_cycle(ls, rb, key, critic_step, actor_step, policy_delay=c.policy_delay,
                                                    batch_size=c.batch_size)
        return ls, (jnp.mean(closs), aloss, jnp.mean(q), jnp.min(j))

    def update(ls, rb, key):
        ls, (closs, aloss, q, jmin) = jax.lax.scan(lambda ls, k: update_group(ls, rb, k), ls, jax.random.split(key, n_groups))
        return ls, {"critic_loss": jnp.mean(closs), "actor_loss": jnp.mean(aloss), "q": jnp.mean(q), "worst_q": jnp.mean(jmin)}

    def state_metrics(ls):
        return {"omega_hat": omega_hat(ls.logits, lo, hi), "omega_hat_p": ls.p, "restarts": ls.n_restarts.astype(jnp.float32),
                "worst_count": ls.worst_count.astype(jnp.float32)}

    def policy(ls):
        return ls.actor, jnp.zeros((), jnp.int32)

    def value(critic_params, actor_params, obs, omega, head):
        qs = jax.vmap(lambda p: q(p, obs, act(actor_params, obs, 0), omega))(critic_params)  # (2,)
        return qs[0], jnp.min(qs)

    def saved(ls):
        return {"actor": ls.actor, "critic": ls.critic, "head": jnp.zeros((), jnp.int32),
                "omega_hat": omega_hat(ls.logits, lo, hi), "p": ls.p}

    return Learner(
        init=init, init_slots=init_slots, explore=explore, end_episodes=end_episodes, sample_omega=sample_omega,
        update=update, metric_names=("critic_loss", "actor_loss", "q", "worst_q"), state_metrics=state_metrics,
        params_finite=lambda ls: all_finite((ls.actor, ls.critic, ls.logits)), act=act, policy=policy, saved=saved,
        value=value, actor=actor,
        store_omega=True, timeouts_terminal=c.m2td3_timeouts_terminal, fixed_reset=c.m2td3_fixed_reset,
        omega_needs_state=True,
        parts=Parts(critic=critic, lo=lo, hi=hi, targets=targets, critic_step=critic_step, actor_step=actor_step,
                    end_episode=end_episode),
    )
