"""The algorithm registry: ``algo=NAME`` -> the module that builds its learner, its own config
keys, their validation and its presets.

This module is import-light (no JAX): ``expectjax.config`` reads it to build the ``Config``
dataclass and validate a command line. An algorithm is one module under ``expectjax/algos/``
exposing ``make(config, env) -> Learner`` (see :mod:`expectjax.algos.base` for what a learner
provides) plus one :class:`Entry` in :data:`REGISTRY`, whose ``make`` imports that module
inside the function (so the import happens when a learner is built, not when a config is
parsed). docs/design.md walks through an example.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, List, Mapping, Optional

from expectjax.choices import BANDIT_RULES, SAC_LOG_PROB  # noqa: F401  (also expectjax.algos.BANDIT_RULES, ...)

__all__ = ["Entry", "REGISTRY", "NAMES", "get", "field_classes", "make_learner", "TD3Keys"]


def _no_check(c: Any) -> None:
    return None


@dataclasses.dataclass(frozen=True)
class Entry:
    """One registered algorithm (one or more ``algo=`` names served by one module)."""

    names: tuple[str, ...]  # the algo= values
    make: Callable[[Any, Any], Any]  # (config, env) -> Learner: the algorithm module's make, imported when called
    summary: str  # one line for --help and docs
    keys: Optional[type] = None  # a dataclass of the config keys only this algorithm reads (with defaults)
    validate: Callable[[Any], None] = _no_check  # (Config) -> None; raises ConfigError naming the key
    presets: Mapping[str, Callable[[], dict]] = dataclasses.field(default_factory=dict)  # preset= name -> overrides
    default_preset: str = "paper"  # the preset applied when the command line names none: the family's reference settings
    smoke: Callable[[], dict] = dict  # preset=smoke: overrides applied on top of default_preset (sizes and budgets)


def changed_keys(keys: type, c) -> list[str]:
    """The fields of the key dataclass ``keys`` whose value in config ``c`` is not the default."""
    out = []
    for f in dataclasses.fields(keys):
        default = f.default_factory() if f.default is dataclasses.MISSING else f.default
        if getattr(c, f.name) != default:
            out.append(f.name)
    return out


# ------------------------------------------------------------------------------- TD3 family
@dataclasses.dataclass
class TD3Keys:
    # --- AutoExpectRL --------------------------------------------------------------------
    arms: List[float] = dataclasses.field(default_factory=lambda: [0.2, 0.3, 0.4, 0.5])  # alpha of each head
    eta: float = 0.2  # bandit step size
    bandit: str = "paper"  # the bandit's rule: paper (the paper's) | top (TOP's standardised feedback; opt-in, not the paper's)


def _check_delay_cycles(c) -> None:
    """The TD3 family and M2TD3 update in delay cycles (SAC has none)."""
    from expectjax.errors import ConfigError

    if c.gradient_steps % c.policy_delay:
        raise ConfigError(
            f"gradient_steps ({c.gradient_steps}) must be a multiple of policy_delay ({c.policy_delay}) "
            "so that every iteration holds whole delay cycles"
        )


def _validate_td3(c) -> None:
    from expectjax.errors import ConfigError

    _check_delay_cycles(c)
    if c.alpha is not None and c.algo != "expectrl":
        raise ConfigError(
            f"alpha applies to algo=expectrl only (td3 and td3_single use the L2 loss; auto uses arms=); "
            f"got algo={c.algo} alpha={c.alpha}"
        )
    if not c.arms:
        raise ConfigError("arms must list at least one alpha in (0, 1), e.g. arms=0.2,0.3,0.4,0.5")
    for a in list(c.arms):
        if not isinstance(a, (int, float)) or not 0.0 < float(a) < 1.0:
            raise ConfigError(f"alpha/arms values must lie in the open interval (0, 1); got {a!r}")
    if c.bandit not in BANDIT_RULES:
        raise ConfigError(f"bandit={c.bandit!r} is not known; accepted: {', '.join(BANDIT_RULES)}")
    if c.algo != "auto":  # AutoExpectRL's keys, left at their defaults by the other three
        for k in changed_keys(TD3Keys, c):
            raise ConfigError(f"{k} applies to algo=auto only (its heads and bandit); got algo={c.algo} {k}={getattr(c, k)}")
    if c.algo == "auto" and c.dr:
        raise ConfigError(
            "algo=auto with dr=true is refused: AutoExpectRL's bandit compares returns of consecutive "
            "episodes, and with domain randomisation a return change mostly reflects the new physics "
            "omega, not the head (paper, Section 4.4); use algo=expectrl dr=true instead"
        )


def _small_budget(env: str) -> dict:
    """preset=smoke's sizes and budgets, on top of the family's reference preset (whose update
    rules, learning rates, batch and env slots stay for the M2TD3 and SAC families)."""
    return dict(env=env, steps=30_000, learning_starts=5_000, buffer_size=30_000, hidden=[64, 64], chunk_steps=5_000,
                ckpt_every=0)


def _td3_smoke() -> dict:
    """Learns something on a CPU in a few minutes: hopper, small nets, short warm-up, ten env
    slots sharing the iteration's 100 transitions (update-to-data ratio 1, as the paper's); the
    learning rates 1e-3 and batch 128 instead of the table's, and flax's initialisation."""
    return dict(_small_budget("hopper"), num_envs=10, train_freq=100, gradient_steps=100, batch_size=128,
                actor_lr=1e-3, critic_lr=1e-3, init="flax")


def _make_td3(config, env):
    from expectjax.algos import td3

    return td3.make(config, env)


TD3_FAMILY = Entry(
    names=("td3", "td3_single", "expectrl", "auto"),
    make=_make_td3,
    summary="td3 (twin critics) | td3_single (one critic, L2) | expectrl (one critic, expectile) | auto (AutoExpectRL)",
    keys=TD3Keys,
    validate=_validate_td3,
    default_preset="paper",  # expectjax.config: the paper's appendix table
    smoke=_td3_smoke,
)

# ------------------------------------------------------------------------------- M2TD3
@dataclasses.dataclass
class M2TD3Keys:
    # --- M2TD3 / SoftM2TD3 (expectjax/algos/m2td3.py; defaults: the reference's) ------------
    m2td3_omega_hats: int = 5  # N, the omega-hat estimates of the worst case
    m2td3_omega_lr: float = 3e-4  # Adam step size of each omega-hat
    m2td3_omega_std: float = 1.0  # omega exploration noise: sigma = this x (hi - lo) / 2
    m2td3_omega_std_decay: Optional[bool] = None  # sigma decays linearly to 0.1 of itself over half the run (None: soft_m2td3 only)
    m2td3_omega_target_noise: float = 0.2  # omega target smoothing: sigma = this x (hi - lo) / 2
    m2td3_omega_target_clip: float = 0.5  # ... clipped to +- this x (hi - lo) / 2
    m2td3_restart_distance: bool = True  # restart omega-hat_i when ||omega-hat_i - omega-hat_j||_1 <= m2td3_distance, i < j
    m2td3_distance: float = 0.1  # the L1 distance of the restart rule above (raw omega units)
    m2td3_restart_probability: bool = True  # restart omega-hat_k when p_k < m2td3_p_min
    m2td3_p_min: float = 0.05  # the probability threshold of the restart rule above
    m2td3_timeouts_terminal: bool = True  # the reference stores time-outs as terminal (no bootstrap)
    m2td3_fixed_reset: bool = True  # the reference re-seeds every training episode: one initial state per run
    m2td3_clip_actions: bool = False  # the reference does not clip exploration actions (the physics clamps them)
    m2td3_expl_noise: str = "shared"  # exploration noise: shared (one N(0, expl_noise^2) scalar per env step added to every action dimension, the reference's) | per_dim (one draw per dimension, TD3's)
    m2td3_critic_action: str = "raw"  # the action the critic sees: raw (the env's control, ctrlrange-scaled, the reference's; 0.4 x the policy's on humanoidstandup) | unit (the policy's [-1, 1] action)


M2TD3_EXPL_NOISE = ("shared", "per_dim")  # m2td3_expl_noise=
M2TD3_CRITIC_ACTION = ("raw", "unit")  # m2td3_critic_action=


def _validate_m2td3(c) -> None:
    from expectjax.envs.registry import SET_NAMES, TOY_ENVS
    from expectjax.errors import ConfigError

    _check_delay_cycles(c)
    if c.env not in tuple(SET_NAMES) + TOY_ENVS:
        raise ConfigError(f"algo={c.algo} needs an uncertainty set: env={c.env!r} has none; accepted: "
                          f"{', '.join(tuple(SET_NAMES) + TOY_ENVS)}")
    if c.dr:
        raise ConfigError(f"algo={c.algo} draws omega itself (omega-hat and its noise); dr=true applies to the TD3 and SAC families only")
    if c.batched_resets:  # the learner's omega_needs_state (algos/base.py)
        raise ConfigError(f"batched_resets=true is refused for algo={c.algo}: its reset omegas depend on the learner state "
                          "at each episode's end, so they cannot be computed ahead")
    if c.alpha is not None:
        raise ConfigError(f"alpha applies to algo=expectrl only; got algo={c.algo} alpha={c.alpha}")
    if c.m2td3_omega_hats < 2:
        raise ConfigError(f"m2td3_omega_hats must be >= 2 (a restart sets p_k to the mean of the others); got {c.m2td3_omega_hats}")
    for k in ("m2td3_omega_lr", "m2td3_distance"):
        if getattr(c, k) <= 0:
            raise ConfigError(f"{k} must be > 0; got {getattr(c, k)}")
    for k in ("m2td3_omega_std", "m2td3_omega_target_noise", "m2td3_omega_target_clip"):
        if getattr(c, k) < 0:
            raise ConfigError(f"{k} must be >= 0; got {getattr(c, k)}")
    for k, accepted in (("m2td3_expl_noise", M2TD3_EXPL_NOISE), ("m2td3_critic_action", M2TD3_CRITIC_ACTION)):
        if getattr(c, k) not in accepted:
            raise ConfigError(f"{k}={getattr(c, k)!r} is not known; accepted: {', '.join(accepted)}")
    if not 0.0 <= c.m2td3_p_min < 1.0 / c.m2td3_omega_hats:
        raise ConfigError(f"m2td3_p_min must lie in [0, 1/m2td3_omega_hats); got {c.m2td3_p_min}")


def _m2td3_preset() -> dict:
    """The reference's hyperparameters (§5 of the design notes); steps stays the caller's (the
    reference trains 2M / 4M / 5M steps on 1- / 2- / 3-parameter sets)."""
    return dict(hidden=[256, 256], batch_size=100, actor_lr=3e-4, critic_lr=3e-4, learning_starts=100_000,
                buffer_size=1_000_000, gamma=0.99, tau=0.005, policy_delay=2, expl_noise=0.1, target_noise=0.2,
                target_noise_clip=0.5, num_envs=1, train_freq=100, gradient_steps=100, init="torch")


def _make_m2td3(config, env):
    from expectjax.algos import m2td3

    return m2td3.make(config, env)


M2TD3 = Entry(
    names=("m2td3", "soft_m2td3"),
    make=_make_m2td3,
    summary="m2td3 (max-min TD3 over the set, Tanabe et al. 2022) | soft_m2td3 (its p-weighted policy loss)",
    keys=M2TD3Keys,
    validate=_validate_m2td3,
    presets={"m2td3": _m2td3_preset},
    default_preset="m2td3",
    smoke=lambda: _small_budget("hopper1"),  # M2TD3 needs an uncertainty set
)

# ------------------------------------------------------------------------------- SAC family
@dataclasses.dataclass
class SACKeys:
    # --- SAC / sac_single / expectsac (expectjax/algos/sac.py) ----------------------------
    ent_coef_init: float = 1.0  # initial entropy temperature (SB3's ent_coef='auto' starts at 1.0)
    target_entropy: Optional[float] = None  # the temperature's entropy target (None: -|A|, SB3's 'auto')
    sac_log_prob: str = "sb3"  # log pi's tanh correction: sb3 (log(1 - tanh(u)^2 + 1e-6), SB3's) | exact (2 (log 2 - u - softplus(-2u)))


def _validate_sac(c) -> None:
    from expectjax.errors import ConfigError

    if c.alpha is not None and c.algo != "expectsac":
        raise ConfigError(
            f"alpha applies to algo=expectsac (and expectrl) only (sac and sac_single use the L2 loss); "
            f"got algo={c.algo} alpha={c.alpha}"
        )
    if c.sac_log_prob not in SAC_LOG_PROB:
        raise ConfigError(f"sac_log_prob={c.sac_log_prob!r} is not known; accepted: {', '.join(SAC_LOG_PROB)}")
    if not c.ent_coef_init > 0:
        raise ConfigError(f"ent_coef_init must be > 0 (the temperature is learnt as its log); got {c.ent_coef_init}")


def _sac_preset() -> dict:
    """The SAC family's reference settings: rl-baselines3-zoo's MuJoCo entry (hyperparams/sac.yml,
    ``mujoco-defaults``: ``learning_starts: 10000``, every other key SB3's default) on SB3's SAC
    defaults (stable_baselines3/sac/sac.py, ``SAC.__init__``: learning_rate 3e-4 for actor, critics
    and temperature, buffer_size 1e6, batch_size 256, tau 0.005, gamma 0.99, train_freq 1,
    gradient_steps 1, ent_coef 'auto' starting at 1.0, target_entropy 'auto' = -dim(A); the
    MlpPolicy's net_arch [256, 256]; PyTorch's nn.Linear initialisation) and one env. SB3's own
    ``learning_starts`` default is 100; the 10k warm-up is the zoo's."""
    return dict(actor_lr=3e-4, critic_lr=3e-4, batch_size=256, buffer_size=1_000_000, learning_starts=10_000,
                tau=0.005, gamma=0.99, train_freq=1, gradient_steps=1, num_envs=1, hidden=[256, 256], init="torch")


def _make_sac(config, env):
    from expectjax.algos import sac

    return sac.make(config, env)


SAC_FAMILY = Entry(
    names=("sac", "sac_single", "expectsac"),
    make=_make_sac,
    summary="sac (twin critics) | sac_single (one critic, L2) | expectsac (one critic, expectile)",
    keys=SACKeys,
    validate=_validate_sac,
    presets={"sac": _sac_preset},
    default_preset="sac",
    smoke=lambda: _small_budget("hopper"),
)

REGISTRY: tuple[Entry, ...] = (TD3_FAMILY, M2TD3, SAC_FAMILY)
NAMES: tuple[str, ...] = tuple(n for e in REGISTRY for n in e.names)


def get(name: str) -> Entry:
    for e in REGISTRY:
        if name in e.names:
            return e
    raise KeyError(name)


def field_classes() -> tuple[type, ...]:
    """The algorithms' key dataclasses, in registry order (``Config`` inherits them)."""
    return tuple(e.keys for e in REGISTRY if e.keys is not None)


def make_learner(config, env):
    """The learner of ``config.algo`` on ``env`` (imports the algorithm's module)."""
    return get(config.algo).make(config, env)
