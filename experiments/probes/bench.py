"""Training (and evaluation) throughput of expectjax: one table, one JSON.

    python experiments/probes/bench.py                       # hopper3 and ant3, R in {1,10,40,200}, num_envs in {1,10,100}
    python experiments/probes/bench.py --envs hopper3 --runs 1,40 --num-envs 1,100 --iters 20
    python experiments/probes/bench.py --quick               # tiny, for a CPU

Each configuration trains ExpectRL (paper hyperparameters, UTD 1: train_freq = gradient_steps =
100) with learning on from the first iteration, so every timed iteration collects 100
transitions per run and takes 100 gradient steps per run. The naive configuration (R = 1,
num_envs = 1) always runs first and every row is also given as a ratio to it. Timings are
wall-clock after a warm-up chunk (whose time, compile included, is reported as compile_s).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from experiments.probes import precompile  # noqa: E402


def _peak_bytes():
    import jax

    try:
        stats = jax.local_devices()[0].memory_stats() or {}
    except Exception:  # CPU backends may not report
        stats = {}
    return stats.get("peak_bytes_in_use")


def _train_programs(env_name: str, runs: int, num_envs: int, iters: int, hidden, extra: dict):
    import jax
    import jax.numpy as jnp

    from expectjax import config as config_lib
    from expectjax.envs.registry import make_env
    from expectjax.train import make_train

    c = config_lib.make(
        env=env_name, algo="expectrl", alpha=[0.3], seeds=runs, num_envs=num_envs, learning_starts=0,
        steps=100 * (iters + 1), hidden=hidden, progress=False, tensorboard=False, **extra,
    )
    env = make_env(c)
    tr = make_train(c, env)
    keys = jnp.stack([jax.random.key(s) for s in range(runs)])
    alphas = tr.hyper([0.3] * runs)  # the runs' hyperparameter pytree (Trainer.hyper)
    init = jax.jit(jax.vmap(tr.init))
    chunk = jax.jit(jax.vmap(tr.chunk, in_axes=(0, None, None)), donate_argnums=0)
    return c, init, chunk, keys, alphas


def compile_train(env_name: str, runs: int, num_envs: int, iters: int, hidden, extra: dict) -> dict:
    """Compiles (ahead of time, nothing run) the programs that :func:`bench_train` calls, so
    that a persistent compilation cache (JAX_COMPILATION_CACHE_DIR) holds them."""
    import jax

    t0 = time.perf_counter()
    c, init, chunk, keys, alphas = _train_programs(env_name, runs, num_envs, iters, hidden, extra)
    init.lower(keys, alphas).compile()
    chunk.lower(jax.eval_shape(init, keys, alphas), 0, 1).compile()
    return {"kind": "compile", "env": env_name, "runs": runs, "num_envs": num_envs, "compile_s": round(time.perf_counter() - t0, 2),
            **{f"cfg_{k}": v for k, v in extra.items()}}


def bench_train(env_name: str, runs: int, num_envs: int, iters: int, hidden, extra: dict) -> dict:
    import jax
    import jax.numpy as jnp

    c, init, chunk, keys, alphas = _train_programs(env_name, runs, num_envs, iters, hidden, extra)
    t0 = time.perf_counter()
    state = init(keys, alphas)
    state, m = chunk(state, 0, 1)
    jax.block_until_ready(state)
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    state, m = chunk(state, 1, iters)
    jax.block_until_ready(state)
    dt = time.perf_counter() - t0
    steps_total = runs * c.train_freq * iters
    return {
        "kind": "train", "env": env_name, "runs": runs, "num_envs": num_envs, "iters": iters,
        "hidden": list(hidden), "compile_s": round(compile_s, 2), "time_s": round(dt, 3),
        "env_steps_per_s_total": steps_total / dt, "env_steps_per_s_per_run": steps_total / dt / runs,
        "grad_steps_per_s_total": runs * c.gradient_steps * iters / dt,
        "ms_per_iteration": 1000 * dt / iters, "peak_bytes_so_far": _peak_bytes(),
        "finite": bool(jnp.isfinite(m["critic_loss"]).all()), **{f"cfg_{k}": v for k, v in extra.items()},
    }


def bench_eval(env_name: str, points: int, episodes: int, hidden, chunk: int | None, params_path: str | None = None,
               repeats: int = 1) -> dict:
    import jax
    import jax.numpy as jnp

    from expectjax import config as config_lib
    from expectjax import evaluate
    from expectjax.envs.registry import make_env
    from expectjax.train import make_train

    c = config_lib.make(env=env_name, algo="expectrl", hidden=hidden, progress=False)
    env = make_env(c)
    tr = make_train(c, env)
    st = jax.jit(tr.init)(jax.random.key(0), {"alpha": jnp.float32(0.3)})
    ppd = round(points ** (1 / max(len(env.uset.reference), 1)))
    ev = evaluate.make_evaluator(env, evaluate.policy_fn(tr))
    if params_path:  # a trained policy: episodes last as long as they do in real use
        from flax import serialization

        blob = serialization.msgpack_restore(Path(params_path).read_bytes())
        actor = jax.tree_util.tree_map(jnp.asarray, blob["actor"])
    else:
        actor = tr.policy_params(st)
    times = []  # the first includes the compile of the chunk program; later ones are warm
    for _ in range(max(1, repeats)):
        t0 = time.perf_counter()
        res = evaluate.evaluate_grid(ev, actor, 0, points_per_dim=ppd, episodes=episodes, key=jax.random.key(1), chunk_size=chunk)
        times.append(time.perf_counter() - t0)
    dt = times[-1]
    steps = int(res.points.shape[0]) * episodes * env.episode_length
    return {
        "kind": "eval", "env": env_name, "points": int(res.points.shape[0]), "episodes": episodes, "time_s": round(dt, 2),
        "times_s": [round(t, 2) for t in times], "first_includes_compile": True,
        "policy": params_path or "random init", "chunk_size": res.chunk_size,
        "env_steps_per_s_if_all_1000": steps / dt, "peak_bytes_so_far": _peak_bytes(),
        "worst": float(res.worst), "average": float(res.average),
    }


def _parse_variant(text: str) -> dict:
    """``update_unroll=5,fused_adam=true`` -> config overrides (typed by the Config schema)."""
    from expectjax import config as config_lib

    if text in ("", "base"):
        return {}
    pairs = [kv for kv in text.split(",") if kv]
    c = config_lib.parse(pairs)
    return {k: getattr(c, k) for k in (kv.split("=", 1)[0] for kv in pairs)}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default="hopper3,ant3")
    p.add_argument("--runs", default="1,10,40,200")
    p.add_argument("--num-envs", default="1,10,100")
    p.add_argument("--iters", type=int, default=20)
    p.add_argument("--hidden", default="400,300")
    p.add_argument("--solver-iterations", type=int, default=None)
    p.add_argument("--ls-iterations", type=int, default=None)
    p.add_argument("--variant", action="append", default=[],
                   help="extra rows with these config overrides (e.g. update_unroll=5,fused_adam=true) "
                        "for every configuration but the naive one; repeatable")
    p.add_argument("--variant-only-runs", default=None, help="restrict variant rows to these R (e.g. 40,200)")
    p.add_argument("--variant-only-num-envs", default=None, help="restrict variant rows to these num_envs (e.g. 100)")
    p.add_argument("--eval", action="store_true", help="also time the 1000-point x 30-episode grid (first env)")
    p.add_argument("--eval-points", type=int, default=1000)
    p.add_argument("--eval-episodes", type=int, default=30)
    p.add_argument("--eval-chunk", type=int, default=None)
    p.add_argument("--eval-params", default=None, help="a params/run*.msgpack of a trained policy (else random init)")
    p.add_argument("--eval-repeats", type=int, default=1, help="time the grid this many times (the first compiles)")
    p.add_argument("--skip-train", action="store_true", help="only the evaluation (with --eval)")
    p.add_argument("--precompile", type=int, default=0, metavar="N",
                   help="first compile every training configuration in N parallel processes into a persistent "
                        "compilation cache (JAX_COMPILATION_CACHE_DIR, default /tmp/expectjax-jax-cache); "
                        "timings then run one at a time, and compile_s becomes the cache load")
    p.add_argument("--wait-file", default=None, help="after compiling, wait until this file exists before timing")
    p.add_argument("--compile-only", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--only", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--skip-naive", action="store_true",
                   help="no naive row (a second process of the same call, e.g. under other XLA_FLAGS)")
    p.add_argument("--quick", action="store_true", help="tiny sizes for a CPU")
    p.add_argument("--out", default="experiments/results/bench.json")
    a = p.parse_args(argv)
    if a.precompile or a.compile_only:
        precompile.enable_cache()
    import jax

    envs_ = a.envs.split(",")
    runs = [int(x) for x in a.runs.split(",")]
    nes = [int(x) for x in a.num_envs.split(",")]
    hidden = [int(x) for x in a.hidden.split(",")]
    extra = {k: v for k, v in dict(solver_iterations=a.solver_iterations, ls_iterations=a.ls_iterations).items() if v is not None}
    if a.quick:
        envs_, runs, nes, a.iters, hidden = envs_[:1], [1, 2], [1, 10], 2, [32, 32]
        a.eval_points, a.eval_episodes = 8, 2
    variants = [_parse_variant(v) for v in a.variant]
    vruns = None if a.variant_only_runs is None else {int(x) for x in a.variant_only_runs.split(",")}
    vnes = None if a.variant_only_num_envs is None else {int(x) for x in a.variant_only_num_envs.split(",")}
    # order: the naive rows, then each (env, R, num_envs) that has variants with its variants (the
    # before/after pairs, most wanted if a run is cut short), then the rest of the grid
    naive_cfgs = [] if a.skip_naive else [(e, 1, 1, {}) for e in envs_]
    grid = [(e, r, n) for e in envs_ for r in runs for n in nes if (r, n) != (1, 1)]
    with_v = [g for g in grid if variants and (vruns is None or g[1] in vruns) and (vnes is None or g[2] in vnes)]
    configs = naive_cfgs + [(*g, v) for g in with_v for v in [{}] + variants] + [(*g, {}) for g in grid if g not in with_v]
    if a.skip_train:
        configs = []
    if a.compile_only:  # a precompile worker: one configuration, nothing run
        e, r, n, v = configs[a.only]
        print(json.dumps(compile_train(e, r, n, a.iters, hidden, {**extra, **v})), flush=True)
        return 0
    rows = []
    meta = {
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "device": str(jax.devices()[0]),
        "device_kind": getattr(jax.devices()[0], "device_kind", "?"), "jax": jax.__version__, "hidden": hidden, "extra": extra,
        "argv": argv, "xla_flags": os.environ.get("XLA_FLAGS", ""),
    }

    def save():
        from expectjax.io import write_json_atomic

        write_json_atomic(a.out, {"meta": meta, "rows": rows})

    if a.precompile and configs:
        pre, wall = precompile.run_workers(__file__, argv, len(configs), a.precompile)
        meta["precompile"] = {"workers": a.precompile, "wall_s": wall, "rows": pre}
        print(f"precompiled {len(configs)} configurations in {meta['precompile']['wall_s']} s", flush=True)
        save()
    precompile.wait_for(a.wait_file)
    for e, r, n, v in configs:
        try:
            row = bench_train(e, r, n, a.iters if n > 1 else max(2, a.iters // 4), hidden, {**extra, **v})
        except Exception as ex:  # e.g. out of memory: record and go on
            row = {"kind": "train", "env": e, "runs": r, "num_envs": n, "error": f"{type(ex).__name__}: {str(ex)[:300]}"}
        row["variant"] = ",".join(f"{k}={val}" for k, val in v.items()) or "base"
        rows.append(row)
        print(json.dumps(row), flush=True)
        save()
    if a.eval:
        try:
            row = bench_eval(envs_[0], a.eval_points, a.eval_episodes, hidden, a.eval_chunk, a.eval_params, a.eval_repeats)
        except Exception as ex:
            row = {"kind": "eval", "env": envs_[0], "error": f"{type(ex).__name__}: {str(ex)[:300]}"}
        rows.append(row)
        print(json.dumps(row), flush=True)
    naive = {r["env"]: r for r in rows if r.get("kind") == "train" and r["runs"] == 1 and r["num_envs"] == 1 and "error" not in r}
    for r in rows:
        if r.get("kind") == "train" and "error" not in r and r["env"] in naive:
            r["x_naive_total"] = r["env_steps_per_s_total"] / naive[r["env"]]["env_steps_per_s_total"]
    save()
    print(f"\n{meta['device_kind']}  jax {meta['jax']}  {meta['date']}")
    print(f"{'env':10} {'R':>4} {'nenv':>5} {'variant':>28} {'compile s':>9} {'ms/iter':>8} {'steps/s total':>14} {'per run':>9} "
          f"{'x naive':>8} {'peak GB':>8}")
    for r in rows:
        if r.get("kind") != "train":
            continue
        if "error" in r:
            print(f"{r['env']:10} {r['runs']:>4} {r['num_envs']:>5} {r['variant']:>28}  ERROR {r['error'][:80]}")
            continue
        pk = r["peak_bytes_so_far"]
        print(f"{r['env']:10} {r['runs']:>4} {r['num_envs']:>5} {r['variant']:>28} {r['compile_s']:>9.1f} {r['ms_per_iteration']:>8.1f} "
              f"{r['env_steps_per_s_total']:>14,.0f} {r['env_steps_per_s_per_run']:>9,.0f} {r.get('x_naive_total', float('nan')):>8.1f} "
              f"{(pk or 0) / 1e9:>8.2f}")
    for r in rows:
        if r.get("kind") == "eval":
            print("eval:", json.dumps(r))
    return 0


if __name__ == "__main__":
    sys.exit(main())
