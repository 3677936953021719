"""Figures of the paper's experiments, as pure functions of arrays and dicts.

Every function builds a ``matplotlib.figure.Figure`` directly (no pyplot, so no global state
and no display backend: PNGs are written by the Agg canvas), returns it, and saves it as PNG
when ``path`` is given. Inputs are plain numbers, so notebooks can call these on anything
:mod:`expectjax.evaluate` or the experiment scripts produce.

* :func:`return_vs_param` - R_k against the parameter of a 1-D set, one curve per method;
* :func:`heatmaps` - R_k over the first two parameters (averaged over the others), one panel
  per method, shared colour scale, the worst point marked;
* :func:`learning_curves` - training return against env steps (mean and standard error over
  seeds), with :func:`curves_from_metrics` to read them from ``metrics.jsonl`` rows;
* :func:`perf_vs_alpha` - a score against the expectile level alpha, baselines as lines;
* :func:`arm_probabilities` - AutoExpectRL's bandit distribution over training, one panel per run;
* :func:`campaign_vs_alpha` - the reproduction campaign's score against alpha, the baselines as
  bands, the paper's cells as points;
* :func:`value_estimates` - the critic's estimate Q(s, mu(s)) against the discounted return that
  followed, over training (the TD3 paper's overestimation figure), with
  :func:`value_estimates_from_evals` to read them from evals.jsonl rows and eval.json;
* :func:`value_bias_along_training` - the same per run (a row of panels per method / alpha, a
  line per seed) with the training batch's estimate beside it, so a collapse shows when and
  how it starts, with :func:`value_bias_by_run` to read them from evals.jsonl, eval.json and
  the training curve's rows.
"""

from __future__ import annotations

import warnings
from pathlib import Path
from typing import Mapping, Optional, Sequence

import numpy as np
from matplotlib.figure import Figure
from matplotlib.ticker import EngFormatter

from expectjax.layout import sweep_columns_of, sweep_label

__all__ = [
    "return_vs_param",
    "heatmaps",
    "grid_2d",
    "learning_curves",
    "curves_from_metrics",
    "perf_vs_alpha",
    "arm_probabilities",
    "campaign_vs_alpha",
    "value_estimates",
    "value_estimates_from_evals",
    "value_bias_by_run",
    "value_bias_along_training",
    "mean_se",
    "save",
]

Curve = tuple  # (x, mean, se-or-None)


def mean_se(values, axis: int = 0):
    """Mean and standard error (ddof = 1; 0 where one value) along ``axis``, NaNs ignored."""
    v = np.asarray(values, np.float64)
    n = np.sum(np.isfinite(v), axis=axis)
    with warnings.catch_warnings(), np.errstate(all="ignore"):
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN slices and single values
        m = np.nanmean(v, axis=axis)
        sd = np.nanstd(v, axis=axis, ddof=1)
    se = np.where(n > 1, sd / np.sqrt(np.maximum(n, 1)), 0.0)
    return m, se


def save(fig: Figure, path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, format="png", dpi=110, bbox_inches="tight")
    return path


def _finish(fig: Figure, path) -> Figure:
    if path is not None:
        save(fig, path)
    return fig


def _steps_axis(ax):
    """The x axis of a curve over training: "env steps", ticks as 50k, 1M."""
    ax.set_xlabel("env steps")
    ax.xaxis.set_major_formatter(EngFormatter(sep=""))


def _band(ax, x, m, se, label):
    x, m = np.asarray(x, float), np.asarray(m, float)
    line = ax.plot(x, m, marker="o", ms=3, label=label)[0]
    if se is not None:
        se = np.asarray(se, float)
        ax.fill_between(x, m - se, m + se, color=line.get_color(), alpha=0.2, lw=0)
    return line


def return_vs_param(curves: Mapping[str, Curve], param_name: str, *, title: str = "",
                    reference: Optional[float] = None, path=None) -> Figure:
    """Mean return R_k against a 1-D set's parameter: ``curves[label] = (omega, mean, se)``."""
    fig = Figure(figsize=(5, 3.4))
    ax = fig.add_subplot()
    for label, (x, m, se) in curves.items():
        _band(ax, x, m, se, label)
    if reference is not None:
        ax.axvline(reference, color="k", ls=":", lw=1, label="reference")
    ax.set_xlabel(param_name)
    ax.set_ylabel("mean return $R_k$")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _finish(fig, path)


def grid_2d(points, values):
    """The first two coordinates' unique values and the (n0, n1) mean of ``values`` over the
    remaining coordinates (a 3-D set's heatmap averages over the third parameter)."""
    pts = np.asarray(points, np.float64)
    vals = np.asarray(values, np.float64)
    x0, i0 = np.unique(pts[:, 0], return_inverse=True)
    x1, i1 = np.unique(pts[:, 1], return_inverse=True)
    total = np.zeros((len(x0), len(x1)))
    count = np.zeros((len(x0), len(x1)))
    np.add.at(total, (i0, i1), vals)
    np.add.at(count, (i0, i1), 1)
    with np.errstate(invalid="ignore"):
        return x0, x1, total / count


def heatmaps(points, values: Mapping[str, np.ndarray], names: Sequence[str], *, title: str = "",
             path=None) -> Figure:
    """R_k over the grid, one panel per method (``values[label]`` of shape (K,)).

    ``points`` is (K, D) with D >= 2; dimensions beyond the first two are averaged over
    (the title says so). Colour scale shared across panels; the worst 2-D cell is marked.
    """
    pts = np.asarray(points)
    if pts.ndim != 2 or pts.shape[1] < 2:
        raise ValueError(f"heatmaps needs points of shape (K, D >= 2); got {pts.shape}")
    maps = {k: grid_2d(pts, v) for k, v in values.items()}
    allv = np.concatenate([m[2].ravel() for m in maps.values()]) if maps else np.zeros(1)
    vmin, vmax = np.nanmin(allv), np.nanmax(allv)
    n = max(len(maps), 1)
    fig = Figure(figsize=(3.8 * n + 1.0, 3.8), layout="constrained")
    axes = [fig.add_subplot(1, n, i + 1) for i in range(n)]
    im = None
    for ax, (label, (x0, x1, z)) in zip(axes, maps.items()):
        im = ax.pcolormesh(_edges(x1), _edges(x0), z, vmin=vmin, vmax=vmax, cmap="viridis", shading="flat")
        i, j = np.unravel_index(np.nanargmin(z), z.shape)
        ax.plot(x1[j], x0[i], "rx", ms=8, mew=2)
        ax.set_title(f"{label}\nmin of map {np.nanmin(z):.4g}", fontsize=9)
        ax.set_xlabel(names[1])
        ax.set_ylabel(names[0])
    if im is not None:
        fig.colorbar(im, ax=axes, shrink=0.85, label="mean return $R_k$")
    extra = f" (mean over {', '.join(names[2:])})" if pts.shape[1] > 2 else ""
    fig.suptitle(title + extra, fontsize=10)
    return _finish(fig, path)


def _edges(c):
    c = np.asarray(c, float)
    if len(c) == 1:
        return np.array([c[0] - 0.5, c[0] + 0.5])
    mid = (c[1:] + c[:-1]) / 2
    return np.concatenate([[2 * c[0] - mid[0]], mid, [2 * c[-1] - mid[-1]]])


def curves_from_metrics(rows: Sequence[Mapping], *, key: str = "return", group=None) -> dict[str, Curve]:
    """Learning curves from ``metrics.jsonl`` rows: mean and standard error over runs per step.

    ``group(row) -> label`` picks the curve of a row (default: ``<key>=<value>`` of the row's
    swept key, ``alpha=0.3`` for an alpha sweep, ``expectjax.layout.sweep_label``; ``"all"``
    without one); rows whose ``key`` is null (no finished episode in that chunk) are left out of
    that step.
    """
    if group is None:
        group = lambda r: sweep_label(r) or "all"  # noqa: E731
    by: dict[str, dict[int, list]] = {}
    for r in rows:
        v = r.get(key)
        if v is None:
            continue
        by.setdefault(group(r), {}).setdefault(int(r["step"]), []).append(float(v))
    out = {}
    for label, steps in by.items():
        xs = np.array(sorted(steps))
        stats = [mean_se(steps[s]) for s in xs]
        out[label] = (xs, np.array([m for m, _ in stats]), np.array([s for _, s in stats]))
    return out


def learning_curves(curves: Mapping[str, Curve], *, title: str = "", ylabel: str = "training episode return",
                    path=None) -> Figure:
    """``curves[label] = (env steps, mean return, se)``."""
    fig = Figure(figsize=(5, 3.4))
    ax = fig.add_subplot()
    for label, (x, m, se) in curves.items():
        x, m = np.asarray(x, float), np.asarray(m, float)
        line = ax.plot(x, m, label=label)[0]
        if se is not None:
            se = np.asarray(se, float)
            ax.fill_between(x, m - se, m + se, color=line.get_color(), alpha=0.2, lw=0)
    _steps_axis(ax)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _finish(fig, path)


def perf_vs_alpha(alphas: Sequence[float], scores: Mapping[str, tuple], *,
                  baselines: Optional[Mapping[str, tuple]] = None, title: str = "", ylabel: str = "return",
                  path=None) -> Figure:
    """``scores[label] = (mean per alpha, se per alpha)``; ``baselines[label] = (mean, se)``
    drawn as horizontal lines with a band (e.g. TD3, AutoExpectRL)."""
    fig = Figure(figsize=(5, 3.4))
    ax = fig.add_subplot()
    a = np.asarray(alphas, float)
    for i, (label, (m, se)) in enumerate(scores.items()):
        ax.errorbar(a, np.asarray(m, float), yerr=None if se is None else np.asarray(se, float),
                    marker="o", capsize=3, label=label, color=f"C{i}")
    for j, (label, (m, se)) in enumerate((baselines or {}).items()):
        color = f"C{len(scores) + j}"
        ax.axhline(m, ls="--", lw=1, label=label, color=color)
        if se and np.isfinite(se):
            ax.axhspan(m - se, m + se, color=color, alpha=0.12, lw=0)
    ax.set_xlabel(r"expectile $\alpha$")
    ax.set_xticks(a)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _finish(fig, path)


def arm_probabilities(rows: Sequence[Mapping], runs: Sequence[Mapping], arms: Sequence[float], *,
                      learning_starts: Optional[int] = None, title: str = "", path=None) -> Figure:
    """One panel per run of ``runs.json``: p(d) of every arm at the end of each chunk, from the
    ``arm_probs`` column of ``metrics.jsonl`` rows; a dotted line at ``learning_starts``."""
    fig = Figure(figsize=(4.2 * max(len(runs), 1), 3.2), layout="constrained")
    axes = [fig.add_subplot(1, max(len(runs), 1), i + 1) for i in range(len(runs))]
    for ax, r in zip(axes, runs):
        mine = sorted((row for row in rows if row["run"] == r["index"]), key=lambda row: row["step"])
        step = np.array([row["step"] for row in mine])
        probs = np.array([row["arm_probs"] for row in mine], float).reshape(len(mine), -1)  # (chunks, arms)
        for d, a in enumerate(arms):
            ax.plot(step, probs[:, d], marker="o", ms=3, label=f"alpha={a:g}")
        if learning_starts is not None:
            ax.axvline(learning_starts, color="k", ls=":", lw=1)
        ax.set_ylim(-0.02, 1.02)
        _steps_axis(ax)
        ax.set_ylabel("arm probability")
        ax.set_title(f"seed {r.get('seed', r['index'])}", fontsize=9)
        ax.grid(alpha=0.3)
    if axes:
        axes[0].legend(fontsize=8)
    if title:
        fig.suptitle(title, fontsize=10)
    return _finish(fig, path)


def campaign_vs_alpha(alphas: Sequence[float], mean: Sequence[float], se: Sequence[float], *,
                      bands: Optional[Mapping[str, tuple]] = None, paper: Optional[Mapping[str, tuple]] = None,
                      title: str = "", ylabel: str = "return", path=None) -> Figure:
    """ExpectRL's score per alpha (mean and standard error over seeds); ``bands[label] = (mean,
    se)`` drawn across the figure (TD3, TD3 one critic, AutoExpectRL); ``paper[label] = (mean,
    se)`` the paper's cells as points with error bars at the right of the alphas (their alpha
    is not printed in the paper's table, so they are not placed on the alpha axis)."""
    fig = Figure(figsize=(5.6, 3.6))
    ax = fig.add_subplot()
    a = np.asarray(alphas, float)
    ax.errorbar(a, np.asarray(mean, float), yerr=np.asarray(se, float), marker="o", capsize=3, color="C0",
                label="ExpectRL (ours)")
    for j, (label, (m, s)) in enumerate((bands or {}).items()):
        color = f"C{j + 1}"
        ax.axhline(m, ls="--", lw=1, color=color, label=f"{label} (ours)")
        if s is not None and np.isfinite(s) and s > 0:
            ax.axhspan(m - s, m + s, color=color, alpha=0.15, lw=0)
    step = (a.max() - a.min()) / max(len(a) - 1, 1) if len(a) > 1 else 0.1
    x0 = a.max() + step
    for j, (label, (m, s)) in enumerate((paper or {}).items()):
        ax.errorbar([x0 + j * step * 0.35], [m], yerr=[s], marker="s", ms=5, capsize=3, ls="none",
                    color=f"C{j + 4}", label=label)
    ax.set_xlabel(r"expectile $\alpha$ (ExpectRL); squares: the paper's cells")
    ax.set_xticks(a)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="best")
    return _finish(fig, path)


def value_estimates_from_evals(rows: Sequence[Mapping], final: Optional[Mapping] = None, final_step: Optional[int] = None,
                               *, group=None) -> dict[str, tuple]:
    """``{label: (steps, q mean, q se, g mean, g se)}`` over seeds, from evals.jsonl rows with a
    ``value_bias`` entry, plus ``final`` (an eval.json dict) as the point at ``final_step``.
    ``group(row) -> label`` as in :func:`curves_from_metrics`."""
    if group is None:
        group = lambda r: sweep_label(r) or "all"  # noqa: E731
    pts: dict[str, dict[int, list]] = {}
    rows = [r for r in rows if r.get("value_bias")]
    if final is not None and final_step is not None:
        rows = rows + [{"step": final_step, **sweep_columns_of(r), "value_bias": r["value_bias"]}
                       for r in final.get("runs", []) if r.get("value_bias")]
    for r in rows:
        vb = r["value_bias"]
        if vb.get("q") is None or vb.get("g") is None:
            continue
        pts.setdefault(group(r), {}).setdefault(int(r["step"]), []).append((vb["q"], vb["g"]))
    out = {}
    for label, by_step in pts.items():
        xs = np.array(sorted(by_step))
        q = [mean_se([v[0] for v in by_step[x]]) for x in xs]
        g = [mean_se([v[1] for v in by_step[x]]) for x in xs]
        out[label] = (xs, np.array([m for m, _ in q]), np.array([s for _, s in q]),
                      np.array([m for m, _ in g]), np.array([s for _, s in g]))
    return out


def value_estimates(series: Mapping[str, tuple], *, title: str = "", path=None) -> Figure:
    """Left: the critic's average estimate Q(s, mu(s)) (solid) and the discounted return that
    followed (dashed), over training, one colour per method; right: their difference (the bias).
    Values spanning orders of magnitude (a diverged critic) get symmetric-log axes.
    ``series[label] = (steps, q mean, q se, g mean, g se)``."""
    fig = Figure(figsize=(10, 3.6), layout="constrained")
    ax, bx = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for i, (label, (x, qm, qs, gm, gs)) in enumerate(series.items()):
        color = f"C{i}"
        x = np.asarray(x, float)
        ax.plot(x, qm, color=color, marker="o", ms=3, label=f"{label}: Q")
        ax.fill_between(x, np.asarray(qm) - qs, np.asarray(qm) + qs, color=color, alpha=0.15, lw=0)
        ax.plot(x, gm, color=color, ls="--", marker="x", ms=3, label=f"{label}: return")
        bx.plot(x, np.asarray(qm) - np.asarray(gm), color=color, marker="o", ms=3, label=label)
    if _wide_range([v for (_, qm, _, gm, _) in series.values() for v in (qm, gm)], 10.0):  # a diverged critic
        for a in (ax, bx):
            a.set_yscale("symlog", linthresh=10.0)
    for a in (ax, bx):
        _steps_axis(a)
        a.grid(alpha=0.3)
    ax.set_ylabel("value (discounted)")
    ax.set_title("critic estimate (solid) vs discounted return (dashed)", fontsize=9)
    bx.axhline(0.0, color="k", lw=0.8)
    bx.set_ylabel("Q - return (> 0: overestimation)")
    bx.set_title("value-estimation bias", fontsize=9)
    ax.legend(fontsize=6, ncol=2)
    bx.legend(fontsize=7)
    if title:
        fig.suptitle(title, fontsize=10)
    return _finish(fig, path)


def value_bias_by_run(evals: Sequence[Mapping], final: Optional[Mapping] = None, final_step: Optional[int] = None,
                      curve: Sequence[Mapping] = (), *, group=None) -> dict[str, dict]:
    """Per run, over training: ``{label: {seed: {"step", "q", "g", "rel_bias"} arrays of the
    evaluations, "batch_step", "batch_q" arrays of the training chunks}}``. ``evals``: evals.jsonl
    rows with a ``value_bias`` entry; ``final`` (an eval.json dict) adds its runs at ``final_step``;
    ``curve``: the training curve's rows (``step``, ``seed``, ``alpha``, ``q``: the critic's mean
    estimate on the sampled batch; rows without ``q``, before learning starts, are left out).
    ``group(row) -> label`` as in :func:`curves_from_metrics`; a run is keyed by its ``seed``
    (its ``run`` index where it has none)."""
    if group is None:
        group = lambda r: sweep_label(r) or "all"  # noqa: E731
    seed = lambda r: int(r["seed"] if r.get("seed") is not None else r["run"])  # noqa: E731
    ev = [r for r in evals if r.get("value_bias")]
    if final is not None and final_step is not None:
        ev = ev + [{**r, "step": final_step} for r in final.get("runs", []) if r.get("value_bias")]
    pts: dict[str, dict[int, dict[str, list]]] = {}

    def slot(r):
        return pts.setdefault(group(r), {}).setdefault(seed(r), {"eval": [], "batch": []})

    for r in ev:
        vb = r["value_bias"]
        q, g = vb.get("q"), vb.get("g")
        if q is None or g is None:
            continue
        rel = vb.get("rel_bias")
        if rel is None:
            rel = (q - g) / abs(g) if g else np.nan
        slot(r)["eval"].append((int(r["step"]), q, g, rel))
    for r in curve:
        if r.get("q") is not None:
            slot(r)["batch"].append((int(r["step"]), float(r["q"])))
    out: dict[str, dict] = {}
    for label, by_seed in pts.items():
        out[label] = {}
        for sd in sorted(by_seed):
            e = np.array(sorted(by_seed[sd]["eval"]), float).reshape(-1, 4)
            b = np.array(sorted(by_seed[sd]["batch"]), float).reshape(-1, 2)
            out[label][sd] = {"step": e[:, 0], "q": e[:, 1], "g": e[:, 2], "rel_bias": e[:, 3],
                              "batch_step": b[:, 0], "batch_q": b[:, 1]}
    return out


def _wide_range(values, linthresh: float) -> bool:
    """Whether a panel's values span so many orders of magnitude that a linear axis would flatten
    all but the largest (a diverging critic): the largest above 20x the median magnitude."""
    v = np.abs(np.concatenate([np.asarray(x, float).ravel() for x in values] or [np.zeros(0)]))
    v = v[np.isfinite(v)]
    return v.size > 0 and v.max() > max(20.0 * np.median(v), 10.0 * linthresh)


def value_bias_along_training(panels: Mapping[str, Mapping[int, Mapping]], *, title: str = "",
                              path=None) -> Figure:
    """A row per ``panels`` label (a method, or one alpha of a sweep), a line per seed (one colour
    per seed across the figure). Left: the evaluation's critic estimate Q(s, mu(s)) (solid, dots)
    and the discounted return that followed (dashed, crosses), and the training batches' mean
    estimate per chunk (thin; the training curve's q: Q(s, a) at the batch's actions, averaged
    over the critics and heads, so AutoExpectRL's covers every arm's head); right: the relative bias (Q - G) / |G|. An axis whose values span
    orders of magnitude is symmetric-log (linear near zero). ``panels[label][seed]`` as
    :func:`value_bias_by_run` returns."""
    labels = list(panels)
    n = max(len(labels), 1)
    fig = Figure(figsize=(10, 2.5 * n + 0.6), layout="constrained")
    axes = [(fig.add_subplot(n, 2, 2 * i + 1), fig.add_subplot(n, 2, 2 * i + 2)) for i in range(len(labels))]
    seeds = sorted({sd for lab in labels for sd in panels[lab]})
    color = {sd: f"C{i % 10}" for i, sd in enumerate(seeds)}
    for (ax, bx), label in zip(axes, labels):
        runs = panels[label]
        for sd, r in runs.items():
            c = color[sd]
            ax.plot(r["batch_step"], r["batch_q"], color=c, lw=0.7, alpha=0.6)
            ax.plot(r["step"], r["q"], color=c, marker="o", ms=3, lw=1.2)
            ax.plot(r["step"], r["g"], color=c, marker="x", ms=4, ls="--", lw=1)
            bx.plot(r["step"], r["rel_bias"], color=c, marker="o", ms=3)
        if _wide_range([r[k] for r in runs.values() for k in ("q", "g", "batch_q")], 10.0):
            ax.set_yscale("symlog", linthresh=10.0)
        if _wide_range([r["rel_bias"] for r in runs.values()], 1.0):
            bx.set_yscale("symlog", linthresh=1.0)
        bx.axhline(0.0, color="k", lw=0.8)
        for a in (ax, bx):
            _steps_axis(a)
            a.grid(alpha=0.3)
        ax.set_ylabel("value (discounted)")
        ax.set_title(f"{label}: Q (solid), return G (dashed), batch Q (thin)", fontsize=9)
        bx.set_ylabel("(Q - G) / |G|")
        bx.set_title(f"{label}: relative bias (> 0: overestimation)", fontsize=9)
    if axes:
        from matplotlib.lines import Line2D

        styles = [Line2D([], [], color="k", marker="o", ms=3), Line2D([], [], color="k", marker="x", ls="--"),
                  Line2D([], [], color="k", lw=0.7, alpha=0.6)]
        axes[0][0].legend(styles, ["eval Q(s, mu(s))", "eval discounted return G",
                                   "training batch Q (mean over critics, heads)"], fontsize=7)
        handles = [Line2D([], [], color=color[sd], marker="o", ms=3) for sd in seeds]
        axes[0][1].legend(handles, [f"seed {sd}" for sd in seeds], fontsize=7, ncol=2 if len(seeds) > 5 else 1)
    if title:
        fig.suptitle(title, fontsize=10)
    return _finish(fig, path)
