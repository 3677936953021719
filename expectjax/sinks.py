"""The run loop's sinks: what each chunk's report goes to (``expectjax.run.Session.train``).

After a chunk, the one host sync and the NaN guard, the shell builds a :class:`ChunkReport`
and hands it to every sink in order: the metrics file, TensorBoard, the progress bar, the
``eval_every`` evaluations and the checkpoints (:class:`Every`), the campaign's orphan guard.
A sink takes whatever metrics the algorithm logs, so a new algorithm's metrics reach every sink
with no shell edit. :class:`StopFlag` is the request to stop at the next chunk boundary (SIGTERM,
an orphaned campaign child, the tests' fault hooks).
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Optional

import numpy as np

from expectjax.layout import run_name, swept

__all__ = ["ChunkReport", "Sink", "MetricsFile", "TensorBoard", "ProgressBar", "Every", "StopWithParent", "StopFlag",
           "metric_rows", "finite_or_none"]


def finite_or_none(x: float) -> Optional[float]:
    return None if not np.isfinite(x) else float(x)


class StopFlag:
    """Set by SIGTERM (or a test hook): the training loop stops at its next chunk boundary."""

    requested = False

    @classmethod
    def handler(cls, signum, frame) -> None:  # noqa: ARG003
        cls.requested = True


@dataclasses.dataclass(frozen=True)
class ChunkReport:
    """What one chunk hands to the sinks (after the host sync and the NaN guard)."""

    step: int  # env steps per run after the chunk
    prev_step: int  # ... before it
    final: bool  # the run's last chunk
    rows: list  # one dict per run: step, run, seed, alpha [, hyper] (expectjax.layout), time, every metric (lists for vectors)
    steps_per_s: float  # env steps per second over all runs, this session
    mean_return: Optional[float]  # the mean over runs of each run's last finite episode return


def metric_rows(specs, m: dict, step: int, elapsed: float) -> list:
    """One row per run from the chunk's metrics (every key the algorithm returns but the guard's)."""
    rows = []
    for s in specs:
        row = {"step": step, "run": s.index, "seed": s.seed, **s.columns, "time": elapsed}
        for k, v in m.items():
            if k == "finite":
                continue
            v = np.asarray(v[s.index])
            row[k] = v.tolist() if v.ndim else finite_or_none(float(v))
        rows.append(row)
    return rows


class Sink:
    """A consumer of chunk reports; ``close`` runs once after the loop (also on an error)."""

    def __call__(self, report: ChunkReport) -> None:
        raise NotImplementedError

    def close(self) -> None:
        pass


class MetricsFile(Sink):
    """metrics.jsonl: one line per (chunk, run)."""

    def __init__(self, path: Path):
        self.f = open(path, "a")

    def __call__(self, report):
        for row in report.rows:
            self.f.write(json.dumps(row) + "\n")
        self.f.flush()

    def close(self):
        self.f.close()


class TensorBoard(Sink):
    """Every scalar metric as ``RUN/name``; a vector metric as ``RUN/name/i`` per component
    (flattened), whatever the algorithm logs."""

    SKIP = ("step", "run", "seed", "alpha", "hyper", "time")

    def __init__(self, folder: Path):
        from tensorboardX import SummaryWriter

        self.writer = SummaryWriter(str(folder))

    def __call__(self, report):
        for row in report.rows:
            name = run_name(row["seed"], swept(row))
            for k, v in row.items():
                if k in self.SKIP or v is None:
                    continue
                if isinstance(v, list):
                    flat = np.asarray(v, np.float64).ravel()
                    if flat.size > 1:
                        for i, x in enumerate(flat):
                            if np.isfinite(x):
                                self.writer.add_scalar(f"{name}/{k}/{i}", float(x), report.step)
                    continue
                self.writer.add_scalar(f"{name}/{k}", v, report.step)

    def close(self):
        self.writer.close()


class ProgressBar(Sink):
    def __init__(self, total: int, initial: int, n_runs: int, desc: str):
        from tqdm.auto import tqdm

        self.bar = tqdm(total=total, initial=initial, unit="step", desc=desc, dynamic_ncols=True)
        self.last = initial

    def __call__(self, report):
        self.bar.update(report.step - self.last)
        self.last = report.step
        self.bar.set_postfix({"steps/s": f"{report.steps_per_s:,.0f}",
                              "return": "-" if report.mean_return is None else f"{report.mean_return:.1f}"}, refresh=False)

    def close(self):
        self.bar.close()


class Every(Sink):
    """Calls ``fn(step)`` at the chunk boundary reaching each multiple of ``every`` env steps,
    except after the last chunk (the final evaluation and checkpoint are the run's own)."""

    def __init__(self, every: int, fn):
        self.every, self.fn = every, fn

    def __call__(self, report):
        if report.step // self.every > report.prev_step // self.every and not report.final:
            self.fn(report.step)


class StopWithParent(Sink):
    """EXPECTJAX_STOP_WITH_PARENT=PID (set by experiments/reproduce.py): once this process is
    orphaned (its parent is no longer PID), stop at the chunk boundary as on SIGTERM."""

    def __init__(self, pid: int):
        self.pid = pid

    def __call__(self, report):
        if os.getppid() != self.pid:
            StopFlag.requested = True
