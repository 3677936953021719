"""The typed run configuration, its presets and the key=value override parser.

The schema is a dataclass; OmegaConf parses the ``key=value`` dotlist against it, so the
command line is derived from the dataclass (one field, one docstring-like comment, one key)
and never copied by hand. Presets are functions returning overrides, applied before the
user's own.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any, Callable, List, Optional

from expectjax import algos as algos_lib
from expectjax.choices import INITS  # initial layer weights (expectjax.networks)
from expectjax.envs.registry import TOY_ENV  # noqa: F401  (expectjax.toy.PointMass, registered like any env)
from expectjax.errors import ConfigError

ALGOS = algos_lib.NAMES
COMPUTE_DTYPES = ("float32", "bfloat16")  # the networks' compute dtype (expectjax.networks.COMPUTE_DTYPES)


@dataclass
class _Common:
    # --- what to train -------------------------------------------------------------------
    env: str = "hopper"  # a base env (ant, halfcheetah, hopper, walker2d, humanoidstandup) or a robust set (hopper3, ...)
    algo: str = "expectrl"  # td3 (twin critics) | td3_single (one critic, L2) | expectrl (one critic, expectile) | auto (AutoExpectRL) | m2td3 | soft_m2td3 | sac | sac_single | expectsac; expectjax/algos
    alpha: Optional[List[float]] = None  # expectile level(s) in (0, 1), expectrl and expectsac only (default 0.3); alpha=0.2,0.3 sweeps in one program
    seeds: int = 1  # runs per alpha; seed values are seed, seed+1, ..., seed+seeds-1
    seed: int = 0  # first seed
    steps: int = 1_000_000  # env steps per run
    dr: bool = False  # domain randomisation: omega ~ U(set) at every episode reset (robust sets only)
    preset: Optional[str] = None  # paper | smoke | m2td3 | sac: defaults applied before the other overrides (none given: the algo family's reference preset, see FAMILY_PRESETS; config.json records the one applied)
    # --- hyperparameters (defaults: the paper's appendix table; each family's preset may change them)
    num_envs: int = 1  # env slots per run; each iteration collects train_freq transitions in total
    actor_lr: float = 3e-4  # Adam step size of the actor (SAC: also of the temperature)
    critic_lr: float = 3e-3  # Adam step size of the critic(s)
    batch_size: int = 100  # transitions per gradient step, drawn uniformly from the replay
    buffer_size: int = 300_000  # replay capacity per run (FIFO)
    gamma: float = 0.99  # discount factor
    tau: float = 0.005  # polyak step: target <- (1 - tau) target + tau online
    policy_delay: int = 2  # critic steps per actor and target step (TD3 family, M2TD3)
    target_noise: float = 0.2  # std of the target policy smoothing noise, in [-1, 1] action units (TD3 family, M2TD3)
    target_noise_clip: float = 0.5  # ... clipped to +- this
    expl_noise: float = 0.1  # std of the Gaussian exploration noise added to the policy's action (TD3 family, M2TD3)
    learning_starts: int = 70_000  # uniform random actions and no updates before this many steps
    train_freq: int = 100  # transitions collected per iteration (over all env slots of a run)
    gradient_steps: int = 100  # gradient steps per iteration (update-to-data ratio 1 by default)
    hidden: List[int] = field(default_factory=lambda: [400, 300])  # hidden layer widths of actor and critic
    init: str = "flax"  # initial weights: flax (lecun-normal, zero biases) | torch (nn.Linear's U(+-1/sqrt(fan_in)), preset=paper)
    # --- update program (speed only: the same arithmetic, see docs/performance.md) -------
    update_unroll: int = 1  # unroll factor of the scan over delay cycles (and the cycle's own critic steps when > 1)
    fused_adam: bool = False  # one Adam pass over each network's parameters flattened into one vector (optax.flatten)
    flat_update: bool = False  # TD3 family: parameters, targets and Adam moments as flat vectors over an iteration's gradient steps (one Adam pass per network step, one Polyak pass over both targets; implies fused_adam's optimiser state)
    batched_resets: bool = False  # compute an iteration's env resets for all its env steps in one batched call before them (the same states; not for m2td3)
    # --- networks' arithmetic (changes the numbers, docs/performance.md#throughput-levers) ---
    compute_dtype: str = "float32"  # TD3 family: float32 | bfloat16 matmuls and activations on float32 master weights (parameters, Adam and losses stay float32)
    # --- physics ---------------------------------------------------------------------------
    solver_iterations: Optional[int] = None  # MJX solver iterations (None: the env's documented default)
    ls_iterations: Optional[int] = None  # MJX line-search iterations (None: the env's default)
    # --- shell: logging and output ------------------------------------------------------
    chunk_steps: int = 10_000  # env steps per run between host syncs (progress, metrics, checkpoints)
    out: Optional[str] = None  # output folder (default: a fresh dated folder under runs/)
    overwrite: bool = False  # allow writing into an existing output folder
    progress: bool = True  # show a progress bar
    tensorboard: bool = True  # also write TensorBoard event files
    # --- long runs: checkpoints, resume, guards -------------------------------------------
    ckpt_every: int = 100_000  # env steps per run between orbax checkpoints, at the chunk boundary reaching each multiple (0: only the final one)
    ckpt_keep: int = 2  # checkpoints kept
    resume: Optional[str] = None  # resume=FOLDER continues a killed run from its last checkpoint, with its saved config
    memory_limit_gb: Optional[float] = None  # device memory to plan for (None: what the device reports)
    # --- robust evaluation ---------------------------------------------------------------------
    eval: bool = False  # evaluate on the set's grid (and nominally) at the end: eval.json, eval.csv
    eval_every: int = 0  # also every this many env steps during training: evals.jsonl (0: never)
    eval_grid: int = 10  # grid points per dimension (10 / 100 / 1000 points for 1-D / 2-D / 3-D sets)
    eval_episodes: int = 30  # episodes per grid point
    # --- devices and processes (docs/sharding.md) -------------------------------------------
    devices: str = "all"  # devices (per process) the runs are split over: all | N; runs are padded to a multiple of the count
    coordinator: Optional[str] = None  # HOST:PORT of process 0 of a multi-process run (jax.distributed); None: one process
    num_processes: Optional[int] = None  # processes of a multi-process run (None: one process)
    process_id: Optional[int] = None  # this process's index in 0..num_processes-1; process 0 writes the files


@dataclass
class Config(*reversed(algos_lib.field_classes()), _Common):
    """The run configuration: the common keys above, then each registered algorithm's own keys
    (``expectjax.algos.REGISTRY``), in registry order."""


def _paper() -> dict[str, Any]:
    """The paper's setup: the Config defaults (its appendix table and TD3's constants) and
    PyTorch's layer initialisation, which its baseline code (SB3) uses."""
    return dict(init="torch")


_REFERENCE_PRESETS: dict[str, Callable[[], dict[str, Any]]] = {"paper": _paper}
for _entry in algos_lib.REGISTRY:
    _REFERENCE_PRESETS.update(_entry.presets)


def _smoke(algo: str) -> dict[str, Any]:
    """A run that learns something on a CPU in minutes: the algo family's reference preset with
    its smoke overrides on top (``Entry.smoke``: sizes and budgets; the family's update rules stay)."""
    entry = algos_lib.get(algo)
    return {**_REFERENCE_PRESETS[entry.default_preset](), **entry.smoke()}


# preset= name -> (algo -> overrides); every name but smoke ignores the algo
PRESETS: dict[str, Callable[[str], dict[str, Any]]] = {"paper": lambda algo: _paper(), "smoke": _smoke}
for _name, _fn in _REFERENCE_PRESETS.items():
    PRESETS.setdefault(_name, lambda algo, _fn=_fn: _fn())
# the preset applied when the command line names none: each algo family's reference settings
FAMILY_PRESETS: dict[str, str] = {n: e.default_preset for e in algos_lib.REGISTRY for n in e.names}


def default_preset(algo: str) -> str:
    """The preset ``algo`` gets when none is named (``paper`` for an unknown algo, which
    :func:`validate` then refuses)."""
    return FAMILY_PRESETS.get(algo, "paper")


def preset_overrides(preset: str, algo: str) -> dict[str, Any]:
    """The overrides ``preset`` applies for ``algo`` (before the command line's own)."""
    if preset not in PRESETS:
        raise ConfigError(f"preset={preset!r} is not known; accepted: {', '.join(PRESETS)}")
    if preset == "smoke" and algo not in FAMILY_PRESETS:
        raise ConfigError(f"algo={algo!r} is not known; accepted: {', '.join(ALGOS)}")
    return PRESETS[preset](algo)


FIELDS = tuple(f.name for f in dataclasses.fields(Config))


def _field_kinds(schema) -> tuple[set[str], set[str]]:
    """The schema's integer fields and list fields (from the dataclass annotations)."""
    hints = typing.get_type_hints(schema)
    ints, lists = set(), set()
    for f in dataclasses.fields(schema):
        t = hints.get(f.name, f.type)
        args = [a for a in typing.get_args(t) if a is not type(None)]
        base = args[0] if typing.get_origin(t) is typing.Union and len(args) == 1 else t
        if base is int:
            ints.add(f.name)
        elif typing.get_origin(base) in (list, tuple):
            lists.add(f.name)
    return ints, lists


INT_FIELDS = tuple(sorted(_field_kinds(Config)[0]))


def _normalise(arg: str, ints=INT_FIELDS, lists=("alpha", "arms", "hidden")) -> str:
    """``alpha=0.2,0.3`` is the natural way to write a sweep; OmegaConf wants ``[0.2,0.3]``;
    ``steps=1e6`` and ``steps=1_000_000`` mean an integer."""
    key, sep, value = arg.partition("=")
    if sep and key in ints:
        try:
            f = float(value)
            if f.is_integer():
                return f"{key}={int(f)}"
        except ValueError:
            pass
    if sep and key in lists and value not in ("null", "") and not value.startswith("["):
        return f"{key}=[{value}]"
    return arg


def check_dotlist(args, fields, error=ConfigError, example="env=hopper3 alpha=0.3", accepted_note="") -> list[str]:
    """The non-blank ``key=value`` strings of ``args``; raises ``error`` naming a malformed one or
    an unknown key."""
    args = [a for a in args if a.strip()]
    for a in args:
        if "=" not in a or a.startswith("="):
            raise error(f"malformed override {a!r}: write key=value, e.g. {example}")
        key = a.split("=", 1)[0]
        if key not in fields:
            raise error(f"unknown key {key!r}; accepted keys: {', '.join(fields)}{accepted_note}")
    return args


def parse_dotlist(args, schema, *, error=ConfigError, example="env=hopper3 alpha=0.3", base=(),
                  accepted_note=""):
    """The one ``key=value`` parser of every command line and script: an instance of the
    dataclass ``schema`` from ``args`` (after the ``base`` dotlist, e.g. a preset's), typed and
    checked by OmegaConf. Lists may be written ``a,b``; integers ``1e6`` or ``1_000_000``. A
    malformed argument, an unknown key or a bad value raises ``error`` in one line naming it."""
    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    fields = tuple(f.name for f in dataclasses.fields(schema))
    args = check_dotlist(args, fields, error, example, accepted_note)
    ints, lists = _field_kinds(schema)
    try:
        cfg = OmegaConf.structured(schema)
        if base:
            cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist(list(base)))
        cfg = OmegaConf.merge(cfg, OmegaConf.from_dotlist([_normalise(a, ints, lists) for a in args]))
    except OmegaConfBaseException as e:
        key = getattr(e, "full_key", None) or "?"
        raise error(f"bad value for {key!r}: {_first_line(e)}") from None
    return OmegaConf.to_object(cfg)


def parse(args: list[str] | tuple[str, ...] = ()) -> Config:
    """Builds a validated Config from ``key=value`` strings (preset first, then the rest).

    The preset is the one named by ``preset=``, else the algo family's reference preset
    (:data:`FAMILY_PRESETS`: the TD3 family ``paper``, M2TD3 ``m2td3``, the SAC family ``sac``);
    ``preset=smoke`` is the family's reference preset with its smoke overrides on top. The
    Config's ``preset`` field holds the name applied.

    Pure: no JAX backend starts and MJX is not imported; the device count (``devices=N``) is
    checked when the run starts (:func:`expectjax.sharding.check_device_count`)."""
    args = check_dotlist(args, FIELDS, ConfigError, "env=hopper3 alpha=0.3")
    algo, preset = Config.algo, None
    for a in args:
        key, _, value = a.partition("=")
        if key == "algo":
            algo = value
        elif key == "preset":
            preset = value
    if preset in (None, "null", ""):  # none named: the algo family's reference preset
        preset = default_preset(algo)
    preset_args = [f"{k}={_dump(v)}" for k, v in preset_overrides(preset, algo).items()] + [f"preset={preset}"]
    config: Config = parse_dotlist([a for a in args if not a.startswith("preset=")], Config, base=preset_args)
    validate(config)
    return config


# Keys added after run folders were written without them, and the value that reproduces what
# those runs did (a resumed or evaluated old folder keeps its arithmetic; a new run's default is
# the reference's form)
SAVED_BEFORE_KEY: dict[str, Any] = {"m2td3_expl_noise": "per_dim", "m2td3_critic_action": "unit", "sac_log_prob": "exact"}


def from_dict(d: dict[str, Any]) -> Config:
    """A Config from a saved dict (e.g. the output folder's config.json), validated. A key the
    dict lacks takes its default, except the keys of :data:`SAVED_BEFORE_KEY`, which take the
    value the engine used before the key existed."""
    unknown = set(d) - set(FIELDS)
    if unknown:
        raise ConfigError(f"unknown keys {sorted(unknown)}; accepted keys: {', '.join(FIELDS)}")
    algo = d.get("algo", Config.algo)
    entry = algos_lib.get(algo) if algo in ALGOS else None
    own = {f.name for f in dataclasses.fields(entry.keys)} if entry is not None and entry.keys is not None else set()
    config = Config(**{**{k: v for k, v in SAVED_BEFORE_KEY.items() if k in own}, **d})
    if config.preset is None:  # a hand-written dict without it: name the family's (no overrides are applied here)
        config.preset = default_preset(config.algo)
    validate(config)
    return config


def make(**overrides: Any) -> Config:
    """Programmatic twin of :func:`parse`: ``make(preset="smoke", env="hopper3")``."""
    return parse([f"{k}={_dump(v)}" for k, v in overrides.items()])


def _dump(v: Any) -> str:
    if isinstance(v, (list, tuple)):
        return "[" + ",".join(str(x) for x in v) + "]"
    if v is None:
        return "null"
    return str(v)


def _first_line(e: Exception) -> str:
    return str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__


def validate(c: Config) -> None:
    """Raises ConfigError naming the key and what it accepts."""
    from expectjax.envs import registry

    names = registry.NAMES
    if c.env not in names:
        raise ConfigError(f"env={c.env!r} is not known; accepted: {', '.join(names)}")
    if c.algo not in ALGOS:
        raise ConfigError(f"algo={c.algo!r} is not known; accepted: {', '.join(ALGOS)}")
    if c.alpha is not None and not c.alpha:
        raise ConfigError("alpha must list at least one value in (0, 1), e.g. alpha=0.3 or alpha=0.2,0.3")
    for a in list(c.alpha or []):
        if not isinstance(a, (int, float)) or not 0.0 < float(a) < 1.0:
            raise ConfigError(f"alpha/arms values must lie in the open interval (0, 1); got {a!r}")
    if c.seeds < 1:
        raise ConfigError(f"seeds must be >= 1; got {c.seeds}")
    positive = ("steps", "num_envs", "batch_size", "buffer_size", "policy_delay", "train_freq", "gradient_steps", "chunk_steps",
                "update_unroll")
    for k in positive:
        if getattr(c, k) < 1:
            raise ConfigError(f"{k} must be >= 1; got {getattr(c, k)}")
    if c.learning_starts < 0:
        raise ConfigError(f"learning_starts must be >= 0; got {c.learning_starts}")
    if c.train_freq % c.num_envs:
        raise ConfigError(f"train_freq ({c.train_freq}) must be a multiple of num_envs ({c.num_envs})")
    if not 0.0 < c.gamma <= 1.0:
        raise ConfigError(f"gamma must lie in (0, 1]; got {c.gamma}")
    if not 0.0 < c.tau <= 1.0:
        raise ConfigError(f"tau must lie in (0, 1]; got {c.tau}")
    if c.init not in INITS:
        raise ConfigError(f"init={c.init!r} is not known; accepted: {', '.join(INITS)}")
    if not c.hidden or any(h < 1 for h in c.hidden):
        raise ConfigError(f"hidden must list positive layer widths, e.g. hidden=400,300; got {c.hidden}")
    if c.dr and c.env in registry.ENV_NAMES:  # the toy has a set of its own
        raise ConfigError(
            f"dr=true needs a robust set (e.g. env={c.env}1..3): env={c.env!r} has no uncertainty set; "
            f"accepted: {', '.join(registry.SET_NAMES)}"
        )
    for k in ("ckpt_every", "eval_every"):
        if getattr(c, k) < 0:
            raise ConfigError(f"{k} must be >= 0 (0 disables); got {getattr(c, k)}")
    if c.ckpt_keep < 1:
        raise ConfigError(f"ckpt_keep must be >= 1; got {c.ckpt_keep}")
    if c.eval_grid < 2 or c.eval_episodes < 1:
        raise ConfigError(f"eval_grid must be >= 2 and eval_episodes >= 1; got {c.eval_grid}, {c.eval_episodes}")
    if c.memory_limit_gb is not None and c.memory_limit_gb <= 0:
        raise ConfigError(f"memory_limit_gb must be > 0; got {c.memory_limit_gb}")
    if c.chunk_steps % c.train_freq:
        raise ConfigError(f"chunk_steps ({c.chunk_steps}) must be a multiple of train_freq ({c.train_freq})")
    if c.compute_dtype not in COMPUTE_DTYPES:
        raise ConfigError(f"compute_dtype={c.compute_dtype!r} is not known; accepted: {', '.join(COMPUTE_DTYPES)}")
    if c.compute_dtype != "float32" and c.algo not in algos_lib.TD3_FAMILY.names:
        raise ConfigError(f"compute_dtype={c.compute_dtype} applies to the TD3 family ({', '.join(algos_lib.TD3_FAMILY.names)}); "
                          f"got algo={c.algo}")
    if c.flat_update and c.algo not in algos_lib.TD3_FAMILY.names:
        raise ConfigError(f"flat_update=true applies to the TD3 family ({', '.join(algos_lib.TD3_FAMILY.names)}); got algo={c.algo}")
    _refuse_other_families_keys(c)
    algos_lib.get(c.algo).validate(c)  # the algorithm's own keys (expectjax/algos)
    _validate_devices(c)


def _refuse_other_families_keys(c: Config) -> None:
    """A key only another algorithm family reads, set away from its default, would be ignored
    without a word (``algo=sac eta=0.5``): refused, naming the family that reads it."""
    own = algos_lib.get(c.algo)
    own_keys = {f.name for f in dataclasses.fields(own.keys)} if own.keys is not None else set()
    for entry in algos_lib.REGISTRY:
        if entry is own or entry.keys is None:
            continue
        for k in algos_lib.changed_keys(entry.keys, c):
            if k not in own_keys:
                raise ConfigError(f"{k} applies to algo={'|'.join(entry.names)} only; got algo={c.algo} "
                                  f"{k}={_dump(getattr(c, k))}")


# --- devices and processes (docs/sharding.md) ---------------------------------------------------
def multi_process(c: Config) -> bool:
    """Whether the config asks for a jax.distributed run (any of its three keys given)."""
    return any(x is not None for x in (c.coordinator, c.num_processes, c.process_id))


def _validate_devices(c: Config) -> None:
    d = str(c.devices).strip().lower()
    if d != "all" and not (d.isdigit() and int(d) >= 1):
        raise ConfigError(f"devices must be 'all' or a positive integer (devices per process); got {c.devices!r}")
    if not multi_process(c):
        return
    if c.num_processes is None or c.num_processes < 1:
        raise ConfigError(f"num_processes must be a positive integer with coordinator/process_id; got {c.num_processes!r}")
    if c.process_id is None or not 0 <= c.process_id < c.num_processes:
        raise ConfigError(f"process_id must lie in 0..num_processes-1 = 0..{c.num_processes - 1}; got {c.process_id!r}")
    if c.num_processes > 1:
        host, _, port = str(c.coordinator or "").rpartition(":")
        if not host or not port.isdigit():
            raise ConfigError(f"coordinator must be HOST:PORT of process 0 (e.g. 10.0.0.1:12345); got {c.coordinator!r}")
        if not c.out and not c.resume:
            raise ConfigError("a multi-process run needs out=FOLDER, the same folder (on a shared file system) for every process")


# --- --help: one line per key, grouped by family (expectjax.run) --------------------------------
def enumerated_keys() -> dict[str, tuple[str, ...]]:
    """The keys that take one of a fixed set of values, and those values."""
    from expectjax.envs import registry

    return {"env": tuple(registry.NAMES), "algo": ALGOS, "preset": tuple(PRESETS), "init": INITS,
            "compute_dtype": COMPUTE_DTYPES, "bandit": algos_lib.BANDIT_RULES,
            "m2td3_expl_noise": algos_lib.M2TD3_EXPL_NOISE, "m2td3_critic_action": algos_lib.M2TD3_CRITIC_ACTION,
            "sac_log_prob": algos_lib.SAC_LOG_PROB}


def _key_comments(cls: type) -> list[tuple[Optional[str], str, str]]:
    """(section heading or None, key, its comment) for the fields of ``cls``, in order, from its
    source: each field's trailing comment and the ``# --- heading ---`` lines above fields."""
    import inspect
    import re

    out, heading = [], None
    for line in inspect.getsource(cls).splitlines():
        m = re.match(r"\s+# -+ (.*?) -*$", line)
        if m:
            heading = m.group(1).strip()
            continue
        m = re.match(r"\s+(\w+): [^=]+?=.*?(?:  # (.*))?$", line)
        if m and m.group(1) in FIELDS:
            out.append((heading, m.group(1), (m.group(2) or "").strip()))
            heading = None
    return out


def describe_keys() -> str:
    """Every key on one line: its default, what it does (the Config's own comment), the accepted
    values of enumerated keys; grouped by family (the keys every algo reads first), with the
    values each family's reference preset gives where they differ from the default."""
    enums = enumerated_keys()
    families = [(e, {k: v for k, v in _REFERENCE_PRESETS[e.default_preset]().items()}) for e in algos_lib.REGISTRY]
    defaults = {f.name: (f.default if f.default is not dataclasses.MISSING else f.default_factory())  # type: ignore[misc]
                for f in dataclasses.fields(Config)}

    def show(v):
        return str(v).lower() if isinstance(v, bool) else _dump(v)

    def line(key, comment):
        value = {**defaults, **families[0][1]}[key]  # the default algo's family (TD3: preset=paper)
        text = f"  {key}={show(value)}"
        others = [f"{e.default_preset}: {show(o[key])}" for e, o in families[1:] if key in o and o[key] != value]
        if others:
            text += f" ({', '.join(others)})"
        text += f"  {comment}" if comment else ""
        if key in enums and key != "preset":
            text += f" [accepted: {', '.join(enums[key])}]"
        return text

    out = [f"Keys (default with the TD3 family's preset {families[0][0].default_preset}; in brackets the other "
           "families' reference presets where they differ). With no preset= named, each algo family gets its own: "
           + "; ".join(f"{'|'.join(e.names)} -> preset={e.default_preset}" for e, _ in families) + "."]
    out.append("\nCommon keys (every algo):")
    for heading, key, comment in _key_comments(_Common):
        if heading:
            out.append(f" {heading}:")
        out.append(line(key, comment))
    for e, _ in families:
        if e.keys is None:
            continue
        out.append(f"\n{'|'.join(e.names)} only (expectjax/algos; default preset={e.default_preset}):")
        for heading, key, comment in _key_comments(e.keys):
            out.append(line(key, comment))
    return "\n".join(out)


DEFAULT_ALPHA = 0.3


def run_alphas(c: Config) -> tuple[Optional[float], ...]:
    """The alpha of each run group: the sweep for expectrl and expectsac, (None,) for the other algos."""
    if c.algo in ("expectrl", "expectsac"):
        return tuple(float(a) for a in (c.alpha or [DEFAULT_ALPHA]))
    return (None,)
