"""The reproduction campaign's cells (experiments/reproduce.py): what a cell is, its settings,
and which cells of a table an ``out=`` folder holds finished (``cells/<env>/<method>/cell.json``).

Shared by the runner (:mod:`experiments.reproduce`), the report
(:mod:`experiments.campaign_report`) and its figures (:mod:`experiments.campaign_figures`).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Optional

from experiments import common
from experiments import paper_numbers as paper

METHODS = {  # key -> (label, algo)
    "td3": ("TD3 twin critic", "td3"),
    "td3_single": ("TD3 1 critic", "td3_single"),
    "expectrl": ("ExpectRL", "expectrl"),
    "auto": ("AutoExpectRL", "auto"),
}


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
        c = cell_from_settings((read_json(p) or {}).get("settings") or {})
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
        got = read_json(out / "cells" / c.id / "cell.json")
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


def read_json(p: Path):
    return json.loads(p.read_text()) if p.is_file() else None
