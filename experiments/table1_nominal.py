"""Table 1 of the paper: nominal performance (no uncertainty set) of TD3 (twin critics), TD3 with
one critic, ExpectRL (best expectile of {0.2, 0.3, 0.4, 0.5}) and AutoExpectRL.

    python experiments/table1_nominal.py                      # the full protocol (3M steps, 10 seeds)
    python experiments/table1_nominal.py envs=hopper seeds=2 steps=20000 episodes=5 \
        run.preset=smoke run.learning_starts=2000             # a reduced version in minutes

Keys: envs= (subset of ant, halfcheetah, hopper, walker2d, humanoidstandup; pointmass for the
toy), steps= (default 3M), seeds=, alphas=, algos= (subset of td3, td3_single, expectrl, auto),
episodes= (30), episode_length=, seed=, engine= (mjx | mujoco | both:
evaluation physics, docs/evaluation.md), out=, progress=, dry_run=, grid= (accepted for a
uniform interface, unused: nominal evaluation only) and run.KEY=VALUE trainer overrides.
Writes OUT/table1.md, OUT/table1.json, OUT/figures/*.png.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import List

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments import common  # noqa: E402
from experiments import paper_numbers as paper  # noqa: E402

ALL_ENVS = list(paper.TABLE1)
METHODS = {
    "td3": common.Method("td3", "TD3 twin critic", "td3"),
    "td3_single": common.Method("td3_single", "TD3 1 critic", "td3_single"),
    "expectrl": common.Method("expectrl", "ExpectRL best expectile", "expectrl", sweep=True),
    "auto": common.Method("auto", "AutoExpectRL", "auto"),
}


@dataclasses.dataclass
class Args(common.TableArgs):
    envs: List[str] = dataclasses.field(default_factory=lambda: list(ALL_ENVS))
    algos: List[str] = dataclasses.field(default_factory=lambda: list(METHODS))
    out: str = "experiments/results/table1"


def run(argv) -> int:
    args, extra, methods = common.table_setup(argv, Args, ALL_ENVS, METHODS)
    columns = [(m.label, m.key, "nominal") for m in METHODS.values()]
    common.run_table(
        name="table1", title="Table 1: nominal performance (TD3, TD3 one critic, ExpectRL, AutoExpectRL)",
        args=args, extra=extra, methods=methods, columns=columns, paper_table=paper.TABLE1, paper_methods={},
        metrics=("nominal",), nominal_only=True,
        steps_of=lambda env: args.steps if args.steps is not None else paper.NOMINAL_STEPS, protocol_steps="3M",
        description=f"Nominal training and evaluation: the mean return of {args.episodes} deterministic episodes "
                    "per seed (paper Table 1, label `nominal`). ExpectRL with alpha = 0.5 is TD3 with one critic.",
        alpha_metrics=("nominal",))
    return 0


if __name__ == "__main__":
    sys.exit(common.main_guard(run))
