"""The peer comparison's report (``experiments/peer_sb3.py report`` / ``restat``): summary.json,
table.md and curves.csv from the run folders (or summary.json and cross.json again from a
results folder), the comparisons through :mod:`experiments.peer_stats`, the figures through
:mod:`experiments.peer_figures`."""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any, Dict, List, Optional

import numpy as np

from experiments.peer_figures import curves_figure
from experiments.peer_runner import _write_json, cpu_seconds, curves_table
from experiments.peer_settings import DEFAULT_ENV, ENGINES, ENVS, Args, residual_differences, settings_of
from experiments.peer_stats import EQUIV_MARGIN, POWER, compare, mean_se, returns_at


def cmd_report(a: Args) -> int:
    """summary.json, table.md, curves.csv, curves_<algo>.png and a copy of the root's cross.json
    (where restat reads it). The two sides are compared at the largest evaluation step both have
    (the final step once both finished), a side still running (engine: all seeds, fewer steps)
    or cut short (SB3: fewer seeds) says so."""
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
        summary["methods"][algo] = entry
        curves_figure(ct, f"{ENVS[a.env][1]}, {algo}", res / f"curves_{algo}.png")
    cross = root / "cross.json"
    if cross.exists():  # beside summary.json, where restat reads it
        shutil.copyfile(cross, res / "cross.json")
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
