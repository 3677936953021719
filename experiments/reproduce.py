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
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any, List, Optional

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments import common  # noqa: E402
from experiments import paper_numbers as paper  # noqa: E402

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

METHODS = {  # key -> (label, algo)
    "td3": ("TD3 twin critic", "td3"),
    "td3_single": ("TD3 1 critic", "td3_single"),
    "expectrl": ("ExpectRL", "expectrl"),
    "auto": ("AutoExpectRL", "auto"),
}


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
@dataclasses.dataclass(frozen=True)
class Cell:
    table: str
    env: str
    method: str
    algo: str
    alphas: tuple  # () unless expectrl
    seeds: int
    steps: int
    num_envs: int
    episodes: int
    grid: int
    nominal_only: bool
    eval_every: int
    run_args: tuple
    suffix: str = ""  # table=numenvs: "_ne<N>"

    @property
    def id(self) -> str:
        return f"{self.env}/{self.method}{self.suffix}"

    @property
    def label(self) -> str:
        lab = METHODS[self.method][0]
        if self.suffix:
            lab += f" num_envs={self.num_envs}"
        return lab

    def settings(self) -> dict:
        d = dataclasses.asdict(self)
        d["alphas"] = list(self.alphas)
        d["run_args"] = list(self.run_args)
        return d

    def argv(self, folder: Path, progress: bool) -> list[str]:
        a = [f"env={self.env}", f"algo={self.algo}", f"seeds={self.seeds}", f"steps={self.steps}",
             f"num_envs={self.num_envs}", "eval=true", f"eval_episodes={self.episodes}", f"eval_grid={self.grid}",
             f"eval_every={self.eval_every}", "tensorboard=false", f"progress={str(progress).lower()}"]
        if self.alphas:
            a.append("alpha=" + ",".join(f"{x:g}" for x in self.alphas))
        return a + list(self.run_args) + [f"out={folder}", "overwrite=true"]


@dataclasses.dataclass(frozen=True)
class DerivedCell(Cell):
    """Table 1's TD3-one-critic row read from an ExpectRL cell's alpha = 0.5 runs: at alpha 1/2
    the expectile loss is half the squared error, and Adam's step is invariant to a constant
    factor of the loss (up to its epsilon), so those runs train TD3 with one critic in the same
    program as the sweep. Not trained on its own; shown only when the campaign has no
    td3_single cell of that env."""

    source: str = ""  # the ExpectRL cell's id

    @property
    def label(self) -> str:
        return "TD3 1 critic (ExpectRL α = 0.5)"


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


#: settings every cell of one table in one ``out=`` shares (one report, one budget line); steps
#: and eval_every per env (PER_ENV); num_envs except in table=numenvs, whose cells differ by it
SHARED = ("seeds", "num_envs", "episodes", "grid", "nominal_only", "run_args")
PER_ENV = ("steps", "eval_every")


def cell_from_settings(settings: dict) -> Optional[Cell]:
    """The Cell a finished cell.json's "settings" describe; None for one this version cannot
    rebuild (a field missing, an unknown method)."""
    names = {f.name for f in dataclasses.fields(Cell)}
    if settings.get("method") not in METHODS:
        return None
    try:
        return Cell(**{**{k: v for k, v in settings.items() if k in names},
                       "alphas": tuple(settings["alphas"]), "run_args": tuple(settings["run_args"])})
    except (KeyError, TypeError):
        return None


def finished_cells(out: Path, table: str) -> list[Cell]:
    """The finished cells of ``table`` in ``out`` (``cells/<env>/<method>/cell.json``), rebuilt
    from their settings; a folder whose settings name another cell (a copy, a ``.tmp`` one
    being written) is left out."""
    found = []
    for p in sorted((out / "cells").glob("*/*/cell.json")):
        c = cell_from_settings((_read_json(p) or {}).get("settings") or {})
        if c is not None and c.table == table and c.id == f"{p.parent.parent.name}/{p.parent.name}":
            found.append(c)
    return found


def cell_order(table: str):
    """Sort key of a report's cells: env (the paper's table order, the toy last), then METHODS
    order, then num_envs: the same whichever invocation writes the report."""
    envs = list(paper.TABLE2 if table == "2" else paper.TABLE1) + [common.TOY_ENV]
    methods = list(METHODS)
    return lambda c: (envs.index(c.env) if c.env in envs else len(envs), c.env, methods.index(c.method), c.num_envs)


def report_cells(out: Path, table: str, cells: list[Cell]) -> list[Cell]:
    """The invocation's cells and every other finished cell of ``table`` in ``out``, in
    ``cell_order``."""
    ids = {c.id for c in cells}
    return sorted(list(cells) + [c for c in finished_cells(out, table) if c.id not in ids], key=cell_order(table))


def check_settings(out: Path, table: str, cells: list[Cell]) -> None:
    """Refuses (ArgError) an invocation whose cells' settings differ from those finished in
    ``out``: the same cell's, or what a table's cells share (SHARED, PER_ENV) with the other
    finished cells of the table."""
    for c in cells:
        got = _read_json(out / "cells" / c.id / "cell.json")
        if got is not None and got["settings"] != c.settings():
            diff = sorted(k for k in c.settings() if got["settings"].get(k) != c.settings()[k])
            raise common.ArgError(f"{out / 'cells' / c.id} holds a finished cell with other settings ({', '.join(diff)}); "
                                  "use another out= (and work=) for another budget")
    ids = {c.id for c in cells}
    shared = tuple(k for k in SHARED if not (table == "numenvs" and k == "num_envs"))
    by_env = {c.env: c for c in cells}
    for f in finished_cells(out, table):
        if f.id in ids:
            continue
        mine = by_env.get(f.env)
        diff = [k for k in shared if getattr(f, k) != getattr(cells[0], k)]
        diff += [k for k in PER_ENV if mine is not None and getattr(f, k) != getattr(mine, k)]
        if diff:
            raise common.ArgError(f"{out / 'cells' / f.id} holds a finished cell of table={table} with other settings "
                                  f"({', '.join(diff)}); the table of one out= holds one campaign: use another out= "
                                  "(and work=) for other settings")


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


def _read_json(p: Path):
    return json.loads(p.read_text()) if p.is_file() else None


def _has_bias(ev: Optional[dict]) -> bool:
    return bool(ev) and all(r.get("value_bias") for r in ev.get("runs", []))


def train_cell(cell: Cell, wdir: Path, deadline: Optional[float], progress: bool) -> str:
    """Trains (or resumes) the cell's program in ``wdir``: "trained", "stopped" or "failed"."""
    marker = wdir.with_name(wdir.name + ".cell.json")  # beside the run folder (expectjax.run owns its inside)
    rf = common.RunFolder(wdir)
    same = _read_json(marker) == cell.settings()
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
    if not force and _has_bias(_read_json(common.RunFolder(wdir).eval_json)):
        return "evaluated"
    if Stop.requested or (deadline is not None and time.time() > deadline):
        return "stopped"
    cmd = [sys.executable, "-m", "expectjax.evaluate", f"run={wdir}", f"episodes={cell.episodes}", f"grid={cell.grid}",
           f"nominal_only={str(cell.nominal_only).lower()}", f"progress={str(progress).lower()}"]
    common.log(f"{cell.id}: evaluating {wdir}")
    rc = run_child(cmd, deadline)
    if rc != 0:
        return "stopped" if Stop.requested or (deadline is not None and time.time() > deadline) else "failed"
    return "evaluated" if _has_bias(_read_json(common.RunFolder(wdir).eval_json)) else "failed"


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
    ev = _read_json(rf.eval_json)
    summary = _read_json(rf.summary) or {}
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
    report = write_report(args, budget, report_cells(out, args.table, cells), status)
    print(report)
    n_done = sum(v == "done" for v in status.values())
    common.log(f"{n_done}/{len(cells)} cells done in {time.time() - t0:.0f} s; wrote {out / (report_name(args) + '.md')}")
    if any(v == "failed" for v in status.values()):
        return 1
    return 0 if n_done == len(cells) else STOPPED_EXIT


# ---------------------------------------------------------------------------- the report
def report_name(args: Args) -> str:
    return f"table{args.table}_{args.budget}" if args.table != "numenvs" else f"numenvs_{args.budget}"


def load_cell(out: Path, c: Cell) -> Optional[dict]:
    d = _read_json(out / "cells" / c.id / "cell.json")
    if d is None:
        return None
    d["eval"] = _read_json(out / "cells" / c.id / "eval.json")
    d["evals"] = [json.loads(x) for x in (out / "cells" / c.id / "evals.jsonl").read_text().splitlines() if x.strip()] \
        if (out / "cells" / c.id / "evals.jsonl").is_file() else []
    return d


def values(cell: dict, metric: str, alpha: Optional[float] = None) -> np.ndarray:
    vals = []
    for r in cell["runs"]:
        if alpha is not None and (r["alpha"] is None or abs(r["alpha"] - alpha) > 1e-9):
            continue
        v = r[metric]
        vals.append(np.nan if v is None else v)
    return np.asarray(vals, np.float64)


def bias_values(cell: dict, key: str, alpha: Optional[float] = None) -> np.ndarray:
    vals = []
    for r in cell["runs"]:
        if alpha is not None and (r["alpha"] is None or abs(r["alpha"] - alpha) > 1e-9):
            continue
        vb = r.get("value_bias") or {}
        v = vb.get(key)
        vals.append(np.nan if v is None else v)
    return np.asarray(vals, np.float64)


def cell_stats(cell: dict, metric: str) -> dict:
    """{"all": stat over runs} plus, for a sweep, {alpha: stat} and "best": (alpha, stat)."""
    alphas = sorted({r["alpha"] for r in cell["runs"] if r["alpha"] is not None})
    if not alphas:
        return {"all": common.stat(values(cell, metric))}
    per = {a: common.stat(values(cell, metric, a)) for a in alphas}
    finite = {a: s for a, s in per.items() if np.isfinite(s["mean"])}
    best = max(finite, key=lambda a: finite[a]["mean"]) if finite else None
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


def write_report(args: Args, budget: Budget, cells: list[Cell], status: dict) -> str:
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
           + f"; ExpectRL alphas {_alphas_text(cells, args.alphas or budget.alphas)}"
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
        md += numenvs_section(cells, loaded)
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
        for a in sorted({r["alpha"] for r in d["runs"] if r["alpha"] is not None}) or [None]:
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
        alphas = sorted({r["alpha"] for r in d["runs"] if r["alpha"] is not None}) or [None]
        for a in alphas:
            vals = {k: common.stat(bias_values(d, k, a)) for k in ("q", "g", "bias", "bias_min", "rel_bias", "q0", "g0")}
            label = c.label + (f" α={a:g}" if a is not None else "")
            critic = {"td3": "Q1", "auto": "reported head"}.get(c.algo, "the one")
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


def numenvs_section(cells: list[Cell], loaded: dict) -> list[str]:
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
            f"default is num_envs={DEFAULT_NUM_ENVS} until this comparison is run (see DEFAULT_NUM_ENVS in "
            "experiments/reproduce.py).", "",
            common.md_table(["cell", "num_envs", "nominal return (x 10^3)", "train s", "env steps/s total"], rows), ""]


def make_figures(args: Args, env: str, env_cells: dict, loaded: dict, stats: dict, pcells: dict, fig_dir: Path) -> list:
    from expectjax import plots

    figs = []
    unit = paper.scale(env)
    metric = "nominal" if args.table != "2" else "worst"
    ex = stats.get("expectrl", {}).get(metric, {})
    if args.table != "numenvs" and ex.get("per_alpha"):
        per = ex["per_alpha"]
        alphas = sorted(per)
        bands = {}
        for key, lab in (("td3", "TD3 twin critic"), ("td3_single", "TD3 1 critic (α = 0.5)"), ("auto", "AutoExpectRL")):
            s = stats.get(key, {}).get(metric)
            if s is not None:
                bands[lab] = (s["all"]["mean"] / unit, s["all"]["se"] / unit)
        ppoints = {}
        if args.table == "1":
            for key, lab in (("td3", "paper TD3"), ("td3_single", "paper TD3 1 critic"), ("expectrl", "paper ExpectRL best α"),
                             ("auto", "paper AutoExpectRL")):
                if pcells.get(key):
                    ppoints[lab] = pcells[key]
        else:
            for key, lab in (("td3", "paper TD3"), ("expectrl", "paper ExpectRL best α"), ("auto", "paper AutoExpectRL")):
                w = (pcells.get(key) or {}).get("worst")
                if w:
                    ppoints[lab] = w
        ylabel = {"nominal": "final nominal return", "worst": "worst case over the grid"}[metric]
        ylabel += " (x 10^3)" if unit == 1e3 else (" (x 10^5)" if unit == 1e5 else "")
        p = fig_dir / f"{env}_{metric}_vs_alpha.png"
        plots.campaign_vs_alpha(alphas, [per[a]["mean"] / unit for a in alphas], [per[a]["se"] / unit for a in alphas],
                                bands=bands, paper=ppoints, title=f"{env}: {ylabel.split(' (')[0]} vs α ({args.budget})",
                                ylabel=ylabel, path=p)
        figs.append(p)
    # training curves (curve.csv) and the value estimates over training (evals.jsonl)
    curves, qg = {}, {}
    for cid, c in env_cells.items():
        if loaded[cid] is None or isinstance(c, DerivedCell):  # its runs' curves are the ExpectRL cell's α=0.5
            continue
        rows = _curve_rows(Path(args.out) / "cells" / cid / "curve.csv")
        group = (lambda r, lab=c.label: lab if r.get("alpha") is None else f"{lab} α={r['alpha']:g}")
        curves.update(plots.curves_from_metrics(rows, group=group))
        qg.update(plots.value_estimates_from_evals(loaded[cid]["evals"], loaded[cid]["eval"], c.steps, group=group))
    if curves:
        p = fig_dir / f"{env}_learning_curves.png"
        plots.learning_curves(curves, title=f"{env}: training return ({args.budget})", path=p)
        figs.append(p)
    if qg:
        p = fig_dir / f"{env}_value_bias.png"
        plots.value_estimates(qg, title=f"{env}: critic estimate vs discounted return ({args.budget})", path=p)
        figs.append(p)
    # the same per run, beside the training batch's estimate (curve.csv's q): when a collapse starts
    runs = {}
    for cid, c in env_cells.items():
        if loaded[cid] is None or isinstance(c, DerivedCell):
            continue
        group = (lambda r, lab=c.label: lab if r.get("alpha") is None else f"{lab} α={r['alpha']:g}")
        runs.update(plots.value_bias_by_run(loaded[cid]["evals"], loaded[cid]["eval"], c.steps,
                                            _curve_rows(Path(args.out) / "cells" / cid / "curve.csv"), group=group))
    if runs:
        p = fig_dir / f"{env}_value_bias_along_training.png"
        plots.value_bias_along_training(
            runs, title=f"{env}: per run, the critic's estimate on the evaluation states vs the discounted return "
                        f"that followed, and on the training batches ({args.budget})", path=p)
        figs.append(p)
    # AutoExpectRL: its bandit's arm probabilities over training, one panel per seed
    for cid, c in env_cells.items():
        cfg = _read_json(Path(args.out) / "cells" / cid / "config.json")
        rows = [r for r in _curve_rows(Path(args.out) / "cells" / cid / "curve.csv") if r["arm_probs"]]
        if c.method != "auto" or loaded[cid] is None or cfg is None or not rows:
            continue
        p = fig_dir / f"{env}_auto_arm_probs.png"
        rule = cfg.get("bandit", "paper")
        plots.arm_probabilities(rows, loaded[cid]["runs"], cfg["arms"], learning_starts=cfg["learning_starts"],
                                title=f"{env}: AutoExpectRL's arm probabilities (eta={cfg['eta']:g}, bandit={rule}; {args.budget})",
                                path=p)
        figs.append(p)
    return figs


def _curve_rows(path: Path) -> list[dict]:
    import csv

    if not path.is_file():
        return []
    rows = []
    with open(path) as f:
        for r in csv.DictReader(f):
            rows.append({"step": int(r["step"]), "alpha": float(r["alpha"]) if r["alpha"] else None,
                         "return": float(r["return"]) if r["return"] else None, "run": int(r["run"]),
                         "seed": int(r["seed"]) if r.get("seed") else None,
                         "q": float(r["q"]) if r.get("q") else None,
                         "arm_probs": [float(x) for x in r["arm_probs"].split()] if r.get("arm_probs") else None})
    return rows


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
