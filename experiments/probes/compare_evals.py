"""Two training cells compared at the evaluations they share: nominal return and value bias.

    python experiments/probes/compare_evals.py A=CELL_A B=CELL_B [label_a=..] [label_b=..]
        [steps=200000,400000] [seeds=all|common] [out=FILE.md]

A cell is a folder with the ``evals.jsonl`` that ``python -m expectjax.run eval_every=...``
writes (one line per run and evaluation: step, seed, alpha, nominal, value_bias) and, where
present, the final evaluation (``eval.json``, at ``config.json``'s ``steps``), e.g. a
campaign cell ``experiments/results/reproduction/cells/hopper/expectrl``. Rows are matched on
(alpha, step): the swept value (``expectjax.layout.swept``: alpha, or the family's own swept
key, which then names the column) and the step; ``steps=`` keeps those steps (default: every step both cells evaluated),
``seeds=common`` keeps the seeds both cells ran (a like-for-like pairing of equal seeds; the
default ``all`` uses every seed of each side). Per row: mean +- s.e. over seeds of the
deterministic nominal return and of the relative value bias (critic Q minus the discounted
return that followed, over that return) on each side, the difference of the nominal means with
Welch's p, and the smallest difference Welch's test detects with 80 % power at the observed
spreads (``experiments.common.min_detectable_diff``). The table goes to stdout and, with
``out=``, to FILE.md beside FILE.json (every number).

This is how a cell that stops early is set beside a longer one: the learners have no schedule
that depends on the total budget, so a 1M-step run's evaluation at 400k is the evaluation of a
400k-step run with the same settings and seed.
"""

from __future__ import annotations

import json
import sys
from collections import defaultdict
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from experiments import common  # noqa: E402
from expectjax.io import write_text_atomic  # noqa: E402
from expectjax.layout import RunFolder, sweep_columns, swept  # noqa: E402

KEYS = {"A", "B", "label_a", "label_b", "steps", "seeds", "out"}


def read_evals(cell: Path) -> dict:
    """{(swept, step): {seed: (nominal, rel_bias)}} from a cell's evals.jsonl and eval.json
    (``swept``: ``(key, value)`` of the run's sweep, ``("alpha", 0.2)``; None without one)."""
    rf = RunFolder(Path(cell))
    if not rf.evals.is_file():
        raise common.ArgError(f"{cell}: no evals.jsonl (a cell trained with eval_every=...)")

    def row(nominal, vb):
        return float(nominal), float(vb["rel_bias"]) if "rel_bias" in (vb or {}) else float("nan")

    rows: dict = defaultdict(dict)
    for r in rf.read_jsonl(rf.evals):
        rows[(swept(r), int(r["step"]))][int(r["seed"])] = row(r["nominal"], r.get("value_bias"))
    if rf.eval_json.is_file() and rf.config.is_file():  # the final evaluation, at the run's last step
        step = int(rf.read_config()["steps"])
        for r in rf.read_eval()["runs"]:
            rows[(swept(r), step)].setdefault(int(r["seed"]), row(r["nominal"]["mean"], r.get("value_bias")))
    return dict(rows)


def compare(a: dict, b: dict, steps=None, common_seeds: bool = False) -> list[dict]:
    """One row per (swept value, step) present in both cells (and in ``steps`` when given); the
    swept value as the run rows name it (``alpha``, or ``hyper`` for another key)."""
    from scipy import stats

    out = []
    keys = sorted(set(a) & set(b), key=lambda k: (("", 0.0) if k[0] is None else k[0], k[1]))  # no NaN in a key: it breaks the order
    for k in keys:
        if steps is not None and k[1] not in steps:
            continue
        sa, sb = a[k], b[k]
        if common_seeds:
            both = sorted(set(sa) & set(sb))
            sa, sb = {s: sa[s] for s in both}, {s: sb[s] for s in both}
        if len(sa) < 2 or len(sb) < 2:
            continue
        na = np.array([v[0] for v in sa.values()])
        nb = np.array([v[0] for v in sb.values()])
        ba = np.array([v[1] for v in sa.values()])
        bb = np.array([v[1] for v in sb.values()])
        p = float(stats.ttest_ind(na, nb, equal_var=False).pvalue)
        mdd = common.min_detectable_diff(float(na.std(ddof=1)), float(nb.std(ddof=1)), len(na), len(nb))
        out.append({**sweep_columns(*(k[0] or (None, None))), "step": k[1], "seeds_a": sorted(sa), "seeds_b": sorted(sb),
                    "nominal_a": common.stat(na), "nominal_b": common.stat(nb),
                    "rel_bias_a": common.stat(ba), "rel_bias_b": common.stat(bb),
                    "diff": float(na.mean() - nb.mean()), "welch_p": p, "mdd80": mdd,
                    "per_seed_a": {str(s): v for s, v in sa.items()},
                    "per_seed_b": {str(s): v for s, v in sb.items()}})
    return out


def table(rows: list[dict], label_a: str, label_b: str) -> str:
    def ms(s, unit=1.0, nd=0):
        return f"{s['mean'] / unit:.{nd}f} ± {s['se'] / unit:.{nd}f}"

    sweeps = [swept(r) for r in rows]
    body = [[("-" if s is None else f"{s[1]:g}"), f"{r['step']:,}",
             f"{ms(r['nominal_a'])} (n={r['nominal_a']['n']})", f"{ms(r['nominal_b'])} (n={r['nominal_b']['n']})",
             f"{r['diff']:+.0f} (p={r['welch_p']:.2f}; MDE {r['mdd80']:.0f})",
             ms(r["rel_bias_a"], nd=2), ms(r["rel_bias_b"], nd=2)] for r, s in zip(rows, sweeps)]
    key = next((s[0] for s in sweeps if s is not None), "alpha")  # the swept key's column
    return common.md_table([key, "step", f"nominal, {label_a}", f"nominal, {label_b}", "A - B (Welch p; MDE 80 %)",
                            f"rel. bias, {label_a}", f"rel. bias, {label_b}"], body)


def main(argv=None) -> int:
    kv = {}
    for arg in sys.argv[1:] if argv is None else argv:
        k, sep, v = arg.partition("=")
        if not sep or k not in KEYS:
            raise common.ArgError(f"{arg!r}: expected key=value with key one of {', '.join(sorted(KEYS))}")
        kv[k] = v
    if "A" not in kv or "B" not in kv:
        raise common.ArgError("give both cells: A=FOLDER B=FOLDER")
    seeds = kv.get("seeds", "all")
    if seeds not in ("all", "common"):
        raise common.ArgError(f"seeds={seeds!r}: accepted all, common")
    try:
        steps = None if "steps" not in kv else {int(s) for s in kv["steps"].split(",")}
    except ValueError:
        raise common.ArgError(f"steps={kv['steps']!r}: a comma-separated list of integers") from None
    rows = compare(read_evals(Path(kv["A"])), read_evals(Path(kv["B"])), steps, seeds == "common")
    if not rows:
        raise common.ArgError("the two cells share no (alpha, step) evaluation with >= 2 seeds a side")
    la, lb = kv.get("label_a", "A"), kv.get("label_b", "B")
    md = table(rows, la, lb)
    print(md)
    if "out" in kv:
        out = Path(kv["out"])
        write_text_atomic(out.with_suffix(".json"), json.dumps(
            {"A": kv["A"], "B": kv["B"], "label_a": la, "label_b": lb, "seeds": seeds, "rows": rows}, indent=1))
        write_text_atomic(out.with_suffix(".md"), md + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(common.main_guard(main))
