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
results in experiments/results/peer_sb3_hopper_paper/ (td3_single, 5 seeds a side, 60k steps,
run 2026-12-23) and, with ``results=experiments/results/peer_sb3_hopper_paper_twin``, in
peer_sb3_hopper_paper_twin/ (td3, the same budget, run 2026-12-25). SB3's TD3 has one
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

# This script is the command line (the subcommands, ``main``, ``settings``); the rest lives beside
# it, each module importing only those above it in this list (their names are importable from
# here too, as they always were):
#   peer_settings.py  the envs, the tables, Family, the two translations, the residual differences, Args
#   peer_weights.py   the actor / critic layout both sides share (SB3 models, engine run folders)
#   peer_runner.py    SB3 training, engine training, the run folders' readers, the cross step
#   peer_stats.py     mean +- SE, Welch, bootstrap, compare (MDE and TOST through common.py)
#   peer_figures.py   the curves figures (matplotlib)
#   peer_value.py     the value bias of both sides' policies with their own critics (cross, report;
#                     imported by the runner and the report when needed, it imports the layers above)
#   peer_report.py    report / restat: summary.json, table.md, curves.csv
# A name the runner looks up (gym_eval, train_sb3, mjx_scores) is replaced in peer_runner, not here.

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Sequence

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from experiments.peer_figures import curves_figure  # noqa: E402,F401
from experiments.peer_report import cmd_report, cmd_restat, cross_table, power_table, report_tables  # noqa: E402,F401
from experiments.peer_runner import (  # noqa: E402,F401
    CROSS_SEED, _write_json, cmd_cross, cmd_engine, cmd_sb3, cpu_seconds, curves_table, gym_eval, mjx_scores,
    read_engine, read_sb3, sb3_algorithm, td3_with_critic_rate, train_sb3)
from experiments.peer_settings import (  # noqa: E402,F401
    ALGOS, DEFAULT_ENV, DEFAULT_ROOT, DEFAULT_TABLE, ENGINE_ENV, ENGINES, ENVS, FAMILIES, GYM_ENV,
    PAPER_LEARNING_STARTS, PAPER_RESULTS, PAPER_SETTINGS, RESIDUAL_DIFFERENCES, RESULTS, SAC_ALGOS,
    SAC_RESIDUAL_DIFFERENCES, SAC_RESULTS, SAC_SETTINGS, SETTINGS, SIMS, Args, Family, Table, _COMMON_DIFFERENCES,
    _engine_common, _engine_tail, _sac_engine_keys, _sac_sb3_keys, _td3_engine_keys, _td3_sb3_keys, engine_overrides,
    env_results, env_root, family_of, gym_id, parse_args, residual_differences, sb3_kwargs, settings_of)
from experiments.peer_stats import EQUIV_MARGIN, POWER, bootstrap_diff, compare, mean_se, returns_at, welch  # noqa: E402,F401
from experiments.peer_weights import (  # noqa: E402,F401
    _linear_arrays, engine_actors, flax_actor_weights, mlp_actor, mlp_actor_jax, mlp_actor_numpy, mlp_critics,
    sb3_actor_weights, sb3_critic_weights)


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
