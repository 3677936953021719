"""The names of a run folder's files, in one place (``python -m expectjax.run`` writes them).

::

    config.json          the resolved config
    runs.json            the runs (index, seed, alpha, name) in program order
    metrics.jsonl        one line per (chunk, run)
    evals.jsonl          eval_every=N: one line per (evaluation, run)
    tb/                  TensorBoard event files (tensorboard=true)
    checkpoints/         orbax checkpoints of the whole training state
    params/run{i}_{name}.msgpack   final actor, critic and policy head of run i (flax msgpack)
    summary.json         wall time, steps/s, final returns
    eval.json, eval.csv  eval=true or ``python -m expectjax.evaluate``
    eval_mujoco.json, eval_mujoco.csv   ``python -m expectjax.evaluate engine=mujoco`` (C MuJoCo)
    eval_engines.json    ``engine=both``: MJX and C MuJoCo side by side
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

__all__ = ["RunFolder"]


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
