"""The peer comparison's figures (``experiments/peer_sb3.py report``): per method, both sides'
evaluation curves, mean +- SE over seeds (``expectjax.plots``, matplotlib imported when called)."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Dict

import numpy as np


def curves_figure(curves: Dict[str, Dict[str, Any]], title: str, path: Path):
    """curves_<algo>.png: one line per side of ``curves`` (:func:`experiments.peer_runner.curves_table`'s
    ``{engine: {"steps", "per_seed", "simulator", ...}}``), each evaluated on its own simulator;
    ``title`` the env and method ("Hopper, td3"). Returns the figure."""
    from expectjax import plots

    lines = {}
    for eng, c in curves.items():
        mat = np.asarray([v for _, v in sorted(c["per_seed"].items())], np.float64)
        cm, cse = plots.mean_se(mat, axis=0)
        lines[f"{eng}, evaluated on {c['simulator'].split(' (')[0]} (n={mat.shape[0]})"] = (c["steps"], cm, cse)
    return plots.learning_curves(lines, title=f"{title}: mean +- SE over seeds",
                                 ylabel="deterministic evaluation return", path=path)
