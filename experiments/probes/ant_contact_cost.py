"""Cost of Ant's contact forces (``use_contact_forces=True``: ``mjx.rne_postconstraint`` after the
physics steps, 84 more observations, the contact cost) per env step.

Times the jitted ``lax.scan`` of ``--scan-steps`` batched steps of ``vmap(env.step)`` over N
slots (uniform random actions, reference omega of ant1), with and without contact forces, after
a warm-up call, best of ``--repeats``: env_solver_probe.py's timing loop
(:func:`experiments.probes.env_solver_probe.time_rollouts`), which reports the mean instead.

    nice -n 10 python experiments/probes/ant_contact_cost.py --num-envs 1,16
"""

from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))

import jax  # noqa: E402

from expectjax import envs  # noqa: E402
from experiments.probes.env_solver_probe import time_rollouts  # noqa: E402  (the timing loop of the env-step probes)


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
            t = time_rollouts(env, n, a.scan_steps, a.repeats)
            row = dict(num_envs=n, use_contact_forces=contact, obs=env.observation_size,
                       ms_per_batched_step=1e3 * t["best_s"] / a.scan_steps,
                       compile_and_first_s=round(t["compile_and_first_s"], 1),
                       finite=t["finite"], device=str(jax.devices()[0]))
            rows.append(row)
            print(json.dumps(row), flush=True)
    for n in sorted({r["num_envs"] for r in rows}):
        off, on = (next(r for r in rows if r["num_envs"] == n and r["use_contact_forces"] == c) for c in (False, True))
        print(f"N={n}: {off['ms_per_batched_step']:.2f} ms without, {on['ms_per_batched_step']:.2f} ms with contact "
              f"forces per batched step (+{100 * (on['ms_per_batched_step'] / off['ms_per_batched_step'] - 1):.0f}%)")


if __name__ == "__main__":
    main()
