"""Peer comparison with Stable-Baselines3: the same algorithm, the same settings, two engines.

The paper's baselines ran on Stable-Baselines3 (PyTorch, float32 networks) and C MuJoCo
(float64 physics) through Gymnasium. expectjax trains on MJX (float32 physics, capped solver
iterations), with its own learner code, all seeds of a method in one vmapped program. This
script trains two families of methods, each at ONE table of settings given to both sides by two
translations (:func:`engine_overrides`, :func:`sb3_kwargs`), and compares them:

* ``family=td3`` (the default): TD3 (twin critics) and TD3 with one critic, ``SETTINGS``;
  results in experiments/results/peer_sb3_hopper/;
* ``family=sac``: SAC (twin critics) and SAC with one critic, ``SAC_SETTINGS``; results in
  experiments/results/peer_sb3_hopper_sac/.

``env=hopper`` (the default: Gymnasium ``Hopper-v4`` on the SB3 side, the engine's ``hopper``) or
``env=halfcheetah`` (``HalfCheetah-v4`` / ``halfcheetah``; both action boxes are [-1, 1]): each env
reports to its own folders, hopper's named above, another env's with its name in hopper's place
(experiments/results/peer_sb3_halfcheetah/, peer_sb3_halfcheetah_sac/), and has its own run roots
(runs/peer_runs_halfcheetah, runs/peer_runs_halfcheetah_sac); ``ENVS`` lists them.

Each family's own table is ``table=budget`` (the default: what 2 shared CPU cores allow). The TD3
family also has ``table=paper``, ``PAPER_SETTINGS``: the paper's hyperparameters (actor lr 3e-4,
critic lr 3e-3, batch 100, [400, 300], buffer 3e5, train_freq = gradient_steps = 100, tau 0.005,
policy delay 2, target noise 0.2 clipped at 0.5, exploration N(0, 0.1), PyTorch's init, 1M steps)
with the warm-up cut from the paper's 70 000 steps (``PAPER_LEARNING_STARTS``) to 10 000 on both
sides (``learning_starts=70000`` gives the paper's; the value used is in summary.json's
settings, each SB3 seed file's and the engine's config.json); run root runs/peer_runs_paper,
results in experiments/results/peer_sb3_hopper_paper/. Available, not yet run. SB3's TD3 has one
learning_rate for both networks and resets both optimisers to it at every train(); the SB3 side
of this table trains with :func:`td3_with_critic_rate`'s subclass, whose critic optimiser keeps
``critic_lr``. Its commands (1M steps: a GPU for the engine side, many CPU hours for SB3's)::

    python -m venv --system-site-packages /work/peer-venv
    /work/peer-venv/bin/pip install torch==2.13.0 "stable-baselines3>=2.3,<3"
    python experiments/peer_sb3.py settings table=paper      # both translations
    /work/peer-venv/bin/python experiments/peer_sb3.py sb3 table=paper algos=td3 seeds=5
    /work/peer-venv/bin/python experiments/peer_sb3.py sb3 table=paper algos=td3_single seeds=5
    python experiments/peer_sb3.py engine table=paper algos=td3,td3_single seeds=5
    python experiments/peer_sb3.py cross table=paper episodes=10
    python experiments/peer_sb3.py report table=paper

Value-bias diagnostic (Q against the discounted return that followed, on the same states:
``expectjax.evaluate``'s ``value_bias``) of both sides' final policies: the engine side has it
in eval.json (``eval=true``: its own critics on MJX). The SB3 side saves its critics next to
its actors (``critic_seed<k>.npz``, :func:`sb3_critic_weights`; :func:`mlp_critics` computes
them). The cross step (``value=true``, the default, with ``sims`` holding mjx) scores it for every
final policy of both sides with its own critics along the nominal MJX cells' episodes (the same
reset states): experiments/peer_value.py (the engine critics from params/*.msgpack in the same
layout, one vmapped program for all policies of the same network sizes), rows in cross.json's
``value_rows``; report and restat add its table (Q, G, bias, relative bias, min-critic bias per
side, the relative bias's expectjax - sb3 difference) where cross.json has such rows.

Subcommands (``key=value`` arguments after the subcommand)::

    # SB3 side: Gymnasium Hopper-v4 (env=halfcheetah: HalfCheetah-v4; C MuJoCo), deterministic evaluation episodes every
    # eval_every steps on C MuJoCo. Needs the `peer` extra (torch, stable-baselines3).
    /work/peer-venv/bin/python experiments/peer_sb3.py sb3 algos=td3,td3_single seeds=5 root=/work/peer_runs
    # engine side: python -m expectjax.run, all seeds of one algo in one program; evaluation
    # every eval_every steps on MJX (evals.jsonl)
    python experiments/peer_sb3.py engine algos=td3,td3_single seeds=5 root=/work/peer_runs
    # the final policies of both sides on both simulators from the same initial states
    # (C MuJoCo: expectjax.cross_engine.mujoco_returns; MJX: one vmapped rollout of all policies)
    python experiments/peer_sb3.py cross root=/work/peer_runs episodes=10
    # statistics, figures, tables: experiments/results/peer_sb3_hopper/
    python experiments/peer_sb3.py report root=/work/peer_runs
    # the statistics (Welch, bootstrap, minimum detectable difference, TOST) and table.md again
    # from a results folder's committed summary.json and cross.json, no run folders needed
    python experiments/peer_sb3.py restat [family=sac]
    python experiments/peer_sb3.py settings      # the table and both translations
    # the SAC family: the same subcommands with family=sac (and its own root), e.g.
    /work/peer-venv/bin/python experiments/peer_sb3.py sb3 family=sac algos=sac seeds=5 root=/work/peer_runs_sac
    # HalfCheetah: the same subcommands with env=halfcheetah, e.g.
    /work/peer-venv/bin/python experiments/peer_sb3.py sb3 env=halfcheetah algos=td3 seeds=8 root=/work/peer_runs_halfcheetah

What is identical by construction and what is not is listed in ``RESIDUAL_DIFFERENCES`` and
``SAC_RESIDUAL_DIFFERENCES`` (and the results READMEs).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Sequence

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

RESULTS = REPO_ROOT / "experiments" / "results" / "peer_sb3_hopper"
ALGOS = ("td3", "td3_single")  # method names: the engine's algo= values
SAC_RESULTS = REPO_ROOT / "experiments" / "results" / "peer_sb3_hopper_sac"
SAC_ALGOS = ("sac", "sac_single")
ENGINES = ("sb3", "expectjax")
SIMS = ("mujoco", "mjx")  # C MuJoCo (Gymnasium), MJX
CROSS_SEED = 20_000  # the cross step's episodes: reset keys split(key(CROSS_SEED), episodes), the same for every policy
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


# --------------------------------------------------------------------------- statistics
def mean_se(x) -> tuple[float, float]:
    """Mean and standard error (ddof 1) of a 1-D sample, as floats (``plots.mean_se``)."""
    from expectjax import plots

    m, se = plots.mean_se(x)
    return float(m), float(se)


def welch(a, b) -> Dict[str, float]:
    """Welch's two-sample t-test of mean(a) - mean(b) (scipy)."""
    from scipy import stats

    r = stats.ttest_ind(np.asarray(a, float), np.asarray(b, float), equal_var=False)
    return {"t": float(r.statistic), "p": float(r.pvalue), "df": float(getattr(r, "df", np.nan))}


def bootstrap_diff(a, b, n: int = 10_000, seed: int = 0, level: float = 0.95) -> Dict[str, float]:
    """Percentile bootstrap interval of mean(a) - mean(b), each sample resampled on its own."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    rng = np.random.default_rng(seed)
    da = a[rng.integers(0, len(a), (n, len(a)))].mean(1)
    db = b[rng.integers(0, len(b), (n, len(b)))].mean(1)
    d = da - db
    q = (1.0 - level) / 2.0
    return {"diff": float(a.mean() - b.mean()), "lo": float(np.quantile(d, q)), "hi": float(np.quantile(d, 1.0 - q)),
            "level": level, "n": n}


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


def _write_json(path: Path, obj) -> None:
    from expectjax.io import write_json_atomic

    write_json_atomic(path, obj)


# --------------------------------------------------------------------------- SB3 side
def sb3_actor_weights(model) -> Dict[str, np.ndarray]:
    """The SB3 actor's deterministic path as arrays: W{i} (in, out), b{i} (out,), ReLU between,
    tanh last. TD3: ``actor.mu`` (Linear, ReLU, ..., Linear, Tanh). SAC: ``actor.latent_pi``
    (Linear, ReLU, ...) then the mean head ``actor.mu`` (Linear): the deterministic action is
    ``tanh(mu(latent_pi(obs)))``; the log-std head plays no part in it."""
    import torch

    actor = model.actor
    layers = list(actor.latent_pi) + [actor.mu] if hasattr(actor, "latent_pi") else list(actor.mu)
    return _linear_arrays(layers, "", torch.nn.Linear)


def _linear_arrays(layers, prefix: str, linear) -> Dict[str, np.ndarray]:
    """``{prefix}W{i}`` (in, out) and ``{prefix}b{i}`` of the i-th ``linear`` layer among ``layers``."""
    out, i = {}, 0
    for layer in layers:
        if isinstance(layer, linear):
            out[f"{prefix}W{i}"] = layer.weight.detach().cpu().numpy().T.astype(np.float32)
            out[f"{prefix}b{i}"] = layer.bias.detach().cpu().numpy().astype(np.float32)
            i += 1
    return out


def sb3_critic_weights(model) -> Dict[str, np.ndarray]:
    """The SB3 critics as arrays, for the value-bias diagnostic: ``Q{j}_W{i}`` (in, out),
    ``Q{j}_b{i}`` of critic j (``critic.q_networks[j]``: Linear, ReLU, ..., Linear to 1 output)
    on the input concat[obs, action in [-1, 1]] (ContinuousCritic's ``th.cat([obs, actions])``)."""
    import torch

    out = {}
    for j, q_net in enumerate(model.critic.q_networks):
        out.update(_linear_arrays(q_net, f"Q{j}_", torch.nn.Linear))
    return out


def mlp_critics(weights: Dict[str, np.ndarray], xp=np):
    """The saved critics (:func:`sb3_critic_weights`' layout) as a function (obs [E, obs_dim],
    act [E, act_dim]) -> Q [n_critics, E]."""
    n_critics = len({k.split("_")[0] for k in weights})
    w = {k: xp.asarray(v) for k, v in weights.items()}

    def q(obs, act):
        x = xp.concatenate([xp.asarray(obs, xp.float32), xp.asarray(act, xp.float32)], axis=-1)
        outs = []
        for j in range(n_critics):
            n, h = len([k for k in w if k.startswith(f"Q{j}_W")]), x
            for i in range(n):
                h = h @ w[f"Q{j}_W{i}"] + w[f"Q{j}_b{i}"]
                h = xp.maximum(h, 0.0) if i < n - 1 else h
            outs.append(h[..., 0])
        return xp.stack(outs)

    return q


def mlp_actor(weights: Dict[str, np.ndarray], xp=np):
    """The saved actor as a function obs [E, obs_dim] -> actions [E, act_dim] in [-1, 1], in the
    array module ``xp`` (NumPy, or ``jax.numpy`` for a JAX-traceable policy)."""
    n = len([k for k in weights if k.startswith("W")])
    w = {k: xp.asarray(v) for k, v in weights.items()}

    def policy(obs):
        h = xp.asarray(obs, xp.float32)
        for i in range(n):
            h = h @ w[f"W{i}"] + w[f"b{i}"]
            h = xp.maximum(h, 0.0) if i < n - 1 else xp.tanh(h)
        return h

    return policy


def mlp_actor_numpy(weights: Dict[str, np.ndarray]):
    return mlp_actor(weights, np)


def mlp_actor_jax(weights: Dict[str, np.ndarray]):
    import jax.numpy as jnp

    return mlp_actor(weights, jnp)


def gym_eval(policy, episodes: int, seed: int, gym_env: str = GYM_ENV) -> List[float]:
    """Returns of ``episodes`` deterministic episodes of ``policy`` (obs batch -> action batch) on
    Gymnasium ``gym_env`` (default Hopper-v4; C MuJoCo, its 1000-step time limit), resets seeded
    seed, seed+1, ..."""
    import gymnasium as gym

    env = gym.make(gym_env)
    rets = []
    for k in range(episodes):
        obs, _ = env.reset(seed=seed + k)
        done, ret = False, 0.0
        while not done:
            a = policy(obs[None])[0]
            obs, r, term, trunc, _ = env.step(a)
            ret += float(r)
            done = term or trunc
        rets.append(ret)
    env.close()
    return rets


def td3_with_critic_rate(base):
    """``base`` (``stable_baselines3.TD3``) with the critics' Adam at a rate of its own.

    SB3's TD3 has one ``learning_rate``: ``TD3Policy`` builds the actor's and the critic's Adam
    at ``lr_schedule(1)``, and every ``train()`` starts with ``self._update_learning_rate([
    self.actor.optimizer, self.critic.optimizer])``, which sets every param group of both to
    ``lr_schedule(progress)``. The class returned takes ``critic_learning_rate`` (a float; None:
    SB3's behaviour) and, after SB3's own update, sets the critic optimiser's param groups to it:
    at construction (``_setup_model``, so the rate holds before the first ``train()`` too) and at
    every ``_update_learning_rate`` (logged as ``train/critic_learning_rate``). The actor keeps
    ``learning_rate`` as SB3 sets it. Built when called (SB3 is imported by the caller only), so
    this module imports without SB3; ``load`` works as SB3's (the rate is a saved attribute)."""

    class TD3CriticRate(base):
        def __init__(self, *args, critic_learning_rate: Optional[float] = None, **kwargs):
            self.critic_learning_rate = critic_learning_rate  # before SB3's __init__: its _setup_model reads it
            super().__init__(*args, **kwargs)

        def _setup_model(self) -> None:
            super()._setup_model()
            self._set_critic_rate()

        def _update_learning_rate(self, optimizers) -> None:
            super()._update_learning_rate(optimizers)
            if self._set_critic_rate():
                self.logger.record("train/critic_learning_rate", float(self.critic_learning_rate))

        def _set_critic_rate(self) -> bool:
            if self.critic_learning_rate is None:
                return False
            for group in self.critic.optimizer.param_groups:
                group["lr"] = float(self.critic_learning_rate)
            return True

    TD3CriticRate.__qualname__ = TD3CriticRate.__name__
    return TD3CriticRate


def sb3_algorithm(algo: str, kw: Dict[str, Any]):
    """The SB3 class ``algo`` trains with on the keyword arguments ``kw`` (:func:`sb3_kwargs`):
    the family's ``sb3_class``, made :func:`td3_with_critic_rate` where ``kw`` carries
    ``critic_learning_rate``."""
    import stable_baselines3

    cls = getattr(stable_baselines3, family_of(algo).sb3_class)
    return td3_with_critic_rate(cls) if "critic_learning_rate" in kw else cls


def train_sb3(algo: str, seed: int, s: Dict[str, Any], folder: Path, env_name: str = DEFAULT_ENV) -> Dict[str, Any]:
    """One SB3 TD3 or SAC run on ``env_name``'s Gymnasium env (``ENVS``): curve (deterministic C
    MuJoCo evaluations after the update phase of each eval_every-th step), wall times, and the
    final actor's weights (actor.npz)."""
    import gymnasium as gym
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.noise import NormalActionNoise

    torch.set_num_threads(1)
    gym_env = gym_id(env_name)
    env = gym.make(gym_env)
    act_dim = env.action_space.shape[0]
    fam = family_of(algo)
    extra = {}
    if fam.action_noise:
        extra["action_noise"] = NormalActionNoise(np.zeros(act_dim), s["expl_noise"] * np.ones(act_dim))
    kw = sb3_kwargs(algo, s)
    model = sb3_algorithm(algo, kw)("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **extra, **kw)
    evals: List[Dict[str, Any]] = []
    eval_time = [0.0]

    def evaluate(step):
        t = time.time()
        pol = lambda o: model.predict(o, deterministic=True)[0]  # noqa: E731  (actions in [-1, 1]: the env's box)
        rets = gym_eval(pol, s["eval_episodes"], seed=10_000 * (seed + 1), gym_env=gym_env)
        evals.append({"step": int(step), "mean": float(np.mean(rets)), "returns": rets})
        eval_time[0] += time.time() - t

    class EvalAtSteps(BaseCallback):
        # on_rollout_start runs after the previous update phase: the policy of step k has seen
        # the update that follows step k's collection, as the engine's eval at a chunk boundary
        def __init__(self):
            super().__init__()
            self.next = s["eval_every"]

        def _on_rollout_start(self):
            if self.num_timesteps >= self.next:
                evaluate(self.num_timesteps)
                self.next += s["eval_every"]

        def _on_step(self):
            return True

    t0 = time.time()
    model.learn(total_timesteps=s["steps"], callback=EvalAtSteps())
    if not evals or evals[-1]["step"] < model.num_timesteps:
        evaluate(model.num_timesteps)
    wall = time.time() - t0
    w = sb3_actor_weights(model)
    folder.mkdir(parents=True, exist_ok=True)
    np.savez(folder / f"actor_seed{seed}.npz", **w)
    if hasattr(model, "critic"):  # the critics too (ContinuousCritic), for the value-bias diagnostic
        np.savez(folder / f"critic_seed{seed}.npz", **sb3_critic_weights(model))
    rec = {"engine": "sb3", "env": gym_env, "algo": algo, "seed": seed, "steps": int(model.num_timesteps), "settings": s, "evals": evals,
           "wall_s": round(wall, 2), "eval_wall_s": round(eval_time[0], 2),
           "train_steps_per_s": round(model.num_timesteps / max(wall - eval_time[0], 1e-9), 1),
           "versions": {"stable_baselines3": __import__("stable_baselines3").__version__, "torch": torch.__version__,
                        "gymnasium": gym.__version__, "mujoco": __import__("mujoco").__version__}}
    _write_json(folder / f"seed{seed}.json", rec)
    return rec


def cmd_sb3(a: Args) -> int:
    s = settings_of(a)
    for seed in a.only_seeds or range(a.seeds):  # seed-major: every method has as many seeds at any time
        for algo in a.algos:
            folder = Path(a.root) / "sb3" / algo
            if (folder / f"seed{seed}.json").exists():
                print(f"sb3 {algo} seed {seed}: done, kept", flush=True)
                continue
            rec = train_sb3(algo, seed, s, folder, a.env)
            print(f"sb3 {algo} seed {seed}: final {rec['evals'][-1]['mean']:.1f}, wall {rec['wall_s']:.0f} s, "
                  f"{rec['train_steps_per_s']:.0f} steps/s", flush=True)
    return 0


# --------------------------------------------------------------------------- engine side
def cmd_engine(a: Args) -> int:
    s = settings_of(a)
    for algo in a.algos:
        out = Path(a.root) / "expectjax" / algo
        if (out / "summary.json").exists():
            print(f"expectjax {algo}: done, kept", flush=True)
            continue
        argv = engine_overrides(algo, a.seeds, str(out), s, a.env) + ["overwrite=true"]
        print("python -m expectjax.run " + " ".join(argv), flush=True)
        t0 = time.time()
        subprocess.run([sys.executable, "-m", "expectjax.run", *argv], check=True,
                       env={**os.environ, "PYTHONPATH": str(REPO_ROOT)})
        print(f"expectjax {algo}: {time.time() - t0:.0f} s", flush=True)
    return 0


# --------------------------------------------------------------------------- reading results
def read_sb3(root: Path, algo: str) -> List[Dict[str, Any]]:
    folder = root / "sb3" / algo
    return [json.loads(p.read_text()) for p in sorted(folder.glob("seed*.json"), key=lambda p: int(p.stem[4:]))]


def read_engine(root: Path, algo: str) -> Optional[Dict[str, Any]]:
    """The engine run folder's curves (evals.jsonl nominal returns on MJX) and summary (None
    while it runs: the curves so far, the wall time of its last chunk)."""
    folder = root / "expectjax" / algo
    if not (folder / "evals.jsonl").exists():
        return None
    rows = [json.loads(line) for line in (folder / "evals.jsonl").read_text().splitlines() if line.strip()]
    summary = json.loads((folder / "summary.json").read_text()) if (folder / "summary.json").exists() else None
    seeds = sorted({r["seed"] for r in rows})
    curves = {sd: sorted(((r["step"], r["nominal"]) for r in rows if r["seed"] == sd)) for sd in seeds}
    n = min(len(c) for c in curves.values())  # an evaluation being written: its complete steps only
    curves = {sd: c[:n] for sd, c in curves.items()}
    final_source = None
    if summary is not None and n and curves[seeds[0]][-1][0] < summary.get("steps_per_run", 0):
        # eval_every leaves out the last step: the final policy's MJX score from eval.json (eval=true),
        # else from the cross step's MJX cells (the same final parameters, the cross step's episodes)
        last = summary.get("steps_per_run", 0)
        final = {}
        if (folder / "eval.json").exists():
            final = {r["seed"]: r["nominal"]["mean"] for r in json.loads((folder / "eval.json").read_text())["runs"]}
            final_source = "eval.json"
        elif (root / "cross.json").exists():
            final = {r["seed"]: r["mean"] for r in json.loads((root / "cross.json").read_text())["rows"]
                     if r["algo"] == algo and r["trained_on"] == "expectjax" and r["scored_on"] == "mjx"}
            final_source = "cross.json (MJX cells)"
        if set(final) >= set(seeds):
            curves = {sd: c + [(last, final[sd])] for sd, c in curves.items()}
        else:
            final_source = None
    wall = summary.get("wall_s") if summary else None
    if wall is None and (folder / "metrics.jsonl").exists():
        lines = (folder / "metrics.jsonl").read_text().splitlines()
        wall = json.loads(lines[-1])["time"] if lines else None
    return {"folder": str(folder), "summary": summary, "curves": curves, "wall_s": wall, "final_source": final_source}


def curves_table(root: Path, algo: str, env: str = DEFAULT_ENV) -> Dict[str, Dict[str, Any]]:
    """{engine: {"steps": [...], "per_seed": {seed: [returns]}, "wall_s": .., "finished": ..}} as measured."""
    out: Dict[str, Dict[str, Any]] = {}
    sb = read_sb3(root, algo)
    if sb:
        steps = [e["step"] for e in sb[0]["evals"]]
        out["sb3"] = {"steps": steps, "per_seed": {r["seed"]: [e["mean"] for e in r["evals"]] for r in sb},
                      "wall_s": sum(r["wall_s"] for r in sb), "eval_wall_s": sum(r["eval_wall_s"] for r in sb),
                      "simulator": f"C MuJoCo (Gymnasium {gym_id(env)})", "finished": True}
    en = read_engine(root, algo)
    if en and en["curves"] and next(iter(en["curves"].values())):
        steps = [st for st, _ in next(iter(en["curves"].values()))]
        out["expectjax"] = {"steps": steps, "per_seed": {sd: [v for _, v in c] for sd, c in en["curves"].items()},
                            "wall_s": en["wall_s"], "finished": en["summary"] is not None,
                            "compile_s": (en["summary"] or {}).get("first_chunk_s (compile + 1 chunk)"),
                            "final_point_source": en["final_source"],
                            "simulator": "MJX (float32)"}
    return out


def cpu_seconds(log: Path) -> Dict[str, float]:
    """CPU seconds (user + system) of each side's process per method, from the sampler's log
    (lines ``unix_time pid cpu_s command``; the largest sample of each process)."""
    best: Dict[tuple, float] = {}
    if not log.exists():
        return {}
    for line in log.read_text().splitlines():
        parts = line.split(maxsplit=3)
        if len(parts) < 4:
            continue
        _, pid, cpu, cmd = parts
        if "peer_sb3.py sb3" in cmd:
            key = "sb3 " + cmd.split("algos=")[1].split()[0]
        elif "expectjax.run" in cmd and "algo=" in cmd:
            key = "expectjax " + cmd.split("algo=")[1].split()[0]
        else:
            continue
        best[(key, pid)] = max(best.get((key, pid), 0.0), float(cpu))
    out: Dict[str, float] = {}
    for (key, _), v in best.items():
        out[key] = out.get(key, 0.0) + v
    return out


# --------------------------------------------------------------------------- cross-engine step
def flax_actor_weights(params) -> Dict[str, np.ndarray]:
    """An engine actor's parameters in the layout of :func:`sb3_actor_weights`: the body's Dense
    layers in order, then the output layer ``Dense_0``, which is the action layer of
    ``expectjax.networks.Actor`` (one head) and the mean head of ``expectjax.algos.sac.GaussianActor``
    (its log-std head, ``Dense_1``, is left out: the deterministic action is ``tanh(mean)``)."""
    p = params["params"] if "params" in params else params
    body = p["_Body_0"]
    layers = [body[f"Dense_{i}"] for i in range(len(body))] + [p["Dense_0"]]
    out = {}
    for i, d in enumerate(layers):
        out[f"W{i}"] = np.asarray(d["kernel"], np.float32)
        out[f"b{i}"] = np.asarray(d["bias"], np.float32)
    return out


def engine_actors(folder: Path) -> List[Dict[str, Any]]:
    """Every run's final actor of an engine run folder (params/run*.msgpack) as weight dicts."""
    from flax import serialization

    from expectjax.layout import RunFolder

    rf = RunFolder(folder)
    out = []
    for r in rf.read_runs():
        d = serialization.msgpack_restore(rf.params(r["index"], r["name"]).read_bytes())
        if int(np.asarray(d.get("head", 0))) != 0:
            raise ValueError("only one-head actors are compared here")
        out.append({"seed": r["seed"], "weights": flax_actor_weights(d["actor"])})
    return out


def mjx_scores(weights: List[Dict[str, np.ndarray]], episodes: int, seed: int, env: str = DEFAULT_ENV) -> np.ndarray:
    """(P, episodes) returns of P MLP actors on MJX ``env`` (default hopper; the engine's env and defaults), all
    policies in one vmapped rollout (expectjax.evaluate's evaluator: deterministic actions,
    episodes end at termination or the 1000-step limit)."""
    import jax
    import jax.numpy as jnp

    from expectjax import config as config_lib
    from expectjax import evaluate
    from expectjax.envs.registry import make_env

    gym_id(env)
    env = make_env(config_lib.make(env=env))
    n = len([k for k in weights[0] if k.startswith("W")])

    def act(w, obs, head):
        h = obs
        for i in range(n):
            h = h @ w[f"W{i}"] + w[f"b{i}"]
            h = jnp.maximum(h, 0.0) if i < n - 1 else jnp.tanh(h)
        return h  # the control range of every env in ENVS is [-1, 1]

    ev = evaluate.make_evaluator(env, act)
    stacked = {k: jnp.stack([jnp.asarray(w[k]) for w in weights]) for k in weights[0]}
    ref = jnp.asarray(env.uset.reference, jnp.float32)[None]
    heads = jnp.zeros((len(weights),), jnp.int32)
    rets = ev.returns_runs(stacked, heads, ref, jax.random.key(seed), episodes=episodes, chunk_size=episodes)
    return np.asarray(rets)[:, 0, :]


def cmd_cross(a: Args) -> int:
    """The 2x2 table's cells: every final policy of both sides scored on C MuJoCo and on MJX.

    C MuJoCo: ``expectjax.cross_engine.mujoco_returns`` (Gymnasium's ``<Env>-v4`` started from the
    engine's reset states of ``split(key(CROSS_SEED), episodes)``). MJX: :func:`mjx_scores`, every policy in one
    vmapped rollout from those same reset states (what ``cross_engine.mjx_returns`` computes for
    one policy, without its one compile per policy). Every policy plays the same episodes."""
    from expectjax import cross_engine

    root = Path(a.root)
    policies = []  # (algo, trained_on, seed, weights)
    for algo in a.algos:
        for r in (read_sb3(root, algo) if "sb3" in a.sides else ()):
            policies.append((algo, "sb3", r["seed"], dict(np.load(root / "sb3" / algo / f"actor_seed{r['seed']}.npz"))))
        folder = root / "expectjax" / algo
        if "expectjax" in a.sides and (folder / "summary.json").exists():
            policies += [(algo, "expectjax", e["seed"], e["weights"]) for e in engine_actors(folder)]
    if not policies:
        print(f"cross: no finished runs under {root}", file=sys.stderr)
        return 2
    path = root / "cross.json"
    old = json.loads(path.read_text()) if path.exists() else {"rows": []}
    if old.get("episodes", a.episodes) != a.episodes:
        print(f"cross: {path} has {old['episodes']} episodes per cell, not {a.episodes}: remove it or match it",
              file=sys.stderr)
        return 2
    cell = lambda r: (r["algo"], r["trained_on"], r["seed"], r["scored_on"])  # noqa: E731
    have = set() if a.rescore else {cell(r) for r in old["rows"]}
    todo = {sim: [p for p in policies if (p[0], p[1], p[2], sim) not in have] for sim in a.sims}
    rows = []
    t0 = time.time()
    scorer = {"mujoco": "expectjax.cross_engine.mujoco_returns",
              "mjx": "peer_sb3.mjx_scores (expectjax.evaluate.make_evaluator)"}
    if "mujoco" in a.sims:
        for algo, tr, seed, w in todo["mujoco"]:
            # the engine's initial states written into C MuJoCo: the MJX episodes' starts
            rets = np.asarray(cross_engine.mujoco_returns(mlp_actor_numpy(w), a.env, a.episodes, CROSS_SEED),
                              np.float64).tolist()
            rows.append({"algo": algo, "trained_on": tr, "seed": seed, "scored_on": "mujoco", "scorer": scorer["mujoco"],
                         "mean": float(np.mean(rets)), "returns": rets})
    if "mjx" in a.sims and todo["mjx"]:  # all policies in one program (cross_engine.mjx_returns compiles one per policy)
        for (algo, tr, seed, w), m in zip(todo["mjx"], mjx_scores([p[3] for p in todo["mjx"]], a.episodes, CROSS_SEED, a.env)):
            rows.append({"algo": algo, "trained_on": tr, "seed": seed, "scored_on": "mjx", "scorer": scorer["mjx"],
                         "mean": float(m.mean()), "returns": m.tolist()})
    value_rows, n_value = old.get("value_rows", []), 0
    if a.value and "mjx" in a.sims:  # each policy's own critics along the same MJX episodes
        from experiments import peer_value

        value_rows, n_value = peer_value.cross_value_rows(root, policies, a.episodes, a.env, settings_of(a)["gamma"],
                                                          value_rows, a.rescore)
    # merged into cross.json: a cell scored again replaces its old row
    new = {cell(r) for r in rows}
    rows = [r for r in old["rows"] if cell(r) not in new] + rows
    _write_json(path, {"episodes": a.episodes, "seed": CROSS_SEED, "rows": rows,
                       **({"value_rows": value_rows} if value_rows else {}),
                       "wall_s": round(old.get("wall_s", 0.0) + time.time() - t0, 1)})
    print(f"wrote {path} ({len(new)} cells scored, {len(rows)} in all; {n_value} value rows scored, "
          f"{len(value_rows)} in all; {time.time() - t0:.0f} s)")
    return 0


# --------------------------------------------------------------------------- report
EQUIV_MARGIN = 0.10  # the equivalence margin of the TOST, a fraction of the SB3 side's mean, fixed in advance
POWER = 0.80  # the power at which the minimum detectable difference is given (two-sided, alpha 0.05)


def returns_at(curves: Dict[str, Any], step: int) -> np.ndarray:
    """Each seed's evaluation return at env step ``step``, as measured (seeds in numeric order)."""
    i = curves["steps"].index(step)
    return np.asarray([v[i] for _, v in sorted(curves["per_seed"].items(), key=lambda kv: int(kv[0]))], np.float64)


def compare(a_vals, b_vals, seed: int = 0) -> Dict[str, Any]:
    """mean +- SE of both samples, Welch's t-test and the bootstrap interval of mean(a) - mean(b);
    with 2 or more values a side also the smallest difference Welch's test detects with
    ``POWER`` at these SDs and seeds (``mde``) and the equivalence test (TOST, Welch) within
    ``EQUIV_MARGIN`` x mean(b), b the reference (SB3) side (``tost``)."""
    from experiments.common import min_detectable_diff, tost_welch

    a_vals, b_vals = np.asarray(a_vals, np.float64), np.asarray(b_vals, np.float64)
    ma, sa = mean_se(a_vals)
    mb, sb = mean_se(b_vals)
    out = {"a": {"mean": ma, "se": sa, "n": len(a_vals)}, "b": {"mean": mb, "se": sb, "n": len(b_vals)},
           "welch": welch(a_vals, b_vals), "bootstrap": bootstrap_diff(a_vals, b_vals, seed=seed)}
    if len(a_vals) > 1 and len(b_vals) > 1:
        sd_a, sd_b = float(a_vals.std(ddof=1)), float(b_vals.std(ddof=1))
        out["mde"] = {"power": POWER, "alpha": 0.05, "sd_a": sd_a, "sd_b": sd_b,
                      "diff": min_detectable_diff(sd_a, sd_b, len(a_vals), len(b_vals), power=POWER),
                      "test": "two-sided Welch t (df estimated), normal populations at the samples' SDs"}
        out["tost"] = {"margin_frac_of_b": EQUIV_MARGIN, **tost_welch(a_vals, b_vals, EQUIV_MARGIN * abs(mb))}
    return out


def cmd_report(a: Args) -> int:
    """summary.json, table.md, curves.csv and curves_<algo>.png. The two sides are compared at
    the largest evaluation step both have (the final step once both finished), a side still
    running (engine: all seeds, fewer steps) or cut short (SB3: fewer seeds) says so."""
    from expectjax import plots

    root, res = Path(a.root), Path(a.results)
    res.mkdir(parents=True, exist_ok=True)
    cpu = cpu_seconds(root / "cpu.log")
    summary: Dict[str, Any] = {"family": a.family, "table": a.table, "settings": settings_of(a),
                               **({"env": a.env} if a.env != DEFAULT_ENV else {}),
                               "residual_differences": residual_differences(a.family, a.env),
                               "methods": {}, "cpu_s": cpu}
    csv = ["method,engine,seed,step,return"]
    for algo in a.algos:
        ct = curves_table(root, algo, a.env)
        if not ct:
            continue
        entry: Dict[str, Any] = {}
        fig_curves = {}
        for eng, c in ct.items():
            last = c["steps"][-1]
            vals = returns_at(c, last)
            m, se = mean_se(vals)
            entry[eng] = {"steps": c["steps"], "per_seed": {str(k): v for k, v in c["per_seed"].items()},
                          "last_step": last, "at_last_step": vals.tolist(), "mean": m, "se": se,
                          "finished": c["finished"], "wall_s": c["wall_s"], "cpu_s": cpu.get(f"{eng} {algo}"),
                          "simulator": c["simulator"], **({"compile_s": c["compile_s"]} if "compile_s" in c else {}),
                          **({"eval_wall_s": c["eval_wall_s"]} if "eval_wall_s" in c else {}),
                          **({"final_point_source": c["final_point_source"]} if c.get("final_point_source") else {})}
            for sd, v in sorted(c["per_seed"].items()):
                csv += [f"{algo},{eng},{sd},{st},{x}" for st, x in zip(c["steps"], v)]
            mat = np.asarray([v for _, v in sorted(c["per_seed"].items())], np.float64)
            cm, cse = plots.mean_se(mat, axis=0)
            fig_curves[f"{eng}, evaluated on {c['simulator'].split(' (')[0]} (n={mat.shape[0]})"] = (c["steps"], cm, cse)
        summary["methods"][algo] = entry
        plots.learning_curves(fig_curves, title=f"{ENVS[a.env][1]}, {algo}: mean +- SE over seeds",
                              ylabel="deterministic evaluation return", path=res / f"curves_{algo}.png")
    cross = root / "cross.json"
    md = report_tables(summary, json.loads(cross.read_text()) if cross.exists() else None)
    _write_json(res / "summary.json", summary)
    (res / "curves.csv").write_text("\n".join(csv) + "\n")
    (res / "table.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


def cmd_restat(a: Args) -> int:
    """The statistics and tables again from a results folder's committed ``summary.json`` and
    ``cross.json`` (no run folders, no training): summary.json and table.md rewritten, the
    figures and curves.csv left as they are."""
    from expectjax.io import json_default, write_text_atomic

    res = Path(a.results)
    text = (res / "summary.json").read_text()
    summary = json.loads(text)
    cross = res / "cross.json"
    md = report_tables(summary, json.loads(cross.read_text()) if cross.exists() else None)
    lines = text.splitlines()
    indent = len(lines[1]) - len(lines[1].lstrip(" ")) if len(lines) > 1 else 2  # the file's own indentation
    write_text_atomic(res / "summary.json", json.dumps(summary, indent=indent or 2, default=json_default))
    (res / "table.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    return 0


def report_tables(summary: Dict[str, Any], cross: Optional[Dict[str, Any]]) -> List[str]:
    """table.md's lines from the summary's per-seed returns (and the cross step's rows); the
    comparisons (``expectjax_minus_sb3``, ``cross``, ``cross_sim_gap``) are (re)computed into
    ``summary``."""
    md = ["| method | engine (curve simulator) | seeds | last step | return there (mean +- SE) | wall s | CPU s |",
          "|---|---|---:|---:|---:|---:|---:|"]
    cmp_md = ["| method | step | expectjax - sb3 | Welch t (df) | Welch p | bootstrap 95% CI |",
              "|---|---:|---:|---:|---:|---:|"]
    for algo, entry in summary["methods"].items():
        for eng in [e for e in ENGINES if e in entry]:
            c = entry[eng]
            last, vals = c["last_step"], np.asarray(c["at_last_step"], np.float64)
            state = "" if c["finished"] else " (running)"
            if (c.get("final_point_source") or "").startswith("cross"):
                state = " (cross step's MJX episodes)"
            cs = c.get("cpu_s")
            md.append(f"| {algo} | {eng} ({c['simulator']}) | {len(vals)} | {last}{state} | {c['mean']:.0f} +- "
                      f"{c['se']:.0f} | {c['wall_s'] or float('nan'):.0f} | {'-' if cs is None else f'{cs:.0f}'} |")
        if "sb3" in entry and "expectjax" in entry:
            common = sorted(set(entry["sb3"]["steps"]) & set(entry["expectjax"]["steps"]))
            if common:
                step = common[-1]
                c = compare(returns_at(entry["expectjax"], step), returns_at(entry["sb3"], step))
                entry["expectjax_minus_sb3"] = {"step": step, **c}
                cmp_md.append(f"| {algo} | {step} | {c['bootstrap']['diff']:.0f} | {c['welch']['t']:.2f} "
                              f"({c['welch']['df']:.1f}) | {c['welch']['p']:.3f} | "
                              f"[{c['bootstrap']['lo']:.0f}, {c['bootstrap']['hi']:.0f}] |")
    md += ["", "Each side's evaluation on its own simulator, compared at the largest step both have:", "", *cmp_md]
    if cross is not None:
        md += ["", *cross_table(cross, summary)]
        from experiments import peer_value

        md += peer_value.value_table(cross, summary)  # no lines where cross.json has no value rows
    else:
        md += ["", "Cross-engine 2x2 table: pending (`python experiments/peer_sb3.py cross root=...`, then report)."]
    md += ["", *power_table(summary)]
    return md


def power_table(summary: Dict[str, Any]) -> List[str]:
    """What the comparisons could have seen: per comparison of the two trainers (each side on its
    own simulator; the final policies on C MuJoCo and on MJX), the minimum detectable difference
    and the TOST at ``EQUIV_MARGIN`` of the SB3 side's mean."""
    rows = []
    for algo, entry in summary["methods"].items():
        if "expectjax_minus_sb3" in entry:
            c = entry["expectjax_minus_sb3"]
            rows.append((algo, f"own simulators, step {c['step']}", c))
        for sim, c in (summary.get("cross") or {}).get(algo, {}).items():
            rows.append((algo, f"final policies on {'C MuJoCo' if sim == 'mujoco' else 'MJX'}", c))
    rows = [r for r in rows if "mde" in r[2]]
    if not rows:
        return []
    pct = f"{EQUIV_MARGIN:.0%}".replace("%", " %")
    md = [f"What these samples can detect (expectjax - sb3): MDE, the smallest true difference the two-sided "
          f"Welch test at alpha 0.05 finds with {POWER:.0%} power at these SDs and seeds".replace("%", " %")
          + f"; TOST, two one-sided Welch tests of |difference| < {pct} of the SB3 mean (margin fixed in advance; "
          f"equivalence shown when p < 0.05, i.e. the 90 % interval lies inside +-margin):", "",
          "| method | compared | seeds | expectjax - sb3 | SB3 mean | MDE (80 % power) | MDE / SB3 mean "
          "| margin | 90 % CI | TOST p | equivalent |",
          "|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---|"]
    for algo, what, c in rows:
        t, mb = c["tost"], c["b"]["mean"]
        md.append(f"| {algo} | {what} | {c['a']['n']} + {c['b']['n']} | {t['diff']:.0f} | {mb:.0f} | "
                  f"{c['mde']['diff']:.0f} | {c['mde']['diff'] / abs(mb):.0%} | {t['margin']:.0f} | "
                  f"[{t['ci'][0]:.0f}, {t['ci'][1]:.0f}] | {t['p']:.2f} | {'yes' if t['equivalent'] else 'no'} |"
                  .replace("%", " %"))
    return md


def cross_table(cross: Dict[str, Any], summary: Dict[str, Any]) -> List[str]:
    """The 2x2 (trained by x scored on) table per method, mean +- SE over seeds, and the
    difference of the two trainers on each simulator (Welch p, bootstrap CI)."""
    rows = cross["rows"]
    md = [f"Final policies on both simulators ({cross['episodes']} deterministic episodes per policy), mean +- SE "
          "over seeds:", "",
          "| method | trained by | on C MuJoCo | on MJX |", "|---|---|---:|---:|"]
    summary["cross"] = {}
    for algo in sorted({r["algo"] for r in rows}):
        cells = {}
        for tr in ENGINES:
            for sim in ("mujoco", "mjx"):
                v = [r["mean"] for r in rows if r["algo"] == algo and r["trained_on"] == tr and r["scored_on"] == sim]
                cells[(tr, sim)] = v
            if cells[(tr, "mujoco")]:
                f = lambda v: "%.0f +- %.0f" % mean_se(v) if v else "-"  # noqa: E731
                md.append(f"| {algo} | {tr} | {f(cells[(tr, 'mujoco')])} | {f(cells[(tr, 'mjx')])} |")
        summary["cross"][algo] = {}
        for sim in ("mujoco", "mjx"):
            a, b = cells[("expectjax", sim)], cells[("sb3", sim)]
            if len(a) > 1 and len(b) > 1:
                summary["cross"][algo][sim] = compare(a, b)
    md += ["", "Per policy, MJX minus C MuJoCo from the same initial states (mean +- SE over policies of the "
           f"{cross['episodes']}-episode means' difference; largest |difference| of those means and of single "
           "episodes):",
           "", "| method | trained by | policies | MJX - C MuJoCo | max abs (mean) | max abs (one episode) |",
           "|---|---|---:|---:|---:|---:|"]
    summary["cross_sim_gap"] = {}
    for algo in sorted({r["algo"] for r in rows}):
        for tr in ENGINES:
            by = {sim: {r["seed"]: r for r in rows if r["algo"] == algo and r["trained_on"] == tr
                        and r["scored_on"] == sim} for sim in ("mujoco", "mjx")}
            both = sorted(set(by["mujoco"]) & set(by["mjx"]))
            if both:
                d = np.asarray([by["mjx"][sd]["mean"] - by["mujoco"][sd]["mean"] for sd in both])
                ep = [np.abs(np.asarray(by["mjx"][sd]["returns"]) - np.asarray(by["mujoco"][sd]["returns"])).max()
                      for sd in both
                      if len(by["mjx"][sd].get("returns", [])) == len(by["mujoco"][sd].get("returns", [])) > 0]
                m, se = mean_se(d)
                summary["cross_sim_gap"][f"{algo} {tr}"] = {"seeds": both, "mjx_minus_mujoco": d.tolist(),
                                                            **({"max_abs_episode": float(max(ep))} if ep else {})}
                md.append(f"| {algo} | {tr} | {len(both)} | {m:.1f} +- {se:.1f} | {np.abs(d).max():.1f} | "
                          f"{f'{max(ep):.1f}' if ep else '-'} |")
    md += ["", "| method | scored on | expectjax - sb3 | Welch p | bootstrap 95% CI |", "|---|---|---:|---:|---:|"]
    for algo, d in summary["cross"].items():
        for sim, c in d.items():
            md.append(f"| {algo} | {sim} | {c['bootstrap']['diff']:.0f} | {c['welch']['p']:.3f} | "
                      f"[{c['bootstrap']['lo']:.0f}, {c['bootstrap']['hi']:.0f}] |")
    return md


def cmd_settings(a: Args) -> int:
    s = settings_of(a)
    print(json.dumps(s, indent=1))
    for algo in a.algos:
        print(f"\n{algo} engine: python -m expectjax.run " + " ".join(engine_overrides(algo, a.seeds, "OUT", s, a.env)))
        noise = f"action_noise=NormalActionNoise(0, {s['expl_noise']}), " if FAMILIES[a.family].action_noise else ""
        kw = sb3_kwargs(algo, s)
        cls = FAMILIES[a.family].sb3_class
        if "critic_learning_rate" in kw:
            cls = f"td3_with_critic_rate({cls})"
        print(f"{algo} sb3: {cls}('MlpPolicy', gymnasium.make({gym_id(a.env)!r}), {noise}" + ", ".join(f"{k}={v!r}" for k, v in kw.items()) + ")")
    return 0


COMMANDS = {"sb3": cmd_sb3, "engine": cmd_engine, "cross": cmd_cross, "report": cmd_report, "restat": cmd_restat,
            "settings": cmd_settings}


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help") or argv[0] not in COMMANDS:
        print(__doc__)
        if argv and argv[0] not in ("-h", "--help"):
            print(f"unknown subcommand {argv[0]!r}; accepted: {', '.join(COMMANDS)}", file=sys.stderr)
            return 2
        return 0
    from expectjax.errors import ConfigError

    try:
        a = parse_args(argv[1:])
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return COMMANDS[argv[0]](a)


if __name__ == "__main__":
    sys.exit(main())
