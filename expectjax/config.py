"""The typed run configuration, its presets and the key=value override parser.

The schema is a dataclass; OmegaConf parses the ``key=value`` dotlist against it, so the
command line is derived from the dataclass (one field, one key, its documentation in the
field's metadata: :func:`expectjax.keys.key`) and never copied by hand. ``Config`` is the
common keys (:class:`_Common`) plus each registered family's own key dataclass
(``expectjax.algos``), rebuilt when a family is registered at run time. Presets are functions
returning overrides, applied before the user's own. Validation checks the common keys, refuses
a key that the chosen algo does not read (asking its registry entry) and the env capabilities
it needs (asking the env's record), then runs the family's own checks.
"""

from __future__ import annotations

import dataclasses
import typing
from dataclasses import dataclass, field
from typing import Any, Callable, List, Optional

from expectjax import algos as algos_lib
from expectjax import keys as keys_lib
from expectjax.choices import INITS  # initial layer weights (expectjax.networks)
from expectjax.envs import registry as env_registry
from expectjax.errors import ConfigError
from expectjax.keys import key

COMPUTE_DTYPES = ("float32", "bfloat16")  # the networks' compute dtype (expectjax.networks.COMPUTE_DTYPES)


@dataclass
class _Common:
    env: str = key("hopper", "a base env (ant, halfcheetah, hopper, walker2d, humanoidstandup) or a robust set (hopper3, ...)", accepted=lambda: env_registry.NAMES, section="what to train")
    algo: str = key("expectrl", lambda: algos_lib.describe_names() + "; expectjax/algos", accepted=lambda: algos_lib.NAMES)
    alpha: Optional[List[float]] = key(None, "expectile level(s) in (0, 1), expectrl and expectsac only (default 0.3); alpha=0.2,0.3 sweeps in one program")
    seeds: int = key(1, "runs per alpha; seed values are seed, seed+1, ..., seed+seeds-1")
    seed: int = key(0, "first seed")
    steps: int = key(1_000_000, "env steps per run")
    dr: bool = key(False, "domain randomisation: omega ~ U(set) at every episode reset (robust sets only)")
    preset: Optional[str] = key(None, "paper | smoke | m2td3 | sac: defaults applied before the other overrides (none given: the algo family's reference preset, see FAMILY_PRESETS; config.json records the one applied)", accepted=lambda: tuple(PRESETS))
    num_envs: int = key(1, "env slots per run; each iteration collects train_freq transitions in total",
                        section="hyperparameters (defaults: the paper's appendix table; each family's preset may change them)")
    actor_lr: float = key(3e-4, "Adam step size of the actor (SAC: also of the temperature)")
    critic_lr: float = key(3e-3, "Adam step size of the critic(s)")
    batch_size: int = key(100, "transitions per gradient step, drawn uniformly from the replay")
    buffer_size: int = key(300_000, "replay capacity per run (FIFO)")
    gamma: float = key(0.99, "discount factor")
    tau: float = key(0.005, "polyak step: target <- (1 - tau) target + tau online")
    policy_delay: int = key(2, "critic steps per actor and target step (TD3 family, M2TD3)")
    target_noise: float = key(0.2, "std of the target policy smoothing noise, in [-1, 1] action units (TD3 family, M2TD3)")
    target_noise_clip: float = key(0.5, "... clipped to +- this")
    expl_noise: float = key(0.1, "std of the Gaussian exploration noise added to the policy's action (TD3 family, M2TD3)")
    learning_starts: int = key(70_000, "uniform random actions and no updates before this many steps")
    train_freq: int = key(100, "transitions collected per iteration (over all env slots of a run)")
    gradient_steps: int = key(100, "gradient steps per iteration (update-to-data ratio 1 by default)")
    hidden: List[int] = key(doc="hidden layer widths of actor and critic", factory=lambda: [400, 300])
    init: str = key("flax", "initial weights: flax (lecun-normal, zero biases) | torch (nn.Linear's U(+-1/sqrt(fan_in)), preset=paper)", accepted=INITS)
    update_unroll: Optional[int] = key(None, "unroll factor of the scan over delay cycles (and the cycle's own critic steps when > 1); null (the default): 5 for the TD3 family on a GPU (its fastest exact row), else 1", section="update program (speed only: the same arithmetic, see docs/performance.md)")
    fused_adam: bool = key(False, "one Adam pass over each network's parameters flattened into one vector (optax.flatten)")
    flat_update: bool = key(False, "TD3 family: parameters, targets and Adam moments as flat vectors over an iteration's gradient steps (one Adam pass per network step, one Polyak pass over both targets; implies fused_adam's optimiser state)", option=True)
    batched_resets: bool = key(False, "compute an iteration's env resets for all its env steps in one batched call before them (the same states; not for m2td3)")
    compute_dtype: str = key("float32", "TD3 family: float32 | bfloat16 matmuls and activations on float32 master weights (parameters, Adam and losses stay float32)", accepted=COMPUTE_DTYPES, option=True, section="networks' arithmetic (changes the numbers, docs/performance.md#throughput-levers)")
    solver_iterations: Optional[int] = key(None, "MJX solver iterations (None: the env's documented default)", section="physics")
    ls_iterations: Optional[int] = key(None, "MJX line-search iterations (None: the env's default)")
    chunk_steps: int = key(10_000, "env steps per run between host syncs (progress, metrics, checkpoints)", section="shell: logging and output")
    out: Optional[str] = key(None, "output folder (default: a fresh dated folder under runs/)")
    overwrite: bool = key(False, "allow writing into an existing output folder")
    progress: bool = key(True, "show a progress bar")
    tensorboard: bool = key(True, "also write TensorBoard event files")
    ckpt_every: int = key(100_000, "env steps per run between orbax checkpoints, at the chunk boundary reaching each multiple (0: only the final one)", section="long runs: checkpoints, resume, guards")
    ckpt_keep: int = key(2, "checkpoints kept")
    resume: Optional[str] = key(None, "resume=FOLDER continues a killed run from its last checkpoint, with its saved config")
    memory_limit_gb: Optional[float] = key(None, "device memory to plan for (None: what the device reports)")
    eval: bool = key(False, "evaluate on the set's grid (and nominally) at the end: eval.json, eval.csv", section="robust evaluation")
    eval_every: int = key(0, "also every this many env steps during training: evals.jsonl (0: never)")
    eval_grid: int = key(10, "grid points per dimension (10 / 100 / 1000 points for 1-D / 2-D / 3-D sets)")
    eval_episodes: int = key(30, "episodes per grid point")
    devices: str = key("all", "devices (per process) the runs are split over: all | N; runs are padded to a multiple of the count", section="devices and processes (docs/sharding.md)")
    coordinator: Optional[str] = key(None, "HOST:PORT of process 0 of a multi-process run (jax.distributed); None: one process")
    num_processes: Optional[int] = key(None, "processes of a multi-process run (None: one process)")
    process_id: Optional[int] = key(None, "this process's index in 0..num_processes-1; process 0 writes the files")


_CONFIG_CLASSES: dict[tuple, type] = {}


def _config_class(key_classes: tuple[type, ...]) -> type:
    """The ``Config`` dataclass of these family key classes (one class per set of families, so
    that unregistering a plug-in gives back the very class configs were made with)."""
    if key_classes not in _CONFIG_CLASSES:
        ns = {"__module__": __name__, "__qualname__": "Config",
              "__doc__": "The run configuration: the common keys (_Common), then each registered algorithm "
                         "family's own keys (``expectjax.algos.REGISTRY``), in registry order."}
        _CONFIG_CLASSES[key_classes] = dataclass(type("Config", (*reversed(key_classes), _Common), ns))
    return _CONFIG_CLASSES[key_classes]


def _paper() -> dict[str, Any]:
    """The paper's setup: the Config defaults (its appendix table and TD3's constants) and
    PyTorch's layer initialisation, which its baseline code (SB3) uses."""
    return dict(init="torch")


def _smoke(algo: str) -> dict[str, Any]:
    """A run that learns something on a CPU in minutes: the algo family's reference preset with
    its smoke overrides on top (``Entry.smoke``: sizes and budgets; the family's update rules stay)."""
    entry = algos_lib.get(algo)
    return {**_REFERENCE_PRESETS[entry.default_preset](), **entry.smoke()}


def _rebuild() -> None:
    """The tables derived from the registry: ``Config``, its fields, the presets (at import and
    after every ``algos.register`` / ``unregister``)."""
    global Config, FIELDS, INT_FIELDS, _REFERENCE_PRESETS, PRESETS, FAMILY_PRESETS
    Config = _config_class(algos_lib.field_classes())
    FIELDS = tuple(f.name for f in dataclasses.fields(Config))
    INT_FIELDS = tuple(sorted(_field_kinds(Config)[0]))
    _REFERENCE_PRESETS = {"paper": _paper}
    for entry in algos_lib.REGISTRY:
        _REFERENCE_PRESETS.update(entry.presets)
    # preset= name -> (algo -> overrides); every name but smoke ignores the algo
    PRESETS = {"paper": lambda algo: _paper(), "smoke": _smoke}
    for name, fn in _REFERENCE_PRESETS.items():
        PRESETS.setdefault(name, lambda algo, _fn=fn: _fn())
    # the preset applied when the command line names none: each algo family's reference settings
    FAMILY_PRESETS = {n: e.default_preset for e in algos_lib.REGISTRY for n in e.names}


def default_preset(algo: str) -> str:
    """The preset ``algo`` gets when none is named (``paper`` for an unknown algo, which
    :func:`validate` then refuses)."""
    return FAMILY_PRESETS.get(algo, "paper")


def preset_overrides(preset: str, algo: str) -> dict[str, Any]:
    """The overrides ``preset`` applies for ``algo`` (before the command line's own)."""
    if preset not in PRESETS:
        raise ConfigError(f"preset={preset!r} is not known; accepted: {', '.join(PRESETS)}")
    if preset == "smoke" and algo not in FAMILY_PRESETS:
        raise ConfigError(f"algo={algo!r} is not known; accepted: {', '.join(algos_lib.NAMES)}")
    return PRESETS[preset](algo)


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


_rebuild()
algos_lib.on_change(_rebuild)


def _normalise(arg: str, ints=(), lists=("alpha", "arms", "hidden")) -> str:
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


def from_dict(d: dict[str, Any]) -> Config:
    """A Config from a saved dict (e.g. the output folder's config.json), validated. A key the
    dict lacks takes its default, except a family key declared with ``key(before=...)``
    (added after run folders were written without it), which takes the value the engine used
    before the key existed: a resumed or evaluated old folder keeps its arithmetic."""
    unknown = set(d) - set(FIELDS)
    if unknown:
        raise ConfigError(f"unknown keys {sorted(unknown)}; accepted keys: {', '.join(FIELDS)}")
    algo = d.get("algo", Config.algo)
    entry = algos_lib.get(algo) if algo in algos_lib.NAMES else None
    own = dataclasses.fields(entry.keys) if entry is not None and entry.keys is not None else ()
    before = {f.name: keys_lib.saved_before(f) for f in own if keys_lib.saved_before(f) is not dataclasses.MISSING}
    config = Config(**{**before, **d})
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


def _show(v: Any) -> str:
    return str(v).lower() if isinstance(v, bool) else _dump(v)


def _check_accepted(c: Config, fields) -> None:
    """Every enumerated key among ``fields`` holds one of its accepted values (``key(accepted=)``)."""
    for f in fields:
        values = keys_lib.accepted(f)
        if values is not None and getattr(c, f.name) not in values:
            raise ConfigError(f"{f.name}={getattr(c, f.name)!r} is not known; accepted: {', '.join(values)}")


def validate(c: Config) -> None:
    """Raises ConfigError naming the key and what it accepts."""
    _check_accepted(c, dataclasses.fields(_Common))  # env, algo, preset, init, compute_dtype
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
        if getattr(c, k) is not None and getattr(c, k) < 1:  # update_unroll None: the backend's default
            raise ConfigError(f"{k} must be >= 1; got {getattr(c, k)}")
    if c.learning_starts < 0:
        raise ConfigError(f"learning_starts must be >= 0; got {c.learning_starts}")
    if c.train_freq % c.num_envs:
        raise ConfigError(f"train_freq ({c.train_freq}) must be a multiple of num_envs ({c.num_envs})")
    if not 0.0 < c.gamma <= 1.0:
        raise ConfigError(f"gamma must lie in (0, 1]; got {c.gamma}")
    if not 0.0 < c.tau <= 1.0:
        raise ConfigError(f"tau must lie in (0, 1]; got {c.tau}")
    if not c.hidden or any(h < 1 for h in c.hidden):
        raise ConfigError(f"hidden must list positive layer widths, e.g. hidden=400,300; got {c.hidden}")
    if c.dr and env_registry.UNCERTAINTY_SET not in env_registry.capabilities(c.env):
        sets = env_registry.set_names_of(c.env)
        hint = f" (e.g. env={sets[0]}..{sets[-1]})" if sets else ""
        raise ConfigError(
            f"dr=true needs a robust set{hint}: env={c.env!r} has no uncertainty set; "
            f"accepted: {', '.join(env_registry.names_with(env_registry.UNCERTAINTY_SET))}"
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
    entry = algos_lib.get(c.algo)
    _refuse_keys_not_read(c, entry)
    if entry.keys is not None:
        _check_accepted(c, dataclasses.fields(entry.keys))
    for cap in sorted(entry.needs):  # the env capabilities the family needs, from the env's record
        if cap not in env_registry.capabilities(c.env):
            raise ConfigError(f"algo={c.algo} needs {env_registry.CAPABILITIES[cap]}: env={c.env!r} has none; accepted: "
                              f"{', '.join(env_registry.names_with(cap))}")
    entry.validate(c)  # the family's own checks (expectjax/algos)
    _validate_devices(c)


def _refuse_keys_not_read(c: Config, own: algos_lib.Entry) -> None:
    """A key that ``c.algo`` does not read, set away from its default, would be ignored without a
    word (``algo=sac eta=0.5``): refused, naming who reads it. Asks the registry entries: the
    swept key (``Entry.sweep``), the common option keys (``Entry.options``), another family's
    keys, and the own family's keys that only some of its names read (``key(only=)``)."""
    for k in sorted({e.sweep.key for e in algos_lib.REGISTRY if e.sweep is not None}):
        if getattr(c, k) is None or own.sweeps(c.algo) and own.sweep.key == k:
            continue
        if own.sweep is not None and own.sweep.key == k:
            readers, note = own.sweep.names, own.sweep.note
        else:
            readers, note = tuple(n for e in algos_lib.REGISTRY if e.sweep is not None and e.sweep.key == k
                                  for n in e.sweep.names), ""
        raise ConfigError(f"{k} applies to algo={'|'.join(readers)} only{note}; got algo={c.algo} {k}={_dump(getattr(c, k))}")
    for f in dataclasses.fields(_Common):
        if keys_lib.is_option(f) and f.name not in own.options and getattr(c, f.name) != keys_lib.default_of(f):
            readers = [f"{e.title} ({', '.join(e.names)})" for e in algos_lib.REGISTRY if f.name in e.options]
            raise ConfigError(f"{f.name}={_show(getattr(c, f.name))} applies to {' and '.join(readers)}; got algo={c.algo}")
    own_keys = {f.name for f in dataclasses.fields(own.keys)} if own.keys is not None else set()
    for entry in algos_lib.REGISTRY:
        if entry is own or entry.keys is None:
            continue
        for k in algos_lib.changed_keys(entry.keys, c):
            if k not in own_keys:
                raise ConfigError(f"{k} applies to algo={'|'.join(entry.names)} only; got algo={c.algo} "
                                  f"{k}={_dump(getattr(c, k))}")
    if own.keys is not None:
        for f in dataclasses.fields(own.keys):
            readers = keys_lib.only(f)
            if readers and c.algo not in readers and getattr(c, f.name) != keys_lib.default_of(f):
                raise ConfigError(f"{f.name} applies to algo={'|'.join(readers)} only; got algo={c.algo} "
                                  f"{f.name}={_dump(getattr(c, f.name))}")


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


# --- what --help lists (expectjax.helptext) -------------------------------------------------------
def key_fields() -> list[tuple[Optional[algos_lib.Entry], tuple[dataclasses.Field, ...]]]:
    """The keys by owner: (None, the common keys), then (entry, its family's keys) per family."""
    return [(None, dataclasses.fields(_Common))] + [(e, dataclasses.fields(e.keys)) for e in algos_lib.REGISTRY
                                                     if e.keys is not None]


def enumerated_keys() -> dict[str, tuple[str, ...]]:
    """The keys that take one of a fixed set of values, and those values (``key(accepted=)``)."""
    return {f.name: keys_lib.accepted(f) for _, fields in key_fields() for f in fields if keys_lib.accepted(f) is not None}


def reference_preset(entry: algos_lib.Entry) -> dict[str, Any]:
    """The overrides of ``entry``'s reference preset (its names' default)."""
    return _REFERENCE_PRESETS[entry.default_preset]()


def run_alphas(c: Config) -> tuple[Optional[float], ...]:
    """The swept value of each run group (the family's sweep: alpha for expectrl and expectsac),
    ``(None,)`` for a family or algo without one."""
    return algos_lib.sweep_values(c)
