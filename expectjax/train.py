"""The TD3 family (twin TD3, one-critic TD3, ExpectRL, AutoExpectRL) as pure functions.

``make_train(config, env)`` returns a :class:`Trainer` whose ``init(key, alpha)`` and
``chunk(state, it0, n_iters)`` are pure: no I/O, no globals, no PRNGKey made inside. A run is
(seed, alpha); ``jax.jit(jax.vmap(trainer.chunk, in_axes=(0, None, None)))`` trains many runs in
one compiled program, every env slot of every run stepping in one batched physics call.

One iteration = collect ``train_freq`` transitions with ``num_envs`` env slots
(``train_freq / num_envs`` batched env steps), insert them, then ``gradient_steps`` updates. With
``num_envs = 1`` this is SB3's TD3 loop of the paper: random actions while fewer than
``learning_starts`` steps were taken (decided per env step, as SB3's ``_sample_action``),
training after every iteration that ends with more than ``learning_starts`` steps taken, an
actor step and target update after every ``policy_delay``-th critic step.
``it0`` (the global iteration index) is an unbatched argument, so the warm-up test stays a
real branch (``lax.cond``) under ``vmap``: no update is computed and thrown away.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from expectjax import bandit as bandit_lib
from expectjax import losses, networks, replay
from expectjax.config import Config

__all__ = ["TrainState", "Trainer", "make_train", "n_critics", "critic_kind", "tree_where"]


def n_critics(algo: str) -> int:
    return 2 if algo == "td3" else 1


def critic_kind(algo: str) -> str:
    return "expectile" if algo in ("expectrl", "auto") else "l2"


def n_heads(config: Config) -> int:
    return len(config.arms) if config.algo == "auto" else 1


@struct.dataclass
class TrainState:
    actor: Any
    critic: Any  # n_critics parameter sets stacked on axis 0
    actor_targ: Any
    critic_targ: Any
    actor_opt: Any
    critic_opt: Any
    replay: replay.Replay
    env_state: Any  # brax State, leading axis num_envs
    ep_return: jax.Array  # (num_envs,) return of the running episode
    ep_length: jax.Array  # (num_envs,)
    head: jax.Array  # (num_envs,) int32: acting head of the running episode (bandit arm)
    head_prob: jax.Array  # (num_envs,) its probability when drawn
    bandit: bandit_lib.Bandit
    alphas: jax.Array  # (n_heads,) expectile level of each critic head (0.5 for L2 critics: unused)
    key: jax.Array
    steps: jax.Array  # () env steps taken (transitions collected) by this run
    n_updates: jax.Array  # () critic gradient steps
    n_actor_updates: jax.Array  # () actor steps = target updates


class Metrics(NamedTuple):
    ep_return_sum: jax.Array
    ep_count: jax.Array
    critic_loss: jax.Array
    actor_loss: jax.Array
    q_mean: jax.Array
    learn_iters: jax.Array


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The pure functions of one method on one env (see the module docstring)."""

    config: Config
    env: Any
    actor: networks.Actor
    critic: networks.Critic
    init: Callable  # (key, alpha) -> TrainState
    chunk: Callable  # (state, it0, n_iters) -> (state, metrics dict)
    iteration: Callable  # (state, it) -> (state, Metrics)
    collect_step: Callable  # (state, (key, random_phase)) -> (state, (transition, return_sum, n_done)): one batched env step
    learn: Callable  # (state, key) -> (state, (critic_loss, actor_loss, q) means): an iteration's gradient steps
    update_group: Callable  # (state, key) -> (state, (critic_loss, actor_loss, q)) : one delay cycle
    targets: Callable  # (state, r, next_obs, term, key) -> (B, n_heads) TD targets
    critic_step: Callable  # (state, batch, key) -> (state, (loss, q))
    actor_step: Callable  # (state, batch) -> (state, loss): actor step + polyak of both targets
    act: Callable  # (actor_params, obs, head) -> action in [-1, 1], deterministic
    policy_head: Callable  # (state) -> the head to evaluate (best arm for auto, else 0)
    scale_action: Callable  # [-1, 1] -> the env's control range

    @property
    def iters_total(self) -> int:
        return -(-self.config.steps // self.config.train_freq)


def tree_where(cond, a, b):
    """Per env slot: a where cond else b (cond has the slot axis only)."""

    def pick(x, y):
        c = cond.reshape(cond.shape + (1,) * (x.ndim - cond.ndim))
        return jnp.where(c, x, y)

    return jax.tree_util.tree_map(pick, a, b)


def _all_finite(tree) -> jax.Array:
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)]))


def make_train(config: Config, env) -> Trainer:
    c = config
    H = n_heads(c)
    C = n_critics(c.algo)
    kind = critic_kind(c.algo)
    N = c.num_envs
    env_steps_per_iter = c.train_freq // N
    obs_dim, act_dim = env.observation_size, env.action_size
    actor = networks.Actor(tuple(c.hidden), act_dim, H, weight_init=c.init)
    critic = networks.Critic(tuple(c.hidden), H, weight_init=c.init)
    actor_tx = optax.adam(c.actor_lr)
    critic_tx = optax.adam(c.critic_lr)
    if c.fused_adam:  # elementwise Adam on one concatenated vector: the same numbers, fewer kernels
        actor_tx, critic_tx = optax.flatten(actor_tx), optax.flatten(critic_tx)
    ctrl = jnp.asarray(env.sys.actuator_ctrlrange, jnp.float32)
    lo, hi = ctrl[:, 0], ctrl[:, 1]
    uset = env.uset
    n_groups = c.gradient_steps // c.policy_delay

    def scale_action(a):
        return lo + (a + 1.0) * 0.5 * (hi - lo)

    def act(actor_params, obs, head):
        """Deterministic action of ``head`` for a batch of observations."""
        a = actor.apply(actor_params, obs)  # (..., H, A)
        return jnp.take_along_axis(a, jnp.broadcast_to(head, a.shape[:-2])[..., None, None], axis=-2)[..., 0, :]

    def draw_omegas(key, n):
        if c.dr:
            return uset.sample(key, n)
        return jnp.broadcast_to(jnp.asarray(uset.reference, jnp.float32), (n, len(uset.reference)))

    def reset_slots(key, n):
        k_omega, k_reset = jax.random.split(key)
        omegas = draw_omegas(k_omega, n)
        return jax.vmap(env.reset)(jax.random.split(k_reset, n), omegas)

    def draw_heads(b, key, n):
        if H == 1:
            return jnp.zeros((n,), jnp.int32), jnp.ones((n,), jnp.float32)
        heads, p = jax.vmap(lambda k: bandit_lib.draw(b, k))(jax.random.split(key, n))
        return heads.astype(jnp.int32), p

    def init(key, alpha) -> TrainState:
        k_actor, k_critic, k_env, k_head, key = jax.random.split(key, 5)
        dummy_obs = jnp.zeros((obs_dim,), jnp.float32)
        dummy_act = jnp.zeros((act_dim,), jnp.float32)
        actor_params = actor.init(k_actor, dummy_obs)
        critic_params = networks.init_critics(critic, k_critic, C, dummy_obs, dummy_act)
        b = bandit_lib.init(H)
        heads, head_prob = draw_heads(b, k_head, N)
        if c.algo == "auto":
            alphas = jnp.asarray(c.arms, jnp.float32)
        else:
            alphas = jnp.full((1,), alpha, jnp.float32)
        return TrainState(
            actor=actor_params,
            critic=critic_params,
            actor_targ=actor_params,
            critic_targ=critic_params,
            actor_opt=actor_tx.init(actor_params),
            critic_opt=critic_tx.init(critic_params),
            replay=replay.init(c.buffer_size, obs_dim, act_dim),
            env_state=reset_slots(k_env, N),
            ep_return=jnp.zeros((N,), jnp.float32),
            ep_length=jnp.zeros((N,), jnp.int32),
            head=heads,
            head_prob=head_prob,
            bandit=b,
            alphas=alphas,
            key=key,
            steps=jnp.zeros((), jnp.int32),
            n_updates=jnp.zeros((), jnp.int32),
            n_actor_updates=jnp.zeros((), jnp.int32),
        )

    # ---------------------------------------------------------------- updates
    def targets(ts: TrainState, r, next_obs, term, key):
        """TD3 targets per head (B, H): target policy smoothing, min over the target critics
        (twin TD3; a no-op with one critic), head d bootstrapping from target actor head d."""
        a_next = actor.apply(ts.actor_targ, next_obs)  # (B, H, A)
        noise = jnp.clip(c.target_noise * jax.random.normal(key, a_next.shape), -c.target_noise_clip, c.target_noise_clip)
        a_next = jnp.clip(a_next + noise, -1.0, 1.0)
        q_next = jax.vmap(lambda p: networks.q_per_head(critic, p, next_obs, a_next))(ts.critic_targ)  # (C, B, H)
        return losses.td_target(r[:, None], term[:, None], jnp.min(q_next, axis=0), c.gamma)

    def critic_step(ts: TrainState, batch, key):
        obs, a, r, next_obs, term = batch
        y = targets(ts, r, next_obs, term, key)  # (B, H)

        def loss_fn(params):
            q = networks.apply_critics(critic, params, obs, a)  # (C, B, H)
            per_head = jax.vmap(  # over critics, then heads
                jax.vmap(lambda q_h, y_h, al: losses.critic_loss(q_h, y_h, kind, al), in_axes=(1, 1, 0)),
                in_axes=(0, None, None),
            )(q, y, ts.alphas)
            return jnp.sum(per_head), jnp.mean(q)

        (loss, q_mean), grads = jax.value_and_grad(loss_fn, has_aux=True)(ts.critic)
        updates, opt = critic_tx.update(grads, ts.critic_opt, ts.critic)
        ts = ts.replace(critic=optax.apply_updates(ts.critic, updates), critic_opt=opt, n_updates=ts.n_updates + 1)
        return ts, (loss, q_mean)

    def actor_step(ts: TrainState, batch):
        obs = batch[0]
        critic0 = jax.tree_util.tree_map(lambda x: x[0], ts.critic)

        def loss_fn(params):
            q = networks.q_per_head(critic, critic0, obs, actor.apply(params, obs))  # (B, H)
            return jnp.sum(jax.vmap(losses.actor_loss, in_axes=1)(q))

        loss, grads = jax.value_and_grad(loss_fn)(ts.actor)
        updates, opt = actor_tx.update(grads, ts.actor_opt, ts.actor)
        actor_params = optax.apply_updates(ts.actor, updates)
        ts = ts.replace(
            actor=actor_params,
            actor_opt=opt,
            actor_targ=optax.incremental_update(actor_params, ts.actor_targ, c.tau),
            critic_targ=optax.incremental_update(ts.critic, ts.critic_targ, c.tau),
            n_actor_updates=ts.n_actor_updates + 1,
        )
        return ts, loss

    def update_group(ts: TrainState, key):
        """One delay cycle: policy_delay critic steps, the last one followed by the actor step
        and the target updates (SB3's ``n_updates % policy_delay == 0``)."""
        keys = jax.random.split(key, (c.policy_delay, 2))

        def one(ts, k):
            batch = replay.sample(ts.replay, k[0], c.batch_size)
            ts, (loss, q) = critic_step(ts, batch, k[1])
            return ts, (batch, loss, q)

        ts, (batches, closs, q) = jax.lax.scan(one, ts, keys, unroll=c.update_unroll > 1)  # True: the whole cycle
        last = jax.tree_util.tree_map(lambda x: x[-1], batches)
        ts, aloss = actor_step(ts, last)
        return ts, (jnp.mean(closs), aloss, jnp.mean(q))

    def learn(ts: TrainState, key):
        ts, (closs, aloss, q) = jax.lax.scan(update_group, ts, jax.random.split(key, n_groups),
                                             unroll=max(1, min(c.update_unroll, n_groups)))
        return ts, (jnp.mean(closs), jnp.mean(aloss), jnp.mean(q))

    # ---------------------------------------------------------------- collection
    def env_step(ts: TrainState, x):
        key, random_phase = x
        k_noise, k_rand, k_reset, k_head = jax.random.split(key, 4)
        obs = ts.env_state.obs
        a = act(ts.actor, obs, ts.head)
        a = jnp.clip(a + c.expl_noise * jax.random.normal(k_noise, a.shape), -1.0, 1.0)
        a = jnp.where(random_phase, jax.random.uniform(k_rand, a.shape, minval=-1.0, maxval=1.0), a)
        nxt = jax.vmap(env.step)(ts.env_state, scale_action(a))
        done = nxt.done > 0
        term = nxt.done * (1.0 - nxt.info["truncation"])
        ep_return = ts.ep_return + nxt.reward
        b = ts.bandit
        if H > 1:  # the warm-up's random actions say nothing about the heads
            b = bandit_lib.update_many(b, ts.head, ts.head_prob, ep_return, done & ~random_phase, c.eta)
        new_heads, new_p = draw_heads(b, k_head, N)
        ts = ts.replace(
            env_state=tree_where(done, reset_slots(k_reset, N), nxt),
            ep_return=jnp.where(done, 0.0, ep_return),
            ep_length=jnp.where(done, 0, ts.ep_length + 1),
            head=jnp.where(done, new_heads, ts.head),
            head_prob=jnp.where(done, new_p, ts.head_prob),
            bandit=b,
        )
        transition = (obs, a, nxt.reward, nxt.obs, term)
        return ts, (transition, jnp.sum(jnp.where(done, ep_return, 0.0)), jnp.sum(done))

    def iteration(ts: TrainState, it):
        """Global iteration ``it`` (unbatched): collect train_freq transitions, then learn."""
        key, k_collect, k_learn = jax.random.split(ts.key, 3)
        ts = ts.replace(key=key)
        # SB3's rule, per batched env step: random actions while fewer than learning_starts steps
        # were taken before it (so a learning_starts that is not a multiple of train_freq or of
        # num_envs switches to the policy inside an iteration, as SB3 does)
        random_phase = it * c.train_freq + jnp.arange(env_steps_per_iter) * N < c.learning_starts
        keys = jax.random.split(k_collect, env_steps_per_iter)
        ts, (tr, ret_sum, n_done) = jax.lax.scan(env_step, ts, (keys, random_phase))
        flat = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), tr)  # (T * N, ...)
        ts = ts.replace(replay=replay.insert(ts.replay, *flat), steps=ts.steps + c.train_freq)
        do_learn = (it + 1) * c.train_freq > c.learning_starts
        zero = jnp.zeros((), jnp.float32)
        ts, (closs, aloss, q) = jax.lax.cond(do_learn, learn, lambda ts, k: (ts, (zero, zero, zero)), ts, k_learn)
        m = Metrics(jnp.sum(ret_sum), jnp.sum(n_done), closs, aloss, q, do_learn.astype(jnp.float32))
        return ts, m

    def chunk(ts: TrainState, it0, n_iters):
        """``n_iters`` iterations from global iteration ``it0`` (both unbatched, traced: one
        compile serves every chunk length). Returns per-chunk metrics."""
        zeros = Metrics(*(jnp.zeros((), jnp.float32) for _ in Metrics._fields))

        def body(i, carry):
            ts, acc = carry
            ts, m = iteration(ts, it0 + i)
            return ts, Metrics(*(a + jnp.asarray(b, jnp.float32) for a, b in zip(acc, m)))

        ts, acc = jax.lax.fori_loop(0, n_iters, body, (ts, zeros))
        n_learn = jnp.maximum(acc.learn_iters, 1.0)
        metrics = {
            "episodes": acc.ep_count,
            "return": jnp.where(acc.ep_count > 0, acc.ep_return_sum / jnp.maximum(acc.ep_count, 1.0), jnp.nan),
            "critic_loss": jnp.where(acc.learn_iters > 0, acc.critic_loss / n_learn, jnp.nan),
            "actor_loss": jnp.where(acc.learn_iters > 0, acc.actor_loss / n_learn, jnp.nan),
            "q": jnp.where(acc.learn_iters > 0, acc.q_mean / n_learn, jnp.nan),
            "arm_probs": bandit_lib.probs(ts.bandit),
            # the guard's input: every parameter finite, and the losses wherever learning ran
            "finite": _all_finite((ts.actor, ts.critic)) & jnp.isfinite(acc.critic_loss) & jnp.isfinite(acc.actor_loss),
        }
        return ts, metrics

    def policy_head(ts: TrainState):
        return bandit_lib.best_arm(ts.bandit) if H > 1 else jnp.zeros((), jnp.int32)

    return Trainer(
        config=c,
        env=env,
        actor=actor,
        critic=critic,
        init=init,
        chunk=chunk,
        iteration=iteration,
        collect_step=env_step,
        learn=learn,
        update_group=update_group,
        targets=targets,
        critic_step=critic_step,
        actor_step=actor_step,
        act=act,
        policy_head=policy_head,
        scale_action=scale_action,
    )
