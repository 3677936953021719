"""The training loop shared by every algorithm, as pure functions.

``make_train(config, env)`` returns a :class:`Trainer` whose ``init(key, hyper)`` and
``chunk(state, it0, n_iters)`` are pure: no I/O, no globals, no PRNGKey made inside. A run is
(seed, hyper), ``hyper`` the run's hyperparameter pytree (``Trainer.hyper``: the family's swept
value, ``{"alpha": a}`` for expectrl and expectsac, ``{}`` for an algo without a sweep);
``jax.jit(jax.vmap(trainer.chunk, in_axes=(0, None, None)))`` trains many runs in
one compiled program, every env slot of every run stepping in one batched physics call.

The algorithm is a :class:`~expectjax.algos.base.Learner` from the registry
(``expectjax/algos``): this module owns the schedule, the collector
(``expectjax/algos/collector.py``) the env slots, the learner its networks and updates.

One iteration = collect ``train_freq`` transitions with ``num_envs`` env slots
(``train_freq / num_envs`` batched env steps), insert them, then the learner's update
(``gradient_steps`` gradient steps). With ``num_envs = 1`` and the TD3 family this is SB3's TD3
loop of the paper: random actions while fewer than ``learning_starts`` steps were taken
(decided per env step, as SB3's ``_sample_action``), training after every iteration that ends
with more than ``learning_starts`` steps taken, an actor step and target update after every
``policy_delay``-th critic step. ``it0`` (the global iteration index) is an
unbatched argument, so the warm-up test stays a real branch (``lax.cond``) under ``vmap``: no
update is computed and thrown away.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp
from flax import struct

from expectjax import algos as algos_lib
from expectjax import replay
from expectjax.algos.base import Learner
from expectjax.algos.collector import make_collector, tree_where
from expectjax.config import Config

__all__ = ["TrainState", "Trainer", "make_train", "tree_where"]


@struct.dataclass
class TrainState:
    learner: Any  # the algorithm's own state (networks, optimisers, bandit, ...): Learner.init
    slots: Any  # the algorithm's per-env-slot state, leading axis num_envs: Learner.init_slots
    replay: replay.Replay
    env_state: Any  # brax State, leading axis num_envs
    ep_return: jax.Array  # (num_envs,) return of the running episode
    ep_length: jax.Array  # (num_envs,)
    key: jax.Array
    steps: jax.Array  # () env steps taken (transitions collected) by this run
    reset_key: Any = None  # the one reset key of every episode (Learner.fixed_reset), else None


@dataclasses.dataclass(frozen=True)
class Trainer:
    """The pure functions of one method on one env (see the module docstring)."""

    config: Config
    env: Any
    learner: Learner
    init: Callable  # (key, hyper) -> TrainState; hyper: the run's hyperparameter pytree (Trainer.hyper)
    chunk: Callable  # (state, it0, n_iters) -> (state, metrics dict)
    iteration: Callable  # (state, it) -> (state, metrics dict of sums)
    collect_step: Callable  # (state, (key, warmup)) -> (state, (transition, return_sum, n_done)): one batched env step
    learn: Callable  # (state, key) -> (state, {name: mean}): an iteration's gradient steps
    act: Callable  # (actor_params, obs, head) -> action in [-1, 1], deterministic
    policy_head: Callable  # (state) -> the head to evaluate (best arm for auto, else 0)
    policy_params: Callable  # (state) -> the actor parameters evaluation plays
    saved: Callable  # (state) -> the dict written to params/run*.msgpack
    scale_action: Callable  # [-1, 1] -> the env's control range

    @property
    def actor(self):
        return self.learner.actor

    @property
    def critic(self):
        """The critic network module (flax), where the algorithm has one (``Learner.parts.critic``)."""
        return getattr(self.learner.parts, "critic", None)

    def hyper(self, values) -> dict:
        """The hyperparameter pytree of runs whose swept values are ``values`` (one per run, a
        leading runs axis; None for an algo without a sweep): ``init``'s second argument, vmapped."""
        return algos_lib.hyperparams(self.config, values)

    @property
    def iters_total(self) -> int:
        return -(-self.config.steps // self.config.train_freq)


def _finite(x) -> jax.Array:
    return jnp.all(jnp.isfinite(x))


def make_train(config: Config, env) -> Trainer:
    c = config
    L = algos_lib.make_learner(c, env)
    N = c.num_envs
    env_steps_per_iter = c.train_freq // N
    obs_dim, act_dim = env.observation_size, env.action_size
    omega_dim = len(env.uset.reference) if L.store_omega else 0
    col = make_collector(env, L, N)
    if c.batched_resets and L.omega_needs_state:
        raise ValueError(f"batched_resets=true needs reset omegas that do not read the learner state; algo={c.algo}'s do")

    def init(key, hyper) -> TrainState:
        k_actor, k_critic, k_env, k_slots, key = jax.random.split(key, 5)
        ls = L.init(jnp.stack([k_actor, k_critic]), hyper)
        slots = L.init_slots(ls, k_slots, N)
        reset_key = jax.random.fold_in(k_env, 1) if L.fixed_reset else None
        return TrainState(
            learner=ls,
            slots=slots,
            replay=replay.init(c.buffer_size, obs_dim, act_dim, omega_dim),
            env_state=col.reset_slots(ls, slots, k_env, jnp.bool_(True), reset_key),
            ep_return=jnp.zeros((N,), jnp.float32),
            ep_length=jnp.zeros((N,), jnp.int32),
            key=key,
            steps=jnp.zeros((), jnp.int32),
            reset_key=reset_key,
        )

    def collect_step(ts: TrainState, x):
        key, warmup = x[0], x[1]
        return col.step(ts, key, warmup, *x[2:])  # x[2]: this step's resets (batched_resets)

    def learn(ts: TrainState, key):
        ls, m = L.update(ts.learner, ts.replay, key)
        return ts.replace(learner=ls), m

    def iteration(ts: TrainState, it):
        """Global iteration ``it`` (unbatched): collect train_freq transitions, then learn."""
        key, k_collect, k_learn = jax.random.split(ts.key, 3)
        ts = ts.replace(key=key)
        # SB3's rule, per batched env step: random actions while fewer than learning_starts steps
        # were taken before it (so a learning_starts that is not a multiple of train_freq or of
        # num_envs switches to the policy inside an iteration, as SB3 does)
        warmup = it * c.train_freq + jnp.arange(env_steps_per_iter) * N < c.learning_starts
        keys = jax.random.split(k_collect, env_steps_per_iter)
        xs = (keys, warmup)
        if c.batched_resets:  # every env step's resets in one batched call, the same keys and omegas
            xs = xs + (jax.vmap(lambda k, w: col.reset_slots(ts.learner, ts.slots, col.reset_key(k), w, ts.reset_key))(keys, warmup),)
        ts, (tr, ret_sum, n_done) = jax.lax.scan(collect_step, ts, xs)
        flat = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), tr)  # (T * N, ...)
        ts = ts.replace(replay=replay.insert(ts.replay, *flat), steps=ts.steps + c.train_freq)
        do_learn = (it + 1) * c.train_freq > c.learning_starts
        zeros = {k: jnp.zeros((), jnp.float32) for k in L.metric_names}
        ls, m = jax.lax.cond(do_learn, L.update, lambda ls, rb, k: (ls, zeros), ts.learner, ts.replay, k_learn)
        ts = ts.replace(learner=ls)
        sums = {"ep_return_sum": jnp.sum(ret_sum), "ep_count": jnp.sum(n_done), **m,
                "learn_iters": do_learn.astype(jnp.float32)}
        return ts, sums

    def chunk(ts: TrainState, it0, n_iters):
        """``n_iters`` iterations from global iteration ``it0`` (both unbatched, traced: one
        compile serves every chunk length). Returns per-chunk metrics."""
        names = ("ep_return_sum", "ep_count", *L.metric_names, "learn_iters")
        zeros = {k: jnp.zeros((), jnp.float32) for k in names}

        def body(i, carry):
            ts, acc = carry
            ts, m = iteration(ts, it0 + i)
            return ts, {k: acc[k] + jnp.asarray(m[k], jnp.float32) for k in names}

        ts, acc = jax.lax.fori_loop(0, n_iters, body, (ts, zeros))
        learned = acc["learn_iters"] > 0
        n_learn = jnp.maximum(acc["learn_iters"], 1.0)
        metrics = {
            "episodes": acc["ep_count"],
            "return": jnp.where(acc["ep_count"] > 0, acc["ep_return_sum"] / jnp.maximum(acc["ep_count"], 1.0), jnp.nan),
            **{k: jnp.where(learned, acc[k] / n_learn, jnp.nan) for k in L.metric_names},
            **L.state_metrics(ts.learner),
        }
        # the guard's input: every parameter finite, and the update's metrics wherever learning ran
        finite = L.params_finite(ts.learner)
        for k in L.metric_names:
            finite = finite & _finite(acc[k])
        metrics["finite"] = finite
        return ts, metrics

    return Trainer(
        config=c,
        env=env,
        learner=L,
        init=init,
        chunk=chunk,
        iteration=iteration,
        collect_step=collect_step,
        learn=learn,
        act=L.act,
        policy_head=lambda ts: L.policy(ts.learner)[1],
        policy_params=lambda ts: L.policy(ts.learner)[0],
        saved=lambda ts: L.saved(ts.learner),
        scale_action=col.scale_action,
    )
