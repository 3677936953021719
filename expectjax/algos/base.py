"""What an algorithm gives the shared training loop: a :class:`Learner` of pure functions.

The loop (``expectjax/train.py``, with the collector in ``expectjax/algos/collector.py``) owns
what every off-policy algorithm here shares: the env slots, auto-reset, episode returns and
lengths, the transition record, the on-device replay, the warm-up's uniform random actions, the
iteration schedule, chunks and their metrics. The learner owns the rest, as Brax's agents do
(acting shared, networks and losses per agent):

=================  ==========================================================================
``init``           ``(keys (2,), hyper) -> ls``: the learner state (networks, optimisers, ...);
                   ``hyper`` is the run's hyperparameter pytree, ``{key: value}`` of the
                   family's sweep (``expectjax.algos.Sweep``: ``{"alpha": a}`` for expectrl and
                   expectsac), ``{}`` for an algo without one; the learner reads its own
``init_slots``     ``(ls, key, n) -> slots``: per-env-slot state, leading axis n (e.g. the
                   bandit arm of each slot's running episode; ``()`` if none)
``explore``        ``(ls, slots, obs (n, O), key) -> act (n, A)``: the acting policy after the
                   warm-up (the warm-up's uniform actions are the loop's)
``end_episodes``   ``(ls, slots, done (n,), ep_return (n,), ep_length (n,), warmup, key) ->
                   (ls, slots)``: after every env step; folds the episodes that ended into the
                   learner (bandit, M2TD3's p and restarts) and gives the ended slots their
                   next episode's state (slots where not done must come back unchanged)
``sample_omega``   ``(ls, slots, key, n, warmup) -> omega (n, d)``: the physics parameter of the
                   episodes that start now (used where a slot resets; the set's reference,
                   DR's uniform draw, M2TD3's omega-hat draw)
``update``         ``(ls, replay, key) -> (ls, {name: scalar})``: one iteration's gradient
                   steps; the scalars' chunk means are logged under ``metric_names``
``state_metrics``  ``(ls) -> {name: array}``: logged once per chunk (arm probabilities, ...)
``params_finite``  ``(ls) -> bool``: the NaN guard's look at the parameters
``act``            ``(actor_params, obs, head) -> action``: deterministic, in [-1, 1]
``policy``         ``(ls) -> (actor_params, head)``: what evaluation plays
``saved``          ``(ls) -> dict``: the final parameters written to ``params/run*.msgpack``
                   (``actor``, ``head`` and ``critic``, which ``expectjax.evaluate`` reads)
``value``          ``(critic_params, actor_params, obs, omega, head) -> (q_first, q_min)``: the
                   critic's value of the evaluation action at one observation (the evaluation's
                   value-bias diagnostic)
=================  ==========================================================================

Flags: ``store_omega`` (the replay keeps each transition's omega), ``timeouts_terminal``
(time-outs stored as terminal, M2TD3's reference; else they bootstrap), ``fixed_reset`` (every
episode starts from one initial state per run, M2TD3's reference re-seeding), ``omega_needs_state``
(``sample_omega`` reads the learner state or the slots, so an iteration's resets cannot be
computed ahead of its env steps: ``batched_resets`` is refused).

Everything here is pure and unbatched over runs: the loop is vmapped over runs by the caller.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable

import jax
import jax.numpy as jnp

from expectjax import replay

__all__ = ["Learner", "reference_or_uniform_omega", "all_finite", "delay_cycle", "update_unroll"]

# The unroll of the update's scan where ``update_unroll`` is None (``update_unroll=null``): the
# fastest exact lever on a GPU; on a CPU unrolling compiles longer and did not run faster, so 1
# there. The rows: docs/performance.md#throughput-levers.
GPU_UPDATE_UNROLL = 5


def update_unroll(c, on_gpu: int = GPU_UPDATE_UNROLL) -> int:
    """``c.update_unroll``, or where it is None the backend's default: ``on_gpu`` on a GPU, 1
    elsewhere. Read when the learner is built; the unroll changes the program, not its arithmetic beyond
    reassociation (tests/test_update_variants.py)."""
    if c.update_unroll is not None:
        return int(c.update_unroll)
    return on_gpu if jax.default_backend() == "gpu" else 1


def all_finite(tree) -> jax.Array:
    """() bool: every element of every leaf of ``tree`` is finite (a ``params_finite``)."""
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(x)) for x in jax.tree_util.tree_leaves(tree)]))


def delay_cycle(ls, rb: replay.Replay, key, critic_step: Callable, actor_step: Callable, *, policy_delay: int,
                batch_size: int, unroll=False):
    """One delay cycle of the TD3 family and M2TD3: ``policy_delay`` critic steps, each on its
    own batch, the last one followed by the actor step on that batch (and whatever target
    updates ``actor_step`` makes: SB3's ``n_updates % policy_delay == 0``).

    ``critic_step(ls, batch, key) -> (ls, (loss, q))``, ``actor_step(ls, batch) -> (ls, out)``;
    ``unroll`` is the critic steps' ``lax.scan`` unroll. Returns ``(ls, (losses, out, qs))``,
    ``losses`` and ``qs`` of shape ``(policy_delay,)``.
    """
    keys = jax.random.split(key, (policy_delay, 2))

    def one(ls, k):
        batch = replay.sample(rb, k[0], batch_size)
        ls, (loss, q) = critic_step(ls, batch, k[1])
        return ls, (batch, loss, q)

    ls, (batches, closs, q) = jax.lax.scan(one, ls, keys, unroll=unroll)
    last = jax.tree_util.tree_map(lambda x: x[-1], batches)
    ls, out = actor_step(ls, last)
    return ls, (closs, out, q)


def reference_or_uniform_omega(uset, dr: bool) -> Callable:
    """The ``sample_omega`` of a learner whose omega does not depend on its state (TD3, SAC).

    ``dr``: each new episode draws omega uniformly from ``uset``'s box (``uset.sample``, one
    draw of ``n`` points from ``key``); else every episode plays at the set's reference.
    Reads neither the learner state nor the slots, so ``batched_resets`` may batch it.
    """

    def sample_omega(ls, slots, key, n, warmup):
        if dr:
            return uset.sample(key, n)
        return jnp.broadcast_to(jnp.asarray(uset.reference, jnp.float32), (n, len(uset.reference)))

    return sample_omega


@dataclasses.dataclass(frozen=True)
class Learner:
    init: Callable
    init_slots: Callable
    explore: Callable
    end_episodes: Callable
    sample_omega: Callable
    update: Callable
    metric_names: tuple
    state_metrics: Callable
    params_finite: Callable
    act: Callable
    policy: Callable
    saved: Callable
    value: Callable
    actor: Any  # the policy network module (flax): actor.init(key, obs) builds parameters for act
    store_omega: bool
    timeouts_terminal: bool
    fixed_reset: bool
    parts: Any  # the algorithm's own pure functions, for tests and probes (e.g. TD3's critic_step)
    omega_needs_state: bool = False  # sample_omega reads the learner state or slots (M2TD3): no batched_resets
