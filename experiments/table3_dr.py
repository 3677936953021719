"""Table 3 of the paper: domain randomisation, TD3 + DR ("DR") vs ExpectRL + DR vs M2TD3, all
trained and evaluated by this engine on the same envs, seeds, budgets and grid; the paper's
M2TD3 numbers (from the M2TD3 authors' code on other env versions) stand beside them, labelled
quoted.

    python experiments/table3_dr.py                           # the full protocol
    python experiments/table3_dr.py envs=hopper1 seeds=2 steps=20000 grid=3 episodes=2 \
        run.preset=smoke run.learning_starts=2000             # a reduced version in minutes

Keys as in table2_robust.py (algos= is a subset of td3_dr, expectrl_dr, m2td3). The DR methods
resample omega uniformly from the set at every episode reset (``dr=true``); M2TD3 trains with
its own omega-hat draws and ``preset=m2td3`` (the reference's hyperparameters; a ``run.preset=``
override replaces it). Writes OUT/table3.md,
OUT/table3.json, OUT/figures/*.png.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import List

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments import common  # noqa: E402
from experiments import paper_numbers as paper  # noqa: E402

ALL_SETS = list(paper.TABLE3)
METHODS = {
    "expectrl_dr": common.Method("expectrl_dr", "ExpectRL+DR", "expectrl", dr=True, sweep=True),
    "td3_dr": common.Method("td3_dr", "DR (TD3)", "td3", dr=True),
    "m2td3": common.Method("m2td3", "M2TD3", "m2td3", preset="m2td3"),
}


@dataclasses.dataclass
class Args(common.TableArgs):
    envs: List[str] = dataclasses.field(default_factory=lambda: list(ALL_SETS))
    algos: List[str] = dataclasses.field(default_factory=lambda: list(METHODS))
    out: str = "experiments/results/table3"


def best_alpha_section(stats: dict) -> str:
    rows = []
    for env, s in stats.items():
        cells = s.get("expectrl_dr", {}).get("cells", {})
        p = paper.BEST_ALPHA_DR.get(env, {})
        rows.append([paper.PAPER_ROW.get(env, env),
                     _a(cells.get("worst", {}).get("alpha")), _a(p.get("worst")),
                     _a(cells.get("average", {}).get("alpha")), _a(p.get("mean"))])
    return "## Best expectile under DR (paper appendix table `Best_expect`)\n\n" + common.md_table(
        ["env", "worst: ours", "worst: paper", "mean: ours", "mean: paper"], rows)


def _a(x):
    return "-" if x is None else f"{x:g}"


def run(argv) -> int:
    args, extra, methods = common.table_setup(argv, Args, ALL_SETS, METHODS)
    columns = [("DR+ExpectRL (m)", "expectrl_dr", "average"), ("M2TD3 (m)", "m2td3", "average"),
               ("M2TD3 quoted (m)", "m2td3_quoted", "average"),
               ("DR (m)", "td3_dr", "average"), ("DR+ExpectRL (w)", "expectrl_dr", "worst"),
               ("M2TD3 (w)", "m2td3", "worst"), ("M2TD3 quoted (w)", "m2td3_quoted", "worst"), ("DR (w)", "td3_dr", "worst")]
    common.run_table(
        name="table3", title="Table 3: robust benchmark with domain randomisation (ExpectRL+DR, DR, M2TD3; M2TD3 also quoted)",
        args=args, extra=extra, methods=methods, columns=columns, paper_table=paper.TABLE3,
        paper_methods={"m2td3_quoted": "m2td3"}, quoted=("m2td3_quoted",),
        metrics=("nominal", "average", "worst"), nominal_only=False,
        steps_of=lambda env: common.robust_steps(env, args.steps), protocol_steps="2M / 4M / 5M by set dimension",
        description="Trained with omega ~ U(set) at every episode reset; evaluated on the grid: (m) = average "
                    "over the grid of R_k, (w) = min_k R_k (paper Table 3, label `benchmark:robust`). M2TD3 is "
                    "this engine's (expectjax/algos/m2td3.py, preset=m2td3); the `M2TD3 quoted` columns are the "
                    "paper's numbers, produced by the M2TD3 authors' code on other env versions.",
        alpha_metrics=("worst", "average"), paper_extra=best_alpha_section)
    return 0


if __name__ == "__main__":
    sys.exit(common.main_guard(run))
