"""The names of a run folder's files, in one place (``python -m expectjax.run`` writes them).

::

    config.json          the resolved config
    runs.json            the runs (index, seed, alpha, name) in program order; a family that
                         sweeps a key other than alpha: also hyper, {key: value}
    metrics.jsonl        one line per (chunk, run)
    evals.jsonl          eval_every=N: one line per (evaluation, run)
    tb/                  TensorBoard event files (tensorboard=true)
    checkpoints/         orbax checkpoints of the whole training state
    params/run{i}_{name}.msgpack   final actor, critic and policy head of run i (flax msgpack)
    summary.json         wall time, steps/s, final returns
    eval.json, eval.csv  eval=true or ``python -m expectjax.evaluate``
    eval_mujoco.json, eval_mujoco.csv   ``python -m expectjax.evaluate engine=mujoco`` (C MuJoCo)
    eval_engines.json    ``engine=both``: MJX and C MuJoCo side by side

A run's row (runs.json, and the per-run rows of metrics.jsonl, evals.jsonl, eval.json and
eval_engines.json) names its swept value in one of two ways; ``alpha`` means what it meant in
every folder written before a family could sweep another key, so those read as they did:

* ``alpha``: the run's expectile level where its family sweeps ``alpha`` (expectrl, expectsac);
  null for an algo without a sweep (td3, auto, m2td3, sac, ...);
* where the family sweeps another key (``Entry.sweep.key``), ``alpha`` is null and ``hyper`` is
  ``{key: value}`` (the run's value of it: ``Learner.init``'s ``hyper``).

The run's ``name`` (its parameter file, summary.json's ``final_return``, TensorBoard's run) is
``seed<s>`` then ``_<key><value>`` for a sweep (``seed0_alpha0.3``). :func:`swept` reads either
form; :func:`sweep_label` names a run's group (``alpha=0.3``).
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path
from typing import Optional

__all__ = ["RunFolder", "sweep_columns", "swept", "sweep_columns_of", "sweep_label", "run_name"]


def sweep_columns(key: Optional[str], value: Optional[float]) -> dict:
    """A run row's columns naming its swept value: ``{"alpha": value}`` for an alpha sweep and
    ``{"alpha": None}`` for none (``key`` None or ``value`` None), ``{"alpha": None, "hyper":
    {key: value}}`` for a sweep of another key."""
    if value is None or key is None:
        return {"alpha": None}
    if key == "alpha":
        return {"alpha": value}
    return {"alpha": None, "hyper": {key: value}}


def swept(row) -> Optional[tuple[str, float]]:
    """``(key, value)`` of a run row's swept value (either form of :func:`sweep_columns`), None
    for a run of an algo without a sweep."""
    hyper = row.get("hyper")
    if hyper:
        (k, v), = hyper.items()
        return k, v
    return None if row.get("alpha") is None else ("alpha", row["alpha"])


def sweep_columns_of(row) -> dict:
    """The sweep columns of ``row``, to carry into a row derived from it (eval.json's from runs.json's)."""
    s = swept(row)
    return sweep_columns(*s) if s is not None else {"alpha": None}


def sweep_label(row) -> Optional[str]:
    """``key=value`` of a run row's sweep (``alpha=0.3``); None without one."""
    s = swept(row)
    return None if s is None else f"{s[0]}={s[1]:g}"


def run_name(seed: int, sweep: Optional[tuple[str, float]] = None) -> str:
    """A run's name: ``seed<s>`` and, for a sweep ``(key, value)``, ``_<key><value>``."""
    return f"seed{seed}" + ("" if sweep is None else f"_{sweep[0]}{sweep[1]:g}")


@dataclasses.dataclass(frozen=True)
class RunFolder:
    """A run folder's paths: ``RunFolder("runs/x").summary`` is ``runs/x/summary.json``."""

    path: Path

    def __post_init__(self):
        object.__setattr__(self, "path", Path(self.path))

    @property
    def config(self) -> Path:
        return self.path / "config.json"

    @property
    def runs(self) -> Path:
        return self.path / "runs.json"

    @property
    def metrics(self) -> Path:
        return self.path / "metrics.jsonl"

    @property
    def evals(self) -> Path:
        return self.path / "evals.jsonl"

    @property
    def tb(self) -> Path:
        return self.path / "tb"

    @property
    def checkpoints(self) -> Path:
        return self.path / "checkpoints"

    @property
    def params_dir(self) -> Path:
        return self.path / "params"

    def params(self, index: int, name: str) -> Path:
        """The parameter file of run ``index`` called ``name`` (runs.json's ``name``)."""
        return self.params_dir / f"run{index}_{name}.msgpack"

    @property
    def summary(self) -> Path:
        return self.path / "summary.json"

    @property
    def eval_json(self) -> Path:
        return self.path / "eval.json"

    @property
    def eval_csv(self) -> Path:
        return self.path / "eval.csv"

    def eval_json_of(self, engine: str) -> Path:
        """The evaluation file of ``engine`` (``"mjx"``: eval.json; ``"mujoco"``: eval_mujoco.json)."""
        return self.eval_json if engine == "mjx" else self.path / f"eval_{engine}.json"

    def eval_csv_of(self, engine: str) -> Path:
        return self.eval_csv if engine == "mjx" else self.path / f"eval_{engine}.csv"

    @property
    def eval_engines_json(self) -> Path:
        return self.path / "eval_engines.json"

    def is_run_folder(self) -> bool:
        """Whether the folder holds a run (its config.json)."""
        return self.config.is_file()

    def read_config(self) -> dict:
        return json.loads(self.config.read_text())

    def read_runs(self) -> list[dict]:
        return json.loads(self.runs.read_text())

    def read_summary(self) -> dict:
        return json.loads(self.summary.read_text())

    def read_eval(self) -> dict:
        return json.loads(self.eval_json.read_text())

    def read_jsonl(self, path: Path) -> list[dict]:
        """The rows of a .jsonl file of the folder ([] when it is absent)."""
        if not path.is_file():
            return []
        return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
