"""Robust grid evaluation (the M2TD3 protocol): worst case and average over an uncertainty set,
the impure shell: ``python -m expectjax.evaluate run=FOLDER``, :func:`evaluate_run_folder` /
:func:`evaluate_runs` (a training folder's runs in, eval.json and eval.csv out) and the choice of
engine (MJX or MuJoCo C, :func:`compare_engines` for both).

The protocol and the pure evaluator (jax only, no I/O) are :mod:`expectjax.evaluation.core`
(:func:`make_evaluator`, :func:`summarize`, the value-estimation-bias diagnostic); the chunked
runner that plays its chunk programs from a Python loop, and the same slots on MuJoCo C, is
:mod:`expectjax.evaluation.runner` (:func:`run_slots`, :func:`evaluate_grid`,
:func:`evaluate_nominal`, :func:`grid_and_reference`). Their names are importable from here
too (``from expectjax.evaluate import make_evaluator``).

AutoExpectRL (``algo=auto``), ``auto_eval=best_return`` (default): "in the testing phase the
best arm is chosen to maximize the reward" (paper, App. C). Every head is evaluated on the same
slots; each run reports every head's nominal, worst and average scores (``heads`` in eval.json)
and, as its own scores, those of its best head: the highest grid average (mean_k R_k), or the
highest nominal mean where there is no grid. ``auto_eval=best_weight`` evaluates only the head
the bandit weights most at the end of training (what ``head`` in the run's parameters file
names). Which runs choose among heads is asked in one place, :func:`bandit_heads`.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import sys
import time
from pathlib import Path
from typing import Any, Optional, Sequence

import jax
import numpy as np

from expectjax import compile_cache
from expectjax.envs.robust import UncertaintySetLike
from expectjax.errors import EvalError
from expectjax.evaluation.core import (  # noqa: F401  (re-exported: the names this module always had)
    VALUE_STATS,
    VALUE_TAIL,
    Evaluator,
    critic_label,
    episode_keys,
    make_evaluator,
    policy_fn,
    slot_layout,
    summarize,
    summarize_value,
    value_fn,
    value_horizon,
)
from expectjax.evaluation.core import json_float as _num
from expectjax.evaluation.core import set_dim as _set_dim
from expectjax.evaluation.runner import (  # noqa: F401  (re-exported)
    CPU_MEMORY_BYTES,
    DEVICE_MEMORY_FRACTION,
    MAX_DEFAULT_CHUNK,
    SLOT_BYTES_FACTOR,
    GridResult,
    NominalResult,
    balanced_chunk,
    bytes_per_slot,
    c_grid_and_reference,
    default_chunk_size,
    default_memory_bytes,
    evaluate_grid,
    evaluate_nominal,
    grid_and_reference,
    run_slots,
)
from expectjax.io import write_json_atomic, write_text_atomic
from expectjax.layout import RunFolder, sweep_columns_of, swept

__all__ = [
    "Evaluator",
    "GridResult",
    "NominalResult",
    "make_evaluator",
    "policy_fn",
    "episode_keys",
    "slot_layout",
    "default_chunk_size",
    "bytes_per_slot",
    "summarize",
    "evaluate_grid",
    "evaluate_nominal",
    "grid_and_reference",
    "load_run_folder",
    "LoadedRuns",
    "evaluate_run_folder",
    "evaluate_runs",
    "c_grid_and_reference",
    "compare_engines",
    "EvalArgs",
    "main",
]

AUTO_EVAL = ("best_return", "best_weight")
ENGINES = ("mjx", "mujoco", "both")  # engine=: the physics the policies are evaluated on


# ------------------------------------------------------------------------------ impure shell
@dataclasses.dataclass
class EvalArgs:
    run: Optional[str] = None  # a finished output folder of `python -m expectjax.run` (required)
    grid: int = 10  # points per dimension of the uncertainty set (protocol: 10)
    episodes: int = 30  # episodes per grid point and at the nominal omega (protocol: 30)
    chunk: Optional[int] = None  # slots per policy per program call (default: from a memory estimate)
    seed: int = 0  # evaluation key: episode e starts from split(key(seed), episodes)[e] at every point
    episode_length: Optional[int] = None  # cap on steps per episode (default: the env's 1000); for smoke tests
    memory_mb: Optional[int] = None  # memory budget of the default chunk (default: 1/4 of the device's, 1 GiB on CPU)
    nominal_only: bool = False  # skip the grid (what Table 1 needs)
    auto_eval: str = "best_return"  # algo=auto: best_return (every head, the best reported) | best_weight (the bandit's head only)
    engine: str = "mjx"  # mjx (eval.json) | mujoco: Gymnasium's C MuJoCo (eval_mujoco.json) | both (+ eval_engines.json)
    progress: bool = True  # tqdm bar over chunks (stderr)


EVAL_FIELDS = tuple(f.name for f in dataclasses.fields(EvalArgs))
USAGE = """usage: python -m expectjax.evaluate run=OUTPUT_FOLDER [grid=10] [episodes=30] [chunk=N] [seed=0]
(installed: expectjax-evaluate run=OUTPUT_FOLDER ...)

Evaluates every run of a finished training folder (one vmapped program) on its env's
uncertainty set: per-point mean returns R_k, worst case min_k R_k, average mean_k R_k, and the
nominal score at the reference omega. Writes eval.json and eval.csv into the folder.
engine=mujoco plays the same policies, episodes and initial states on Gymnasium's C MuJoCo
(<Env>-v4, float64, the XML's solver) and writes eval_mujoco.json / eval_mujoco.csv;
engine=both writes both and eval_engines.json (MJX and C side by side, their differences).

Keys (default):"""


def parse_args(argv: Sequence[str]) -> EvalArgs:
    from expectjax.config import parse_dotlist

    args: EvalArgs = parse_dotlist(argv, EvalArgs, error=EvalError, example="run=runs/hopper1-td3 grid=10")
    validate_args(args)
    return args


def validate_args(a: EvalArgs) -> None:
    if not a.run:
        raise EvalError("run= is required: the output folder of a finished `python -m expectjax.run`")
    check_run_folder(a.run)
    if a.grid < 2:
        raise EvalError(f"grid must be >= 2 points per dimension (protocol: 10); got {a.grid}")
    if a.episodes < 1:
        raise EvalError(f"episodes must be >= 1 (protocol: 30); got {a.episodes}")
    if a.chunk is not None and a.chunk < 1:
        raise EvalError(f"chunk must be >= 1 slots; got {a.chunk}")
    if a.episode_length is not None and a.episode_length < 1:
        raise EvalError(f"episode_length must be >= 1; got {a.episode_length}")
    if a.memory_mb is not None and a.memory_mb < 1:
        raise EvalError(f"memory_mb must be >= 1; got {a.memory_mb}")
    if a.auto_eval not in AUTO_EVAL:
        raise EvalError(f"auto_eval={a.auto_eval!r} is not known; accepted: {', '.join(AUTO_EVAL)}")
    if a.engine not in ENGINES:
        raise EvalError(f"engine={a.engine!r} is not known; accepted: {', '.join(ENGINES)}")
    if a.engine != "mjx":
        check_c_engine(RunFolder(a.run).read_config().get("env"), a.engine)


def check_c_engine(env_name, engine: str) -> None:
    """engine=mujoco / both needs an env with a Gymnasium v4 counterpart (not the toy): its
    record's capability."""
    from expectjax.envs import records
    from expectjax.mujoco_c import GYM_IDS

    try:
        ok = records.GYM_REFERENCE in records.capabilities(str(env_name))
    except KeyError:
        ok = False
    if not ok:
        raise EvalError(f"engine={engine} needs a MuJoCo env ({', '.join(GYM_IDS)} or one of their sets); "
                        f"this run's env is {env_name!r}")


def check_run_folder(folder) -> Path:
    p = Path(folder)
    if not p.is_dir():
        raise EvalError(f"run={str(folder)!r}: no such folder")
    rf = RunFolder(p)
    missing = [f.name for f in (rf.config, rf.runs) if not f.is_file()]
    if missing:
        raise EvalError(f"run={str(folder)!r} is not a training output folder: missing {', '.join(missing)}")
    absent = [str(rf.params(r["index"], r["name"]).relative_to(p)) for r in rf.read_runs()
              if not rf.params(r["index"], r["name"]).is_file()]
    if absent:
        raise EvalError(f"run={str(folder)!r} is not finished: missing {', '.join(absent[:3])}"
                        + (f" and {len(absent) - 3} more" if len(absent) > 3 else ""))
    return p


@dataclasses.dataclass
class LoadedRuns:
    config: Any
    env: Any
    trainer: Any
    runs: list  # runs.json rows
    actor: Any  # actor params stacked on a leading run axis
    head: np.ndarray  # (R,) int32
    critic: Any = None  # critic params stacked on a leading run axis (None: no value diagnostic)


def load_run_folder(folder) -> LoadedRuns:
    """Config, env, trainer and every run's actor parameters (stacked) of a training folder."""
    from flax import serialization

    from expectjax import config as config_lib
    from expectjax.envs.registry import make_env
    from expectjax.train import make_train

    rf = RunFolder(check_run_folder(folder))
    config = config_lib.from_dict(rf.read_config())
    runs = rf.read_runs()
    env = make_env(config)
    trainer = make_train(config, env)
    actors, critics, heads = [], [], []
    for r in runs:
        blob = rf.params(r["index"], r["name"]).read_bytes()
        d = serialization.msgpack_restore(blob)
        actors.append(d["actor"])
        critics.append(d["critic"])
        heads.append(int(np.asarray(d["head"])))
    stack = lambda *xs: np.stack([np.asarray(x) for x in xs])  # noqa: E731
    actor = jax.tree_util.tree_map(stack, *actors)
    critic = jax.tree_util.tree_map(stack, *critics)
    return LoadedRuns(config, env, trainer, runs, actor, np.asarray(heads, np.int32), critic)


def bandit_heads(config) -> Optional[int]:
    """How many policy heads a run of ``config`` chooses among at evaluation (``auto_eval=``):
    AutoExpectRL's, one per arm; None for an algorithm with one policy per run. The family's
    registry entry says (``expectjax.algos.head_alphas``)."""
    from expectjax import algos as algos_lib

    arms = algos_lib.head_alphas(config)
    return None if arms is None else len(arms)


def evaluate_run_folder(folder, grid: int = 10, episodes: int = 30, *, seed: int = 0, chunk: Optional[int] = None,
                        episode_length: Optional[int] = None, memory_mb: Optional[int] = None,
                        nominal_only: bool = False, progress: bool = True, write: bool = True, mesh=None,
                        auto_eval: str = "best_return", engine: str = "mjx") -> dict:
    """Evaluates every run of a finished training folder and (``write``) writes eval.json and
    eval.csv into it (atomically). Returns the eval.json dict.

    The grid and the reference omega are evaluated together: one compiled program, all runs
    vmapped. A base env with no uncertainty set (D = 0) gets the nominal evaluation only.
    ``mesh``: the slots split over its devices (:func:`run_slots`). ``auto_eval``: which heads of
    an AutoExpectRL run are evaluated (module docstring). ``engine``: see :func:`evaluate_runs`.
    """
    validate_args(EvalArgs(run=str(folder), grid=grid, episodes=episodes, chunk=chunk, seed=seed,
                           episode_length=episode_length, memory_mb=memory_mb, auto_eval=auto_eval, engine=engine))
    t0 = time.time()
    return evaluate_runs(load_run_folder(folder), folder, grid, episodes, seed=seed, chunk=chunk,
                         episode_length=episode_length, memory_mb=memory_mb, nominal_only=nominal_only,
                         progress=progress, write=write, mesh=mesh, t0=t0, auto_eval=auto_eval, engine=engine)


def evaluate_runs(loaded: LoadedRuns, folder, grid: int = 10, episodes: int = 30, *, seed: int = 0,
                  chunk: Optional[int] = None, episode_length: Optional[int] = None, memory_mb: Optional[int] = None,
                  nominal_only: bool = False, progress: bool = True, write: bool = True, mesh=None,
                  evaluator: Optional[Evaluator] = None, t0: Optional[float] = None,
                  auto_eval: str = "best_return", engine: str = "mjx", arrays: Optional[dict] = None) -> dict:
    """:func:`evaluate_run_folder` of runs held in memory: ``loaded`` carries the config, env,
    trainer, runs.json rows and the stacked actor parameters and heads (as
    :func:`load_run_folder` returns them, or as ``python -m expectjax.run eval=true`` holds them
    after training); eval.json and eval.csv go to ``folder``. ``evaluator``: one already built
    for this env and trainer (its compiled chunk programs are reused; default episode length).

    ``engine``: ``"mjx"`` (the engine's physics; eval.json / eval.csv), ``"mujoco"`` (the same
    policies, episodes and initial states on Gymnasium's C MuJoCo, :mod:`expectjax.cross_engine`;
    eval_mujoco.json / eval_mujoco.csv, no value diagnostic) or ``"both"`` (both files and
    eval_engines.json: :func:`compare_engines`; returns ``{"mjx": ..., "mujoco": ...,
    "comparison": ...}``). ``arrays``: a dict that receives the reported per-episode returns
    ``grid (R, K, E)`` and ``nominal (R, E)``.
    """
    t0 = time.time() if t0 is None else t0
    if engine == "both":
        kw = dict(grid=grid, episodes=episodes, seed=seed, chunk=chunk, episode_length=episode_length,
                  memory_mb=memory_mb, nominal_only=nominal_only, progress=progress, write=write, mesh=mesh,
                  auto_eval=auto_eval)
        am, ac = {}, {}
        res_m = evaluate_runs(loaded, folder, evaluator=evaluator, t0=t0, engine="mjx", arrays=am, **kw)
        res_c = evaluate_runs(loaded, folder, engine="mujoco", arrays=ac, **kw)
        comp = compare_engines(res_m, res_c, am, ac)
        comp["wall_s"] = round(time.time() - t0, 2)
        if write:
            write_json_atomic(RunFolder(folder).eval_engines_json, comp)
        return {"engine": "both", "mjx": res_m, "mujoco": res_c, "comparison": comp}
    if engine not in ("mjx", "mujoco"):
        raise EvalError(f"engine={engine!r} is not known; accepted: {', '.join(ENGINES)}")
    c_engine = engine == "mujoco"
    env = loaded.env
    uset: UncertaintySetLike = env.uset
    D = _set_dim(uset)
    nominal_only = nominal_only or D == 0
    names = list(uset.names)
    ref = np.asarray(uset.reference, np.float32).reshape(D)
    if D == 0 and progress:
        print(f"expectjax.evaluate: env {loaded.config.env!r} has no uncertainty set: nominal evaluation only",
              file=sys.stderr)
    gamma = float(loaded.config.gamma)
    value = loaded.critic is not None and not c_engine  # the value-estimation diagnostic (evaluation.core)
    if c_engine:
        ev = None
    elif evaluator is not None and episode_length is None and evaluator.with_value == value:
        ev = evaluator
    else:
        ev = make_evaluator(env, policy_fn(loaded.trainer), episode_length,
                            value_fn=value_fn(loaded.trainer) if value else None, gamma=gamma)
    R = len(loaded.runs)
    from expectjax import algos as algos_lib

    arms = algos_lib.head_alphas(loaded.config)  # a policy of bandit-chosen heads (auto): each head's alpha
    rule = None if arms is None else auto_eval  # auto_eval= as it applies here (None: one policy per run)
    H = len(arms) if rule == "best_return" else 1
    actor, head, critic = loaded.actor, loaded.head, loaded.critic
    if H > 1:  # every head of every run as a policy of its own: run-major, R * H policies
        rep = lambda t: jax.tree_util.tree_map(lambda x: np.repeat(np.asarray(x), H, axis=0), t)  # noqa: E731
        actor, critic = rep(actor), (rep(critic) if value else None)
        head = np.tile(np.arange(H, dtype=np.int32), R)
    if c_engine:
        points, grid_ret, nom_ret, chunk_used = c_grid_and_reference(
            loaded.trainer, env, actor, head, points_per_dim=grid, episodes=episodes, seed=seed,
            nominal_only=nominal_only, episode_length=episode_length, chunk_size=chunk, progress=progress,
            desc=f"eval {loaded.config.env} (mujoco)")
        episode_length_used = int(env.episode_length if episode_length is None else episode_length)
    else:
        points, grid_ret, nom_ret, chunk_used = grid_and_reference(  # (K, D), (R*H, K, E), (R*H, E)
            ev, (actor, critic) if value else actor, head, points_per_dim=grid, episodes=episodes,
            key=jax.random.key(seed), nominal_only=nominal_only, chunk_size=chunk,
            memory_bytes=None if memory_mb is None else memory_mb << 20, progress=progress,
            desc=f"eval {loaded.config.env}", mesh=mesh)
        episode_length_used = ev.episode_length
    if value:  # VALUE_STATS at the reference: (R*H, F, E)
        (grid_ret, _), (nom_ret, nom_stats) = grid_ret, nom_ret
    per_head = None
    if H > 1:
        grid_ret, nom_ret, per_head, best = _best_heads(grid_ret, nom_ret, R, H, nominal_only, arms)
        chosen = best
        if value:  # the diagnostic of the head that is reported
            nom_stats = np.asarray(nom_stats).reshape((R, H) + np.shape(nom_stats)[1:])[np.arange(R), best]
    else:
        chosen = loaded.head
    s = summarize(grid_ret) if not nominal_only else None
    out_runs = []
    for i, r in enumerate(loaded.runs):
        row = {"index": r["index"], "seed": r["seed"], **sweep_columns_of(r), "name": r["name"],
               "head": int(chosen[i]),
               "nominal": {"mean": _num(nom_ret[i].mean()), "std": _num(nom_ret[i].std()), "episodes": episodes}}
        if value:
            row["value_bias"] = summarize_value(nom_stats[i], gamma, episode_length_used, loaded.config.algo)
        if s is not None:
            row.update({
                "worst": _num(s["worst"][i]),
                "average": _num(s["average"][i]),
                "worst_point": points[s["worst_index"][i]].tolist(),
                "per_point_mean": [_num(x) for x in s["mean"][i]],
                "per_point_std": [_num(x) for x in s["std"][i]],
            })
        else:
            row.update({"worst": None, "average": None, "worst_point": None, "per_point_mean": None, "per_point_std": None})
        if rule is not None:
            row["auto_eval"] = rule
            row["bandit_head"] = int(loaded.head[i])  # the bandit's highest-weight head at the end of training
            if per_head is not None:
                row["heads"] = per_head[i]
        out_runs.append(row)
    result = {
        "run_folder": str(folder),
        "env": loaded.config.env,
        "algo": loaded.config.algo,
        "dr": loaded.config.dr,
        "nominal_only": bool(nominal_only),
        "set": {"name": uset.name, "names": names, "low": np.asarray(uset.low).tolist(),
                "high": np.asarray(uset.high).tolist(), "reference": ref.tolist()},
        "eval": {"grid": None if nominal_only else grid, "episodes": episodes, "seed": seed, "chunk": chunk_used,
                 "runs_per_program": len(loaded.runs) * H, "auto_eval": rule,
                 "engine": engine, "physics": C_PHYSICS if c_engine else MJX_PHYSICS.format(**_solver(env)),
                 "device": "cpu (MuJoCo C); policy on " + str(jax.devices()[0]) if c_engine else str(jax.devices()[0]),
                 "episode_length": episode_length_used, "points": int(points.shape[0]),
                 "compile_cache": compile_cache.stats(),
                 "protocol": "R_k = mean return over episodes at grid point k; worst = min_k R_k; average = mean_k R_k; "
                             "deterministic policy; episode e uses reset key split(key(seed), episodes)[e] at every point",
                 **({"value_bias": "at the reference omega: the critic's Q(s, mu(s)) averaged over the evaluation "
                                   "episodes' states against the discounted return G that followed them (states cut "
                                   "by the time limit within the discount horizon left out); q0 / g0 at the initial "
                                   "states"} if value else {})},
        "points": points.tolist(),
        "runs": out_runs,
        "wall_s": round(time.time() - t0, 2),
    }
    if arrays is not None:
        arrays.update(grid=np.asarray(grid_ret), nominal=np.asarray(nom_ret))
    if write:
        rf = RunFolder(folder)
        write_text_atomic(rf.eval_csv_of(engine), _csv_text(result, grid_ret, nom_ret))
        write_json_atomic(rf.eval_json_of(engine), result)
    return result


C_PHYSICS = "MuJoCo C through Gymnasium's <Env>-v4 (float64, the XML's solver settings)"
MJX_PHYSICS = "MJX (float32, {iterations} solver / {ls_iterations} line-search iterations)"


def _solver(env) -> dict:
    opt = getattr(getattr(env, "sys", None), "opt", None)
    return {"iterations": getattr(opt, "iterations", "no"), "ls_iterations": getattr(opt, "ls_iterations", "no")}


def compare_engines(res_m: dict, res_c: dict, arrays_m: dict, arrays_c: dict) -> dict:
    """eval_engines.json: per run, MJX and MuJoCo C side by side (nominal mean, worst, average,
    per-point means) with their differences (C - MJX), and the per-episode return differences
    of the same episodes (same initial states) at the reference and over the grid."""
    from expectjax.mujoco_c import episode_differences

    runs = []
    for i, (m, c) in enumerate(zip(res_m["runs"], res_c["runs"])):
        diff = lambda a, b: None if a is None or b is None else _num(b - a)  # noqa: E731
        row = {"index": m["index"], "seed": m["seed"], **sweep_columns_of(m), "name": m["name"],
               "head": {"mjx": m["head"], "mujoco": c["head"]},
               "nominal": {"mjx": m["nominal"]["mean"], "mujoco": c["nominal"]["mean"],
                           "difference": diff(m["nominal"]["mean"], c["nominal"]["mean"])}}
        same_head = m["head"] == c["head"]
        if same_head:
            row["nominal"]["episodes"] = episode_differences(arrays_m["nominal"][i], arrays_c["nominal"][i])
        for key in ("worst", "average"):
            row[key] = {"mjx": m[key], "mujoco": c[key], "difference": diff(m[key], c[key])}
        if m["per_point_mean"] is not None:
            row["worst_point"] = {"mjx": m["worst_point"], "mujoco": c["worst_point"]}
            row["per_point_mean"] = {"mjx": m["per_point_mean"], "mujoco": c["per_point_mean"],
                                     "difference": [diff(a, b) for a, b in zip(m["per_point_mean"], c["per_point_mean"])]}
            if same_head:
                row["grid_episodes"] = episode_differences(arrays_m["grid"][i], arrays_c["grid"][i])
        runs.append(row)
    return {"run_folder": res_m["run_folder"], "env": res_m["env"], "algo": res_m["algo"], "points": res_m["points"],
            "set": res_m["set"],
            "eval": {k: res_m["eval"][k] for k in ("grid", "episodes", "seed", "episode_length", "points")},
            "physics": {"mjx": res_m["eval"]["physics"], "mujoco": res_c["eval"]["physics"]},
            "protocol": "the same deterministic policies and episodes on both engines: episode e starts from the "
                        "engine's reset state of key split(key(seed), episodes)[e] on both; difference = MuJoCo C - "
                        "MJX; episodes: per-episode differences of the reported head (where both engines report "
                        "the same head)",
            "runs": runs}


def _best_heads(grid_ret, nom_ret, R: int, H: int, nominal_only: bool, arms):
    """Per run, every head's scores and the best head's returns (module docstring).

    ``grid_ret (R*H, K, E)`` and ``nom_ret (R*H, E)`` are run-major. Returns the best heads'
    ``(grid (R, K, E), nominal (R, E))``, per run the list of every head's scores, and the best
    head of each run (ties: the lowest index).
    """
    grid_ret = np.asarray(grid_ret).reshape((R, H) + np.shape(grid_ret)[1:])
    nom_ret = np.asarray(nom_ret).reshape(R, H, -1)
    nominal = nom_ret.mean(-1)  # (R, H)
    if nominal_only:
        score = nominal
    else:
        s = summarize(grid_ret)  # (R, H) worst / average
        score = s["average"]
    best = np.argmax(np.where(np.isfinite(score), score, -np.inf), axis=1).astype(np.int32)
    per_head = []
    for i in range(R):
        rows = []
        for h in range(H):
            rows.append({"head": h, "alpha": float(arms[h]), "nominal": _num(nominal[i, h]),
                         "worst": None if nominal_only else _num(s["worst"][i, h]),
                         "average": None if nominal_only else _num(s["average"][i, h]), "best": bool(h == best[i])})
        per_head.append(rows)
    idx = np.arange(R)
    return grid_ret[idx, best], nom_ret[idx, best], per_head, best


def _csv_text(result: dict, grid_ret: np.ndarray, nom_ret: np.ndarray) -> str:
    """One row per run x grid point (the nominal point alone when there is no grid)."""
    names = result["set"]["names"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    sweeps = [swept(r) for r in result["runs"]]  # the swept key's column: alpha, or the family's own key
    w.writerow(["run", "seed", next((s[0] for s in sweeps if s is not None), "alpha"), *names, "mean_return", "std_return"])
    for i, r in enumerate(result["runs"]):
        alpha = "" if sweeps[i] is None else sweeps[i][1]
        if result["nominal_only"]:
            w.writerow([r["index"], r["seed"], alpha, *result["set"]["reference"], nom_ret[i].mean(), nom_ret[i].std()])
            continue
        for k, pt in enumerate(result["points"]):
            w.writerow([r["index"], r["seed"], alpha, *[f"{x:.6g}" for x in pt], grid_ret[i, k].mean(), grid_ret[i, k].std()])
    return buf.getvalue()


def _help() -> str:
    lines = [USAGE]
    for f in dataclasses.fields(EvalArgs):
        lines.append(f"  {f.name}={f.default}")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help", "help") for a in argv):
        print(_help())
        return 0
    try:
        a = parse_args(argv)
    except EvalError as e:
        print(f"expectjax.evaluate: error: {e}", file=sys.stderr)
        return 2
    compile_cache.enable()
    res = evaluate_run_folder(a.run, a.grid, a.episodes, seed=a.seed, chunk=a.chunk, episode_length=a.episode_length,
                              memory_mb=a.memory_mb, nominal_only=a.nominal_only, progress=a.progress,
                              auto_eval=a.auto_eval, engine=a.engine)
    rf = RunFolder(a.run)
    if a.engine == "both":
        for r in res["comparison"]["runs"]:
            msg = f"{r['name']}: nominal mjx {_fmt(r['nominal']['mjx'])} mujoco {_fmt(r['nominal']['mujoco'])}"
            for key in ("worst", "average"):
                if r[key]["mjx"] is not None:
                    msg += f", {key} mjx {_fmt(r[key]['mjx'])} mujoco {_fmt(r[key]['mujoco'])}"
            print(msg)
        print(f"wrote {rf.eval_json}, {rf.eval_json_of('mujoco').name}, {rf.eval_engines_json.name} and the csv files "
              f"({res['comparison']['wall_s']} s)", file=sys.stderr)
        return 0
    for r in res["runs"]:
        msg = f"{r['name']}: nominal {r['nominal']['mean']:.2f}"
        if r["worst"] is not None:
            msg += f", worst {r['worst']:.2f} at {r['worst_point']}, average {r['average']:.2f}"
        if r.get("heads"):
            msg += " (best head " + str(r["head"]) + " of " + ", ".join(
                f"{h['head']}: {h['average'] if h['average'] is not None else h['nominal']:.2f}" for h in r["heads"]) + ")"
        print(msg)
    print(f"wrote {rf.eval_json_of(a.engine)} and {rf.eval_csv_of(a.engine).name} ({res['wall_s']} s)", file=sys.stderr)
    return 0


def _fmt(x) -> str:
    return "nan" if x is None else f"{x:.2f}"

if __name__ == "__main__":
    sys.exit(main())
