"""The update alone: ms per gradient step of R vmapped TD3 learners, no env in the timed program.

    python experiments/probes/update_probe.py --runs 1,40,200 --variant base --variant update_unroll=5 \
        --out $OUT/update.json
    python experiments/probes/update_probe.py --quick          # tiny, for a CPU

Each row builds the learner of ``bench.py`` (ExpectRL, hopper3's observation and action sizes,
paper hyperparameters: batch 100, policy delay 2, [400, 300]) for R runs, fills every run's
replay buffer with random transitions, and times one jitted program that is exactly the
learning half of a training iteration: ``vmap`` over runs of ``Trainer.learn`` (the scan of
gradient_steps / policy_delay delay cycles that training runs), state donated. It compiles in seconds (no
MJX), so one short GPU job can time many variants; training's ``ms / iteration`` minus this is
the collection's share. The memory-traffic floor printed beside each row counts, per run and
gradient step, the parameter, gradient, Adam-moment and target bytes that must move
(read + write) -- a lower bound that ignores activations and launch latency.

The floor's bytes are those of the tensors as the learner state holds them, read from the
state (:func:`floor_bytes_per_grad_step`): the parameters' and target networks' dtype, which
the gradients (jax's cotangents take their primal's dtype) and Adam's moments (optax's default
``mu_dtype``: the parameters') share -- checked, not assumed. ``compute_dtype=bfloat16`` does
not change it: the parameters stay float32 master weights (flax ``param_dtype``), so do their
gradients, Adam's moments and the targets; only the matmuls' operands (the weights cast to
bfloat16 at each use, the activations) and their results are bfloat16, and those casts, like
the activations, are outside the floor (a matmul can read the float32 weights and convert them
as it loads). Each row records both dtypes (``param_dtype``, ``compute_dtype``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from experiments.probes.bench import _parse_variant, _peak_bytes  # noqa: E402  (neither imports jax at import)


def floor_bytes_per_grad_step(learner, runs: int, policy_delay: int) -> tuple[int, str]:
    """``(bytes, dtype)``: the memory-traffic floor per run and gradient step of a TD3-family
    learner state ``learner`` (arrays or ``jax.ShapeDtypeStruct``s, leading axis ``runs``) and
    the dtype its parameters are held in. Every critic step: Adam reads and writes the critic's
    parameters, gradients and two moments (8 passes) and the targets read both target networks
    once; every ``policy_delay``-th step adds the actor's 8 passes and the Polyak update of both
    targets (read online, read target, write target). Activations and the replay gather are left
    out: a floor, not a model."""
    import jax
    import jax.numpy as jnp

    def leaves(tree):
        return [x for x in jax.tree_util.tree_leaves(tree) if jnp.issubdtype(x.dtype, jnp.floating)]

    params = leaves((learner.critic, learner.actor, learner.critic_targ, learner.actor_targ))
    dtypes = {str(x.dtype) for x in params + leaves((learner.critic_opt, learner.actor_opt))}
    if len(dtypes) != 1:  # the passes below count every tensor at one itemsize
        raise ValueError(f"parameters, targets and Adam moments in more than one dtype: {sorted(dtypes)}")

    def nbytes(tree):
        return sum(x.size * x.dtype.itemsize for x in leaves(tree)) // runs

    b_critic, b_actor = nbytes(learner.critic), nbytes(learner.actor)
    total = 8 * b_critic + (b_critic + b_actor) + (8 * b_actor + 3 * (b_actor + b_critic)) / policy_delay
    return int(total), dtypes.pop()


def probe(env_name: str, runs: int, hidden, extra: dict, repeats: int) -> dict:
    import jax
    import jax.numpy as jnp

    from expectjax import config as config_lib
    from expectjax.envs.registry import make_env
    from expectjax.train import make_train

    c = config_lib.make(env=env_name, algo="expectrl", alpha=[0.3], seeds=runs, learning_starts=0,
                        hidden=hidden, progress=False, tensorboard=False, **extra)
    env = make_env(c)
    tr = make_train(c, env)
    keys = jnp.stack([jax.random.key(s) for s in range(runs)])
    alphas = tr.hyper([0.3] * runs)  # the runs' hyperparameter pytree (Trainer.hyper)

    def fill(ts, key):
        r = ts.replay
        ks = jax.random.split(key, 4)
        cap = r.rew.shape[0]
        return ts.replace(replay=r.replace(
            obs=jax.random.normal(ks[0], r.obs.shape), act=jax.random.uniform(ks[1], r.act.shape, minval=-1, maxval=1),
            rew=jax.random.normal(ks[2], r.rew.shape), next_obs=jax.random.normal(ks[3], r.next_obs.shape),
            size=jnp.full((), cap, jnp.int32)))

    def learn(ts, key):  # training's own learning half (Trainer.learn), the critic loss kept
        ts, m = tr.learn(ts, key)
        return ts, m["critic_loss"]

    t0 = time.perf_counter()
    init = jax.jit(jax.vmap(lambda k, a: fill(tr.init(k, a), jax.random.fold_in(k, 1))))
    state = jax.block_until_ready(init(keys, alphas))
    init_s = time.perf_counter() - t0
    step = jax.jit(jax.vmap(learn), donate_argnums=0)
    t0 = time.perf_counter()
    compiled = step.lower(state, keys).compile()
    compile_s = time.perf_counter() - t0
    state, loss = compiled(state, keys)  # warm-up
    jax.block_until_ready(state)
    times = []
    for i in range(repeats):
        k = jax.vmap(lambda kk: jax.random.fold_in(kk, i + 2))(keys)
        t0 = time.perf_counter()
        state, loss = compiled(state, k)
        jax.block_until_ready(loss)
        times.append(time.perf_counter() - t0)
    dt = sorted(times)[len(times) // 2]  # median call
    n_critic, n_actor = (sum(x.size for x in jax.tree_util.tree_leaves(t)) // runs for t in (state.learner.critic, state.learner.actor))
    bytes_step, param_dtype = floor_bytes_per_grad_step(state.learner, runs, c.policy_delay)
    return {
        "env": env_name, "runs": runs, "hidden": list(hidden), "batch_size": c.batch_size,
        "gradient_steps_per_call": c.gradient_steps, "init_s": round(init_s, 2), "compile_s": round(compile_s, 2),
        "ms_per_call": 1000 * dt, "ms_per_grad_step": 1000 * dt / c.gradient_steps,
        "grad_steps_per_s_total": runs * c.gradient_steps / dt, "times_s": [round(t, 5) for t in times],
        "params_per_run": int(n_critic + n_actor), "floor_bytes_per_grad_step_per_run": bytes_step,
        "param_dtype": param_dtype, "compute_dtype": c.compute_dtype,
        "finite": bool(jnp.isfinite(loss).all()), "peak_bytes_so_far": _peak_bytes(),
        **{f"cfg_{k}": v for k, v in extra.items()},
    }


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="hopper3")
    p.add_argument("--runs", default="1,10,40,200")
    p.add_argument("--hidden", default="400,300")
    p.add_argument("--variant", action="append", default=[], help="config overrides, e.g. update_unroll=5,fused_adam=true")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--label", default="", help="a tag for every row (e.g. the XLA_FLAGS of this process)")
    p.add_argument("--quick", action="store_true", help="tiny sizes for a CPU")
    p.add_argument("--out", default="experiments/results/update_probe.json")
    a = p.parse_args(argv)
    import expectjax  # noqa: F401  (first: it may add an XLA flag before jax starts)
    import jax

    from expectjax.io import write_text_atomic

    runs = [int(x) for x in a.runs.split(",")]
    hidden = [int(x) for x in a.hidden.split(",")]
    if a.quick:
        runs, hidden, a.repeats = [1, 4], [64, 64], 2
    variants = a.variant or ["base"]
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    rows = []
    meta = {"device": str(jax.devices()[0].device_kind), "jax": jax.__version__, "label": a.label,
            "date": datetime.now(timezone.utc).isoformat(timespec="seconds")}
    for R in runs:
        for v in variants:
            row = {"variant": v, "label": a.label, **probe(a.env, R, hidden, _parse_variant(v), a.repeats)}
            rows.append(row)
            write_text_atomic(out, json.dumps({**meta, "rows": rows}, indent=1))  # a cut run keeps what it measured
            print(f"R={R:4d} {v:32s} compile {row['compile_s']:6.1f} s  {row['ms_per_grad_step']:.4f} ms/grad step "
                  f"({row['grad_steps_per_s_total']:,.0f} /s total)", flush=True)
    print(f"\n{meta['device']}  jax {meta['jax']}  {a.label}")
    print(f"{'R':>4} {'variant':32} {'compile s':>9} {'ms/grad step':>12} {'grad steps/s':>13} {'floor ms @3TB/s':>15}")
    for r in rows:
        floor = r["runs"] * r["floor_bytes_per_grad_step_per_run"] / 3e12 * 1e3
        print(f"{r['runs']:4d} {r['variant']:32} {r['compile_s']:9.1f} {r['ms_per_grad_step']:12.4f} "
              f"{r['grad_steps_per_s_total']:13,.0f} {floor:15.4f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
