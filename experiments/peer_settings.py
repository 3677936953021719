"""The peer comparison's settings (``experiments/peer_sb3.py``): the envs, each family's tables
of settings and what stays different, the two translations of a table (:func:`engine_overrides`
for ``python -m expectjax.run``, :func:`sb3_kwargs` for Stable-Baselines3) and the command
line's keys (:class:`Args`, :func:`parse_args`, :func:`settings_of`). The standard library only
at module level (expectjax inside the functions that need it): no torch, SB3 or JAX."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

REPO_ROOT = Path(__file__).resolve().parents[1]

RESULTS = REPO_ROOT / "experiments" / "results" / "peer_sb3_hopper"
ALGOS = ("td3", "td3_single")  # method names: the engine's algo= values
SAC_RESULTS = REPO_ROOT / "experiments" / "results" / "peer_sb3_hopper_sac"
SAC_ALGOS = ("sac", "sac_single")
ENGINES = ("sb3", "expectjax")
SIMS = ("mujoco", "mjx")  # C MuJoCo (Gymnasium), MJX
GYM_ENV = "Hopper-v4"  # env=hopper's (the default); ENVS has every env's
ENGINE_ENV = "hopper"
# env=NAME: the engine's env name -> its Gymnasium id (the SB3 side), title and reset law (both
# sides'). Both have the action box [-1, 1] (the XML's ctrlrange), so an actor's tanh output is the
# action on either simulator.
ENVS: Dict[str, tuple] = {"hopper": ("Hopper-v4", "Hopper", "U(+-0.005)"),
                          "halfcheetah": ("HalfCheetah-v4", "HalfCheetah", "qpos + U(+-0.1), qvel + N(0, 0.1^2)")}
DEFAULT_ENV = "hopper"


def gym_id(env: str) -> str:
    """The Gymnasium id of the engine env ``env`` (``ENVS``; a clear error naming the accepted ones)."""
    if env not in ENVS:
        raise ValueError(f"unknown env {env!r}; accepted: {', '.join(ENVS)}")
    return ENVS[env][0]


def env_results(path: Path, env: str) -> Path:
    """A table's results folder for ``env``: hopper's as named (peer_sb3_hopper...), another env's
    with the env in hopper's place (peer_sb3_halfcheetah, peer_sb3_halfcheetah_sac, ...)."""
    gym_id(env)
    return path if env == DEFAULT_ENV else path.with_name(path.name.replace("hopper", env, 1))


def env_root(root: str, family: str, env: str) -> str:
    """A table's default run root for ``env``: hopper's as named; another env's
    runs/peer_runs_<env> (family td3) or runs/peer_runs_<env>_<family>, a root of its own per family."""
    gym_id(env)
    if env == DEFAULT_ENV:
        return root
    return f"{root}_{env}" + ("" if family == "td3" else f"_{family}")

# --------------------------------------------------------------------------- the tables
# One table per family, written once, translated for both sides below. The budget (2 shared CPU
# cores) sets the small networks and the update-to-data ratio 1/4: see the results READMEs.
SETTINGS: Dict[str, Any] = dict(  # the TD3 family (stable_baselines3.TD3)
    steps=150_000,  # env steps per run
    learning_starts=10_000,  # uniform random actions and no updates before this many steps
    hidden=[64, 64],  # actor and each critic: ReLU MLP; actor output tanh
    lr=1e-3,  # Adam, actor and critics (SB3's TD3 has one learning_rate for both)
    batch_size=256,
    buffer_size=150_000,  # >= steps: nothing is ever evicted
    train_freq=200,  # env steps collected (one env) between update phases
    gradient_steps=50,  # critic gradient steps per update phase (update-to-data ratio 1/4)
    policy_delay=2,  # actor step + Polyak update after every 2nd critic step
    tau=0.005,
    gamma=0.99,
    expl_noise=0.1,  # N(0, 0.1) added to the actor's action in [-1, 1], then clipped
    target_noise=0.2,  # target policy smoothing
    target_noise_clip=0.5,
    init="torch",  # nn.Linear's U(+-1/sqrt(fan_in)) weights and biases (SB3's)
    eval_every=25_000,  # evaluation during training, at these env steps (after that step's update phase)
    eval_episodes=10,  # deterministic episodes per evaluation
)

PAPER_LEARNING_STARTS = 70_000  # the paper's warm-up (the engine's Config default): PAPER_SETTINGS cuts it
PAPER_RESULTS = REPO_ROOT / "experiments" / "results" / "peer_sb3_hopper_paper"
PAPER_SETTINGS: Dict[str, Any] = dict(  # the TD3 family at the paper's hyperparameters (table=paper)
    steps=1_000_000,
    # the paper's 70 000 warm-up steps cut to 10 000 on both sides (rl-baselines3-zoo's MuJoCo
    # warm-up); learning_starts=70000 on the command line gives the paper's, and summary.json's
    # settings and each side's run record (SB3 seed files, the engine's config.json) the one used
    learning_starts=10_000,
    hidden=[400, 300],
    lr=3e-4,  # Adam, the actor (SB3's learning_rate)
    critic_lr=3e-3,  # Adam, the critics; the SB3 side keeps it with td3_with_critic_rate (SB3's TD3 has one rate)
    batch_size=100,
    buffer_size=300_000,
    train_freq=100,
    gradient_steps=100,  # update-to-data ratio 1
    policy_delay=2,
    tau=0.005,
    gamma=0.99,
    expl_noise=0.1,
    target_noise=0.2,
    target_noise_clip=0.5,
    init="torch",
    eval_every=50_000,
    eval_episodes=10,
)

SAC_SETTINGS: Dict[str, Any] = dict(  # the SAC family (stable_baselines3.SAC): SB3's defaults but the budget's keys
    steps=150_000,
    learning_starts=10_000,  # rl-baselines3-zoo's MuJoCo warm-up (SB3's own default is 100)
    hidden=[64, 64],  # actor body and each critic: ReLU MLP; the actor's mean and log-std heads are linear
    lr=3e-4,  # Adam, actor, critics and the entropy coefficient (SB3's one learning_rate)
    batch_size=256,
    buffer_size=150_000,
    train_freq=200,
    gradient_steps=50,  # SAC steps (temperature, critics, actor, Polyak) per update phase: UTD 1/4
    tau=0.005,
    gamma=0.99,
    ent_coef_init=1.0,  # ent_coef="auto": log(ent_coef) learnt, starting at 1.0
    target_entropy="auto",  # -dim(A) (-3 on Hopper, -6 on HalfCheetah)
    target_update_interval=1,  # Polyak update of the target critics after every gradient step
    log_prob="sb3",  # log pi's tanh correction: sum log(1 - tanh(u)^2 + 1e-6), SB3's
    init="torch",
    eval_every=25_000,
    eval_episodes=10,
)

_COMMON_DIFFERENCES = (
    "physics: SB3 trains on C MuJoCo (float64, Newton solver with the XML's 100 iterations, 50 line-search "
    "iterations); the engine trains on MJX (float32, Newton with the engine's hopper default of 8 solver and 8 "
    "line-search iterations).",
)


def residual_differences(family: str, env: str = DEFAULT_ENV) -> List[str]:
    """The family's ``residual_differences`` for ``env``: the physics line names that env's solver
    caps (``expectjax.envs.records``), the random-streams line its reset law (``ENVS``)."""
    from expectjax.envs.records import record

    lines = list(FAMILIES[family].residual_differences)
    if env == DEFAULT_ENV:
        return lines
    solver = record(env).solver
    caps = f"{env} default of {solver['solver_iterations']} solver and {solver['ls_iterations']}"
    law = f"same {ENVS[env][2]} law"
    return [x.replace("hopper default of 8 solver and 8", caps).replace("same U(+-0.005) law", law) for x in lines]

RESIDUAL_DIFFERENCES = (
    *_COMMON_DIFFERENCES,
    "warm-up actions: SB3 adds the exploration noise to the warm-up's uniform actions too (then clips to [-1, 1]: "
    "off_policy_algorithm._sample_action); the engine's warm-up actions are plain U(-1, 1).",
    "random streams: the seeds name different generators (PyTorch/NumPy vs JAX), so no run is a copy of another; "
    "initial states are Gymnasium's reset noise vs the engine's (same U(+-0.005) law).",
    "arithmetic: PyTorch float32 on the CPU vs XLA float32 (the engine's runs of one method vmapped in one program); "
    "same formulas (mean-squared critic loss summed over critics, Adam eps 1e-8, betas 0.9/0.999).",
    "evaluation curves: each side's during-training evaluation runs on its own simulator (SB3 on C MuJoCo, the "
    "engine on MJX); the cross step scores both sides' final policies on both.",
)

SAC_RESIDUAL_DIFFERENCES = (
    *_COMMON_DIFFERENCES,
    "random streams: the seeds name different generators (PyTorch/NumPy vs JAX): the warm-up's U(-1, 1) actions, "
    "the policy's Gaussian draws and the batches are different draws of the same laws; initial states are "
    "Gymnasium's reset noise vs the engine's (same U(+-0.005) law).",
    "log pi's tanh correction: SB3 takes 1 - tanh(u)^2 from PyTorch's float32 tanh(u); the engine's sac_log_prob=sb3 "
    "takes it as exp(2 (log 2 - u - softplus(-2u))), both then log(. + 1e-6): within 5.5e-4 nats per dimension "
    "for |u| < 5 against a float32 tanh, up to 0.10 nats where that tanh has rounded to 1 (|u| ~ 9 to 10).",
    "arithmetic: PyTorch float32 on the CPU vs XLA float32 (the engine's runs of one method vmapped in one program); "
    "same formulas (0.5 * mean-squared critic loss summed over critics, Adam eps 1e-8, betas 0.9/0.999 for "
    "actor, critics and log(ent_coef)).",
    "evaluation curves: each side's during-training evaluation runs on its own simulator (SB3 on C MuJoCo, the "
    "engine on MJX); the cross step scores both sides' final policies on both.",
)


def _td3_engine_keys(s: Dict[str, Any]) -> List[str]:
    if s["gradient_steps"] % s["policy_delay"]:
        raise ValueError("gradient_steps must be a multiple of policy_delay (the engine's delay cycles)")
    return [f"policy_delay={s['policy_delay']}", f"target_noise={s['target_noise']}",
            f"target_noise_clip={s['target_noise_clip']}", f"expl_noise={s['expl_noise']}"]


def _sac_engine_keys(s: Dict[str, Any]) -> List[str]:
    if "critic_lr" in s:
        raise ValueError("SB3's SAC has one learning rate for actor, critics and temperature: no critic_lr")
    if s["target_update_interval"] != 1:
        raise ValueError("the engine's SAC moves its target critics after every gradient step: "
                         "target_update_interval must be 1")
    own = ["preset=sac", f"ent_coef_init={s['ent_coef_init']}", f"sac_log_prob={s['log_prob']}"]
    if s["target_entropy"] != "auto":  # auto: the engine's None, -dim(A) as SB3's
        own.append(f"target_entropy={float(s['target_entropy'])}")
    return own


def _td3_sb3_keys(s: Dict[str, Any]) -> Dict[str, Any]:
    own = dict(policy_delay=s["policy_delay"], target_policy_noise=s["target_noise"],
               target_noise_clip=s["target_noise_clip"])
    if "critic_lr" in s:  # the critics' own rate: a keyword of td3_with_critic_rate's class, not of TD3
        own["critic_learning_rate"] = float(s["critic_lr"])
    return own


def _sac_sb3_keys(s: Dict[str, Any]) -> Dict[str, Any]:
    if "critic_lr" in s:
        raise ValueError("SB3's SAC has one learning rate for actor, critics and temperature: no critic_lr")
    if s["log_prob"] != "sb3":
        raise ValueError("SB3's SAC has one log-probability form: the table must say log_prob=sb3")
    init = float(s["ent_coef_init"])
    return dict(ent_coef="auto" if init == 1.0 else f"auto_{init}", target_entropy=s["target_entropy"],
                target_update_interval=s["target_update_interval"], use_sde=False)


@dataclasses.dataclass(frozen=True)
class Table:
    """A further table of a family (``table=NAME``): its settings, where ``report`` writes, and
    the default run root (a table's runs never share a root with another table's: ``sb3`` and
    ``engine`` keep what a root already has)."""

    settings: Dict[str, Any]
    results: Path
    root: str


DEFAULT_TABLE = "budget"  # each family's own table (Family.settings, Family.results)
DEFAULT_ROOT = "runs/peer_runs"  # under the ignored runs/ of the checkout


@dataclasses.dataclass(frozen=True)
class Family:
    """One compared algorithm family: its methods, its table, what differs, where it reports, and
    the family's own keys of both translations (the shared ones are in :func:`engine_overrides`
    and :func:`sb3_kwargs`)."""

    name: str
    algos: tuple
    settings: Dict[str, Any]
    residual_differences: tuple
    results: Path
    sb3_class: str  # the stable_baselines3 class both methods are trained with
    engine_keys: Callable[[Dict[str, Any]], List[str]]  # table -> the family's expectjax.run overrides
    sb3_keys: Callable[[Dict[str, Any]], Dict[str, Any]]  # table -> the family's sb3_class(...) kwargs
    action_noise: bool  # SB3 explores with NormalActionNoise(0, expl_noise) (TD3); SAC samples its Gaussian
    tables: Dict[str, Table] = dataclasses.field(default_factory=dict)  # table=NAME besides DEFAULT_TABLE

    def table(self, name: str = DEFAULT_TABLE) -> Table:
        if name == DEFAULT_TABLE:
            return Table(self.settings, self.results, DEFAULT_ROOT)
        if name not in self.tables:
            raise ValueError(f"unknown table {name!r} for family={self.name}; accepted: "
                             + ", ".join([DEFAULT_TABLE, *self.tables]))
        return self.tables[name]


FAMILIES: Dict[str, Family] = {
    "td3": Family("td3", ALGOS, SETTINGS, RESIDUAL_DIFFERENCES, RESULTS, "TD3", _td3_engine_keys, _td3_sb3_keys, True,
                  tables={"paper": Table(PAPER_SETTINGS, PAPER_RESULTS, "runs/peer_runs_paper")}),
    "sac": Family("sac", SAC_ALGOS, SAC_SETTINGS, SAC_RESIDUAL_DIFFERENCES, SAC_RESULTS, "SAC", _sac_engine_keys,
                  _sac_sb3_keys, False),
}


def family_of(algo: str) -> Family:
    for f in FAMILIES.values():
        if algo in f.algos:
            return f
    accepted = [x for f in FAMILIES.values() for x in f.algos]
    raise ValueError(f"algo={algo!r} is not compared here; accepted: {', '.join(accepted)}")


def _engine_common(algo: str, seeds: int, out: str, s: Dict[str, Any], env: str = DEFAULT_ENV) -> List[str]:
    """The arguments both families' engine runs share: env, budget, schedule, networks, evaluation."""
    if s["eval_every"] % s["train_freq"]:
        raise ValueError("eval_every must be a multiple of train_freq")
    gym_id(env)
    return [
        f"env={env}", f"algo={algo}", f"seeds={seeds}", "seed=0", f"steps={s['steps']}",
        "num_envs=1", f"train_freq={s['train_freq']}", f"gradient_steps={s['gradient_steps']}",
        f"learning_starts={s['learning_starts']}", f"batch_size={s['batch_size']}", f"buffer_size={s['buffer_size']}",
        f"hidden={','.join(str(h) for h in s['hidden'])}", f"actor_lr={s['lr']}", f"critic_lr={s.get('critic_lr', s['lr'])}",
        f"tau={s['tau']}", f"gamma={s['gamma']}",
    ]


def _engine_tail(out: str, s: Dict[str, Any]) -> List[str]:
    return [
        f"init={s['init']}", f"eval_every={s['eval_every']}", f"eval_episodes={s['eval_episodes']}",
        f"chunk_steps={s['eval_every']}",
        "eval=true",  # eval_every skips the last step: the final policy's episodes go to eval.json
        "ckpt_every=0", "tensorboard=false", "progress=false", f"out={out}",
    ]


def engine_overrides(algo: str, seeds: int, out: str, s: Optional[Dict[str, Any]] = None,
                     env: str = DEFAULT_ENV) -> List[str]:
    """The ``python -m expectjax.run`` arguments of the table of ``algo``'s family (``s``: that
    family's table, by default :data:`SETTINGS` or :data:`SAC_SETTINGS`): one env slot, so an
    iteration is train_freq env steps then gradient_steps updates, as SB3's ``train_freq=(N,
    "step")`` with one env. ``env``: the engine env (``ENVS``; default hopper)."""
    fam = family_of(algo)
    s = fam.settings if s is None else s
    return _engine_common(algo, seeds, out, s, env) + fam.engine_keys(s) + _engine_tail(out, s)


def sb3_kwargs(algo: str, s: Optional[Dict[str, Any]] = None) -> Dict[str, Any]:
    """``stable_baselines3.TD3(...)`` or ``SAC(...)`` keyword arguments of the table of ``algo``'s
    family (plain values: the caller adds env, seed, device and, for TD3,
    ``action_noise=NormalActionNoise(0, expl_noise)``). A TD3 table with ``critic_lr`` adds
    ``critic_learning_rate``, a keyword of :func:`td3_with_critic_rate`'s class
    (:func:`sb3_algorithm` picks it)."""
    fam = family_of(algo)
    s = fam.settings if s is None else s
    if s["init"] != "torch":
        raise ValueError("SB3's layers always start at nn.Linear's init: the table must say init=torch")
    return dict(
        learning_rate=s["lr"], buffer_size=s["buffer_size"], learning_starts=s["learning_starts"],
        batch_size=s["batch_size"], tau=s["tau"], gamma=s["gamma"], train_freq=(s["train_freq"], "step"),
        gradient_steps=s["gradient_steps"], **fam.sb3_keys(s),
        replay_buffer_kwargs=dict(handle_timeout_termination=True),  # time-outs bootstrap (the engine's term flag)
        policy_kwargs=dict(net_arch=list(s["hidden"]), n_critics=1 if algo.endswith("_single") else 2),
    )


# --------------------------------------------------------------------------- arguments
@dataclasses.dataclass
class Args:
    family: str = "td3"  # td3 (td3, td3_single: SETTINGS) | sac (sac, sac_single: SAC_SETTINGS)
    env: str = DEFAULT_ENV  # hopper (Hopper-v4) | halfcheetah (HalfCheetah-v4): ENVS
    table: str = DEFAULT_TABLE  # budget (the family's table) | paper (td3 only: PAPER_SETTINGS)
    algos: List[str] = dataclasses.field(default_factory=list)  # empty: the family's methods
    seeds: int = 5
    only_seeds: List[int] = dataclasses.field(default_factory=list)  # sb3: train only these of range(seeds) (one process per seed); empty: all
    root: Optional[str] = None  # where runs, curves and SB3 actors are written (outside git); None: the table's (env_root)
    results: Optional[str] = None  # None: the table's folder (RESULTS, SAC_RESULTS, PAPER_RESULTS; env_results)
    episodes: int = 10  # cross step: episodes per final policy per engine
    steps: Optional[int] = None  # override the table's steps (smoke tests of the pipeline only)
    learning_starts: Optional[int] = None
    eval_every: Optional[int] = None
    sims: List[str] = dataclasses.field(default_factory=lambda: ["mujoco", "mjx"])  # cross step: simulators to score on
    sides: List[str] = dataclasses.field(default_factory=lambda: list(ENGINES))  # cross step: whose policies to score
    rescore: bool = False  # cross step: score again the cells cross.json already has (else skipped)
    value: bool = True  # cross step (sims with mjx): each policy's own critics' value bias, peer_value.py


def parse_args(argv: Sequence[str]) -> Args:
    from expectjax.config import parse_dotlist
    from expectjax.errors import ConfigError

    class ArgError(ConfigError):
        pass

    a = parse_dotlist(list(argv), Args, error=ArgError, example="family=sac algos=sac seeds=5")
    if a.family not in FAMILIES:
        raise ArgError(f"unknown family {a.family!r}; accepted: {', '.join(FAMILIES)}")
    if a.env not in ENVS:
        raise ArgError(f"unknown env {a.env!r}; accepted: {', '.join(ENVS)}")
    fam = FAMILIES[a.family]
    a.algos = list(a.algos) or list(fam.algos)
    bad = [x for x in a.algos if x not in fam.algos]
    if bad:
        raise ArgError(f"unknown algos {bad} for family={a.family}; accepted: {', '.join(fam.algos)}")
    try:
        table = fam.table(a.table)
    except ValueError as e:
        raise ArgError(str(e)) from None
    if a.results is None:
        a.results = str(env_results(table.results, a.env))
    if a.root is None:
        a.root = env_root(table.root, a.family, a.env)
    bad = [x for x in a.sides if x not in ENGINES]
    if bad:
        raise ArgError(f"unknown sides {bad}; accepted: {', '.join(ENGINES)}")
    bad = [x for x in a.sims if x not in SIMS]
    if bad:
        raise ArgError(f"unknown sims {bad}; accepted: {', '.join(SIMS)}")
    if a.seeds < 1:
        raise ArgError(f"seeds must be >= 1; got {a.seeds}")
    a.only_seeds = [int(x) for x in a.only_seeds]
    bad = [x for x in a.only_seeds if not 0 <= x < a.seeds]
    if bad:
        raise ArgError(f"only_seeds {bad} outside range(seeds={a.seeds})")
    return a


def settings_of(a: Args) -> Dict[str, Any]:
    """The family's table (``table=``) with the budget keys the command line overrides."""
    s = dict(FAMILIES[a.family].table(a.table).settings)
    for k in ("steps", "learning_starts", "eval_every"):
        if getattr(a, k) is not None:
            s[k] = getattr(a, k)
    return s
