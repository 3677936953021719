"""The reproduction campaign's report (experiments/reproduce.py): ``<table>.md`` / ``<table>.json``
from the finished cells of a table in ``out=``, with the statistics over seeds (those of
:mod:`experiments.common`: :func:`~experiments.common.stat`, the best alpha of a sweep), the
orderings the paper claims, the value-estimation bias and the reporting rules; the figures are
:mod:`experiments.campaign_figures`'s.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import TYPE_CHECKING, Any, Optional

import numpy as np

from expectjax import algos as algos_lib
from experiments import common
from experiments import paper_numbers as paper
from experiments.campaign_cells import Cell, DerivedCell, cell_order, read_json
from experiments.campaign_figures import make_figures

if TYPE_CHECKING:
    from experiments.reproduce import Args, Budget


def report_name(args: Args) -> str:
    return f"table{args.table}_{args.budget}" if args.table != "numenvs" else f"numenvs_{args.budget}"


def load_cell(out: Path, c: Cell) -> Optional[dict]:
    d = read_json(out / "cells" / c.id / "cell.json")
    if d is None:
        return None
    d["eval"] = read_json(out / "cells" / c.id / "eval.json")
    d["evals"] = [json.loads(x) for x in (out / "cells" / c.id / "evals.jsonl").read_text().splitlines() if x.strip()] \
        if (out / "cells" / c.id / "evals.jsonl").is_file() else []
    return d


# ---------------------------------------------------------------------------- statistics
def values(cell: dict, metric: str, alpha: Optional[float] = None) -> np.ndarray:
    """One score per run of a cell.json (``metric``: nominal, worst or average)."""
    return common.run_values(cell["runs"], lambda r: r[metric], alpha)


def bias_values(cell: dict, key: str, alpha: Optional[float] = None) -> np.ndarray:
    """One value of the value-estimation diagnostic per run of a cell.json (``value_bias[key]``)."""
    return common.run_values(cell["runs"], lambda r: (r.get("value_bias") or {}).get(key), alpha)


def cell_stats(cell: dict, metric: str) -> dict:
    """{"all": stat over runs} plus, for a sweep, {alpha: stat} and "best": (alpha, stat)."""
    alphas = common.alphas_of(cell)
    if not alphas:
        return {"all": common.stat(values(cell, metric))}
    per = {a: common.stat(values(cell, metric, a)) for a in alphas}
    best = common.best_alpha(per)
    return {"per_alpha": per, "best": (best, per[best] if best is not None else None),
            "all": per[best] if best is not None else common.stat([np.nan])}


def verdict(a: Optional[dict], b: Optional[dict], strict: bool) -> dict:
    """Whether a > b (strict) or a >= b, on the means, with the difference's standard error."""
    if a is None or b is None or not (np.isfinite(a["mean"]) and np.isfinite(b["mean"])):
        return {"holds": None, "text": "pending"}
    d = a["mean"] - b["mean"]
    se = float(np.hypot(a["se"], b["se"]))
    holds = bool(d > 0 if strict else d >= 0)
    clear = se > 0 and abs(d) > 2 * se
    return {"holds": holds, "diff": d, "se": se,
            "text": ("yes" if holds else "no") + (" (beyond 2 SE)" if clear else " (within 2 SE)")}


def paper_verdict(a, b, strict: bool) -> str:
    if a is None or b is None:
        return "-"
    return "yes" if (a[0] > b[0] if strict else a[0] >= b[0]) else "no"


def derived_single(table: str, env_cells: dict, loaded: dict) -> tuple[dict, dict]:
    """Table 1: with no td3_single cell for the env, an ExpectRL cell whose sweep holds 0.5 gives
    that row (``DerivedCell``), and its own view keeps the alphas below 0.5 (the paper's "best
    alpha" is a pessimistic one). Returns new (env_cells, loaded); the inputs are not changed."""
    ex = next((c for c in env_cells.values() if c.method == "expectrl" and not c.suffix), None)
    if table != "1" or ex is None or any(c.method == "td3_single" for c in env_cells.values()):
        return env_cells, loaded
    if not any(abs(a - 0.5) < 1e-9 for a in ex.alphas):
        return env_cells, loaded
    half = lambda r: r["alpha"] is not None and abs(r["alpha"] - 0.5) < 1e-9  # noqa: E731
    d = DerivedCell(**{**dataclasses.asdict(ex), "method": "td3_single", "alphas": (0.5,)}, source=ex.id)
    cells, loaded = dict(env_cells), dict(loaded)
    cells[d.id] = d
    src = loaded.get(ex.id)
    if src is None:
        loaded[d.id] = None
    else:
        loaded[d.id] = {**src, "runs": [{**r, "alpha": None} for r in src["runs"] if half(r)], "evals": []}
        loaded[ex.id] = {**src, "runs": [r for r in src["runs"] if not half(r)]}
    return cells, loaded


# ---------------------------------------------------------------------------- the report
def write_report(args: Args, budget: Budget, cells: list[Cell], status: dict, *, default_num_envs: int) -> str:
    """Writes ``<table>.md`` / ``.json`` and ``figures/`` of ``cells`` (run_campaign passes
    ``report_cells``: the invocation's and the other finished ones in out=) and returns the text."""
    out = Path(args.out)
    loaded = {c.id: load_cell(out, c) for c in cells}
    envs = list(dict.fromkeys(c.env for c in cells))
    order = cell_order(args.table)
    md = [f"# Reproduction campaign: {report_name(args)} ({budget.label})", ""]
    c0 = cells[0]
    md += [f"Budget: {c0.steps:,} env steps per run, {c0.seeds} seeds, num_envs={c0.num_envs if args.table != 'numenvs' else args.num_envs_list}, "
           f"{c0.episodes} deterministic evaluation episodes" + ("" if c0.nominal_only else f" per point of the {c0.grid}-point grid")
           + (f"; ExpectRL alphas {_alphas_text(cells, args.alphas or budget.alphas)}" if any(map(_sweeps_alpha, cells)) else "")
           + (f"; trainer overrides: {' '.join(c0.run_args)}" if c0.run_args else "") + ".",
           "Ours: mean ± standard error over seeds (returns in the paper's units, x 10^3 for the MuJoCo envs); "
           "the paper's cell (3M steps / the protocol's budget, 10 seeds) beside it. "
           "ExpectRL best = the alpha with the highest mean over the same seeds (a selection that flatters it). "
           + ("**Provisional**: a CPU budget far below the paper's; it shows whether the ordering starts to appear, "
              "nothing more." if args.budget == "cpu" else
              "**Reduced budget**: not comparable with the paper's numbers, only their orderings." if args.budget != "full" else ""),
           ""]
    result: dict[str, Any] = {"table": args.table, "budget": args.budget, "label": budget.label,
                              "cells": {c.id: {"status": status.get(c.id, "done" if loaded[c.id] else "not started"),
                                               "settings": c.settings()} for c in cells}, "envs": {}}
    metric_cols = [("nominal", "")] if args.table != "2" else [("average", "mean"), ("worst", "worst")]
    figures = []
    for env in envs:
        unit = paper.scale(env)
        env_cells, env_loaded = derived_single(args.table, {c.id: c for c in cells if c.env == env}, loaded)
        env_cells = dict(sorted(env_cells.items(), key=lambda kv: order(kv[1])))  # a derived row in METHODS order
        stats: dict[str, dict] = {}
        for cid, c in env_cells.items():
            if env_loaded[cid] is not None:
                stats[c.method + c.suffix] = {m: cell_stats(env_loaded[cid], m) for m, _ in metric_cols}
        result["envs"][env] = {"stats": _jsonable(stats)}
        pcells = (paper.TABLE2 if args.table == "2" else paper.TABLE1).get(env, {})
        md += [f"## {paper.PAPER_ROW.get(env, env)} ({env})", ""]
        header = ["method", "cell"] + [f"ours {m}" for m, _ in metric_cols] + [f"paper {m}" for m, _ in metric_cols]
        rows = []
        for cid, c in env_cells.items():
            key = c.method + c.suffix
            st = stats.get(key)
            state = status.get(getattr(c, "source", cid)) or ("done" if env_loaded[cid] else "not started")
            pc = pcells.get(c.method)
            prow = []
            for m, pk in metric_cols:
                p = pc.get(pk) if isinstance(pc, dict) else pc
                prow.append(common.fmt_paper(p))
            if st is None:
                rows.append([c.label, state] + ["-"] * len(metric_cols) + prow)
                continue
            ours = []
            for m, _ in metric_cols:
                s = st[m]
                txt = common.fmt(s["all"]["mean"], s["all"]["se"], unit, s["all"]["n"])
                if "best" in s and s["best"][0] is not None and len(s["per_alpha"]) > 1:
                    txt += f" (best α={s['best'][0]:g})"
                elif "best" in s and s["best"][0] is not None:
                    txt += f" (α={s['best'][0]:g})"
                ours.append(txt)
            rows.append([c.label, state] + ours + prow)
            for m, _ in metric_cols[:1]:
                if "per_alpha" in st[m] and len(st[m]["per_alpha"]) > 1:
                    for a, s in st[m]["per_alpha"].items():
                        rows.append([f"  ExpectRL α={a:g}", ""] + [common.fmt(st[mm]["per_alpha"][a]["mean"], st[mm]["per_alpha"][a]["se"], unit, st[mm]["per_alpha"][a]["n"]) for mm, _ in metric_cols] + ["-"] * len(metric_cols))
        md += [common.md_table(header, rows), ""]
        claims = orderings(args.table, stats, pcells, {c.method + c.suffix for c in env_cells.values()})
        result["envs"][env]["orderings"] = claims
        if claims:
            md += ["Orderings the paper claims:", ""]
            md += [common.md_table(["claim", "ours", "Δ ± SE (ours)", "paper's cells"],
                                   [[k, v["text"], _fmt_diff(v, unit), v["paper"]] for k, v in claims.items()]), ""]
        md += bias_section(env_cells, env_loaded, unit)
        md += rules_section(env_cells, env_loaded, unit)
        figures += make_figures(args, env, env_cells, env_loaded, stats, pcells, out / "figures")
    if args.table == "numenvs":
        md += numenvs_section(cells, loaded, default_num_envs)
    md += ["## Figures", ""] + [f"![{p.stem}](figures/{p.name})" for p in figures] + [""]
    md += ["## Cells", "", common.md_table(["cell", "status", "train s", "env steps/s total", "device", "finished"],
                                            [[c.id, status.get(c.id) or ("done" if loaded[c.id] else "not started"),
                                              _g(loaded[c.id], "train_wall_s"), _g(loaded[c.id], "env_steps_per_s_total"),
                                              _g(loaded[c.id], "device"), _g(loaded[c.id], "finished")] for c in cells]), ""]
    text = "\n".join(md) + "\n"
    result["figures"] = [str(p) for p in figures]
    common.write_text_atomic(out / f"{report_name(args)}.md", text)
    common.write_json_atomic(out / f"{report_name(args)}.json", result)
    return text


def _sweeps_alpha(c: Cell) -> bool:
    """Whether the cell's algo sweeps alpha (its registry entry's ``sweep``: expectrl)."""
    try:
        entry = algos_lib.get(c.algo)
    except KeyError:
        return False
    return entry.sweeps(c.algo) and entry.sweep.key == "alpha"


def _alphas_text(cells: list[Cell], default) -> str:
    """The ExpectRL cells' sweep ("0.2, 0.3"; per env where they differ), else ``default``'s."""
    sweeps = {c.env: c.alphas for c in cells if c.method == "expectrl"}
    txt = lambda a: ", ".join(f"{x:g}" for x in a)  # noqa: E731
    if len(set(sweeps.values())) > 1:
        return "; ".join(f"{txt(a)} ({env})" for env, a in sweeps.items())
    return txt(next(iter(sweeps.values())) if sweeps else default)


def _g(d: Optional[dict], k: str) -> str:
    return "-" if not d or d.get(k) is None else str(d.get(k))


def _fmt_diff(v: dict, unit: float) -> str:
    if v.get("holds") is None:
        return "-"
    return f"{v['diff'] / unit:+.2f} ± {v['se'] / unit:.2f}" if unit > 1 else f"{v['diff']:+.1f} ± {v['se']:.1f}"


def _jsonable(x):
    if isinstance(x, dict):
        return {(f"{k:g}" if isinstance(k, float) else k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    return x


def orderings(table: str, stats: dict, pcells: dict, present=None) -> dict:
    """The paper's claimed orderings on ``stats`` (finished cells). A claim on a method that is
    not among ``present`` (the campaign's cells) says "not in this campaign" instead of "pending"."""
    def best(key, metric):
        s = stats.get(key, {}).get(metric)
        return None if s is None else s["all"]

    def claim(a_key, b_key, metric, strict, pa, pb, a_stat=None):
        missing = [k for k in (a_key, b_key) if present is not None and k not in present]
        if missing:
            v = {"holds": None, "text": f"not in this campaign ({', '.join(missing)})"}
        else:
            v = verdict(a_stat if a_stat is not None else best(a_key, metric), best(b_key, metric), strict)
        return {**v, "paper": paper_verdict(pa, pb, strict) if pa is not None or pb is not None else "-"}

    claims = {}
    if table == "1":
        p = lambda k: pcells.get(k)  # noqa: E731
        claims["ExpectRL (best α < 0.5) > TD3 one critic"] = claim("expectrl", "td3_single", "nominal", True,
                                                                   p("expectrl"), p("td3_single"))
        claims["ExpectRL (best α) >= TD3 twin critic"] = claim("expectrl", "td3", "nominal", False, p("expectrl"), p("td3"))
        per = stats.get("expectrl", {}).get("nominal", {}).get("per_alpha", {})
        for a, s in per.items():
            claims[f"ExpectRL α={a:g} > TD3 one critic"] = {**claim("expectrl", "td3_single", "nominal", True, None, None,
                                                                    a_stat=s), "paper": "-"}
        claims["AutoExpectRL >= TD3 twin critic"] = claim("auto", "td3", "nominal", False, p("auto"), p("td3"))
    elif table == "2":
        pw = lambda k: (pcells.get(k) or {}).get("worst")  # noqa: E731
        claims["ExpectRL worst > TD3 worst"] = claim("expectrl", "td3", "worst", True, pw("expectrl"), pw("td3"))
        claims["AutoExpectRL worst > TD3 worst"] = claim("auto", "td3", "worst", True, pw("auto"), pw("td3"))
    return claims


BIAS_KEYS = ("q", "g", "bias", "q0", "g0")


def reporting_rules(cell: dict, alpha: Optional[float] = None, late: float = 0.6) -> dict:
    """Per run, the nominal return under three reporting rules (the paper does not say which
    its Table 1 uses): the final policy's (cell.json), the best of the training-time evaluations
    and the final one, and the mean of those at >= ``late`` x steps. {rule: common.stat}."""
    steps = cell["settings"]["steps"]
    by_run: dict[int, dict[int, float]] = {}
    for r in cell["runs"]:
        if alpha is None or (r["alpha"] is not None and abs(r["alpha"] - alpha) < 1e-9):
            by_run[r["index"]] = {steps: r["nominal"]}
    for e in cell.get("evals", []):
        if e["run"] in by_run and e.get("nominal") is not None:
            by_run[e["run"]].setdefault(e["step"], e["nominal"])
    runs = [v for v in by_run.values() if v.get(steps) is not None]
    return {"final": common.stat([v[steps] for v in runs]),
            "best": common.stat([max(v.values()) for v in runs]),
            "late": common.stat([np.mean([x for s, x in v.items() if s >= late * steps]) for v in runs])}


def rules_section(env_cells: dict, loaded: dict, unit: float) -> list[str]:
    rows = []
    for cid, c in env_cells.items():
        d = loaded[cid]
        if isinstance(c, DerivedCell) and d is not None and loaded.get(c.source):
            d = {**d, "evals": loaded[c.source]["evals"]}  # its runs' evaluations, by run index
        if d is None or not d.get("evals"):
            continue
        for a in common.alphas_of(d) or [None]:
            st = reporting_rules(d, a)
            rows.append([c.label + (f" α={a:g}" if a is not None else "")]
                        + [common.fmt(st[k]["mean"], st[k]["se"], unit, st[k]["n"]) for k in ("final", "best", "late")])
    if not rows:
        return []
    return ["Nominal return under three reporting rules (the paper does not say which its Table 1 uses): the "
            "final policy, the best of the `eval_every` evaluations and the final one, and the mean of those at "
            ">= 60 % of the steps. Mean ± SE over seeds.", "",
            common.md_table(["method", "final", "best evaluation", "mean of the late evaluations"], rows), ""]


def bias_section(env_cells: dict, loaded: dict, unit: float) -> list[str]:
    rows = []
    for cid, c in env_cells.items():
        d = loaded[cid]
        if d is None or not any(r.get("value_bias") for r in d["runs"]):
            continue
        alphas = common.alphas_of(d) or [None]
        for a in alphas:
            vals = {k: common.stat(bias_values(d, k, a)) for k in ("q", "g", "bias", "bias_min", "rel_bias", "q0", "g0")}
            label = c.label + (f" α={a:g}" if a is not None else "")
            critic = algos_lib.critic_column(c.algo)
            rows.append([label, critic] + [f"{vals[k]['mean']:.1f} ± {vals[k]['se']:.1f}" for k in ("q", "g", "bias", "bias_min")]
                        + [f"{vals['rel_bias']['mean']:+.2f} ± {vals['rel_bias']['se']:.2f}"]
                        + [f"{vals[k]['mean']:.1f} ± {vals[k]['se']:.1f}" for k in ("q0", "g0")])
    if not rows:
        return []
    return ["Value-estimation bias at the final evaluation (raw returns, not x 10^3): the critic's Q(s, μ(s)) "
            "averaged over the states of the deterministic evaluation episodes against the discounted return that "
            "followed them (states whose return is cut by the time limit within the discount horizon left out); "
            "bias = Q − G, relative = bias / |G|; Q0 / G0 at the initial states. Q is TD3's Q1 (the critic its "
            "actor maximises); bias (min) uses the minimum over the critics (TD3's target; the same with one "
            "critic); AutoExpectRL's is the reported head's critic. Mean ± SE over seeds.", "",
            common.md_table(["method", "critic", "Q", "G", "bias", "bias (min)", "relative", "Q0", "G0"], rows), ""]


def numenvs_section(cells: list[Cell], loaded: dict, default_num_envs: int) -> list[str]:
    rows = []
    for c in cells:
        d = loaded[c.id]
        if d is None:
            rows.append([c.id, c.num_envs, "-", "-", "-"])
            continue
        s = common.stat(values(d, "nominal"))
        rows.append([c.id, c.num_envs, common.fmt(s["mean"], s["se"], paper.scale(c.env), s["n"]),
                     _g(d, "train_wall_s"), _g(d, "env_steps_per_s_total")])
    return ["## num_envs", "", "Same method, budget and seeds; only the env slots per run differ. The campaign's "
            f"default is num_envs={default_num_envs} until this comparison is run (see DEFAULT_NUM_ENVS in "
            "experiments/reproduce.py).", "",
            common.md_table(["cell", "num_envs", "nominal return (x 10^3)", "train s", "env steps/s total"], rows), ""]
