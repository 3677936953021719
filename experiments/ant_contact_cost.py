"""Cost of Ant's contact forces (``use_contact_forces=True``: ``mjx.rne_postconstraint`` after the
physics steps, 84 more observations, the contact cost) per env step.

Times the jitted ``lax.scan`` of ``--scan-steps`` batched steps of ``vmap(env.step)`` over N
slots (uniform random actions, reference omega of ant1), with and without contact forces, after
a warm-up call, best of ``--repeats``.

    nice -n 10 python experiments/ant_contact_cost.py --num-envs 1,16
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), ".."))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from expectjax import envs  # noqa: E402


def program(env, n, scan_steps):
    lo, hi = (np.asarray(x, np.float32) for x in env.sys.mj_model.actuator_ctrlrange.T)
    omegas = jnp.broadcast_to(jnp.asarray(env.uset.reference), (n, env.uset.dim))
    reset = jax.jit(jax.vmap(env.reset))

    @jax.jit
    def rollout(states, key):
        def body(s, k):
            a = jax.random.uniform(k, (n, env.action_size), minval=lo, maxval=hi)
            s = jax.vmap(env.step)(s, a)
            return s, s.reward
        return jax.lax.scan(body, states, jax.random.split(key, scan_steps))

    return reset(jax.random.split(jax.random.PRNGKey(0), n), omegas), rollout


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--num-envs", default="1,16")
    p.add_argument("--scan-steps", type=int, default=20)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args(argv)
    rows = []
    for n in [int(x) for x in a.num_envs.split(",")]:
        for contact in (False, True):
            env = envs.make("ant1", use_contact_forces=contact)
            states, rollout = program(env, n, a.scan_steps)
            t0 = time.perf_counter()
            states, r = jax.block_until_ready(rollout(states, jax.random.PRNGKey(1)))
            first = time.perf_counter() - t0
            best = np.inf
            for k in range(a.repeats):
                t0 = time.perf_counter()
                states, r = jax.block_until_ready(rollout(states, jax.random.PRNGKey(2 + k)))
                best = min(best, time.perf_counter() - t0)
            row = dict(num_envs=n, use_contact_forces=contact, obs=env.observation_size,
                       ms_per_batched_step=1e3 * best / a.scan_steps, compile_and_first_s=round(first, 1),
                       finite=bool(np.isfinite(np.asarray(r)).all()), device=str(jax.devices()[0]))
            rows.append(row)
            print(json.dumps(row), flush=True)
    for n in sorted({r["num_envs"] for r in rows}):
        off, on = (next(r for r in rows if r["num_envs"] == n and r["use_contact_forces"] == c) for c in (False, True))
        print(f"N={n}: {off['ms_per_batched_step']:.2f} ms without, {on['ms_per_batched_step']:.2f} ms with contact "
              f"forces per batched step (+{100 * (on['ms_per_batched_step'] / off['ms_per_batched_step'] - 1):.0f}%)")


if __name__ == "__main__":
    main()
