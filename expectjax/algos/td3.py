"""The TD3 family as one learner: twin TD3, one-critic TD3, ExpectRL and AutoExpectRL.

``algo=td3`` has two critics (min over them in the target), ``td3_single`` one L2 critic,
``expectrl`` one expectile critic at level alpha (paper Eq. 3), ``auto`` a 4-head expectile
actor and critic whose acting head is drawn per episode by an exponential-weights bandit (paper
Sec. 3.5). With ``num_envs = 1`` the updates are SB3's TD3 of the paper: an actor step and target
update after every ``policy_delay``-th critic step. ``dr=true`` draws omega ~ U(set) at every
episode reset; otherwise episodes play at the set's reference omega.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
import optax
from flax import struct
from jax.flatten_util import ravel_pytree

from expectjax import bandit as bandit_lib
from expectjax import losses, networks, replay
from expectjax.algos.base import Learner, all_finite, delay_cycle, reference_or_uniform_omega, update_unroll

__all__ = ["LearnerState", "Slots", "make", "n_critics", "critic_kind", "n_heads"]


def n_critics(algo: str) -> int:
    return 2 if algo == "td3" else 1


def critic_kind(algo: str) -> str:
    return "expectile" if algo in ("expectrl", "auto") else "l2"


def n_heads(config) -> int:
    return len(config.arms) if config.algo == "auto" else 1


@struct.dataclass
class LearnerState:
    actor: Any
    critic: Any  # n_critics parameter sets stacked on axis 0
    actor_targ: Any
    critic_targ: Any
    actor_opt: Any
    critic_opt: Any
    bandit: bandit_lib.Bandit
    alphas: jax.Array  # (n_heads,) expectile level of each critic head (0.5 for L2 critics: unused)
    n_updates: jax.Array  # () critic gradient steps
    n_actor_updates: jax.Array  # () actor steps = target updates


@struct.dataclass
class Slots:
    head: jax.Array  # (num_envs,) int32: acting head of the running episode (bandit arm)
    head_prob: jax.Array  # (num_envs,) its probability when drawn
    random: jax.Array  # (num_envs,) bool: the running episode took a warm-up (uniform random) action


@dataclasses.dataclass(frozen=True)
class Parts:
    """TD3's own pure functions (tests and probes call them on one run's learner state)."""

    critic: networks.Critic
    targets: Callable  # (ls, r, next_obs, term, key) -> (B, n_heads) TD targets
    critic_step: Callable  # (ls, batch, key) -> (ls, (loss, q))
    actor_step: Callable  # (ls, batch) -> (ls, loss): actor step + polyak of both targets
    update_group: Callable  # (ls, replay, key) -> (ls, (closs, aloss, q)): one delay cycle


def make(config, env) -> Learner:
    c = config
    H = n_heads(c)
    C = n_critics(c.algo)
    kind = critic_kind(c.algo)
    obs_dim, act_dim = env.observation_size, env.action_size
    dtype = networks.COMPUTE_DTYPES[c.compute_dtype]
    actor = networks.Actor(tuple(c.hidden), act_dim, H, weight_init=c.init, dtype=dtype)
    critic = networks.Critic(tuple(c.hidden), H, weight_init=c.init, dtype=dtype)
    actor_tx = optax.adam(c.actor_lr)
    critic_tx = optax.adam(c.critic_lr)
    actor_adam, critic_adam = actor_tx, critic_tx  # flat_update applies these to flat vectors itself
    if c.fused_adam or c.flat_update:  # elementwise Adam on one concatenated vector: the same numbers, fewer kernels
        actor_tx, critic_tx = optax.flatten(actor_tx), optax.flatten(critic_tx)
    uset = env.uset
    n_groups = c.gradient_steps // c.policy_delay
    unroll = update_unroll(c)  # None: the backend's default (5 on a GPU, 1 on a CPU)

    def act(actor_params, obs, head):
        """Deterministic action of ``head`` for a batch of observations."""
        a = actor.apply(actor_params, obs)  # (..., H, A)
        return jnp.take_along_axis(a, jnp.broadcast_to(head, a.shape[:-2])[..., None, None], axis=-2)[..., 0, :]

    def draw_heads(b, key, n):
        if H == 1:
            return jnp.zeros((n,), jnp.int32), jnp.ones((n,), jnp.float32)
        heads, p = jax.vmap(lambda k: bandit_lib.draw(b, k))(jax.random.split(key, n))
        return heads.astype(jnp.int32), p

    def init(keys, hyper) -> LearnerState:
        k_actor, k_critic = keys[0], keys[1]
        dummy_obs = jnp.zeros((obs_dim,), jnp.float32)
        dummy_act = jnp.zeros((act_dim,), jnp.float32)
        actor_params = actor.init(k_actor, dummy_obs)
        critic_params = networks.init_critics(critic, k_critic, C, dummy_obs, dummy_act)
        if c.algo == "auto":
            alphas = jnp.asarray(c.arms, jnp.float32)
        else:
            alphas = jnp.full((1,), hyper.get("alpha", 0.5), jnp.float32)  # the sweep's (expectrl); L2 critics: unused
        return LearnerState(
            actor=actor_params,
            critic=critic_params,
            actor_targ=actor_params,
            critic_targ=critic_params,
            actor_opt=actor_tx.init(actor_params),
            critic_opt=critic_tx.init(critic_params),
            bandit=bandit_lib.init(H, c.bandit),
            alphas=alphas,
            n_updates=jnp.zeros((), jnp.int32),
            n_actor_updates=jnp.zeros((), jnp.int32),
        )

    def init_slots(ls: LearnerState, key, n) -> Slots:
        heads, head_prob = draw_heads(ls.bandit, key, n)
        return Slots(head=heads, head_prob=head_prob, random=jnp.zeros((n,), bool))

    # ---------------------------------------------------------------- acting
    def explore(ls: LearnerState, slots: Slots, obs, key):
        a = act(ls.actor, obs, slots.head)
        return jnp.clip(a + c.expl_noise * jax.random.normal(key, a.shape), -1.0, 1.0)

    def end_episodes(ls: LearnerState, slots: Slots, done, ep_return, ep_length, warmup, key):
        b = ls.bandit
        # the warm-up's random actions say nothing about the heads: an episode that took any of
        # them (also one that began in the warm-up and ends after it) does not update the bandit
        random = slots.random | warmup
        if H > 1:
            b = bandit_lib.update_many(b, slots.head, slots.head_prob, ep_return, done & ~random, c.eta)
        new_heads, new_p = draw_heads(b, key, done.shape[0])
        slots = Slots(head=jnp.where(done, new_heads, slots.head), head_prob=jnp.where(done, new_p, slots.head_prob),
                      random=random & ~done)
        return ls.replace(bandit=b), slots

    sample_omega = reference_or_uniform_omega(uset, c.dr)

    # ---------------------------------------------------------------- updates
    def targets(ls: LearnerState, r, next_obs, term, key):
        """TD3 targets per head (B, H): target policy smoothing, min over the target critics
        (twin TD3; a no-op with one critic), head d bootstrapping from target actor head d."""
        a_next = actor.apply(ls.actor_targ, next_obs)  # (B, H, A)
        noise = jnp.clip(c.target_noise * jax.random.normal(key, a_next.shape), -c.target_noise_clip, c.target_noise_clip)
        a_next = jnp.clip(a_next + noise, -1.0, 1.0)
        q_next = jax.vmap(lambda p: networks.q_per_head(critic, p, next_obs, a_next))(ls.critic_targ)  # (C, B, H)
        return losses.td_target(r[:, None], term[:, None], jnp.min(q_next, axis=0), c.gamma)

    def critic_loss_grad(ls: LearnerState, batch: replay.Transition, key, params):
        """((loss, mean Q), gradient) of the critic loss at critic parameters ``params``."""
        y = targets(ls, batch.rew, batch.next_obs, batch.term, key)  # (B, H)

        def loss_fn(params):
            q = networks.apply_critics(critic, params, batch.obs, batch.act)  # (C, B, H)
            per_head = jax.vmap(  # over critics, then heads
                jax.vmap(lambda q_h, y_h, al: losses.critic_loss(q_h, y_h, kind, al), in_axes=(1, 1, 0)),
                in_axes=(0, None, None),
            )(q, y, ls.alphas)
            return jnp.sum(per_head), jnp.mean(q)

        return jax.value_and_grad(loss_fn, has_aux=True)(params)

    def critic_step(ls: LearnerState, batch: replay.Transition, key):
        (loss, q_mean), grads = critic_loss_grad(ls, batch, key, ls.critic)
        updates, opt = critic_tx.update(grads, ls.critic_opt, ls.critic)
        ls = ls.replace(critic=optax.apply_updates(ls.critic, updates), critic_opt=opt, n_updates=ls.n_updates + 1)
        return ls, (loss, q_mean)

    def actor_loss_grad(ls: LearnerState, batch: replay.Transition, params):
        """(loss, gradient) of the actor loss at actor parameters ``params`` (critic 0's Q)."""
        obs = batch.obs
        critic0 = jax.tree_util.tree_map(lambda x: x[0], ls.critic)

        def loss_fn(params):
            q = networks.q_per_head(critic, critic0, obs, actor.apply(params, obs))  # (B, H)
            return jnp.sum(jax.vmap(losses.actor_loss, in_axes=1)(q))

        return jax.value_and_grad(loss_fn)(params)

    def actor_step(ls: LearnerState, batch: replay.Transition):
        loss, grads = actor_loss_grad(ls, batch, ls.actor)
        updates, opt = actor_tx.update(grads, ls.actor_opt, ls.actor)
        actor_params = optax.apply_updates(ls.actor, updates)
        ls = ls.replace(
            actor=actor_params,
            actor_opt=opt,
            actor_targ=optax.incremental_update(actor_params, ls.actor_targ, c.tau),
            critic_targ=optax.incremental_update(ls.critic, ls.critic_targ, c.tau),
            n_actor_updates=ls.n_actor_updates + 1,
        )
        return ls, loss

    def _cycle(ls, rb: replay.Replay, key, critic_step, actor_step):
        """One delay cycle (``base.delay_cycle``): policy_delay critic steps, the last one
        followed by the actor step and the target updates."""
        ls, (closs, aloss, q) = delay_cycle(ls, rb, key, critic_step, actor_step, policy_delay=c.policy_delay,
                                            batch_size=c.batch_size, unroll=unroll > 1)  # True: the whole cycle
        return ls, (jnp.mean(closs), aloss, jnp.mean(q))

    def update_group(ls: LearnerState, rb: replay.Replay, key):
        """One delay cycle of the learner state (see ``_cycle``)."""
        return _cycle(ls, rb, key, critic_step, actor_step)

    def _scan_cycles(ls, rb, key, group):
        ls, (closs, aloss, q) = jax.lax.scan(lambda ls, k: group(ls, rb, k), ls, jax.random.split(key, n_groups),
                                             unroll=max(1, min(unroll, n_groups)))
        return ls, {"critic_loss": jnp.mean(closs), "actor_loss": jnp.mean(aloss), "q": jnp.mean(q)}

    # ------------------------------------------------ flat_update: the same steps on flat vectors
    # Over one iteration's gradient steps the actor, the critics and both targets live as flat
    # float32 vectors (jax.flatten_util.ravel_pytree's layout, which is optax.flatten's, so Adam's
    # flattened moments line up): each step's Adam and parameter update is one elementwise pass
    # per network, the Polyak update one pass over [actor | critics] -> [actor_targ | critic_targ].
    # The networks see unravelled views (slices). Bit for bit the numbers of fused_adam=true, which
    # differ from the per-leaf program's in the last bits: XLA's simplifier turns Adam's division
    # by the bias correction into a multiplication by its reciprocal when one vector uses it.
    def _views(fs: LearnerState, unravel_a, unravel_c, unravel_t):
        actor_targ, critic_targ = unravel_t(fs.actor_targ)
        actor_p, critic_p = unravel_a(fs.actor), unravel_c(fs.critic)
        return fs.replace(actor=actor_p, critic=critic_p, actor_targ=actor_targ, critic_targ=critic_targ)

    def update_flat(ls: LearnerState, rb: replay.Replay, key):
        fa, unravel_a = ravel_pytree(ls.actor)
        fc, unravel_c = ravel_pytree(ls.critic)
        ft, unravel_t = ravel_pytree((ls.actor_targ, ls.critic_targ))
        views = lambda fs: _views(fs, unravel_a, unravel_c, unravel_t)  # noqa: E731

        def critic_step_flat(fs, batch, key):
            v = views(fs)
            (loss, q_mean), grads = critic_loss_grad(v, batch, key, v.critic)
            g, _ = ravel_pytree(grads)
            updates, opt = critic_adam.update(g, fs.critic_opt, fs.critic)
            return fs.replace(critic=optax.apply_updates(fs.critic, updates), critic_opt=opt,
                              n_updates=fs.n_updates + 1), (loss, q_mean)

        def actor_step_flat(fs, batch):
            v = views(fs)
            loss, grads = actor_loss_grad(v, batch, v.actor)
            g, _ = ravel_pytree(grads)
            updates, opt = actor_adam.update(g, fs.actor_opt, fs.actor)
            actor_flat = optax.apply_updates(fs.actor, updates)
            online = jnp.concatenate([actor_flat, fs.critic])
            return fs.replace(actor=actor_flat, actor_opt=opt, actor_targ=optax.incremental_update(online, fs.actor_targ, c.tau),
                              n_actor_updates=fs.n_actor_updates + 1), loss

        fs = ls.replace(actor=fa, critic=fc, actor_targ=ft, critic_targ=None)  # actor_targ: [actor_targ | critic_targ]
        fs, m = _scan_cycles(fs, rb, key, lambda fs, rb, k: _cycle(fs, rb, k, critic_step_flat, actor_step_flat))
        actor_targ, critic_targ = unravel_t(fs.actor_targ)
        return fs.replace(actor=unravel_a(fs.actor), critic=unravel_c(fs.critic), actor_targ=actor_targ,
                          critic_targ=critic_targ), m

    def update(ls: LearnerState, rb: replay.Replay, key):
        if c.flat_update:
            return update_flat(ls, rb, key)
        return _scan_cycles(ls, rb, key, update_group)

    def policy(ls: LearnerState):
        return ls.actor, (bandit_lib.best_arm(ls.bandit) if H > 1 else jnp.zeros((), jnp.int32))

    def value(critic_params, actor_params, obs, omega, head):
        a = act(actor_params, obs, head)  # (A,) in [-1, 1], the critic's action space
        qh = jnp.take(networks.apply_critics(critic, critic_params, obs, a), head, axis=-1)  # (C,)
        return qh[0], jnp.min(qh)

    def saved(ls: LearnerState):
        return {"actor": ls.actor, "critic": ls.critic, "head": policy(ls)[1]}

    return Learner(
        init=init,
        init_slots=init_slots,
        explore=explore,
        end_episodes=end_episodes,
        sample_omega=sample_omega,
        update=update,
        metric_names=("critic_loss", "actor_loss", "q"),
        state_metrics=lambda ls: {"arm_probs": bandit_lib.probs(ls.bandit)},
        params_finite=lambda ls: all_finite((ls.actor, ls.critic)),
        act=act,
        policy=policy,
        saved=saved,
        value=value,
        actor=actor,
        store_omega=False,
        timeouts_terminal=False,
        fixed_reset=False,
        parts=Parts(critic=critic, targets=targets, critic_step=critic_step, actor_step=actor_step,
                    update_group=update_group),
    )
