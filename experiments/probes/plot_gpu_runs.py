"""Figures and a summary table of the GPU learning runs kept under experiments/results/.

    python experiments/probes/plot_gpu_runs.py [FOLDER [TITLE]]   (default: experiments/results/h100_20261212_learning)

Reads each run folder's metrics.jsonl / runs.json / config.json (the files
``python -m expectjax.run`` writes) and writes into the same folder:
  learning_curves.png   training return of every run folder (mean and s.e. over seeds)
  arm_probs.png         AutoExpectRL's arm probabilities (for folders with algo=auto)
  fast_vs_xml.png       the fast solver setting against the XML's, where both folders exist
  eval_curves.png       the deterministic nominal return of eval_every (evals.jsonl), with the
                        final `expectjax.evaluate` result (eval.csv) at the last step, where present
  summary.md            one row per folder: config, steps reached, return at the end, wall time
"""

from __future__ import annotations

import csv
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from expectjax import plots  # noqa: E402
from expectjax.io import write_text_atomic  # noqa: E402
from expectjax.layout import RunFolder  # noqa: E402

LABELS = {
    "learn_expectrl": "ExpectRL a=0.3, hopper (solver 4/8)",
    "learn_xml": "ExpectRL a=0.3, hopper (XML solver 100/50)",
    "learn_auto": "AutoExpectRL, hopper",
    "learn_dr": "ExpectRL a=0.3 + DR, hopper3",
    "fast": "num_envs 100, solver 4/8",
    "ne10": "num_envs 10, solver 4/8",
    "naive": "num_envs 1, XML solver 100/50",
}


def read_folder(p: Path):
    rf = RunFolder(p)
    return rf.read_jsonl(rf.metrics), rf.read_runs(), rf.read_config()


def read_evals(p: Path, steps: int) -> list:
    """evals.jsonl rows plus the final evaluation (eval.csv's mean_return) as rows at ``steps``."""
    rf = RunFolder(p)
    rows = rf.read_jsonl(rf.evals)
    if rf.eval_csv.is_file():
        with open(rf.eval_csv) as f:
            rows += [{"step": steps, "nominal": float(r["mean_return"])} for r in csv.DictReader(f) if r.get("mean_return")]
    return [r for r in rows if r.get("nominal") is not None]


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    root = Path(argv[0] if argv else "experiments/results/h100_20261212_learning")
    if not root.is_dir():
        print(f"plot_gpu_runs.py: {root} is not a folder; give the folder that holds the run folders", file=sys.stderr)
        return 2
    folders = sorted(p for p in root.iterdir() if RunFolder(p).metrics.is_file())
    if not folders:
        print(f"no run folders (with metrics.jsonl) under {root}", file=sys.stderr)
        return 2
    curves, table, reached, evals = {}, [], {}, {}
    for p in folders:
        rows, runs, cfg = read_folder(p)
        label = LABELS.get(p.name, p.name)
        curves[label] = plots.curves_from_metrics(rows, group=lambda r: "all")["all"]
        last = reached[p.name] = max(r["step"] for r in rows)
        final = [r["return"] for r in rows if r["step"] == last and r["return"] is not None]
        summary = RunFolder(p).read_summary() if RunFolder(p).summary.is_file() else {}
        table.append((p.name, cfg["env"], cfg["algo"], cfg.get("dr"), len(runs), cfg["steps"], last,
                      ", ".join(f"{x:.0f}" for x in final), summary.get("wall_s", "cut"),
                      summary.get("env_steps_per_s_total", "-")))
        ev = read_evals(p, cfg["steps"])
        if ev:
            evals[label] = plots.curves_from_metrics(ev, key="nominal", group=lambda r: "all")["all"]
        if cfg["algo"] == "auto":
            plots.arm_probabilities(rows, runs, cfg["arms"], learning_starts=cfg["learning_starts"],
                                    title=f"AutoExpectRL on {cfg['env']}: arm probabilities (eta={cfg['eta']:g})",
                                    path=p / "arm_probs.png")
    title = argv[1] if len(argv) > 1 else "H100 learning runs (num_envs 100, UTD 1)"
    plots.learning_curves(curves, title=title, path=root / "learning_curves.png")
    if {"learn_expectrl", "learn_xml"} <= set(reached):
        reach = reached["learn_xml"]
        pair = {k: v for k, v in curves.items() if k in (LABELS["learn_expectrl"], LABELS["learn_xml"])}
        pair = {k: tuple(a[x <= reach] for a in (x, m, se)) for k, (x, m, se) in pair.items()}
        plots.learning_curves(pair, title=f"solver settings, equal env steps (to {reach:,})", path=root / "fast_vs_xml.png")
    if evals:
        plots.learning_curves(evals, title=f"{title}: deterministic nominal return", ylabel="nominal return",
                              path=root / "eval_curves.png")
    head = "| folder | env | algo | dr | runs | steps asked | steps reached | return per run at the end | wall s | env steps/s total |"
    lines = [head, "|---" * (head.count("|") - 1) + "|"]
    lines += ["| " + " | ".join(str(x) for x in row) + " |" for row in table]
    write_text_atomic(root / "summary.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
