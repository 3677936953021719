"""Table 1's form for the SAC family: nominal performance of SAC (twin critics), SAC with one
critic and ExpectSAC (one critic, expectile loss; best alpha of {0.2, 0.3, 0.4, 0.5}).

    python experiments/table_sac.py                           # full budget: 3M steps, 10 seeds
    python experiments/table_sac.py budget=reduced            # 500k steps, 3 seeds
    python experiments/table_sac.py envs=pointmass budget=reduced steps=4000 seeds=2 episodes=3 \
        run.preset=smoke run.learning_starts=1000             # a toy version in minutes

Every run uses ``preset=sac`` (SB3's SAC defaults, the zoo's 10k MuJoCo warm-up) unless ``run.preset=`` names
another. The paper has no SAC numbers: the table has no paper row.

Keys: envs= (subset of ant, halfcheetah, hopper, walker2d, humanoidstandup; pointmass for the
toy), budget= (full | reduced), steps= and seeds= (override the budget's), alphas=, algos=
(subset of sac, sac_single, expectsac), episodes= (30), episode_length=, seed=,
engine= (mjx | mujoco | both: evaluation physics, docs/evaluation.md), out=,
progress=, dry_run=, grid= (accepted for a uniform interface, unused: nominal evaluation only)
and run.KEY=VALUE trainer overrides. Writes OUT/table_sac.md, OUT/table_sac.json,
OUT/figures/*.png.
"""

from __future__ import annotations

import dataclasses
import sys
from pathlib import Path
from typing import List, Optional

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments import common  # noqa: E402
from experiments import paper_numbers as paper  # noqa: E402

ALL_ENVS = list(paper.TABLE1)
METHODS = {
    "sac": common.Method("sac", "SAC twin critic", "sac"),
    "sac_single": common.Method("sac_single", "SAC 1 critic", "sac_single"),
    "expectsac": common.Method("expectsac", "ExpectSAC best expectile", "expectsac", sweep=True),
}
BUDGETS = {"full": (paper.NOMINAL_STEPS, paper.PAPER_SEEDS), "reduced": (500_000, 3)}


@dataclasses.dataclass
class Args(common.TableArgs):
    envs: List[str] = dataclasses.field(default_factory=lambda: list(ALL_ENVS))
    seeds: Optional[int] = None  # default: the budget's
    algos: List[str] = dataclasses.field(default_factory=lambda: list(METHODS))
    out: str = "experiments/results/table_sac"
    budget: str = "full"  # full: 3M steps, 10 seeds (Table 1's protocol); reduced: 500k steps, 3 seeds


def run(argv) -> int:
    args, extra, methods = common.table_setup(argv, Args, ALL_ENVS, METHODS)
    if args.budget not in BUDGETS:
        raise common.ArgError(f"budget={args.budget!r} is not known; accepted: {', '.join(BUDGETS)}")
    steps, seeds = BUDGETS[args.budget]
    if args.seeds is None:
        args.seeds = seeds
    if args.steps is None and args.budget != "full":  # set: the table says the budget is reduced
        args.steps = steps
    steps = steps if args.steps is None else args.steps
    if not any(e.startswith("preset=") for e in extra):
        extra = ["preset=sac", *extra]
    columns = [(m.label, m.key, "nominal") for m in METHODS.values()]
    common.run_table(
        name="table_sac", title="SAC family, nominal performance (SAC, SAC one critic, ExpectSAC)",
        args=args, extra=extra, methods=methods, columns=columns, paper_table={}, paper_methods={},
        metrics=("nominal",), nominal_only=True, steps_of=lambda env: steps, protocol_steps="3M",
        description=f"Nominal training and evaluation, Table 1's protocol with SAC: the mean return of "
                    f"{args.episodes} deterministic episodes (tanh of the actor's mean) per seed. ExpectSAC with "
                    "alpha = 0.5 minimises SAC-one-critic's loss (SB3's 0.5 * mse). The paper has no SAC numbers.",
        alpha_metrics=("nominal",))
    return 0


if __name__ == "__main__":
    sys.exit(common.main_guard(run))
