"""``python -m expectjax.run env=hopper alpha=0.2,0.3 seeds=10 steps=1000000``: the impure shell.

Parses ``key=value`` overrides of :class:`expectjax.config.Config`, builds the env and the pure
trainer, trains every run (seed x alpha) in one compiled program, chunk by chunk, and writes one
output folder per invocation:

    config.json        the resolved config
    runs.json          the runs (index, seed, alpha) in program order
    metrics.jsonl      one line per (chunk, run): step, return, losses, arm probabilities
    tb/                TensorBoard event files (tensorboard=true)
    params/run*.msgpack  final actor and critic parameters per run (flax msgpack)
    summary.json       wall time, steps/s, final returns
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import sys
import time
from datetime import datetime
from pathlib import Path
from typing import Any, Optional, Sequence

import numpy as np

from expectjax import config as config_lib
from expectjax.config import Config, ConfigError

USAGE = """usage: python -m expectjax.run [key=value ...]

Trains TD3 / TD3 with one critic / ExpectRL / AutoExpectRL runs (seeds x alphas) in one
compiled program. Examples:
  python -m expectjax.run preset=smoke                      # a few minutes on a CPU
  python -m expectjax.run env=hopper3 algo=expectrl alpha=0.2,0.3,0.4,0.5 seeds=10 steps=2000000
  python -m expectjax.run env=hopper3 algo=td3 dr=true seeds=5

Keys (default):"""


def _help() -> str:
    lines = [USAGE]
    for f in dataclasses.fields(Config):
        default = f.default if f.default is not dataclasses.MISSING else f.default_factory()  # type: ignore[misc]
        lines.append(f"  {f.name}={default}")
    return "\n".join(lines)


@dataclasses.dataclass(frozen=True)
class RunSpec:
    index: int
    seed: int
    alpha: Optional[float]

    @property
    def name(self) -> str:
        return f"seed{self.seed}" + ("" if self.alpha is None else f"_alpha{self.alpha:g}")


def run_specs(c: Config) -> list[RunSpec]:
    """Runs in program order: alpha-major, then seed."""
    specs = []
    for alpha in config_lib.run_alphas(c):
        for s in range(c.seed, c.seed + c.seeds):
            specs.append(RunSpec(len(specs), s, alpha))
    return specs


def make_env(c: Config):
    from expectjax import envs

    if c.env == config_lib.TOY_ENV:
        from expectjax.toy import PointMass

        return PointMass()

    overrides = {}
    if c.solver_iterations is not None:
        overrides["solver_iterations"] = c.solver_iterations
    if c.ls_iterations is not None:
        overrides["ls_iterations"] = c.ls_iterations
    return envs.make(c.env, **overrides)


def default_out(c: Config) -> Path:
    stamp = datetime.now().strftime("%Y%m%d-%H%M%S")
    tag = f"{c.env}-{c.algo}" + ("-dr" if c.dr else "")
    base = Path("runs") / f"{stamp}-{tag}"
    out, k = base, 1
    while out.exists():
        out, k = Path(f"{base}-{k}"), k + 1
    return out


def prepare_out(c: Config) -> Path:
    out = Path(c.out) if c.out else default_out(c)
    if out.exists() and any(out.iterdir()) and not c.overwrite:
        raise ConfigError(f"out={str(out)!r} exists and is not empty; pass overwrite=true or name another folder")
    return out


def write_json_atomic(path: Path, obj: Any) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2, default=_json_default)
    os.replace(tmp, path)


def _json_default(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(type(x))


def _finite_or_none(x: float) -> Optional[float]:
    return None if not np.isfinite(x) else float(x)


class Session:
    """Everything impure of one invocation: the compiled program, the loop, the files."""

    def __init__(self, c: Config, out: Path):
        import jax
        import jax.numpy as jnp

        from expectjax.train import make_train

        self.c, self.out = c, out
        self.specs = run_specs(c)
        self.env = make_env(c)
        self.trainer = make_train(c, self.env)
        keys = jnp.stack([jax.random.key(s.seed) for s in self.specs])
        alphas = jnp.asarray([0.5 if s.alpha is None else s.alpha for s in self.specs], jnp.float32)
        self._init = jax.jit(jax.vmap(self.trainer.init))
        self._chunk = jax.jit(jax.vmap(self.trainer.chunk, in_axes=(0, None, None)), donate_argnums=0)
        self.state = self._init(keys, alphas)
        self.it = 0

    def train(self, progress: bool = True) -> dict:
        import jax
        from tqdm.auto import tqdm

        c, out, specs = self.c, self.out, self.specs
        total_iters = self.trainer.iters_total
        chunk_iters = c.chunk_steps // c.train_freq
        writer = None
        if c.tensorboard:
            from tensorboardX import SummaryWriter

            writer = SummaryWriter(str(out / "tb"))
        last_return = np.full(len(specs), np.nan)
        t0 = time.time()
        t_compiled = None
        bar = tqdm(total=total_iters * c.train_freq, unit="step", disable=not progress, desc=f"{c.env} {c.algo}", dynamic_ncols=True)
        with open(out / "metrics.jsonl", "a") as log:
            while self.it < total_iters:
                n = min(chunk_iters, total_iters - self.it)
                self.state, m = self._chunk(self.state, self.it, n)
                m = jax.device_get(m)  # the one host sync per chunk
                self.it += n
                if t_compiled is None:
                    t_compiled = time.time()
                step = self.it * c.train_freq
                for s in specs:
                    row = {"step": step, "run": s.index, "seed": s.seed, "alpha": s.alpha, "time": round(time.time() - t0, 3)}
                    for k, v in m.items():
                        v = np.asarray(v[s.index])
                        row[k] = v.tolist() if v.ndim else _finite_or_none(float(v))
                    log.write(json.dumps(row) + "\n")
                    if writer is not None:
                        for k in ("return", "critic_loss", "actor_loss", "q"):
                            if row[k] is not None:
                                writer.add_scalar(f"{s.name}/{k}", row[k], step)
                        if len(row["arm_probs"]) > 1:
                            for d, p in enumerate(row["arm_probs"]):
                                writer.add_scalar(f"{s.name}/arm_prob/{c.arms[d]:g}", p, step)
                log.flush()
                rets = np.asarray(m["return"], np.float64)
                last_return = np.where(np.isfinite(rets), rets, last_return)
                bar.update(n * c.train_freq)
                elapsed = max(time.time() - t0, 1e-9)
                bar.set_postfix(
                    {"steps/s": f"{step * len(specs) / elapsed:,.0f}", "return": f"{np.nanmean(last_return):.1f}" if np.isfinite(last_return).any() else "-"},
                    refresh=False,
                )
        bar.close()
        if writer is not None:
            writer.close()
        wall = time.time() - t0
        summary = {
            "runs": len(specs),
            "steps_per_run": self.it * c.train_freq,
            "wall_s": round(wall, 2),
            "first_chunk_s (compile + 1 chunk)": round((t_compiled or time.time()) - t0, 2),
            "env_steps_per_s_total": round(self.it * c.train_freq * len(specs) / wall, 1),
            "final_return": {s.name: _finite_or_none(last_return[s.index]) for s in specs},
        }
        return summary

    def save_params(self) -> None:
        import jax
        from flax import serialization

        (self.out / "params").mkdir(exist_ok=True)
        st = jax.device_get((self.state.actor, self.state.critic, jax.vmap(self.trainer.policy_head)(self.state)))
        for s in self.specs:
            actor, critic, head = jax.tree_util.tree_map(lambda x: np.asarray(x[s.index]), st)
            blob = serialization.to_bytes({"actor": actor, "critic": critic, "head": head})
            tmp = self.out / "params" / f"run{s.index}_{s.name}.msgpack.tmp"
            tmp.write_bytes(blob)
            os.replace(tmp, tmp.with_suffix(""))


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if any(a in ("-h", "--help", "help") for a in argv):
        print(_help())
        return 0
    try:
        c = config_lib.parse(argv)
        out = prepare_out(c)
    except ConfigError as e:
        print(f"expectjax.run: error: {e}", file=sys.stderr)
        return 2
    created = not out.exists()
    out.mkdir(parents=True, exist_ok=True)
    try:
        session = Session(c, out)
    except BaseException:
        if created:
            shutil.rmtree(out, ignore_errors=True)
        raise
    write_json_atomic(out / "config.json", dataclasses.asdict(c))
    write_json_atomic(out / "runs.json", [dataclasses.asdict(s) | {"name": s.name} for s in session.specs])
    print(f"expectjax: {len(session.specs)} run(s) of {c.algo} on {c.env}{' with DR' if c.dr else ''} -> {out}", file=sys.stderr)
    summary = session.train(progress=c.progress)
    session.save_params()
    write_json_atomic(out / "summary.json", summary)
    print(json.dumps(summary, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
