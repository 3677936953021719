"""Soft Actor-Critic as one learner: ``algo=sac`` (twin critics), ``sac_single`` (one L2 critic)
and ``expectsac`` (one critic, the expectile loss at ``alpha=``; alphas sweep in one program).

The network, the squashed Gaussian, the losses and one gradient step are pure functions with
Stable-Baselines3's SAC semantics (``stable_baselines3/sac/sac.py``, ``common/distributions.py``);
:func:`make` puts them on the shared loop (:mod:`expectjax.algos.base`):

* actor: an MLP body, a mean head and a log-std head clipped to [LOG_STD_MIN, LOG_STD_MAX] =
  [-20, 2]; the action is ``tanh(u)``, ``u ~ N(mean, std)``; the deterministic action (evaluation)
  is ``tanh(mean)``;
* log-probability with the change of variables ``log pi(a) = log N(u) - sum log(1 - tanh(u)^2)``,
  the Jacobian term ``log_prob=sb3`` (the default): SB3's ``log(1 - tanh(u)^2 + 1e-6)`` (see
  :func:`tanh_log_det_jacobian_sb3` for how ``1 - tanh(u)^2`` is computed)
  (``common/distributions.py``, ``SquashedDiagGaussianDistribution.log_prob``, epsilon 1e-6), or
  ``log_prob=exact`` (config ``sac_log_prob=exact``): ``2 (log 2 - u - softplus(-2u))``, the
  overflow-free exact form (Brax's and distrax's). They agree to ~1e-6 / (1 - tanh(u)^2) nats
  per dimension away from saturation and part once actions saturate (SB3's term is bounded
  below by log 1e-6 = -13.8): 0.27 nats per dimension at |u| = 7, 4.8 at |u| = 10, which
  moves the temperature;
* one gradient step, in SB3's order: (1) sample ``a~pi(.|s)`` with the current actor; the
  temperature used everywhere in the step is ``exp(log_temp)`` *before* its own update; step the
  log-temperature on ``-mean(log_temp * (log pi(a|s) + target_entropy))``; (2) the soft target
  ``y = r + gamma (1 - term) (min_k Q'_k(s', a') - temp log pi(a'|s'))``, ``a' ~ pi(.|s')`` from the
  same (not yet updated) actor, time-outs bootstrapping (``term`` is 1 at true terminations only);
  step the critics; (3) the actor loss ``mean(temp log pi(a|s) - min_k Q_k(s, a))`` with the
  *updated* critics and the step's own sample; step the actor; (4) polyak the target critics
  with tau (SB3's ``target_update_interval = 1``). There is no target actor.
* critic loss: SB3's ``0.5 * sum_k mse(Q_k, y)`` for ``kind="l2"`` (sac: two critics;
  sac_single: one), the mean expectile loss ``|alpha - 1{u<0}| u^2``, ``u = y - Q``, for
  ``kind="expectile"`` (expectsac; :func:`expectjax.losses.expectile_loss`, the sign convention
  of the TD3 family). At alpha = 0.5 the expectile loss is ``0.5 u^2``: expectsac(0.5) and
  sac_single minimise the same function, so the constant factor between them is 1 (unlike the
  TD3 family, whose L2 loss is the full mse).

On the loop: acting samples from the squashed Gaussian (no added noise; the warm-up's uniform
actions are the loop's); evaluation plays ``tanh(mean)``; ``gradient_steps`` SB3 steps per
iteration, each on its own uniform batch; ``dr=true`` draws omega ~ U(set) at every reset as the
TD3 family does; time-outs bootstrap; the temperature's optimiser is Adam at ``actor_lr`` (SB3
uses one learning rate for all three).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Callable, NamedTuple, Sequence

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import optax
from flax import struct

from expectjax import losses, networks, replay
from expectjax.algos.base import Learner, all_finite, reference_or_uniform_omega, update_unroll
from expectjax.choices import SAC_LOG_PROB

__all__ = [
    "LOG_STD_MIN", "LOG_STD_MAX", "GaussianActor", "tanh_log_det_jacobian", "tanh_log_det_jacobian_sb3", "gaussian_log_prob",
    "sample_tanh_gaussian", "squashed_log_prob", "soft_td_target", "critic_loss", "actor_loss",
    "temperature_loss", "LearnerState", "SACUpdate", "make_update", "make", "n_critics", "critic_kind",
]

LOG_STD_MIN = -20.0  # SB3's sac/policies.py: CAP the standard deviation of the actor
LOG_STD_MAX = 2.0


class GaussianActor(nn.Module):
    """obs (..., obs_dim) -> (mean, log_std), each (..., act_dim), log_std clipped to [-20, 2]."""

    hidden: Sequence[int]
    act_dim: int
    weight_init: str = "flax"  # flax | torch (expectjax.networks)

    @nn.compact
    def __call__(self, obs):
        h = networks.Body(self.hidden, self.weight_init)(obs)
        head = networks.dense_kwargs(self.weight_init, h.shape[-1])
        mean = nn.Dense(self.act_dim, **head)(h)
        log_std = jnp.clip(nn.Dense(self.act_dim, **head)(h), LOG_STD_MIN, LOG_STD_MAX)
        return mean, log_std


# ------------------------------------------------------------------------------ the distribution
def tanh_log_det_jacobian(u: chex.Array) -> chex.Array:
    """``log(1 - tanh(u)^2)`` elementwise, as ``2 (log 2 - u - softplus(-2u))`` (exact, finite for
    every finite u: ``1 - tanh(u)^2 = 4 e^{-2u} / (1 + e^{-2u})^2``)."""
    return 2.0 * (math.log(2.0) - u - jax.nn.softplus(-2.0 * u))


SB3_EPSILON = 1e-6  # SB3's SquashedDiagGaussianDistribution(epsilon=1e-6)


def _check_log_prob_form(form: str) -> None:
    """``form`` is one of :data:`expectjax.choices.SAC_LOG_PROB` (the ``sac_log_prob=`` values)."""
    if form not in SAC_LOG_PROB:
        raise ValueError(f"unknown log-probability form {form!r}; accepted: {', '.join(SAC_LOG_PROB)}")


def tanh_log_det_jacobian_sb3(u: chex.Array) -> chex.Array:
    """SB3's ``log(1 - tanh(u)^2 + 1e-6)`` elementwise, with ``1 - tanh(u)^2`` taken as the
    exponential of :func:`tanh_log_det_jacobian` rather than from a float32 ``tanh``: the value
    then does not depend on the backend's tanh, which rounds to exactly 1 from |u| ~ 7.95 on
    XLA:CPU (numpy's float32 tanh, a stand-in for PyTorch's, from ~ 9). Measured against
    ``log(1 - tanh(u)^2 + 1e-6)`` in float32 with numpy's tanh over u in [0, 15]: at most 5.5e-4
    nats for |u| < 5, 0.10 at most (at |u| ~ 10, where that float32 tanh has rounded to 1)."""
    return jnp.log(jnp.exp(tanh_log_det_jacobian(u)) + SB3_EPSILON)


def gaussian_log_prob(u: chex.Array, mean: chex.Array, log_std: chex.Array) -> chex.Array:
    """Log-density of the diagonal Gaussian, summed over the last (action) axis."""
    z = (u - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * jnp.square(z) - log_std - 0.5 * math.log(2.0 * math.pi), axis=-1)


def squashed_log_prob(u: chex.Array, mean: chex.Array, log_std: chex.Array, form: str = "exact") -> chex.Array:
    """``log pi(tanh(u))`` of the tanh-squashed Gaussian at pre-squash sample ``u``, the Jacobian
    term in ``form`` (``exact`` | ``sb3``, see the module docstring)."""
    _check_log_prob_form(form)
    jac = tanh_log_det_jacobian_sb3(u) if form == "sb3" else tanh_log_det_jacobian(u)
    return gaussian_log_prob(u, mean, log_std) - jnp.sum(jac, axis=-1)


def sample_tanh_gaussian(key, mean: chex.Array, log_std: chex.Array, form: str = "exact"):
    """A reparameterised sample ``a = tanh(mean + std * eps)`` in (-1, 1) and its log-probability."""
    u = mean + jnp.exp(log_std) * jax.random.normal(key, mean.shape, mean.dtype)
    return jnp.tanh(u), squashed_log_prob(u, mean, log_std, form)


# ------------------------------------------------------------------------------ losses
def soft_td_target(r_t, terminated_t, q_t, logp_t, temp, gamma):
    """``r + gamma (1 - terminated) (q_t - temp * logp_t)``: q_t is the min over the target critics
    at (s', a' ~ pi(.|s')), logp_t = log pi(a'|s'); time-outs are not terminations and bootstrap."""
    return losses.td_target(r_t, terminated_t, q_t - temp * logp_t, gamma)


def critic_loss(q_tm1: chex.Array, y: chex.Array, kind: str, alpha: chex.Numeric = 0.5) -> chex.Array:
    """One critic's loss over the batch: SB3's ``0.5 * mse`` (``l2``) or the mean expectile loss at
    alpha (``expectile``, u = y - Q as in :func:`expectjax.losses.critic_loss`). The target is
    not differentiated. At alpha = 0.5 both are ``mean(0.5 u^2)``."""
    if kind == "l2":
        return 0.5 * losses.critic_loss(q_tm1, y, "l2")
    if kind == "expectile":
        return losses.critic_loss(q_tm1, y, "expectile", alpha)
    raise ValueError(f"unknown critic loss kind {kind!r}; accepted: l2, expectile")


def actor_loss(logp: chex.Array, q_min: chex.Array, temp: chex.Numeric) -> chex.Array:
    """``mean(temp * log pi(a|s) - min_k Q_k(s, a))`` with a ~ pi(.|s) reparameterised (SB3)."""
    return jnp.mean(temp * logp - q_min)


def temperature_loss(log_temp: chex.Numeric, logp: chex.Array, target_entropy: chex.Numeric) -> chex.Array:
    """SB3's ``-mean(log_temp * (logp + target_entropy))``, logp not differentiated. Its gradient in
    log_temp is ``-(mean logp + target_entropy) = entropy - target_entropy`` (entropy estimated by
    ``-mean logp``): gradient descent raises the temperature while the entropy is below its target
    and lowers it while above."""
    return -jnp.mean(log_temp * jax.lax.stop_gradient(logp + target_entropy))


# ------------------------------------------------------------------------------ one gradient step
@struct.dataclass
class LearnerState:
    """The learning state of one SAC run (no target actor: SAC has none)."""

    actor: Any
    critic: Any  # n_critics parameter sets stacked on axis 0
    critic_targ: Any
    log_temp: jax.Array  # () log of the entropy temperature (SB3's log_ent_coef)
    actor_opt: Any
    critic_opt: Any
    temp_opt: Any
    alpha: jax.Array  # () expectile level (expectsac; 0.5 and unused for the L2 critics)
    n_updates: jax.Array  # () gradient steps taken


class StepMetrics(NamedTuple):
    critic_loss: jax.Array
    actor_loss: jax.Array
    temp_loss: jax.Array
    q: jax.Array  # mean Q(s, a) of the batch over the critics, before the step
    temperature: jax.Array  # the temperature the step used (before its own update)
    entropy: jax.Array  # -mean log pi(a|s) of the step's sample


@dataclasses.dataclass(frozen=True)
class SACUpdate:
    """The pure SAC pieces for one env's shapes (see :func:`make_update`)."""

    actor: GaussianActor
    critic: networks.Critic
    n_critics: int
    kind: str
    target_entropy: float
    init: Callable  # (keys (2,): actor, critic; obs_dim, alpha) -> LearnerState
    step: Callable  # (LearnerState, batch, key) -> (LearnerState, StepMetrics): one gradient step
    act: Callable  # (actor_params, obs) -> tanh(mean): the deterministic action
    sample: Callable  # (actor_params, obs, key) -> (action, log_prob)


def make_update(
    *,
    hidden: Sequence[int],
    act_dim: int,
    n_critics: int,
    kind: str,
    actor_lr: float,
    critic_lr: float,
    temp_lr: float,
    gamma: float,
    tau: float,
    ent_coef_init: float = 1.0,
    target_entropy: float | None = None,
    fused_adam: bool = False,
    weight_init: str = "flax",
    log_prob: str = "sb3",
) -> SACUpdate:
    """The SAC learner of one env: ``kind`` ``"l2"`` (sac with ``n_critics=2``, sac_single with 1)
    or ``"expectile"`` (expectsac, ``n_critics=1``). ``target_entropy`` None is SB3's ``-act_dim``;
    ``log_prob``: the tanh correction's form, ``sb3`` or ``exact``."""
    if kind not in ("l2", "expectile"):
        raise ValueError(f"unknown critic loss kind {kind!r}; accepted: l2, expectile")
    _check_log_prob_form(log_prob)
    actor = GaussianActor(tuple(hidden), act_dim, weight_init)
    critic = networks.Critic(tuple(hidden), 1, weight_init=weight_init)
    target_entropy = float(-act_dim if target_entropy is None else target_entropy)
    actor_tx, critic_tx, temp_tx = optax.adam(actor_lr), optax.adam(critic_lr), optax.adam(temp_lr)
    if fused_adam:
        actor_tx, critic_tx = optax.flatten(actor_tx), optax.flatten(critic_tx)

    def sample(actor_params, obs, key):
        mean, log_std = actor.apply(actor_params, obs)
        return sample_tanh_gaussian(key, mean, log_std, log_prob)

    def act(actor_params, obs):
        return jnp.tanh(actor.apply(actor_params, obs)[0])

    def q_all(params, obs, a):
        return networks.apply_critics(critic, params, obs, a)[..., 0]  # (C, B)

    def init(keys, obs_dim: int, alpha) -> LearnerState:
        k_actor, k_critic = keys[0], keys[1]
        obs, a = jnp.zeros((obs_dim,), jnp.float32), jnp.zeros((act_dim,), jnp.float32)
        actor_params = actor.init(k_actor, obs)
        critic_params = networks.init_critics(critic, k_critic, n_critics, obs, a)
        log_temp = jnp.asarray(math.log(ent_coef_init), jnp.float32)
        return LearnerState(
            actor=actor_params, critic=critic_params, critic_targ=critic_params, log_temp=log_temp,
            actor_opt=actor_tx.init(actor_params), critic_opt=critic_tx.init(critic_params),
            temp_opt=temp_tx.init(log_temp), alpha=jnp.asarray(alpha, jnp.float32),
            n_updates=jnp.zeros((), jnp.int32),
        )

    def step(ls: LearnerState, batch, key):
        obs, a, r, next_obs, term = batch[:5]  # a replay.Transition or its first five fields
        k_pi, k_next = jax.random.split(key)
        temp = jnp.exp(ls.log_temp)
        _, logp = sample(ls.actor, obs, k_pi)

        # (1) temperature
        t_loss, t_grad = jax.value_and_grad(temperature_loss)(ls.log_temp, logp, target_entropy)
        t_upd, temp_opt = temp_tx.update(t_grad, ls.temp_opt, ls.log_temp)
        log_temp = optax.apply_updates(ls.log_temp, t_upd)

        # (2) critics
        a_next, logp_next = sample(ls.actor, next_obs, k_next)
        q_next = jnp.min(q_all(ls.critic_targ, next_obs, a_next), axis=0)
        y = soft_td_target(r, term, q_next, logp_next, temp, gamma)

        def c_loss_fn(params):
            q = q_all(params, obs, a)
            per = jax.vmap(lambda q_k: critic_loss(q_k, y, kind, ls.alpha))(q)
            return jnp.sum(per), jnp.mean(q)

        (c_loss, q_mean), c_grad = jax.value_and_grad(c_loss_fn, has_aux=True)(ls.critic)
        c_upd, critic_opt = critic_tx.update(c_grad, ls.critic_opt, ls.critic)
        critic_params = optax.apply_updates(ls.critic, c_upd)

        # (3) actor, against the updated critics, with the step's own sample (same key, same params)
        def a_loss_fn(params):
            a_pi, lp = sample(params, obs, k_pi)
            return actor_loss(lp, jnp.min(q_all(critic_params, obs, a_pi), axis=0), temp)

        a_loss, a_grad = jax.value_and_grad(a_loss_fn)(ls.actor)
        a_upd, actor_opt = actor_tx.update(a_grad, ls.actor_opt, ls.actor)

        ls = ls.replace(
            actor=optax.apply_updates(ls.actor, a_upd), actor_opt=actor_opt,
            critic=critic_params, critic_opt=critic_opt,
            critic_targ=optax.incremental_update(critic_params, ls.critic_targ, tau),  # (4)
            log_temp=log_temp, temp_opt=temp_opt, n_updates=ls.n_updates + 1,
        )
        return ls, StepMetrics(c_loss, a_loss, t_loss, q_mean, temp, -jnp.mean(logp))

    return SACUpdate(actor=actor, critic=critic, n_critics=n_critics, kind=kind, target_entropy=target_entropy,
                     init=init, step=step, act=act, sample=sample)


# ------------------------------------------------------------------------------ the learner
def n_critics(algo: str) -> int:
    return 2 if algo == "sac" else 1


def critic_kind(algo: str) -> str:
    return "expectile" if algo == "expectsac" else "l2"


def make(config, env) -> Learner:
    """``algo=sac | sac_single | expectsac`` on ``env`` as a :class:`~expectjax.algos.base.Learner`."""
    c = config
    obs_dim = env.observation_size
    up = make_update(
        hidden=c.hidden, act_dim=env.action_size, n_critics=n_critics(c.algo), kind=critic_kind(c.algo),
        actor_lr=c.actor_lr, critic_lr=c.critic_lr, temp_lr=c.actor_lr, gamma=c.gamma, tau=c.tau,
        ent_coef_init=c.ent_coef_init, target_entropy=c.target_entropy, fused_adam=c.fused_adam, weight_init=c.init,
        log_prob=c.sac_log_prob,
    )
    uset = env.uset
    zero_head = jnp.zeros((), jnp.int32)

    def init(keys, hyper) -> LearnerState:
        return up.init(keys, obs_dim, hyper.get("alpha", 0.5))  # the sweep's (expectsac); L2 critics: unused

    def explore(ls: LearnerState, slots, obs, key):
        return up.sample(ls.actor, obs, key)[0]

    def end_episodes(ls, slots, done, ep_return, ep_length, warmup, key):
        return ls, slots

    sample_omega = reference_or_uniform_omega(uset, c.dr)

    def value(critic_params, actor_params, obs, omega, head):
        """Q_k(s, tanh(mean)) of the critics at one observation: (the first, the min). A soft Q:
        it counts the future steps' entropy bonus temp * H, which the evaluation's return does not."""
        q = networks.apply_critics(up.critic, critic_params, obs, up.act(actor_params, obs))[..., 0]  # (C,)
        return q[0], jnp.min(q)

    def update(ls: LearnerState, rb: replay.Replay, key):
        def one(ls, k):
            k_batch, k_step = jax.random.split(k)
            return up.step(ls, replay.sample(rb, k_batch, c.batch_size), k_step)

        ls, m = jax.lax.scan(one, ls, jax.random.split(key, c.gradient_steps),
                             unroll=max(1, min(update_unroll(c, on_gpu=1), c.gradient_steps)))  # GPU default not timed
        return ls, {name: jnp.mean(v) for name, v in m._asdict().items()}

    return Learner(
        init=init,
        init_slots=lambda ls, key, n: (),
        explore=explore,
        end_episodes=end_episodes,
        sample_omega=sample_omega,
        update=update,
        metric_names=StepMetrics._fields,
        state_metrics=lambda ls: {},
        params_finite=lambda ls: all_finite((ls.actor, ls.critic, ls.log_temp)),
        act=lambda actor_params, obs, head: up.act(actor_params, obs),
        policy=lambda ls: (ls.actor, zero_head),
        value=value,
        saved=lambda ls: {"actor": ls.actor, "critic": ls.critic, "log_temp": ls.log_temp, "head": zero_head},
        actor=up.actor,
        store_omega=False,
        timeouts_terminal=False,
        fixed_reset=False,
        parts=up,
    )
