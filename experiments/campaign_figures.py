"""The reproduction campaign's figures (experiments/reproduce.py's report, ``figures/``): per env,
return vs alpha, training curves, the critic's estimate against the return that followed, the
same per run beside the training batch's estimate, and an AutoExpectRL cell's arm probabilities.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from experiments import paper_numbers as paper
from experiments.campaign_cells import DerivedCell, read_json

if TYPE_CHECKING:
    from experiments.reproduce import Args


def make_figures(args: Args, env: str, env_cells: dict, loaded: dict, stats: dict, pcells: dict, fig_dir: Path) -> list:
    from expectjax import plots

    figs = []
    unit = paper.scale(env)
    metric = "nominal" if args.table != "2" else "worst"
    ex = stats.get("expectrl", {}).get(metric, {})
    if args.table != "numenvs" and ex.get("per_alpha"):
        per = ex["per_alpha"]
        alphas = sorted(per)
        bands = {}
        for key, lab in (("td3", "TD3 twin critic"), ("td3_single", "TD3 1 critic (α = 0.5)"), ("auto", "AutoExpectRL")):
            s = stats.get(key, {}).get(metric)
            if s is not None:
                bands[lab] = (s["all"]["mean"] / unit, s["all"]["se"] / unit)
        ppoints = {}
        if args.table == "1":
            for key, lab in (("td3", "paper TD3"), ("td3_single", "paper TD3 1 critic"), ("expectrl", "paper ExpectRL best α"),
                             ("auto", "paper AutoExpectRL")):
                if pcells.get(key):
                    ppoints[lab] = pcells[key]
        else:
            for key, lab in (("td3", "paper TD3"), ("expectrl", "paper ExpectRL best α"), ("auto", "paper AutoExpectRL")):
                w = (pcells.get(key) or {}).get("worst")
                if w:
                    ppoints[lab] = w
        ylabel = {"nominal": "final nominal return", "worst": "worst case over the grid"}[metric]
        ylabel += " (x 10^3)" if unit == 1e3 else (" (x 10^5)" if unit == 1e5 else "")
        p = fig_dir / f"{env}_{metric}_vs_alpha.png"
        plots.campaign_vs_alpha(alphas, [per[a]["mean"] / unit for a in alphas], [per[a]["se"] / unit for a in alphas],
                                bands=bands, paper=ppoints, title=f"{env}: {ylabel.split(' (')[0]} vs α ({args.budget})",
                                ylabel=ylabel, path=p)
        figs.append(p)
    # training curves (curve.csv) and the value estimates over training (evals.jsonl)
    curves, qg = {}, {}
    for cid, c in env_cells.items():
        if loaded[cid] is None or isinstance(c, DerivedCell):  # its runs' curves are the ExpectRL cell's α=0.5
            continue
        rows = _curve_rows(Path(args.out) / "cells" / cid / "curve.csv")
        group = (lambda r, lab=c.label: lab if r.get("alpha") is None else f"{lab} α={r['alpha']:g}")
        curves.update(plots.curves_from_metrics(rows, group=group))
        qg.update(plots.value_estimates_from_evals(loaded[cid]["evals"], loaded[cid]["eval"], c.steps, group=group))
    if curves:
        p = fig_dir / f"{env}_learning_curves.png"
        plots.learning_curves(curves, title=f"{env}: training return ({args.budget})", path=p)
        figs.append(p)
    if qg:
        p = fig_dir / f"{env}_value_bias.png"
        plots.value_estimates(qg, title=f"{env}: critic estimate vs discounted return ({args.budget})", path=p)
        figs.append(p)
    # the same per run, beside the training batch's estimate (curve.csv's q): when a collapse starts
    runs = {}
    for cid, c in env_cells.items():
        if loaded[cid] is None or isinstance(c, DerivedCell):
            continue
        group = (lambda r, lab=c.label: lab if r.get("alpha") is None else f"{lab} α={r['alpha']:g}")
        runs.update(plots.value_bias_by_run(loaded[cid]["evals"], loaded[cid]["eval"], c.steps,
                                            _curve_rows(Path(args.out) / "cells" / cid / "curve.csv"), group=group))
    if runs:
        p = fig_dir / f"{env}_value_bias_along_training.png"
        plots.value_bias_along_training(
            runs, title=f"{env}: per run, the critic's estimate on the evaluation states vs the discounted return "
                        f"that followed, and on the training batches ({args.budget})", path=p)
        figs.append(p)
    # AutoExpectRL: its bandit's arm probabilities over training, one panel per seed
    for cid, c in env_cells.items():
        cfg = read_json(Path(args.out) / "cells" / cid / "config.json")
        rows = [r for r in _curve_rows(Path(args.out) / "cells" / cid / "curve.csv") if r["arm_probs"]]
        if c.method != "auto" or loaded[cid] is None or cfg is None or not rows:
            continue
        p = fig_dir / f"{env}_auto_arm_probs.png"
        rule = cfg.get("bandit", "paper")
        plots.arm_probabilities(rows, loaded[cid]["runs"], cfg["arms"], learning_starts=cfg["learning_starts"],
                                title=f"{env}: AutoExpectRL's arm probabilities (eta={cfg['eta']:g}, bandit={rule}; {args.budget})",
                                path=p)
        figs.append(p)
    return figs


def _curve_rows(path: Path) -> list[dict]:
    import csv

    if not path.is_file():
        return []
    rows = []
    with open(path) as f:
        for r in csv.DictReader(f):
            rows.append({"step": int(r["step"]), "alpha": float(r["alpha"]) if r["alpha"] else None,
                         "return": float(r["return"]) if r["return"] else None, "run": int(r["run"]),
                         "seed": int(r["seed"]) if r.get("seed") else None,
                         "q": float(r["q"]) if r.get("q") else None,
                         "arm_probs": [float(x) for x in r["arm_probs"].split()] if r.get("arm_probs") else None})
    return rows
