"""The algorithm registry: ``algo=NAME`` -> everything the engine knows of its family.

A family's :class:`Entry` is the one place for its facts: the ``algo=`` names it serves, the
module that builds its learner, its own config keys (a dataclass whose fields document
themselves, :func:`expectjax.keys.key`), its presets (the reference one its names get when the
command line names none, and ``preset=smoke``'s overrides), the hyperparameter it sweeps over
runs (:class:`Sweep`: ``alpha`` for the expectile learners; none for the others), the common
implementation options it implements (``compute_dtype``, ``flat_update``), the env
capabilities it needs (``expectjax.envs.records``: M2TD3 needs an uncertainty set) and its
option checks. ``expectjax.config``, the shell (``expectjax.run``), the evaluation and the
training loop ask the entry; none of them tests a family's name.

This module is import-light (no JAX): ``expectjax.config`` reads it to build the ``Config``
dataclass and validate a command line. An algorithm is one module under ``expectjax/algos/``
exposing ``make(config, env) -> Learner`` (see :mod:`expectjax.algos.base` for what a learner
provides) plus one :class:`Entry`: in :data:`REGISTRY` for the engine's own, or given to
:func:`register` at run time (a plug-in; ``tests/test_extend.py``). The entry's ``make``
imports that module inside the function (so the import happens when a learner is built, not
when a config is parsed). docs/design.md walks through an example.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, List, Mapping, Optional

from expectjax.choices import BANDIT_RULES, SAC_LOG_PROB  # noqa: F401  (also expectjax.algos.BANDIT_RULES, ...)
from expectjax.envs.records import UNCERTAINTY_SET
from expectjax.keys import key

__all__ = ["Entry", "Sweep", "REGISTRY", "NAMES", "get", "field_classes", "make_learner", "register", "unregister",
           "on_change", "describe_names", "sweep_values", "hyperparams", "head_alphas", "critic_label", "critic_column", "AutoKeys", "M2TD3Keys", "SACKeys"]


def _no_check(c: Any) -> None:
    return None


def _one_head(c: Any) -> None:
    return None


@dataclasses.dataclass(frozen=True)
class Sweep:
    """The hyperparameter a family sweeps over runs: one group of ``seeds`` runs per value, all in
    one program (``alpha=0.2,0.3``)."""

    key: str  # the common Config key listing the values ("alpha")
    default: float  # the one value when the key is None
    names: tuple[str, ...]  # the family's algo= names that read it; its other names refuse the key
    note: str = ""  # added to that refusal (why the others do not read it)

    def values(self, c) -> tuple[float, ...]:
        """The values of config ``c``'s runs, in program order."""
        return tuple(float(a) for a in (getattr(c, self.key) or [self.default]))


@dataclasses.dataclass(frozen=True)
class Entry:
    """One registered algorithm family (one or more ``algo=`` names served by one module)."""

    names: tuple[str, ...]  # the algo= values
    make: Callable[[Any, Any], Any]  # (config, env) -> Learner: the algorithm module's make, imported when called
    summary: str  # algo='s --help line for it: each name, a description in brackets where it has one ("td3 (twin critics) | ..."); "": its names
    title: str = ""  # how messages name the family ("the TD3 family"; default: its names)
    keys: Optional[type] = None  # a dataclass of the config keys only this family reads (fields made by expectjax.keys.key)
    validate: Callable[[Any], None] = _no_check  # (Config) -> None; the family's own checks, raising ConfigError naming the key
    presets: Mapping[str, Callable[[], dict]] = dataclasses.field(default_factory=dict)  # preset= name -> overrides
    default_preset: str = "paper"  # the preset applied when the command line names none: the family's reference settings
    smoke: Callable[[], dict] = dict  # preset=smoke: overrides applied on top of default_preset (sizes and budgets)
    sweep: Optional[Sweep] = None  # the hyperparameter swept over runs (None: one run group, no swept key)
    options: frozenset = frozenset()  # the common option keys (expectjax.keys.key(option=True)) it implements
    needs: frozenset = frozenset()  # env capabilities it needs (expectjax.envs.records.capabilities)
    head_alphas: Callable[[Any], Optional[tuple]] = _one_head  # (Config) -> each policy head's alpha, for a policy of bandit-chosen heads; None: one head
    critic_labels: Mapping[str, str] = dataclasses.field(default_factory=dict)  # algo= name -> which critic the evaluation's value diagnostic reads
    critic_columns: Mapping[str, str] = dataclasses.field(default_factory=dict)  # algo= name -> the same in a word or two, for a table's column (default "the one")

    def __post_init__(self):
        if not self.title:
            object.__setattr__(self, "title", "|".join(self.names))

    def sweeps(self, algo: str) -> bool:
        """Whether ``algo`` (one of this family's names) reads the sweep key."""
        return self.sweep is not None and algo in self.sweep.names


def changed_keys(keys: type, c) -> list[str]:
    """The fields of the key dataclass ``keys`` whose value in config ``c`` is not the default."""
    out = []
    for f in dataclasses.fields(keys):
        default = f.default_factory() if f.default is dataclasses.MISSING else f.default
        if getattr(c, f.name) != default:
            out.append(f.name)
    return out


# ------------------------------------------------------------------------------- TD3 family
TD3_NAMES = ("td3", "td3_single", "expectrl", "auto")


@dataclasses.dataclass
class AutoKeys:
    """The TD3 family's own keys: AutoExpectRL's heads and bandit (``algo=auto`` only)."""

    arms: List[float] = key(doc="alpha of each head", factory=lambda: [0.2, 0.3, 0.4, 0.5], only=("auto",))
    eta: float = key(0.2, "bandit step size", only=("auto",))
    bandit: str = key("paper", "the bandit's rule: paper (the paper's) | top (TOP's standardised feedback; opt-in, not the paper's)",
                      accepted=BANDIT_RULES, only=("auto",))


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
    if not c.arms:
        raise ConfigError("arms must list at least one alpha in (0, 1), e.g. arms=0.2,0.3,0.4,0.5")
    for a in list(c.arms):
        if not isinstance(a, (int, float)) or not 0.0 < float(a) < 1.0:
            raise ConfigError(f"alpha/arms values must lie in the open interval (0, 1); got {a!r}")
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


DEFAULT_ALPHA = 0.3  # the expectile level of expectrl and expectsac when alpha= is not given


TD3_FAMILY = Entry(
    names=TD3_NAMES,
    make=_make_td3,
    summary="td3 (twin critics) | td3_single (one critic, L2) | expectrl (one critic, expectile) | auto (AutoExpectRL)",
    title="the TD3 family",
    keys=AutoKeys,
    validate=_validate_td3,
    default_preset="paper",  # expectjax.config: the paper's appendix table
    smoke=_td3_smoke,
    sweep=Sweep("alpha", DEFAULT_ALPHA, ("expectrl",), " (td3 and td3_single use the L2 loss; auto uses arms=)"),
    options=frozenset({"compute_dtype", "flat_update"}),
    head_alphas=lambda c: tuple(float(a) for a in c.arms) if c.algo == "auto" else None,
    critic_labels={
        "td3": "Q1 (critic 0, the one the actor maximises); q_min: the minimum of the twin critics",
        "auto": "the critic head of the evaluated head: eval.json's `head` (under auto_eval=best_return the "
                "best-scoring one, which may differ from the bandit's `bandit_head`); evals.jsonl: the most "
                "probable arm's head"},
    critic_columns={"td3": "Q1", "auto": "reported head"},
)

# ------------------------------------------------------------------------------- M2TD3
M2TD3_EXPL_NOISE = ("shared", "per_dim")  # m2td3_expl_noise=
M2TD3_CRITIC_ACTION = ("raw", "unit")  # m2td3_critic_action=


@dataclasses.dataclass
class M2TD3Keys:
    """M2TD3 / SoftM2TD3's own keys (expectjax/algos/m2td3.py; defaults: the reference's)."""

    m2td3_omega_hats: int = key(5, "N, the omega-hat estimates of the worst case")
    m2td3_omega_lr: float = key(3e-4, "Adam step size of each omega-hat")
    m2td3_omega_std: float = key(1.0, "omega exploration noise: sigma = this x (hi - lo) / 2")
    m2td3_omega_std_decay: Optional[bool] = key(None, "sigma decays linearly to 0.1 of itself over half the run (None: soft_m2td3 only)")
    m2td3_omega_target_noise: float = key(0.2, "omega target smoothing: sigma = this x (hi - lo) / 2")
    m2td3_omega_target_clip: float = key(0.5, "... clipped to +- this x (hi - lo) / 2")
    m2td3_restart_distance: bool = key(True, "restart omega-hat_i when ||omega-hat_i - omega-hat_j||_1 <= m2td3_distance, i < j")
    m2td3_distance: float = key(0.1, "the L1 distance of the restart rule above (raw omega units)")
    m2td3_restart_probability: bool = key(True, "restart omega-hat_k when p_k < m2td3_p_min")
    m2td3_p_min: float = key(0.05, "the probability threshold of the restart rule above")
    m2td3_timeouts_terminal: bool = key(True, "the reference stores time-outs as terminal (no bootstrap)")
    m2td3_fixed_reset: bool = key(True, "the reference re-seeds every training episode: one initial state per run")
    m2td3_clip_actions: bool = key(False, "the reference does not clip exploration actions (the physics clamps them)")
    m2td3_expl_noise: str = key("shared", "exploration noise: shared (one N(0, expl_noise^2) scalar per env step added to every action dimension, the reference's) | per_dim (one draw per dimension, TD3's)", accepted=M2TD3_EXPL_NOISE, before="per_dim")
    m2td3_critic_action: str = key("raw", "the action the critic sees: raw (the env's control, ctrlrange-scaled, the reference's; 0.4 x the policy's on humanoidstandup) | unit (the policy's [-1, 1] action)", accepted=M2TD3_CRITIC_ACTION, before="unit")


def _validate_m2td3(c) -> None:
    from expectjax.errors import ConfigError

    _check_delay_cycles(c)
    if c.dr:
        raise ConfigError(f"algo={c.algo} draws omega itself (omega-hat and its noise); dr=true applies to the TD3 and SAC families only")
    if c.batched_resets:  # the learner's omega_needs_state (algos/base.py)
        raise ConfigError(f"batched_resets=true is refused for algo={c.algo}: its reset omegas depend on the learner state "
                          "at each episode's end, so they cannot be computed ahead")
    if c.m2td3_omega_hats < 2:
        raise ConfigError(f"m2td3_omega_hats must be >= 2 (a restart sets p_k to the mean of the others); got {c.m2td3_omega_hats}")
    for k in ("m2td3_omega_lr", "m2td3_distance"):
        if getattr(c, k) <= 0:
            raise ConfigError(f"{k} must be > 0; got {getattr(c, k)}")
    for k in ("m2td3_omega_std", "m2td3_omega_target_noise", "m2td3_omega_target_clip"):
        if getattr(c, k) < 0:
            raise ConfigError(f"{k} must be >= 0; got {getattr(c, k)}")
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
    summary="m2td3 | soft_m2td3",  # max-min TD3 over the set (Tanabe et al. 2022) | its p-weighted policy loss
    keys=M2TD3Keys,
    title="M2TD3",
    validate=_validate_m2td3,
    presets={"m2td3": _m2td3_preset},
    default_preset="m2td3",
    smoke=lambda: _small_budget("hopper1"),  # M2TD3 needs an uncertainty set
    needs=frozenset({UNCERTAINTY_SET}),  # the omega-hats live in the set's box
)

# ------------------------------------------------------------------------------- SAC family
@dataclasses.dataclass
class SACKeys:
    """SAC / sac_single / expectsac's own keys (expectjax/algos/sac.py)."""

    ent_coef_init: float = key(1.0, "initial entropy temperature (SB3's ent_coef='auto' starts at 1.0)")
    target_entropy: Optional[float] = key(None, "the temperature's entropy target (None: -|A|, SB3's 'auto')")
    sac_log_prob: str = key("sb3", "log pi's tanh correction: sb3 (log(1 - tanh(u)^2 + 1e-6), SB3's) | exact (2 (log 2 - u - softplus(-2u)))", accepted=SAC_LOG_PROB, before="exact")


def _validate_sac(c) -> None:
    from expectjax.errors import ConfigError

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
    summary="sac | sac_single | expectsac",  # twin critics | one critic, L2 | one critic, expectile
    keys=SACKeys,
    title="the SAC family",
    validate=_validate_sac,
    presets={"sac": _sac_preset},
    default_preset="sac",
    smoke=lambda: _small_budget("hopper"),
    sweep=Sweep("alpha", DEFAULT_ALPHA, ("expectsac",), " (sac and sac_single use the L2 loss; expectrl sweeps it too)"),
    critic_labels={"sac": "Q1 (critic 0) of the twin soft critics; q_min: their minimum, which the actor and the target "
                          "use (a soft Q also counts the future steps' entropy bonus)"},
    critic_columns={"sac": "Q1"},
)

REGISTRY: tuple[Entry, ...] = (TD3_FAMILY, M2TD3, SAC_FAMILY)  # the engine's own families; register() adds more
NAMES: tuple[str, ...] = tuple(n for e in REGISTRY for n in e.names)
_LISTENERS: list[Callable[[], None]] = []


def get(name: str) -> Entry:
    for e in REGISTRY:
        if name in e.names:
            return e
    raise KeyError(name)


def field_classes() -> tuple[type, ...]:
    """The families' key dataclasses, in registry order (``Config`` inherits them)."""
    return tuple(e.keys for e in REGISTRY if e.keys is not None)


def on_change(fn: Callable[[], None]) -> None:
    """``fn()`` runs after every :func:`register` / :func:`unregister` (``expectjax.config``
    rebuilds ``Config`` from the new key classes; this module imports nothing above it)."""
    _LISTENERS.append(fn)


def _set(registry: tuple[Entry, ...]) -> None:
    global REGISTRY, NAMES
    REGISTRY, NAMES = registry, tuple(n for e in registry for n in e.names)
    for fn in _LISTENERS:
        fn()


def register(entry: Entry) -> Entry:
    """Adds a family at run time (a plug-in): its names must be new, and so must its keys'
    names (they join ``Config``, which is rebuilt). Returns the entry."""
    taken = [n for n in entry.names if n in NAMES]
    if taken:
        raise ValueError(f"algo names {taken} are registered already")
    if entry.keys is not None:
        known = {f.name for e in REGISTRY if e.keys is not None for f in dataclasses.fields(e.keys)}
        clash = sorted(known & {f.name for f in dataclasses.fields(entry.keys)})
        if clash:
            raise ValueError(f"keys {clash} belong to another family already")
    _set(REGISTRY + (entry,))
    return entry


def unregister(name: str) -> None:
    """Removes the family serving ``algo=name`` (the inverse of :func:`register`)."""
    entry = get(name)
    _set(tuple(e for e in REGISTRY if e is not entry))


def describe_names() -> str:
    """``algo=``'s line in ``--help``: every registered family's summary, in registry order."""
    return " | ".join(e.summary or " | ".join(e.names) for e in REGISTRY)


def make_learner(config, env):
    """The learner of ``config.algo`` on ``env`` (imports the algorithm's module)."""
    return get(config.algo).make(config, env)


def sweep_values(c) -> tuple[Optional[float], ...]:
    """The swept value of each run group of config ``c`` (the family's :class:`Sweep`), or
    ``(None,)``: one group, no swept hyperparameter."""
    e = get(c.algo)
    return e.sweep.values(c) if e.sweeps(c.algo) else (None,)


def hyperparams(c, values) -> dict:
    """The per-run hyperparameter pytree of config ``c``'s learner (``Learner.init``'s second
    argument, stacked over runs): ``{sweep.key: float32 (R,)}`` from each run's swept value, or
    ``{}`` for an algo without a sweep (``values`` are then None and carry nothing)."""
    import numpy as np

    e = get(c.algo)
    if not e.sweeps(c.algo):
        return {}
    return {e.sweep.key: np.asarray(list(values), np.float32)}


def head_alphas(c) -> Optional[tuple]:
    """Each policy head's alpha where ``c.algo``'s policy has heads chosen by a bandit (the
    evaluation may play each); None for a one-head policy."""
    return get(c.algo).head_alphas(c)


def critic_label(algo: str) -> str:
    """Which critic the evaluation's value diagnostic reads, for ``algo`` (eval.json's
    ``value_bias.critic``)."""
    try:
        return get(algo).critic_labels.get(algo, "the one critic")
    except KeyError:
        return "the one critic"


def critic_column(algo: str) -> str:
    """:func:`critic_label` in a word or two, for a table's column (the campaign report's
    value-bias table): ``Entry.critic_columns``, else "the one"."""
    try:
        return get(algo).critic_columns.get(algo, "the one")
    except KeyError:
        return "the one"
