"""Table 2 of the paper: TD3 vs ExpectRL vs AutoExpectRL trained on the nominal model, evaluated
on the robust benchmark's grid (average over the grid and worst case).

    python experiments/table2_robust.py                       # the full protocol (10 seeds, 15 sets)
    python experiments/table2_robust.py envs=hopper1 seeds=2 steps=20000 grid=3 episodes=2 \
        run.preset=smoke run.learning_starts=2000             # a reduced version in minutes

Keys: envs= (subset of the 15 sets; pointmass for the toy), steps= (default: 2M / 4M / 5M for
1-D / 2-D / 3-D sets), seeds=, alphas= (ExpectRL sweep; the best alpha per column is reported),
algos= (subset of td3, expectrl, auto), grid=, episodes=, episode_length= (cap, smoke tests
only), seed= (evaluation key), engine= (mjx | mujoco |
both: evaluation physics, docs/evaluation.md), out=, progress=, dry_run= (print the training commands), and
run.KEY=VALUE overrides passed to ``python -m expectjax.run``. Writes OUT/table2.md,
OUT/table2.json, OUT/figures/*.png and the training folders OUT/runs/<env>/<method>/.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import List

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments import common  # noqa: E402
from experiments import paper_numbers as paper  # noqa: E402

ALL_SETS = list(paper.TABLE2)
METHODS = {
    "td3": common.Method("td3", "TD3", "td3"),
    "expectrl": common.Method("expectrl", "ExpectRL", "expectrl", sweep=True),
    "auto": common.Method("auto", "AutoExpectRL", "auto"),
}


@dataclasses.dataclass
class Args(common.TableArgs):
    envs: List[str] = dataclasses.field(default_factory=lambda: list(ALL_SETS))
    algos: List[str] = dataclasses.field(default_factory=lambda: list(METHODS))
    out: str = "experiments/results/table2"


def run(argv) -> int:
    args, extra, methods = common.table_setup(argv, Args, ALL_SETS, METHODS)
    columns = [("TD3 mean", "td3", "average"), ("ExpectRL mean", "expectrl", "average"),
               ("Auto mean", "auto", "average"), ("TD3 worst", "td3", "worst"),
               ("ExpectRL worst", "expectrl", "worst"), ("Auto worst", "auto", "worst")]
    common.run_table(
        name="table2", title="Table 2: robust benchmark, nominal training (TD3, ExpectRL, AutoExpectRL)",
        args=args, extra=extra, methods=methods, columns=columns, paper_table=paper.TABLE2, paper_methods={},
        metrics=("nominal", "average", "worst"), nominal_only=False,
        steps_of=lambda env: common.robust_steps(env, args.steps), protocol_steps="2M / 4M / 5M by set dimension",
        description="Trained on the reference (nominal) model; evaluated on the set's grid: mean = average over "
                    "the grid of R_k, worst = min_k R_k (paper Table 2, label `classical`).",
        alpha_metrics=("worst", "average"))
    return 0


if __name__ == "__main__":
    sys.exit(common.main_guard(run))
