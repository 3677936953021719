"""Shared machinery of the table scripts: arguments, training, evaluation, aggregation, output.

A table script names its methods (algo, DR or not, alpha sweep or not) and its columns; this
module trains each (env, method) once with ``python -m expectjax.run`` (all seeds and alphas
of a method in one compiled program), evaluates the folder with
:func:`expectjax.evaluate.evaluate_run_folder`, aggregates over seeds (mean +/- standard error),
picks the best alpha of a sweep per metric, and writes the markdown table (ours, with the
paper's numbers on the row below), a JSON of every number, and PNG figures.

Finished training folders (summary.json present, same settings) and evaluations (eval.json
with the same evaluation settings) are reused, and a killed training with checkpoints is
continued (``python -m expectjax.run resume=FOLDER``), so an interrupted full protocol resumes
by running the same command again. (Only env, algo, steps, seeds, dr and the alphas are
compared: change ``run.*`` overrides in a fresh ``out=``.)
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, List, Optional, Sequence

import numpy as np

REPO_ROOT = Path(__file__).resolve().parents[1]
if str(REPO_ROOT) not in sys.path:
    sys.path.insert(0, str(REPO_ROOT))

from expectjax import plots  # noqa: E402
from expectjax.envs.registry import TOY_ENV  # noqa: E402,F401
from expectjax.errors import ConfigError  # noqa: E402
from expectjax.io import write_json_atomic, write_text_atomic  # noqa: E402,F401
from expectjax.layout import RunFolder  # noqa: E402
from experiments import paper_numbers as paper  # noqa: E402

METRICS = ("nominal", "average", "worst")


class ArgError(ConfigError):
    """A bad argument of a table script (exit 2, one line)."""


# ----------------------------------------------------------------------------- arguments
@dataclasses.dataclass
class TableArgs:
    """The keys every table script takes. A script subclasses it, redeclaring ``envs``, ``algos``
    and ``out`` with its own defaults (and adding keys of its own, after these)."""

    envs: List[str] = dataclasses.field(default_factory=list)
    steps: Optional[int] = None  # env steps per run (default: the script's protocol budget)
    seeds: int = paper.PAPER_SEEDS
    alphas: List[float] = dataclasses.field(default_factory=lambda: list(paper.ALPHAS))  # the alpha sweep
    algos: List[str] = dataclasses.field(default_factory=list)  # which of the script's methods to run
    grid: int = 10  # evaluation points per dimension (unused by the nominal-only tables)
    episodes: int = 30
    episode_length: Optional[int] = None
    seed: int = 0
    engine: str = "mjx"  # evaluation physics: mjx | mujoco (Gymnasium's C MuJoCo) | both (a MuJoCo C row under ours)
    out: str = ""
    progress: bool = True
    dry_run: bool = False


def table_setup(argv: Sequence[str], schema, envs: Sequence[str], methods: dict) -> tuple[Any, list[str], list]:
    """A table script's arguments: ``(args, run overrides, the Method of each algos= name)``,
    with ``envs=`` checked against ``envs`` (and the toy env) and ``algos=`` against ``methods``."""
    args, extra = parse_args(argv, schema)
    check_envs(args.envs, list(envs) + [TOY_ENV])
    bad = [a for a in args.algos if a not in methods]
    if bad:
        raise ArgError(f"unknown algos {bad}; accepted: {', '.join(methods)}")
    return args, extra, [methods[a] for a in args.algos]


def parse_args(argv: Sequence[str], schema) -> tuple[Any, list[str]]:
    """``key=value`` arguments over the dataclass ``schema`` (the package's one parser,
    :func:`expectjax.config.parse_dotlist`), plus ``run.KEY=VALUE`` pass-through overrides for the
    trainer (e.g. ``run.learning_starts=1000 run.hidden=64,64``). Lists may be written ``a,b``."""
    from expectjax.config import parse_dotlist

    example = "seeds=3 envs=hopper1,walker1"
    own, extra = [], []
    for a in (x for x in argv if x.strip()):
        k, sep, v = a.partition("=")
        if sep and k.startswith("run."):
            if k[4:] in ("env", "algo", "alpha", "seeds", "steps", "dr", "out"):
                raise ArgError(f"{k} is set by the script; use the script's own keys (envs=, seeds=, steps=, alphas=, out=)")
            extra.append(f"{k[4:]}={v}")
            continue
        own.append(a)
    args = parse_dotlist(own, schema, error=ArgError, example=example,
                         accepted_note=" and run.KEY=VALUE for the trainer")
    for key, low in (("seeds", 1), ("grid", 2), ("episodes", 1)):  # None (a schema's "default"): not checked
        if getattr(args, key, None) is not None and getattr(args, key) < low:
            raise ArgError(f"{key} must be >= {low}")
    if getattr(args, "steps", None) is not None and args.steps < 1:
        raise ArgError("steps must be >= 1")
    from expectjax.evaluate import ENGINES

    if getattr(args, "engine", "mjx") not in ENGINES:
        raise ArgError(f"engine={args.engine!r} is not known; accepted: {', '.join(ENGINES)}")
    return args, extra


def main_guard(fn, argv=None) -> int:
    from expectjax import compile_cache

    compile_cache.enable()  # the evaluations here (the training subprocesses: expectjax.run enables its own)
    try:
        return fn(list(sys.argv[1:] if argv is None else argv))
    except ArgError as e:
        print(f"{Path(sys.argv[0]).name}: error: {e}", file=sys.stderr)
        return 2


def check_envs(names: Sequence[str], allowed: Sequence[str]) -> None:
    bad = [n for n in names if n not in allowed]
    if bad:
        raise ArgError(f"unknown env(s) {bad}; accepted: {', '.join(allowed)}")
    if not names:
        raise ArgError("envs= must name at least one env")


def set_dim(env: str) -> int:
    from expectjax import envs
    from expectjax.envs import records

    rec = records.BY_NAME.get(env)
    if rec is not None and "set_dim" in (rec.kwargs or {}):  # a JAX env's record (the toy) names its set's dimension
        return int(rec.kwargs["set_dim"])

    return envs.uncertainty_set(env).dim


def robust_steps(env: str, steps: Optional[int]) -> int:
    """The protocol's budget for a set (2M / 4M / 5M for D = 1 / 2 / 3) unless ``steps`` given."""
    return steps if steps is not None else paper.ROBUST_STEPS[max(1, set_dim(env))]


# ------------------------------------------------------------------------------- methods
@dataclasses.dataclass(frozen=True)
class Method:
    key: str  # folder name and key in the results (paper dicts use the same keys)
    label: str  # column label
    algo: str  # expectjax.run algo=
    dr: bool = False
    sweep: bool = False  # an alpha sweep (expectrl): the best alpha per metric is reported
    preset: Optional[str] = None  # expectjax.run preset= (before the user's own overrides, which may change it)


def train(folder: Path, env: str, m: Method, *, steps: int, seeds: int, alphas: Sequence[float],
          extra: Sequence[str] = (), progress: bool = True, dry_run: bool = False) -> Path:
    """Trains (env, method) into ``folder`` with ``python -m expectjax.run`` unless a finished
    folder with the same settings is there."""
    args = ([f"preset={m.preset}"] if m.preset else []) + [
        f"env={env}", f"algo={m.algo}", f"seeds={seeds}", f"steps={steps}", f"dr={str(m.dr).lower()}",
        "tensorboard=false", f"progress={str(progress).lower()}", *extra]
    if m.sweep:
        args.append("alpha=" + ",".join(f"{a:g}" for a in alphas))
    cmd = [sys.executable, "-m", "expectjax.run", *args, f"out={folder}", "overwrite=true"]
    if dry_run:
        print(" ".join(cmd))
        return folder
    env_vars = {**os.environ, "PYTHONPATH": os.pathsep.join([str(REPO_ROOT), os.environ.get("PYTHONPATH", "")])}
    same = _same_settings(folder, env, m, steps, seeds, alphas)
    if same and RunFolder(folder).summary.is_file():
        log(f"reusing {folder}")
        return folder
    ckpts = RunFolder(folder).checkpoints
    if same and ckpts.is_dir() and any(ckpts.iterdir()):  # a killed run: continue it
        log(f"resuming {folder}")
        res = subprocess.run([sys.executable, "-m", "expectjax.run", f"resume={folder}",
                              f"progress={str(progress).lower()}"], cwd=REPO_ROOT, env=env_vars, stdout=subprocess.PIPE,
                             text=True)
        if res.returncode == 0:
            return folder
        log(f"resume failed (exit {res.returncode}); training {folder} afresh")
    if folder.exists():  # stale or different settings: this script's own folder, start clean
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    log(f"training {env} {m.key}: {' '.join(args)}")
    t0 = time.time()
    res = subprocess.run(cmd, cwd=REPO_ROOT, env=env_vars, stdout=subprocess.PIPE, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"training failed (exit {res.returncode}): {' '.join(cmd)}")
    log(f"trained {env} {m.key} in {time.time() - t0:.0f} s")
    return folder


def _same_settings(folder: Path, env: str, m: Method, steps: int, seeds: int, alphas) -> bool:
    if not RunFolder(folder).is_run_folder():
        return False
    c = RunFolder(folder).read_config()
    same = c.get("env") == env and c.get("algo") == m.algo and c.get("steps") == steps and c.get("seeds") == seeds \
        and bool(c.get("dr")) == m.dr
    if m.sweep:
        same = same and [round(a, 6) for a in (c.get("alpha") or [])] == [round(a, 6) for a in alphas]
    return same


def evaluate(folder: Path, *, grid: int, episodes: int, seed: int, episode_length: Optional[int],
             nominal_only: bool, progress: bool = True, engine: str = "mjx") -> dict:
    """eval.json of ``folder`` (engine=mujoco: eval_mujoco.json; both: ``{"mjx": ..., "mujoco": ...}``),
    computed unless present with the same evaluation settings."""
    from expectjax.evaluate import evaluate_run_folder

    if engine == "both":
        return {e: evaluate(folder, grid=grid, episodes=episodes, seed=seed, episode_length=episode_length,
                            nominal_only=nominal_only, progress=progress, engine=e) for e in ("mjx", "mujoco")}
    rf = RunFolder(folder)
    p = rf.eval_json_of(engine)
    if p.is_file() and rf.summary.stat().st_mtime <= p.stat().st_mtime:
        ev = json.loads(p.read_text())
        e = ev["eval"]
        if e["episodes"] == episodes and e["seed"] == seed and (ev["nominal_only"] or e["grid"] == grid) \
                and (episode_length is None or e["episode_length"] == episode_length) \
                and (nominal_only or not ev["nominal_only"]) \
                and (ev["algo"] != "auto" or e.get("auto_eval") == "best_return"):  # every head evaluated
            log(f"reusing {p}")
            return ev
    log(f"evaluating {folder}")
    return evaluate_run_folder(folder, grid, episodes, seed=seed, episode_length=episode_length,
                               nominal_only=nominal_only, progress=progress, engine=engine)


def log(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


# ---------------------------------------------------------------------------- aggregation
def auto_head_rows(evals: dict, envs: Sequence[str], metrics: Sequence[str]):
    """(header, rows) of every AutoExpectRL head's score per env and metric (eval.json ``heads``)."""
    rows, n_heads = [], 0
    for env in envs:
        ev = evals.get(env, {}).get("auto")
        runs = [r for r in (ev or {}).get("runs", []) if r.get("heads")]
        if not runs:
            continue
        unit = paper.scale(env)
        H = len(runs[0]["heads"])
        n_heads = max(n_heads, H)
        for metric in metrics:
            cells = []
            for h in range(H):
                v = np.asarray([np.nan if r["heads"][h][metric] is None else r["heads"][h][metric] for r in runs])
                v = v[np.isfinite(v)]
                se = v.std(ddof=1) / np.sqrt(len(v)) if len(v) > 1 else np.nan
                n_best = sum(int(r["heads"][h]["best"]) for r in runs)
                cells.append((fmt(v.mean(), se, unit, len(v)) if len(v) else "-") + f", best {n_best}")
            rows.append([paper.PAPER_ROW.get(env, env), metric, *cells])
    alphas = []
    for env in envs:
        ev = evals.get(env, {}).get("auto")
        for r in (ev or {}).get("runs", []):
            if r.get("heads"):
                alphas = [h["alpha"] for h in r["heads"]]
                break
    header = ["env", "metric"] + [f"head {h} (α={a:g})" for h, a in enumerate(alphas)]
    return header, rows



def run_values(runs: Sequence[dict], value, alpha: Optional[float] = None) -> np.ndarray:
    """``value(row)`` of every run row (None: NaN), of the rows of ``alpha`` only when given: the
    values over seeds that :func:`stat` summarises (eval.json's rows, a campaign cell's)."""
    out = []
    for r in runs:
        if alpha is not None and (r["alpha"] is None or abs(r["alpha"] - alpha) > 1e-9):
            continue
        v = value(r)
        out.append(np.nan if v is None else v)
    return np.asarray(out, np.float64)


def seed_values(ev: dict, metric: str, alpha: Optional[float] = None) -> np.ndarray:
    """One value per training seed (runs of ``alpha`` only, when given)."""
    return run_values(ev["runs"], lambda r: r["nominal"]["mean"] if metric == "nominal" else r[metric], alpha)


def alphas_of(ev: dict) -> list[float]:
    return sorted({r["alpha"] for r in ev["runs"] if r["alpha"] is not None})


def stat(values) -> dict:
    m, se = plots.mean_se(values)
    return {"mean": float(m), "se": float(se), "n": int(np.sum(np.isfinite(values)))}


def best_alpha(per_alpha: dict) -> Optional[float]:
    """The alpha whose :func:`stat` (``{alpha: stat}``) has the highest finite mean over seeds
    (ties: the first); None when no mean is finite."""
    finite = {a: s for a, s in per_alpha.items() if np.isfinite(s["mean"])}
    return max(finite, key=lambda a: finite[a]["mean"]) if finite else None


# ----------------------------------------------------------------------------- two-sample power and equivalence
def _welch_se_df(sd_a: float, sd_b: float, n_a: int, n_b: int) -> tuple[float, float]:
    """Standard error of mean(a) - mean(b) and the Welch-Satterthwaite degrees of freedom."""
    va, vb = sd_a ** 2 / n_a, sd_b ** 2 / n_b
    se = float(np.sqrt(va + vb))
    df = (va + vb) ** 2 / (va ** 2 / (n_a - 1) + vb ** 2 / (n_b - 1)) if va + vb > 0 else float(n_a + n_b - 2)
    return se, float(df)


def _welch_critical(sd_a: float, sd_b: float, n_a: int, n_b: int, alpha: float, grid: int) -> np.ndarray:
    """Welch's rejection threshold on |mean(a) - mean(b)|, t_{1-alpha/2}(df_hat) x se_hat, on a
    grid of the two sample variances' chi-square quantiles (midpoints of ``grid`` equal-probability
    cells each), normal populations of SDs ``sd_a``, ``sd_b``."""
    from scipy import stats

    q = (np.arange(grid) + 0.5) / grid
    va = sd_a ** 2 * stats.chi2.ppf(q, n_a - 1) / (n_a - 1) / n_a  # s_a^2 / n_a
    vb = sd_b ** 2 * stats.chi2.ppf(q, n_b - 1) / (n_b - 1) / n_b
    va, vb = va[:, None], vb[None, :]
    df = (va + vb) ** 2 / (va ** 2 / (n_a - 1) + vb ** 2 / (n_b - 1))
    return stats.t.ppf(1.0 - alpha / 2.0, df) * np.sqrt(va + vb)


def welch_power(diff: float, sd_a: float, sd_b: float, n_a: int, n_b: int, alpha: float = 0.05,
                method: str = "welch", grid: int = 200) -> float:
    """Power of the two-sided Welch t-test at level ``alpha`` to detect a true difference of
    means ``diff`` between normal populations of SDs ``sd_a``, ``sd_b``, ``n_a`` and ``n_b``
    values a side.

    ``method="welch"``: the test as run (scipy's ``ttest_ind(equal_var=False)``: df estimated
    from the sample SDs), the probability of rejection integrated over both sample variances
    (``grid`` x ``grid`` chi-square quantile cells; within ~1e-3 of a Monte-Carlo run). With
    5 values a side it is a little below the t approximation (0.777 vs 0.80 at its 80 %
    difference), the Welch test being conservative there (size 0.044 at equal SDs).
    ``method="t"``: the noncentral-t approximation, the SDs taken as known in Welch-Satterthwaite's
    df; with equal SDs and n it is the exact power of Student's two-sample test (G*Power,
    statsmodels' ``TTestIndPower``)."""
    from scipy import stats

    se, df = _welch_se_df(sd_a, sd_b, n_a, n_b)
    if method == "t":
        nc = abs(diff) / se
        crit = stats.t.ppf(1.0 - alpha / 2.0, df)
        # P(T' > crit) + P(T' < -crit); the second as P(T'(-nc) > crit), which scipy's nct.cdf
        # returns as nan far in the tail
        return float(stats.nct.sf(crit, df, nc) + stats.nct.sf(crit, df, -nc))
    if method != "welch":
        raise ValueError(f"method must be 'welch' or 't'; got {method!r}")
    c = _welch_critical(sd_a, sd_b, n_a, n_b, alpha, grid)
    return float(np.mean(stats.norm.sf((c - diff) / se) + stats.norm.cdf((-c - diff) / se)))


def min_detectable_diff(sd_a: float, sd_b: float, n_a: int, n_b: int, power: float = 0.8,
                        alpha: float = 0.05, method: str = "welch") -> float:
    """The smallest true difference of means that the two-sided Welch t-test at level ``alpha``
    detects with probability ``power`` (:func:`welch_power` solved for the difference), in the
    units of the SDs. With 5 values a side and equal SDs: 2.08 SDs (``method="t"``: 2.02)."""
    from scipy import optimize, stats

    se, df = _welch_se_df(sd_a, sd_b, n_a, n_b)
    if se == 0.0:
        return 0.0
    if method == "welch":  # the threshold grid does not depend on the difference: once
        c = _welch_critical(sd_a, sd_b, n_a, n_b, alpha, 200)
        f = lambda d: float(np.mean(stats.norm.sf((c - d) / se) + stats.norm.cdf((-c - d) / se))) - power  # noqa: E731
    else:
        f = lambda d: welch_power(d, sd_a, sd_b, n_a, n_b, alpha, method) - power  # noqa: E731
    hi = (stats.t.ppf(1.0 - alpha / 2.0, df) + stats.t.ppf(power, df)) * se * 4.0 + se
    return float(optimize.brentq(f, 0.0, hi, xtol=1e-10 * se))


def tost_welch(a, b, margin: float, alpha: float = 0.05) -> dict:
    """Two one-sided Welch t-tests (TOST) of equivalence of mean(a) and mean(b) within
    ``+-margin`` (a margin fixed before looking at the data, e.g. 10 % of the reference side's
    mean). H0: |mean(a) - mean(b)| >= margin. ``p`` is the larger one-sided p; ``equivalent``
    when p < alpha, i.e. when the (1 - 2 alpha) Welch interval of the difference lies inside
    (-margin, margin)."""
    from scipy import stats

    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    diff = float(a.mean() - b.mean())
    se, df = _welch_se_df(float(a.std(ddof=1)), float(b.std(ddof=1)), len(a), len(b))
    p_lower = float(stats.t.sf((diff + margin) / se, df))  # H0: diff <= -margin
    p_upper = float(stats.t.cdf((diff - margin) / se, df))  # H0: diff >= +margin
    q = stats.t.ppf(1.0 - alpha, df) * se
    p = max(p_lower, p_upper)
    return {"diff": diff, "margin": float(margin), "p_lower": p_lower, "p_upper": p_upper, "p": p,
            "df": df, "ci": [diff - q, diff + q], "ci_level": 1.0 - 2.0 * alpha, "alpha": alpha,
            "equivalent": bool(p < alpha)}


def aggregate(ev: dict, metrics: Sequence[str], sweep: bool) -> dict:
    """{metric: {mean, se, n[, alpha]}} over seeds; for a sweep, the best alpha per metric
    (highest mean over seeds) and the full per-alpha breakdown."""
    if not sweep:
        return {"cells": {k: stat(seed_values(ev, k)) for k in metrics}}
    per_alpha = {a: {k: stat(seed_values(ev, k, a)) for k in metrics} for a in alphas_of(ev)}
    cells = {}
    for k in metrics:
        best = best_alpha({a: v[k] for a, v in per_alpha.items()})
        if best is not None:
            cells[k] = {**per_alpha[best][k], "alpha": best}
        else:
            cells[k] = {"mean": float("nan"), "se": float("nan"), "n": 0, "alpha": None}
    return {"cells": cells, "per_alpha": {f"{a:g}": v for a, v in per_alpha.items()}}


def point_curve(ev: dict, alpha: Optional[float] = None):
    """Per grid point: mean and standard error over seeds of R_k (runs of ``alpha`` only)."""
    rows = [r["per_point_mean"] for r in ev["runs"]
            if alpha is None or (r["alpha"] is not None and abs(r["alpha"] - alpha) < 1e-9)]
    vals = np.asarray([[np.nan if v is None else v for v in row] for row in rows], np.float64)
    return plots.mean_se(vals, axis=0)


def read_metrics(folder: Path) -> list[dict]:
    rf = RunFolder(folder)
    return rf.read_jsonl(rf.metrics)


# -------------------------------------------------------------------------------- output
def fmt(mean: float, se: float, unit: float, n: int = 2) -> str:
    """``mean ± se`` in the paper's unit; with one seed the standard error is undefined: ``± -``."""
    if mean is None or not np.isfinite(mean):
        return "n/a"
    digits = 2 if unit > 1 else 1
    return f"{mean / unit:.{digits}f} ± " + (f"{se / unit:.{digits}f}" if n > 1 else "-")


def fmt_paper(cell) -> str:
    return "-" if cell is None else f"{cell[0]:g} ± {cell[1]:g}"


def md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def unit_note(envs: Sequence[str]) -> str:
    units = {e: paper.scale(e) for e in envs}
    parts = []
    if any(u == 1e3 for u in units.values()):
        parts.append("returns x 10^3")
    if any(u == 1e5 for u in units.values()):
        parts.append("HumanoidStandup x 10^5")
    if any(u == 1.0 for u in units.values()):
        parts.append(f"{', '.join(e for e, u in units.items() if u == 1.0)} in raw returns")
    return "; ".join(parts)


def budget_note(args, protocol_steps: str, steps_used: dict, nominal_only: bool = False) -> str:
    reduced = []
    if args.seeds != paper.PAPER_SEEDS:
        reduced.append(f"seeds={args.seeds} (paper 10)")
    if not nominal_only and args.grid != 10:
        reduced.append(f"grid={args.grid} (protocol 10)")
    if args.episodes != 30:
        reduced.append(f"episodes={args.episodes} (protocol 30)")
    if getattr(args, "episode_length", None) is not None:
        reduced.append(f"episode_length={args.episode_length} (protocol 1000)")
    if args.steps is not None:
        reduced.append(f"steps={args.steps} (protocol {protocol_steps})")
    lines = ["Training steps per run: " + ", ".join(f"{e} {s:,}" for e, s in steps_used.items()) + "."]
    if reduced:
        lines.append("**Reduced budget** (" + "; ".join(reduced) + "): these numbers are not comparable with the paper's.")
    else:
        lines.append("Full protocol budget.")
    return "\n".join(lines)


def set_figures(env: str, evals: dict[str, tuple[dict, Optional[float]]], fig_dir: Path) -> list[Path]:
    """Return vs parameter (1-D) or heatmaps (2-D, 3-D averaged over the third) of R_k, mean
    over seeds, one curve / panel per method: ``evals[label] = (eval dict, alpha or None)``."""
    evals = {k: v for k, v in evals.items() if not v[0]["nominal_only"]}
    if not evals:
        return []
    first = next(iter(evals.values()))[0]
    pts = np.asarray(first["points"], np.float64)
    names = first["set"]["names"]
    if pts.shape[1] == 1:
        curves = {}
        for label, (ev, alpha) in evals.items():
            m, se = point_curve(ev, alpha)
            curves[label] = (pts[:, 0], m, se)
        path = fig_dir / f"{env}_return_vs_{names[0]}.png"
        plots.return_vs_param(curves, names[0], title=f"{env}: mean return per grid point",
                              reference=first["set"]["reference"][0], path=path)
        return [path]
    values = {label: point_curve(ev, alpha)[0] for label, (ev, alpha) in evals.items()}
    path = fig_dir / f"{env}_heatmap.png"
    plots.heatmaps(pts, values, names, title=f"{env}: mean return per grid point", path=path)
    return [path]


def learning_figure(env: str, folders: dict[str, Path], fig_dir: Path) -> Path:
    curves = {}
    for label, folder in folders.items():
        rows = read_metrics(folder)
        for sub, curve in plots.curves_from_metrics(rows).items():
            curves[label if sub == "all" else f"{label} {sub}"] = curve
    path = fig_dir / f"{env}_learning_curves.png"
    plots.learning_curves(curves, title=f"{env}: training return (mean ± s.e. over seeds)", path=path)
    return path


def alpha_figure(env: str, metric: str, sweep_key: str, stats: dict, baselines: Sequence[str], labels: dict,
                 fig_dir: Path, unit: float) -> Optional[Path]:
    per_alpha = stats.get(sweep_key, {}).get("per_alpha")
    if not per_alpha:
        return None
    alphas = sorted(float(a) for a in per_alpha)
    m = [per_alpha[f"{a:g}"][metric]["mean"] / unit for a in alphas]
    se = [per_alpha[f"{a:g}"][metric]["se"] / unit for a in alphas]
    base = {labels[b]: (stats[b]["cells"][metric]["mean"] / unit, stats[b]["cells"][metric]["se"] / unit)
            for b in baselines if b in stats and np.isfinite(stats[b]["cells"][metric]["mean"])}
    path = fig_dir / f"{env}_{metric}_vs_alpha.png"
    ylabel = {"nominal": "nominal return", "average": "average over grid", "worst": "worst case"}[metric]
    if unit != 1.0:
        ylabel += f" (x{unit:.0e})"
    plots.perf_vs_alpha(alphas, {labels[sweep_key]: (m, se)}, baselines=base, title=f"{env}: {ylabel} vs alpha",
                        ylabel=ylabel, path=path)
    return path


def run_table(*, name: str, title: str, args, extra: Sequence[str], methods: Sequence[Method],
              columns: Sequence[tuple[str, str, str]], paper_table: dict, paper_methods: dict[str, str],
              metrics: Sequence[str], nominal_only: bool, steps_of, protocol_steps: str,
              description: str, alpha_metrics: Sequence[str], paper_extra=None, quoted: Sequence[str] = ()) -> dict:
    """The whole flow of one table (see the module docstring).

    ``columns``: (header, method key, metric); a method key absent from ``methods`` is a
    paper-only column; a key in ``quoted`` shows the paper's cell on our row too, marked quoted. ``paper_table[env][paper key]`` gives the paper's cell, with
    ``paper_methods[method key] = paper key``; a cell is ``(mean, se)`` or ``{metric: (mean, se)}``
    (the paper's "mean" is our "average").
    """
    out = Path(args.out)
    fig_dir = out / "figures"
    t0 = time.time()
    stats, evals, steps_used, figures = {}, {}, {}, []
    stats_c = {}  # engine=both: the MuJoCo C evaluation's stats, one more row per env
    for env in args.envs:
        steps = steps_of(env)
        steps_used[env] = steps
        folders = {}
        for m in methods:
            folder = out / "runs" / env / m.key
            folders[m.key] = train(folder, env, m, steps=steps, seeds=args.seeds, alphas=args.alphas, extra=extra,
                                   progress=args.progress, dry_run=args.dry_run)
        if args.dry_run:
            continue
        stats[env], evals[env], stats_c[env] = {}, {}, {}
        for m in methods:
            ev = evaluate(folders[m.key], grid=args.grid, episodes=args.episodes, seed=args.seed,
                          episode_length=args.episode_length, nominal_only=nominal_only, progress=args.progress,
                          engine=args.engine)
            if args.engine == "both":
                stats_c[env][m.key] = aggregate(ev["mujoco"], metrics, m.sweep)
                ev = ev["mjx"]
            evals[env][m.key] = ev
            stats[env][m.key] = aggregate(ev, metrics, m.sweep)
        labels = {m.key: m.label for m in methods}
        unit = paper.scale(env)
        if not nominal_only:
            curves = {}
            for m in methods:
                for metric in alpha_metrics[:1]:
                    alpha = stats[env][m.key]["cells"][metric].get("alpha") if m.sweep else None
                    label = m.label + (f" (α={alpha:g})" if alpha is not None else "")
                    curves[label] = (evals[env][m.key], alpha)
            figures += set_figures(env, curves, fig_dir)
        figures.append(learning_figure(env, {m.label: folders[m.key] for m in methods}, fig_dir))
        for sweep in (m for m in methods if m.sweep):
            for metric in alpha_metrics:
                p = alpha_figure(env, metric, sweep.key, stats[env], [m.key for m in methods if not m.sweep],
                                 labels, fig_dir, unit)
                if p is not None:
                    figures.append(p)
    if args.dry_run:
        return {}

    header = ["env"] + [c[0] for c in columns]
    rows = []
    for env in args.envs:
        unit = paper.scale(env)
        row_label = paper.PAPER_ROW.get(env, env)
        engine_note = {"mjx": "", "mujoco": ", MuJoCo C", "both": ", MJX"}[args.engine]
        ours = [f"**{row_label}** (ours{engine_note})"]
        theirs = [f"{row_label} (paper)"]
        c_row = [f"{row_label} (ours, MuJoCo C)"]
        for _, key, metric in columns:
            if args.engine == "both":
                c = stats_c[env].get(key, {}).get("cells", {}).get(metric)
                txt = "-" if c is None or key in quoted else fmt(c["mean"], c["se"], unit, c["n"])
                c_row.append(txt + (f" (α={c['alpha']:g})" if c is not None and c.get("alpha") is not None else ""))
            pcell = paper_table.get(env, {}).get(paper_methods.get(key, key))
            if isinstance(pcell, dict):
                pcell = pcell.get("mean" if metric == "average" else metric)
            if key in quoted:
                ours.append(fmt_paper(pcell) + " (quoted)")
            elif key in stats[env]:
                c = stats[env][key]["cells"][metric]
                txt = fmt(c["mean"], c["se"], unit, c["n"])
                if c.get("alpha") is not None:
                    txt += f" (α={c['alpha']:g})"
                ours.append(txt)
            else:
                ours.append("not run")
            theirs.append(fmt_paper(pcell))
        rows += [ours, c_row, theirs] if args.engine == "both" else [ours, theirs]

    sweep_methods = [m for m in methods if m.sweep]
    alpha_keys = sorted({a for env in args.envs for m in sweep_methods for a in stats[env][m.key].get("per_alpha", {})},
                        key=float)
    alpha_rows = []
    for env in args.envs:
        unit = paper.scale(env)
        for m in sweep_methods:
            pa = stats[env][m.key].get("per_alpha", {})
            for metric in alpha_metrics:
                cells = [fmt(pa[a][metric]["mean"], pa[a][metric]["se"], unit, pa[a][metric]["n"]) if a in pa else "-"
                         for a in alpha_keys]
                alpha_rows.append([paper.PAPER_ROW.get(env, env), m.label, metric, *cells])
    alpha_header = ["env", "method", "metric"] + [f"α={float(a):g}" for a in alpha_keys]

    md = [f"# {title}", "", description, "",
          f"Mean ± standard error over {args.seeds} training seed(s) (values in the paper's units: "
          f"{unit_note(args.envs)}); the row below each env is the paper's own cell. α = the best "
          f"expectile of the sweep for that column (highest mean over seeds).", "",
          budget_note(args, protocol_steps, steps_used, nominal_only),
          f"Evaluation: grid={args.grid} points per dimension, {args.episodes} episodes per point, "
          f"deterministic policy, eval seed {args.seed}" + (
              f", episodes capped at {args.episode_length} steps" if args.episode_length else "") + ". Physics: " + {
              "mjx": "MJX (the training engine)", "mujoco": "MuJoCo C through Gymnasium's v4 envs (float64, the "
              "XML's solver settings)", "both": "MJX, and MuJoCo C (Gymnasium's v4 envs) on the row below"}[args.engine]
          + " (docs/evaluation.md).", "",
          md_table(header, rows), ""]
    if alpha_rows:
        md += ["## Every expectile", "", md_table(alpha_header, alpha_rows), ""]
    head_header, head_rows = auto_head_rows(evals, args.envs, metrics)
    if head_rows:
        md += ["## AutoExpectRL: every head", "",
               "Each run is evaluated with every head; its reported score (the Auto column) is that of "
               "its best head (highest grid average, or nominal mean without a grid: `auto_eval=best_return`). "
               "Mean ± standard error over seeds of each head's score; `best` counts the runs whose best "
               "head it was.", "", md_table(head_header, head_rows), ""]
    if paper_extra:
        md += [paper_extra(stats), ""]
    md += ["## Figures", ""] + [f"![{p.stem}](figures/{p.name})" for p in figures] + [""]
    md += [f"Wall time {time.time() - t0:.0f} s."]
    write_text_atomic(out / f"{name}.md", "\n".join(md) + "\n")
    result = {"table": name, "args": dataclasses.asdict(args), "run_overrides": list(extra), "steps": steps_used,
              "stats": stats, **({"stats_mujoco": stats_c} if args.engine == "both" else {}),
              "paper": {e: paper_table.get(e) for e in args.envs},
              "figures": [str(p) for p in figures]}
    write_json_atomic(out / f"{name}.json", result)
    log(f"wrote {out / (name + '.md')}, {out / (name + '.json')} and {len(figures)} figure(s)")
    return result
