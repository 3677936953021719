"""What the collector's per-step resets cost: one batched env step with and without them.

    python experiments/probes/reset_probe.py --env hopper --runs 2 --num-envs 100,1 --steps 10

Every collector step (``expectjax/algos/collector.py``) builds a fresh env state for every slot
(``reset_slots``: ``vmap(env.reset)``) and keeps it where the slot's episode ended, because a
branch on "is any slot done" becomes a select of both branches once the training program is
vmapped over runs. This times, per configuration (R runs vmapped, N slots per run, ExpectRL's
acting policy, learning on):

* ``step``: ``lax.scan`` of ``--steps`` collector steps, exactly as training runs them;
* ``no_reset``: the same scan with ``env.reset`` replaced by a constant state of the same
  structure (the select is kept), so ``step - no_reset`` is what computing the resets costs;
* ``reset``: ``reset_slots`` alone for every slot.

The share printed is ``(step - no_reset) / step``: a difference of two timings, so only on an
idle machine. Medians of ``--repeats`` calls after a warm-up call. ``--reset-only`` times
``reset_slots`` alone (a short compile). ``--train`` times the training chunk with
``batched_resets`` off and on (2 gradient steps an iteration, so that collection dominates) and
checks that the two trained states are equal bit for bit.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from datetime import datetime, timezone
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))


class _ConstantReset:
    """The env with ``reset`` replaced by a constant state of the same structure."""

    def __init__(self, env, template):
        self._env, self._template = env, template

    def __getattr__(self, name):
        return getattr(self._env, name)

    def reset(self, key, omega=None):
        import jax

        return jax.tree_util.tree_map(lambda x: x, self._template)


def _median_time(f, *args, repeats: int) -> float:
    import jax

    jax.block_until_ready(f(*args))  # warm-up (compile)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(f(*args))
        times.append(time.perf_counter() - t0)
    return sorted(times)[len(times) // 2]


def probe(env_name: str, runs: int, num_envs: int, steps: int, hidden, repeats: int, reset_only: bool = False) -> dict:
    import jax
    import jax.numpy as jnp

    from expectjax import config as config_lib
    from expectjax.algos.collector import make_collector
    from expectjax.envs.registry import make_env
    from expectjax.train import make_train

    c = config_lib.make(env=env_name, algo="expectrl", alpha=[0.3], seeds=runs, num_envs=num_envs, learning_starts=0,
                        hidden=hidden, progress=False, tensorboard=False)
    env = make_env(c)
    tr = make_train(c, env)
    keys = jnp.stack([jax.random.key(s) for s in range(runs)])
    state = jax.jit(jax.vmap(tr.init))(keys, tr.hyper([0.3] * runs))
    template = jax.tree_util.tree_map(lambda x: x[0, 0], state.env_state)  # one slot's state, run 0
    cols = {"step": make_collector(env, tr.learner, num_envs),
            "no_reset": make_collector(_ConstantReset(env, template), tr.learner, num_envs)}
    step_keys = jax.vmap(lambda k: jax.random.split(k, steps))(keys)
    row = {"env": env_name, "runs": runs, "num_envs": num_envs, "steps": steps, "hidden": list(hidden)}
    for name, col in ([] if reset_only else cols.items()):
        def scan(ts, ks, col=col):
            ts, (_, _, n_done) = jax.lax.scan(lambda ts, k: col.step(ts, k, jnp.bool_(False)), ts, ks)
            return ts.env_state.obs, jnp.sum(n_done)

        f = jax.jit(jax.vmap(scan))
        t0 = time.perf_counter()
        f.lower(state, step_keys).compile()
        row[f"{name}_compile_s"] = round(time.perf_counter() - t0, 1)
        row[f"{name}_ms"] = 1000 * _median_time(f, state, step_keys, repeats=repeats) / steps
    col = cols["step"]
    # the whole state is returned: with only obs, XLA would drop the physics forward of the reset
    reset = jax.jit(jax.vmap(lambda ts, k: col.reset_slots(ts.learner, ts.slots, k, jnp.bool_(False))))
    row["reset_ms"] = 1000 * _median_time(reset, state, keys, repeats=repeats)
    if not reset_only:
        row["reset_share"] = (row["step_ms"] - row["no_reset_ms"]) / row["step_ms"]
    return row


def train_pair(env_name: str, runs: int, num_envs: int, iters: int, hidden, repeats: int) -> dict:
    """The training chunk with batched_resets off and on (learning after 2 iterations, 2
    gradient steps an iteration, so that collection dominates): ms per iteration of each and
    whether the trained states are equal bit for bit."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from expectjax import config as config_lib
    from expectjax.envs.registry import make_env
    from expectjax.train import make_train

    def raw(x):
        return jax.random.key_data(x) if jnp.issubdtype(x.dtype, jax.dtypes.prng_key) else x

    row, states = {"kind": "train", "env": env_name, "runs": runs, "num_envs": num_envs, "iters": iters, "hidden": list(hidden)}, []
    for b in (False, True):
        c = config_lib.make(env=env_name, algo="expectrl", alpha=[0.3], seeds=runs, num_envs=num_envs, learning_starts=200,
                            gradient_steps=2, batch_size=16, buffer_size=2000, hidden=hidden, steps=100 * (1 + iters * repeats),
                            progress=False, tensorboard=False, batched_resets=b)
        tr = make_train(c, make_env(c))
        keys = jnp.stack([jax.random.key(s) for s in range(runs)])
        init, chunk = jax.jit(jax.vmap(tr.init)), jax.jit(jax.vmap(tr.chunk, in_axes=(0, None, None)))
        t0 = time.perf_counter()
        st, _ = chunk(init(keys, tr.hyper([0.3] * runs)), 0, 1)
        jax.block_until_ready(st)
        row[f"batched_resets_{b}_compile_s"] = round(time.perf_counter() - t0, 1)
        times = []
        for i in range(repeats):
            t0 = time.perf_counter()
            st, _ = chunk(st, 1 + iters * i, iters)
            jax.block_until_ready(st)
            times.append(1000 * (time.perf_counter() - t0) / iters)
        row[f"batched_resets_{b}_ms_per_iteration"] = [round(t, 1) for t in times]
        states.append(jax.tree_util.tree_leaves(jax.device_get(st)))
    row["states_equal"] = all(bool(np.array_equal(raw(x), raw(y))) for x, y in zip(*states))
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--env", default="hopper")
    p.add_argument("--runs", type=int, default=2)
    p.add_argument("--num-envs", default="100,1")
    p.add_argument("--steps", type=int, default=10, help="collector steps per timed call")
    p.add_argument("--hidden", default="400,300")
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--reset-only", action="store_true", help="time reset_slots alone (no collector step)")
    p.add_argument("--train", action="store_true",
                   help="time the training chunk with batched_resets off and on instead, and compare the states")
    p.add_argument("--iters", type=int, default=2, help="iterations per timed chunk call (--train)")
    p.add_argument("--out", default="experiments/results/reset_probe.json")
    a = p.parse_args(argv)
    import expectjax  # noqa: F401  (first: it may add an XLA flag before jax starts)
    import jax

    from expectjax.io import write_text_atomic

    hidden = [int(x) for x in a.hidden.split(",")]
    meta = {"device": str(jax.devices()[0].device_kind), "jax": jax.__version__,
            "date": datetime.now(timezone.utc).isoformat(timespec="seconds"), "argv": sys.argv[1:] if argv is None else argv}
    rows = []
    for n in [int(x) for x in a.num_envs.split(",")]:
        if a.train:
            row = train_pair(a.env, a.runs, n, a.iters, hidden, a.repeats)
            rows.append(row)
            write_text_atomic(Path(a.out), json.dumps({**meta, "rows": rows}, indent=1))
            print(json.dumps(row), flush=True)
            continue
        row = probe(a.env, a.runs, n, a.steps, hidden, a.repeats, a.reset_only)
        rows.append(row)
        write_text_atomic(Path(a.out), json.dumps({**meta, "rows": rows}, indent=1))
        if a.reset_only:
            print(f"{a.env} R={a.runs} N={n}: reset_slots alone {row['reset_ms']:.2f} ms", flush=True)
            continue
        print(f"{a.env} R={a.runs} N={n}: step {row['step_ms']:.2f} ms, without resets {row['no_reset_ms']:.2f} ms, "
              f"reset_slots alone {row['reset_ms']:.2f} ms; resets' share {100 * row['reset_share']:.1f}%", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
