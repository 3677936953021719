"""The reproduction campaign: the paper's Tables 1 and 2 cell by cell, resumable across short
GPU windows, with the orderings the paper claims checked on what has finished.

    python experiments/reproduce.py table=1 envs=hopper,walker2d budget=reduced max_minutes=8
    python experiments/reproduce.py table=2 budget=reduced                  # hopper1, 2M steps, grid 10
    python experiments/reproduce.py table=numenvs                           # num_envs 10 vs 100
    python experiments/reproduce.py table=1 budget=cpu out=experiments/results/reproduction_cpu

A campaign is a list of cells, one per (env, method) at one budget; a cell is ONE training
program over all its seeds (an ExpectRL cell sweeps its alphas in the same program) followed by
the deterministic evaluation (``python -m expectjax.run ... eval=true``: nominal episodes, plus
the set's grid for Table 2) and the value-estimation-bias diagnostic (eval.json's
``value_bias``). Two folders:

* ``out=`` (small files, meant to be committed): ``cells/<env>/<method>/`` holds a finished
  cell's cell.json (settings, per-run scores, the diagnostic), eval.json, evals.jsonl (the
  ``eval_every`` evaluations), curve.csv (training curve per chunk), config.json, runs.json
  and summary.json; the cell folder appears at once (written aside, then renamed) when the
  cell finishes. ``<table>.md`` / ``<table>.json`` and ``figures/`` (per env: return vs alpha,
  training curves, the critic's estimate against the return that followed, the same per run
  beside the training batch's estimate, and an AutoExpectRL cell's arm probabilities) are
  rewritten at the end of each invocation from every finished cell of the table in ``out=``,
  the invocation's and those of earlier ones (e.g. one invocation per method: ``methods=expectrl``,
  then ``methods=td3``, ... give one table, one set of orderings and figures).
* ``work=`` (default ``runs/reproduction/<out's name>``, ignored by git): the training folders
  with their checkpoints and parameters.

A rerun skips finished cells (their cell.json holds the same settings; other settings in the
same ``out=`` are refused: a cell's own, and those every cell of one table shares with the other
finished cells of that table, see ``SHARED``), continues an interrupted one from its last checkpoint
(``expectjax.run resume=``, bit-exact), and trains the rest. ``max_minutes=`` stops cleanly: no
new cell starts after the limit, and a training in flight gets SIGTERM, finishes its chunk,
checkpoints and exits; so does a SIGTERM sent to this script (``timeout``, a scheduler). A
trainer whose campaign died stops the same way at its next chunk boundary. Exit status 0 when every cell is
done, 75 when stopped early (run the same command again), 2 for bad input, 1 when a cell failed.

Keys: table= (1 | 2 | numenvs), budget= (reduced | full | cpu), envs=, methods=, alphas=,
seeds=, steps=, num_envs= (default 100: see DEFAULT_NUM_ENVS), num_envs_list= (table=numenvs),
episodes=, grid=, eval_every=, out=, work=, max_minutes=, max_cells= (at most this many cells
trained or resumed in this invocation), reeval= (evaluate finished cells again from their
training folders, e.g. after an evaluator change), progress=, dry_run= (print the cells and
their commands) and run.KEY=VALUE trainer overrides (part of the cells' settings).

This script is the command line, the budgets and the runner; the cells and their settings
checks are ``campaign_cells.py``, the report (its statistics through ``common.py``) is
``campaign_report.py`` and its figures ``campaign_figures.py``, all beside it (their names are
importable from here too).
"""

from __future__ import annotations

import dataclasses
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import List, Optional

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments import common  # noqa: E402
from experiments import paper_numbers as paper  # noqa: E402
from experiments.campaign_cells import (  # noqa: E402,F401  (also reproduce.Cell, ...: the names this script always had)
    METHODS,
    PER_ENV,
    SHARED,
    Cell,
    DerivedCell,
    cell_from_settings,
    cell_order,
    check_settings,
    finished_cells,
    read_json,
    report_cells,
)
from experiments.campaign_figures import make_figures  # noqa: E402,F401
from experiments.campaign_report import (  # noqa: E402,F401
    bias_section,
    bias_values,
    cell_stats,
    derived_single,
    load_cell,
    numenvs_section,
    orderings,
    paper_verdict,
    report_name,
    reporting_rules,
    rules_section,
    values,
    verdict,
    write_report,
)

STOPPED_EXIT = 75  # as expectjax.run's: stopped on request, resumable
TABLES = ("1", "2", "numenvs")
BUDGETS = ("reduced", "full", "cpu")
#: num_envs of the campaign until the GPU comparison (table=numenvs) says otherwise. The CPU
#: evidence (docs/results.md, the `num_envs` 1 / 10 / 100 row; hopper, ExpectRL 0.3, [64, 64], 3 seeds):
#: 100 slots trail one slot early (253 vs 446 at 60k steps) but lie within the seeds' spread of
#: both 1 and 10 slots from 125k steps on (1108 vs 1379 and 920 at 200k), while on the H100 100
#: slots run ~14x faster per run than one (1,409 vs 98 env steps/s). At 1M+ steps the early lag
#: is a small part of the budget; the GPU comparison at 1M steps decides.
DEFAULT_NUM_ENVS = 100


@dataclasses.dataclass
class Args:
    table: str = "1"
    budget: str = "reduced"
    envs: Optional[List[str]] = None  # default: the budget's
    methods: Optional[List[str]] = None  # default: the table's (subset of td3, td3_single, expectrl, auto)
    alphas: Optional[List[float]] = None  # ExpectRL's sweep (default: the budget's)
    seeds: Optional[int] = None
    steps: Optional[int] = None
    num_envs: Optional[int] = None  # default DEFAULT_NUM_ENVS
    num_envs_list: List[int] = dataclasses.field(default_factory=lambda: [10, 100])  # table=numenvs
    episodes: Optional[int] = None  # deterministic evaluation episodes (per grid point)
    grid: int = 10
    eval_every: Optional[int] = None  # default: steps / 5
    out: str = "experiments/results/reproduction"
    work: Optional[str] = None
    max_minutes: Optional[float] = None
    max_cells: Optional[int] = None
    reeval: bool = False
    progress: bool = True
    dry_run: bool = False


# ------------------------------------------------------------------------------ budgets
@dataclasses.dataclass(frozen=True)
class Budget:
    label: str  # "reduced", "full protocol", "provisional (CPU)"
    envs: tuple
    methods: tuple
    alphas: tuple
    seeds: int
    steps: Optional[int]  # None: the protocol's by env
    episodes: int = 30
    run_args: tuple = ()  # trainer overrides of the budget
    eval_every: Optional[int] = None  # None: steps / 5


def budget_of(table: str, budget: str) -> Budget:
    t1 = ("td3", "td3_single", "expectrl", "auto")
    t2 = ("td3", "expectrl", "auto")
    if table == "numenvs":
        if budget == "cpu":
            raise common.ArgError("table=numenvs is a GPU comparison (1M steps); accepted budgets: reduced, full")
        return Budget("num_envs comparison", ("hopper",), ("expectrl",), (0.3,), 3, 1_000_000)
    if budget == "cpu":
        if table != "1":
            raise common.ArgError("budget=cpu is Table 1 on hopper only; use table=1")
        return Budget("provisional (CPU)", ("hopper",), ("td3", "td3_single", "expectrl"), (0.3,), 3, 300_000,
                      run_args=("hidden=64,64",), eval_every=100_000)
    if budget == "reduced":
        if table == "1":  # TD3 one critic's row from the ExpectRL program's alpha 0.5 (derived_single)
            return Budget("reduced", ("hopper", "walker2d"), ("td3", "expectrl", "auto"), (0.2, 0.3, 0.4, 0.5), 5,
                          1_000_000)
        return Budget("reduced", ("hopper1",), t2, (0.2, 0.3, 0.4), 5, 2_000_000)
    if table == "1":  # full: the paper's protocol
        return Budget("full protocol", tuple(paper.TABLE1), t1, (0.2, 0.3, 0.4), paper.PAPER_SEEDS, paper.NOMINAL_STEPS)
    return Budget("full protocol", tuple(paper.TABLE2), t2, (0.2, 0.3, 0.4, 0.5), paper.PAPER_SEEDS, None)


# -------------------------------------------------------------------------------- cells
def make_cells(args: Args, extra: list[str]) -> tuple[Budget, list[Cell]]:
    if args.table not in TABLES:
        raise common.ArgError(f"table={args.table!r} is not known; accepted: {', '.join(TABLES)}")
    if args.budget not in BUDGETS:
        raise common.ArgError(f"budget={args.budget!r} is not known; accepted: {', '.join(BUDGETS)}")
    b = budget_of(args.table, args.budget)
    envs = list(args.envs) if args.envs is not None else list(b.envs)
    allowed = (list(paper.TABLE2) if args.table == "2" else list(paper.TABLE1)) + [common.TOY_ENV]
    common.check_envs(envs, allowed)
    methods = list(args.methods) if args.methods is not None else list(b.methods)
    ok = ("td3", "expectrl", "auto") if args.table == "2" else tuple(METHODS)
    bad = [m for m in methods if m not in ok]
    if bad or not methods:
        raise common.ArgError(f"methods= {bad or methods} not accepted for table={args.table}; accepted: {', '.join(ok)}")
    alphas = tuple(float(a) for a in (args.alphas if args.alphas is not None else b.alphas))
    if not alphas or any(not 0.0 < a < 1.0 for a in alphas):
        raise common.ArgError(f"alphas must list values in (0, 1); got {list(alphas)}")
    seeds = args.seeds if args.seeds is not None else b.seeds
    episodes = args.episodes if args.episodes is not None else b.episodes
    num_envs = args.num_envs if args.num_envs is not None else DEFAULT_NUM_ENVS
    for k, v in (("num_envs", num_envs), ("max_cells", args.max_cells), ("eval_every", args.eval_every)):
        if v is not None and v < (0 if k == "eval_every" else 1):
            raise common.ArgError(f"{k} must be >= {0 if k == 'eval_every' else 1}; got {v}")
    if args.max_minutes is not None and args.max_minutes < 0:
        raise common.ArgError(f"max_minutes must be >= 0; got {args.max_minutes}")
    if args.table == "numenvs" and (not args.num_envs_list or any(n < 1 for n in args.num_envs_list)):
        raise common.ArgError(f"num_envs_list must list positive slot counts; got {args.num_envs_list}")
    own = {"num_envs": "num_envs=", "eval": "the campaign (eval=true)", "eval_every": "eval_every=",
           "eval_grid": "grid=", "eval_episodes": "episodes=", "resume": "the campaign", "overwrite": "the campaign",
           "progress": "progress=", "tensorboard": "the campaign"}
    for a in extra:
        k = a.split("=", 1)[0]
        if k in own:
            raise common.ArgError(f"run.{k} is set by {own[k]}; leave it out of the run.KEY=VALUE overrides")
    run_args = tuple(b.run_args) + tuple(extra)
    cells = []
    for env in envs:
        steps = args.steps if args.steps is not None else (
            b.steps if b.steps is not None else common.robust_steps(env, None))
        eval_every = args.eval_every if args.eval_every is not None else (b.eval_every or steps // 5)
        nominal_only = args.table != "2"
        slots = list(args.num_envs_list) if args.table == "numenvs" else [num_envs]
        for m in methods:
            for n in slots:
                cells.append(Cell(table=args.table, env=env, method=m, algo=METHODS[m][1],
                                  alphas=alphas if m == "expectrl" else (), seeds=seeds, steps=steps, num_envs=n,
                                  episodes=episodes, grid=args.grid, nominal_only=nominal_only, eval_every=eval_every,
                                  run_args=run_args, suffix=f"_ne{n}" if args.table == "numenvs" else ""))
    return b, cells


# ------------------------------------------------------------------------- the runner
class Stop:
    """SIGTERM / SIGINT to this script: stop cleanly (forwarded to the trainer in flight)."""

    requested = False
    child: Optional[subprocess.Popen] = None

    @classmethod
    def handler(cls, signum, frame) -> None:  # noqa: ARG003
        cls.requested = True
        if cls.child is not None and cls.child.poll() is None:
            cls.child.send_signal(signal.SIGTERM)


_PARENT_ENV: dict = {}  # variables this script set for itself only (see __main__), restored for the children


def _env() -> dict:
    root = str(common.REPO_ROOT)
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([root] + ([os.environ["PYTHONPATH"]] if os.environ.get("PYTHONPATH") else []))}
    env["EXPECTJAX_STOP_WITH_PARENT"] = str(os.getpid())  # the trainer stops at a chunk boundary if this dies
    for k, v in _PARENT_ENV.items():
        if v is None:
            env.pop(k, None)
        else:
            env[k] = v
    return env


def run_child(cmd: list[str], deadline: Optional[float]) -> int:
    """Runs a trainer / evaluator subprocess (stdout discarded: its JSON summary is in its
    folder; stderr passed through), sending it SIGTERM once when ``deadline`` passes. A child
    that SIGTERM ended before it could checkpoint (still importing) is reported as stopped
    (STOPPED_EXIT), not failed."""
    proc = subprocess.Popen(cmd, cwd=common.REPO_ROOT, env=_env(), stdout=subprocess.DEVNULL)
    Stop.child = proc
    signalled = False
    try:
        while True:
            try:
                rc = proc.wait(timeout=1.0)
                return STOPPED_EXIT if signalled and rc == -signal.SIGTERM else rc
            except subprocess.TimeoutExpired:
                pass
            if not signalled and (Stop.requested or (deadline is not None and time.time() > deadline)):
                proc.send_signal(signal.SIGTERM)
                signalled = True
    finally:
        Stop.child = None


def _has_bias(ev: Optional[dict]) -> bool:
    return bool(ev) and all(r.get("value_bias") for r in ev.get("runs", []))


def train_cell(cell: Cell, wdir: Path, deadline: Optional[float], progress: bool) -> str:
    """Trains (or resumes) the cell's program in ``wdir``: "trained", "stopped" or "failed"."""
    marker = wdir.with_name(wdir.name + ".cell.json")  # beside the run folder (expectjax.run owns its inside)
    rf = common.RunFolder(wdir)
    same = read_json(marker) == cell.settings()
    if same and rf.summary.is_file():
        return "trained"
    ckpts = rf.checkpoints
    if same and ckpts.is_dir() and any(p.name.isdigit() for p in ckpts.iterdir()):
        common.log(f"{cell.id}: resuming {wdir}")
        cmd = [sys.executable, "-m", "expectjax.run", f"resume={wdir}", f"progress={str(progress).lower()}"]
    else:
        if wdir.exists():
            if not (marker.is_file() or rf.is_run_folder()):
                raise common.ArgError(f"work folder {wdir} exists and is not a campaign cell's: not removing it")
            shutil.rmtree(wdir)
        common.write_json_atomic(marker, cell.settings())
        cmd = [sys.executable, "-m", "expectjax.run", *cell.argv(wdir, progress)]
        common.log(f"{cell.id}: training {' '.join(cmd[3:])}")
    rc = run_child(cmd, deadline)
    if rc != 0 and rf.summary.is_file():  # trained; its own final evaluation did not finish
        return "trained"
    if rc == STOPPED_EXIT:
        common.log(f"{cell.id}: stopped at a chunk boundary and checkpointed; the same command resumes it")
        return "stopped"
    if rc != 0:
        common.log(f"{cell.id}: training failed (exit {rc}); its folder {wdir} is kept")
        return "failed"
    return "trained"


def evaluate_cell(cell: Cell, wdir: Path, deadline: Optional[float], progress: bool, force: bool = False) -> str:
    """eval.json with the diagnostic in ``wdir`` (the trainer's eval=true wrote it unless it was
    stopped during evaluation, or ``force``): "evaluated", "stopped" or "failed"."""
    if not force and _has_bias(read_json(common.RunFolder(wdir).eval_json)):
        return "evaluated"
    if Stop.requested or (deadline is not None and time.time() > deadline):
        return "stopped"
    cmd = [sys.executable, "-m", "expectjax.evaluate", f"run={wdir}", f"episodes={cell.episodes}", f"grid={cell.grid}",
           f"nominal_only={str(cell.nominal_only).lower()}", f"progress={str(progress).lower()}"]
    common.log(f"{cell.id}: evaluating {wdir}")
    rc = run_child(cmd, deadline)
    if rc != 0:
        return "stopped" if Stop.requested or (deadline is not None and time.time() > deadline) else "failed"
    return "evaluated" if _has_bias(read_json(common.RunFolder(wdir).eval_json)) else "failed"


def curve_csv(metrics: list[dict]) -> str:
    cols = ["step", "run", "seed", "alpha", "episodes", "return", "q", "critic_loss", "actor_loss", "time", "arm_probs"]
    lines = [",".join(cols)]
    for r in metrics:
        vals = []
        for c in cols:
            v = r.get(c)
            if c == "arm_probs":
                v = " ".join(f"{x:.4g}" for x in v) if isinstance(v, list) and len(v) > 1 else ""
            elif v is None:
                v = ""
            elif isinstance(v, float):
                v = f"{v:.6g}"
            vals.append(str(v))
        lines.append(",".join(vals))
    return "\n".join(lines) + "\n"


def collect_cell(cell: Cell, wdir: Path, rdir: Path, wall: dict) -> None:
    """The cell's small files into ``rdir``, atomically (written aside, then renamed)."""
    rf = common.RunFolder(wdir)
    ev = read_json(rf.eval_json)
    summary = read_json(rf.summary) or {}
    tmp = rdir.with_name(rdir.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    for src in (rf.config, rf.runs, rf.evals):
        if src.is_file():
            shutil.copyfile(src, tmp / src.name)
    common.write_json_atomic(tmp / "summary.json", {k: v for k, v in summary.items() if k != "compile_cache"})
    common.write_json_atomic(tmp / "eval.json", ev)
    common.write_text_atomic(tmp / "curve.csv", curve_csv(common.read_metrics(wdir)))
    runs = [{"index": r["index"], "seed": r["seed"], "alpha": r["alpha"], "nominal": r["nominal"]["mean"],
             "worst": r["worst"], "average": r["average"], "value_bias": r.get("value_bias")} for r in ev["runs"]]
    common.write_json_atomic(tmp / "cell.json", {
        "settings": cell.settings(), "status": "done", "finished": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        "device": ev["eval"].get("device"), "train_wall_s": summary.get("wall_s"),
        "env_steps_per_s_total": summary.get("env_steps_per_s_total"), "campaign_wall_s": wall, "runs": runs})
    if rdir.exists():
        shutil.rmtree(rdir)
    os.replace(tmp, rdir)


class Lock:
    """One campaign per work folder: a second one (e.g. a second background start) is refused."""

    def __init__(self, work: Path):
        self.path = work / ".campaign.lock"

    def __enter__(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.is_file():
            try:
                pid = int(self.path.read_text().strip() or 0)
                os.kill(pid, 0)
                if pid != os.getpid():
                    raise common.ArgError(f"another campaign (pid {pid}) is running on {self.path.parent}; "
                                          "wait for it or stop it (kill -TERM, it checkpoints)")
            except (ValueError, ProcessLookupError, PermissionError):
                pass  # stale lock of a dead campaign
        self.path.write_text(str(os.getpid()))
        return self

    def __exit__(self, *exc):
        try:
            if self.path.read_text().strip() == str(os.getpid()):
                self.path.unlink()
        except OSError:
            pass


def run_campaign(args: Args, extra: list[str]) -> int:
    budget, cells = make_cells(args, extra)
    out = Path(args.out)
    work = Path(args.work) if args.work else common.REPO_ROOT / "runs" / "reproduction" / out.resolve().name
    if args.dry_run:
        for c in cells:
            print(f"{c.id}: {sys.executable} -m expectjax.run {' '.join(c.argv(work / c.id, args.progress))}")
        return 0
    check_settings(out, args.table, cells)  # refuse to mix settings in one out= before anything runs
    t0 = time.time()
    deadline = None if args.max_minutes is None else t0 + 60.0 * args.max_minutes
    status: dict[str, str] = {}
    started = 0
    previous = {s: signal.signal(s, Stop.handler) for s in (signal.SIGTERM, signal.SIGINT)}
    Stop.requested = False
    try:
        with Lock(work):
            for c in cells:
                rdir, wdir = out / "cells" / c.id, work / c.id
                done = (rdir / "cell.json").is_file()
                if done and not (args.reeval and common.RunFolder(wdir).summary.is_file()):
                    status[c.id] = "done"
                    common.log(f"{c.id}: done (skipped)")
                    continue
                if Stop.requested or (deadline is not None and time.time() > deadline):
                    status[c.id] = "not started (time limit)" if not Stop.requested else "not started (stopped)"
                    continue
                if args.max_cells is not None and started >= args.max_cells and not done:
                    status[c.id] = "not started (max_cells)"
                    continue
                tc = time.time()
                if not done:
                    started += 1
                    st = train_cell(c, wdir, deadline, args.progress)
                    if st != "trained":
                        status[c.id] = st
                        continue
                te = time.time()
                st = evaluate_cell(c, wdir, deadline, args.progress, force=args.reeval and done)
                if st != "evaluated":
                    status[c.id] = st
                    continue
                collect_cell(c, wdir, rdir, {"train_s": round(te - tc, 1), "eval_s": round(time.time() - te, 1)})
                status[c.id] = "done"
                common.log(f"{c.id}: done in {time.time() - tc:.0f} s -> {rdir}")
    finally:
        for s, h in previous.items():
            signal.signal(s, h)
    report = write_report(args, budget, report_cells(out, args.table, cells), status,
                          default_num_envs=DEFAULT_NUM_ENVS)
    print(report)
    n_done = sum(v == "done" for v in status.values())
    common.log(f"{n_done}/{len(cells)} cells done in {time.time() - t0:.0f} s; wrote {out / (report_name(args) + '.md')}")
    if any(v == "failed" for v in status.values()):
        return 1
    return 0 if n_done == len(cells) else STOPPED_EXIT


def parse(argv) -> tuple[Args, list[str]]:
    args, extra = common.parse_args(argv, Args)
    args.table = str(args.table)
    return args, extra


def run(argv) -> int:
    args, extra = parse(argv)
    return run_campaign(args, extra)


if __name__ == "__main__":
    # this process only plans, copies and plots: it must not take the accelerator's memory (JAX
    # preallocates most of a GPU) from the trainers it starts, which get the caller's setting back
    _PARENT_ENV["JAX_PLATFORMS"] = os.environ.get("JAX_PLATFORMS")
    os.environ["JAX_PLATFORMS"] = "cpu"
    sys.exit(common.main_guard(run))
