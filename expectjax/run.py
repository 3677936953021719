"""``python -m expectjax.run env=hopper alpha=0.2,0.3 seeds=10 steps=1000000``: the impure shell.

Parses ``key=value`` overrides of :class:`expectjax.config.Config`, builds the env and the pure
trainer, trains every run (seed x alpha) in one compiled program, chunk by chunk, and writes one
output folder per invocation (file names: :class:`expectjax.layout.RunFolder`):

    config.json        the resolved config
    runs.json          the runs (index, seed, swept value, name) in program order
    metrics.jsonl      one line per (chunk, run): step, return, losses, arm probabilities
    tb/                TensorBoard event files (tensorboard=true)
    params/run*.msgpack  final actor and critic parameters per run (flax msgpack)
    summary.json       wall time, steps/s, final returns

SIGTERM stops a run cleanly: the chunk in flight finishes, its state is checkpointed, and the
process exits with status 75 (``STOPPED_EXIT``); ``resume=FOLDER`` continues it bit-exactly.
So a job killed by ``timeout`` or a scheduler's grace signal loses nothing but that signal's wait.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from expectjax import config as config_lib
from expectjax.config import Config
from expectjax.envs.registry import make_env  # noqa: F401  (also expectjax.run.make_env)
from expectjax.errors import CheckpointLayoutError, ConfigError, NonFiniteError
from expectjax.io import write_bytes_atomic, write_json_atomic, write_text_atomic
from expectjax.layout import RunFolder, run_name, sweep_columns
from expectjax.memory_plan import plan_memory
from expectjax.sinks import (ChunkReport, Every, MetricsFile, ProgressBar, StopFlag, StopWithParent, TensorBoard,
                             finite_or_none, metric_rows)

USAGE = """usage: python -m expectjax.run [key=value ...]   (installed: expectjax-run [key=value ...])

Trains TD3 / TD3 with one critic / ExpectRL / AutoExpectRL, M2TD3 / SoftM2TD3 and SAC /
SAC with one critic / ExpectSAC runs (seeds x alphas) in one compiled program. Examples:
  python -m expectjax.run preset=smoke                      # a few minutes on a CPU
  python -m expectjax.run env=hopper3 algo=expectrl alpha=0.2,0.3,0.4,0.5 seeds=10 steps=2000000
  python -m expectjax.run env=hopper3 algo=td3 dr=true seeds=5
  python -m expectjax.run env=hopper1 algo=m2td3 steps=2000000     # the reference's settings (preset=m2td3)
  python -m expectjax.run env=hopper algo=expectsac alpha=0.3,0.5 seeds=3  # SB3's / the zoo's (preset=sac)
"""


def _help() -> str:
    from expectjax import helptext

    return USAGE + "\n" + helptext.describe_keys()


@dataclasses.dataclass(frozen=True)
class RunSpec:
    index: int
    seed: int
    value: Optional[float]  # the run's value of the family's swept key, None for an algo without a sweep
    key: str = "alpha"  # the swept key (Entry.sweep.key)

    @property
    def alpha(self) -> Optional[float]:
        """The run's alpha where the family sweeps alpha (expectrl, expectsac), else None."""
        return self.value if self.key == "alpha" else None

    @property
    def columns(self) -> dict:
        """The row columns naming the swept value (``expectjax.layout.sweep_columns``)."""
        return sweep_columns(self.key, self.value)

    @property
    def name(self) -> str:
        return run_name(self.seed, None if self.value is None else (self.key, self.value))


def run_specs(c: Config) -> list[RunSpec]:
    """Runs in program order: sweep-major (the family's swept key, ``algos.sweep_values``), then seed."""
    from expectjax import algos as algos_lib

    entry = algos_lib.get(c.algo)
    key = entry.sweep.key if entry.sweeps(c.algo) else "alpha"
    specs = []
    for value in algos_lib.sweep_values(c):
        for s in range(c.seed, c.seed + c.seeds):
            specs.append(RunSpec(len(specs), s, value, key))
    return specs


def run_rows(specs: Sequence[RunSpec]) -> list[dict]:
    """runs.json: one row (index, seed, the swept value's columns, name) per run, in program order
    (``expectjax.layout``: ``alpha``, and ``hyper`` for a sweep of another key)."""
    return [{"index": s.index, "seed": s.seed, **s.columns, "name": s.name} for s in specs]


def default_out(c: Config) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    tag = f"{c.env}-{c.algo}" + ("-dr" if c.dr else "")
    base = Path("runs") / f"{stamp}-{tag}"
    out, k = base, 1
    while out.exists():
        out, k = Path(f"{base}-{k}"), k + 1
    return out


def prepare_out(c: Config) -> Path:
    """The output folder; an existing non-empty one only with overwrite=true, and only if it is a
    run folder (it holds config.json), whose old results are then removed, not appended to."""
    out = Path(c.out) if c.out else default_out(c)
    if out.exists() and any(out.iterdir()):
        if not c.overwrite:
            raise ConfigError(f"out={str(out)!r} exists and is not empty; pass overwrite=true or name another folder")
        if not RunFolder(out).is_run_folder():
            raise ConfigError(f"out={str(out)!r} is not empty and not a run folder (no config.json): not overwriting it")
    return out


def clear_run_folder(out: Path) -> None:
    if out.exists() and RunFolder(out).is_run_folder():
        shutil.rmtree(out)


STOPPED_EXIT = 75  # EX_TEMPFAIL: stopped on request at a chunk boundary, checkpointed; resume= continues


def _rows(tree, idx):
    """Rows ``idx`` of every leaf of a per-run pytree (the hyperparameters; padding repeats rows)."""
    import jax

    return jax.tree_util.tree_map(lambda x: np.asarray(x)[idx], tree)


class Session:
    """Everything impure of one invocation: the compiled program, the loop, the files."""

    def __init__(self, c: Config, out: Path):
        import jax
        import jax.numpy as jnp

        from expectjax import sharding
        from expectjax.train import make_train

        self.c, self.out = c, out
        self.folder = RunFolder(out)
        self.specs = run_specs(c)
        self.env = make_env(c)
        self.trainer = make_train(c, self.env)
        keys = jnp.stack([jax.random.key(s.seed) for s in self.specs])
        hyper = self.trainer.hyper([s.value for s in self.specs])  # one row per run; {} without a sweep
        init = jax.vmap(self.trainer.init)

        # --- sharding (docs/sharding.md): the runs, padded to a multiple of the devices by repeating
        # the last one, are split over a mesh; rows >= len(specs) are padding and never reported
        self.mesh = sharding.make_mesh(c.devices)
        self.pad = sharding.pad_index(len(self.specs), self.mesh.size)  # row -> real run
        self.is_main = jax.process_index() == 0  # only process 0 writes files
        per_dev = len(self.pad) // self.mesh.size  # the memory plan is per device
        self.memory_plan = plan_memory(c, jax.eval_shape(init, keys[self.pad[:per_dev]], _rows(hyper, self.pad[:per_dev])),
                                       per_dev)
        self.memory_plan.update(devices=self.mesh.size, runs_padded=len(self.pad), runs_per_device=per_dev)
        self._abstract = (init, keys, hyper)
        self._chunk = sharding.sharded_chunk(self.trainer, self.mesh)
        self.state = sharding.sharded_init(self.trainer, self.mesh)(
            np.asarray(jax.random.key_data(keys))[self.pad], _rows(hyper, self.pad))
        self._shardings = jax.tree_util.tree_map(lambda x: x.sharding, self.state)  # what restore() gives back
        # --- end sharding
        self.it = 0
        self.ckpt = None
        self._evaluator = None
        self._final = None  # (actor, head, critic) of the real runs on the host, once trained (save_params)

    def abstract_state(self, rows: int, replicated: bool = False):
        """The state of ``rows`` runs (real ones, then the last repeated) as ShapeDtypeStructs
        carrying the mesh sharding (split over runs, or ``replicated``): the restore target."""
        import jax
        from jax.sharding import NamedSharding, PartitionSpec

        from expectjax import sharding

        init, keys, hyper = self._abstract
        idx = np.minimum(np.arange(rows), len(self.specs) - 1)
        sh = NamedSharding(self.mesh, PartitionSpec()) if replicated else sharding.row_sharding(self.mesh)
        return jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sh),
                                      jax.eval_shape(init, keys[idx], _rows(hyper, idx)))

    # ------------------------------------------------------------------ checkpoints
    def open_checkpoints(self):
        from expectjax.checkpoint import Checkpointer

        if self.ckpt is None:
            self.ckpt = Checkpointer(self.folder.checkpoints, keep=self.c.ckpt_keep)
        return self.ckpt

    def save_checkpoint(self) -> None:
        step = self.it * self.c.train_freq
        ck = self.open_checkpoints()
        if step not in ck.steps():  # e.g. resuming a finished run: its final state is saved already
            ck.save(step, self.state, {"it": self.it, "runs_padded": len(self.pad)})

    def restore(self) -> int:
        """Loads the newest good checkpoint; returns its step (0 and a fresh start if none)."""
        import jax

        from expectjax import sharding

        # a checkpoint holds the padded state; one saved on another device count (another padding;
        # none before sharding existed) is read whole and re-padded for this mesh
        saved_rows = lambda meta: int(meta.get("runs_padded", len(self.specs)))  # noqa: E731
        got = self.open_checkpoints().restore_latest(
            lambda meta: self.abstract_state(saved_rows(meta), replicated=saved_rows(meta) != len(self.pad)))
        if got is None:
            return 0
        step, state, meta = got
        if saved_rows(meta) != len(self.pad):
            idx = self.pad
            state = jax.jit(lambda t: jax.tree_util.tree_map(lambda x: x[idx], t),
                            out_shardings=sharding.row_sharding(self.mesh))(state)
        # each leaf as the fresh state holds it: on one device the init program returns some
        # leaves replicated (P()) where the restore target says split over runs; the same
        # layout, but another signature for the chunk program, which would then compile again
        # instead of loading the one the interrupted session put in the compilation cache
        state = jax.tree_util.tree_map(_with_sharding, state, self._shardings)
        self.state, self.it = state, int(meta["it"])
        if self.is_main:
            _truncate_jsonl(self.folder.metrics, step)
            _truncate_jsonl(self.folder.evals, step)
        return step

    # ------------------------------------------------------------------ the loop
    def check_finite(self, m: dict, step: int) -> None:
        bad = np.nonzero(~np.asarray(m["finite"], bool))[0]
        if bad.size:
            names = ", ".join(f"run {s.index} (seed {s.seed}, {s.key} {s.value})" for s in (self.specs[i] for i in bad))
            good = self.ckpt.steps() if self.ckpt is not None else []
            where = f"the last good checkpoint is step {good[-1]} in {self.folder.checkpoints} (resume=" \
                    f"{self.out} continues from it)" if good else "no checkpoint was written yet"
            raise NonFiniteError(f"non-finite loss or parameters in {names} at step {step}; stopped; {where}")

    def sinks(self, progress: bool) -> list:
        """What each chunk's report goes to, in order (process 0 only, except checkpoints, whose
        save is collective)."""
        c = self.c
        out: list = []
        if self.is_main:
            out.append(MetricsFile(self.folder.metrics))
            if c.tensorboard:
                out.append(TensorBoard(self.folder.tb))
        if progress and self.is_main:
            out.append(ProgressBar(self.trainer.iters_total * c.train_freq, self.it * c.train_freq, len(self.specs),
                                   f"{c.env} {c.algo}"))
        if c.eval_every:
            out.append(Every(c.eval_every, self.evaluate_now))
        if c.ckpt_every:
            out.append(Every(c.ckpt_every, lambda step: self.save_checkpoint()))
        parent = int(os.environ.get("EXPECTJAX_STOP_WITH_PARENT", "0"))  # a campaign's pid
        if parent:
            out.append(StopWithParent(parent))
        return out

    def train(self, progress: bool = True) -> dict:
        """The run loop: a chunk, the one host sync, the NaN guard, then every sink."""
        from expectjax import compile_cache, sharding

        c, specs = self.c, self.specs
        total_iters = self.trainer.iters_total
        chunk_iters = c.chunk_steps // c.train_freq
        sinks = self.sinks(progress and self.is_main)  # sharding: only process 0 reports and writes
        last_return = np.full(len(specs), np.nan)
        t0, it_start = time.time(), self.it
        t_compiled = None
        stopped = False
        try:
            while self.it < total_iters:
                n = min(chunk_iters, total_iters - self.it)
                self.state, m = self._chunk(self.state, self.it, n)
                m = sharding.to_host(m)  # the one host sync per chunk (all processes' runs: process_allgather)
                m = {k: np.asarray(v)[:len(specs)] for k, v in m.items()}  # sharding: padding rows dropped
                step = (self.it + n) * c.train_freq
                self.check_finite(m, step)
                self.it += n
                if t_compiled is None:
                    t_compiled = time.time()
                rets = np.asarray(m["return"], np.float64)
                last_return = np.where(np.isfinite(rets), rets, last_return)
                report = ChunkReport(step=step, prev_step=step - n * c.train_freq, final=self.it >= total_iters,
                                     rows=metric_rows(specs, m, step, round(time.time() - t0, 3)),
                                     steps_per_s=(self.it - it_start) * c.train_freq * len(specs) / max(time.time() - t0, 1e-9),
                                     mean_return=float(np.nanmean(last_return)) if np.isfinite(last_return).any() else None)
                for sink in sinks:
                    sink(report)
                if StopFlag.requested and self.it < total_iters:  # SIGTERM: stop at this chunk boundary
                    stopped = True
                    break
        finally:
            for sink in sinks:
                sink.close()
        self.save_checkpoint()  # the final state: resume of a finished run is a no-op
        wall = time.time() - t0
        done_steps = (self.it - it_start) * c.train_freq
        return {
            "runs": len(specs),
            "steps_per_run": self.it * c.train_freq,
            "steps_per_run_this_invocation": done_steps,  # a resume counts its own steps only (wall_s, steps/s too)
            "wall_s": round(wall, 2),
            "first_chunk_s (compile + 1 chunk)": round((t_compiled or time.time()) - t0, 2),
            "env_steps_per_s_total": round(done_steps * len(specs) / max(wall, 1e-9), 1),
            "final_return": {s.name: finite_or_none(last_return[s.index]) for s in specs},
            "memory_plan": self.memory_plan,
            "compile_cache": compile_cache.stats(),
            **({"stopped_at_step": self.it * c.train_freq} if stopped else {}),
        }

    def evaluator(self):
        """The robust evaluator of this env and policy, built once (eval_every and eval=true)."""
        from expectjax import evaluate

        if self._evaluator is None:  # with the value-estimation diagnostic (evaluate.py)
            self._evaluator = evaluate.make_evaluator(self.env, evaluate.policy_fn(self.trainer),
                                                      value_fn=evaluate.value_fn(self.trainer), gamma=self.c.gamma)
        return self._evaluator

    def evaluate_now(self, step: int) -> None:
        """The robust grid (and the nominal point) for every run's current policy: evals.jsonl."""
        import jax

        from expectjax import evaluate

        c = self.c
        from expectjax import sharding

        # sharding: the real runs' policies on the host (every process takes part in the gather),
        # evaluated by process 0 with its slots split over its own devices
        actor, critic, heads = sharding.to_host((jax.vmap(self.trainer.policy_params)(self.state),
                                                 jax.vmap(self.trainer.saved)(self.state)["critic"],
                                                 jax.vmap(self.trainer.policy_head)(self.state)))
        if not self.is_main:
            return
        actor, critic, heads = jax.tree_util.tree_map(lambda x: np.asarray(x)[:len(self.specs)], (actor, critic, heads))
        if not hasattr(self, "_eval_mesh"):
            self._eval_mesh = sharding.make_mesh(c.devices, local=True)
        points, (grid_ret, _), (nom_ret, nom_stats), _ = evaluate.grid_and_reference(  # one program, one compile
            self.evaluator(), (actor, critic), heads, points_per_dim=c.eval_grid, episodes=c.eval_episodes,
            key=jax.random.key(0), mesh=self._eval_mesh)
        nominal = nom_ret.mean(-1)
        grid = evaluate.summarize(grid_ret) if len(points) else None
        with open(self.folder.evals, "a") as f:
            for s in self.specs:
                row = {"step": step, "run": s.index, "seed": s.seed, **s.columns,
                       "nominal": finite_or_none(nominal[s.index]),
                       "worst": None if grid is None else finite_or_none(grid["worst"][s.index]),
                       "average": None if grid is None else finite_or_none(grid["average"][s.index]),
                       "value_bias": evaluate.summarize_value(nom_stats[s.index], c.gamma, self.evaluator().episode_length,
                                                              c.algo)}
                f.write(json.dumps(row) + "\n")

    def save_params(self) -> None:
        import jax
        from flax import serialization

        from expectjax import sharding

        # sharding: gathered on every process (a collective), written by process 0, real runs only
        st = sharding.to_host(jax.vmap(self.trainer.saved)(self.state))  # {"actor", "head", ...}: the algorithm's
        if not self.is_main:
            return
        n = len(self.specs)
        self._final = jax.tree_util.tree_map(lambda x: np.asarray(x)[:n], (st["actor"], st["head"], st["critic"]))
        for s in self.specs:
            blob = serialization.to_bytes(jax.tree_util.tree_map(lambda x: np.asarray(x[s.index]), st))
            write_bytes_atomic(self.folder.params(s.index, s.name), blob)

    def evaluate_final(self, mesh=None) -> dict:
        """eval=true: the robust grid and the nominal score of every run's trained policy, from
        the state in memory (after :meth:`save_params`; process 0), written to eval.json/eval.csv
        with the content ``python -m expectjax.evaluate run=FOLDER`` writes."""
        from expectjax import evaluate

        actor, head, critic = self._final
        loaded = evaluate.LoadedRuns(self.c, self.env, self.trainer, run_rows(self.specs), actor, np.asarray(head, np.int32),
                                     critic)
        return evaluate.evaluate_runs(loaded, self.out, self.c.eval_grid, self.c.eval_episodes,
                                      progress=self.c.progress, mesh=mesh, evaluator=self.evaluator())

    def close(self) -> None:
        if self.ckpt is not None:
            self.ckpt.close()


def _with_sharding(x, sharding):
    """``x`` carrying ``sharding`` where it places the array's shards as ``x``'s own does
    (Session.restore); otherwise ``x`` as it is."""
    import jax

    if x.sharding == sharding or not x.sharding.is_equivalent_to(sharding, x.ndim):
        return x
    return jax.device_put(x, sharding)


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def _truncate_jsonl(path: Path, step: int) -> None:
    """Drops rows logged after ``step`` (they belong to the lost part of a killed run)."""
    if not path.exists():
        return
    keep = [l for l in path.read_text().splitlines() if l.strip() and json.loads(l)["step"] <= step]
    write_text_atomic(path, "".join(l + "\n" for l in keep))


@dataclasses.dataclass
class ResumeArgs:
    """What ``resume=FOLDER`` takes beside the folder: the rest is the run's saved config."""

    resume: Optional[str] = None
    progress: Optional[bool] = None  # None: the saved value
    tensorboard: Optional[bool] = None
    # sharding: where it runs, not what; the saved placement is process 0's, a resume gives its own
    devices: str = "all"
    coordinator: Optional[str] = None
    num_processes: Optional[int] = None
    process_id: Optional[int] = None


def _resume_config(argv: list[str]) -> tuple[Config, Path]:
    allowed = sorted(f.name for f in dataclasses.fields(ResumeArgs) if f.name != "resume")
    bad = [a for a in argv if a.split("=", 1)[0] not in allowed and not a.startswith("resume=")]
    if bad:
        raise ConfigError(f"resume= takes the run's saved config; only {allowed} may be given with it, got {bad}")
    a: ResumeArgs = config_lib.parse_dotlist(argv, ResumeArgs, example="resume=runs/FOLDER devices=1")
    p = Path(a.resume or "")
    if not a.resume or not RunFolder(p).is_run_folder():
        raise ConfigError(f"resume={a.resume!r}: not a run folder (no config.json in it)")
    d = RunFolder(p).read_config()
    d.update(devices=a.devices, coordinator=a.coordinator, num_processes=a.num_processes, process_id=a.process_id)
    for k in ("progress", "tensorboard"):
        if getattr(a, k) is not None:
            d[k] = getattr(a, k)
    d["resume"] = str(p)
    return config_lib.from_dict(d), p


def main(argv: Sequence[str] | None = None) -> int:
    """The CLI. SIGTERM from here on (setup and compile included) stops the training at its next
    chunk boundary (module docstring); during the final evaluation it lets the evaluation finish."""
    StopFlag.requested = False
    previous = signal.signal(signal.SIGTERM, StopFlag.handler) if _main_thread() else None
    try:
        return _main(argv)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help", "help") for a in argv):
        print(_help())
        return 0
    try:
        if any(a.startswith("resume=") for a in argv):
            c, out = _resume_config(argv)
        else:
            c = config_lib.parse(argv)
            out = None
        from expectjax import compile_cache

        compile_cache.enable()  # a program compiled by an earlier run loads instead (compile_cache.py)
        # --- sharding (docs/sharding.md): jax.distributed first (before any backend starts);
        # only process 0 checks, clears and writes the output folder
        from expectjax import sharding

        sharding.initialize_distributed(c.coordinator, c.num_processes, c.process_id)
        sharding.check_device_count(c)  # devices=N within this process's devices (starts the backend)
        import jax

        is_main = jax.process_index() == 0
        if out is None:
            out = prepare_out(c) if is_main else Path(c.out)
    except ConfigError as e:
        print(f"expectjax.run: error: {e}", file=sys.stderr)
        return 2
    if not c.resume and is_main:
        clear_run_folder(out)  # overwrite=true: start fresh files
    created = is_main and not out.exists()
    if is_main:
        out.mkdir(parents=True, exist_ok=True)
    # --- end sharding
    try:
        session = Session(c, out)
    except ConfigError as e:  # MemoryPlanError, or a mesh that does not fit
        if created:
            shutil.rmtree(out, ignore_errors=True)
        print(f"expectjax.run: error: {e}", file=sys.stderr)
        return 2
    except BaseException:
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise
    if c.resume:
        try:
            step = session.restore()
        except CheckpointLayoutError as e:  # a checkpoint of another state layout: refused, nothing written
            session.close()
            print(f"expectjax.run: error: {e}", file=sys.stderr)
            return 2
        print(f"expectjax: resuming {out} from step {step}", file=sys.stderr)
    elif is_main:
        write_json_atomic(session.folder.config, dataclasses.asdict(c))
        write_json_atomic(session.folder.runs, run_rows(session.specs))
    print(f"expectjax: {len(session.specs)} run(s) of {c.algo} on {c.env}{' with DR' if c.dr else ''} -> {out}", file=sys.stderr)
    try:
        summary = session.train(progress=c.progress)
    except NonFiniteError as e:
        session.close()
        print(f"expectjax.run: error: {e}", file=sys.stderr)
        return 3
    if "stopped_at_step" in summary:  # SIGTERM: checkpointed at the chunk boundary, no params/summary
        session.close()
        print(f"expectjax: stopped at step {summary['stopped_at_step']} (SIGTERM), checkpointed; "
              f"resume={out} continues it", file=sys.stderr)
        return STOPPED_EXIT
    session.save_params()
    session.close()
    if not is_main:  # sharding: process 0 writes the summary and evaluates
        return 0
    write_json_atomic(session.folder.summary, summary)
    if c.eval:  # the trained state in memory: no file re-read, no env or trainer rebuilt
        session.evaluate_final(mesh=sharding.make_mesh(c.devices, local=True))
        summary["eval"] = str(session.folder.eval_json)
    print(json.dumps({k: v for k, v in summary.items() if k != "memory_plan"}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
