"""Side by side with Rejax's TD3 (pure JAX, vmapped): same seeds, same steps, same Brax hopper.

    python experiments/rejax_compare.py --seeds 40 --steps 100000 --out $OUT/rejax.json

Rejax (`rejax` from PyPI, with distrax, gymnax, tfp-nightly) steps `brax.envs.create("hopper")`
(Brax's own hopper model and default pipeline, not MJX); its TD3 collects one transition per
env and takes one gradient step per transition (UTD 1), bootstrapping with (1 - done) where done
includes time-outs. We run our trainer on the SAME Brax env through a small adapter (our API:
reset(key, omega), no auto-reset, truncation flagged so time-outs bootstrap), and on our
Gymnasium-parity MJX hopper, both at UTD 1, each at num_envs 1 (the paper's sequencing) and at
--num-envs (the fast setting). Compile time is reported apart from the timed run.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import jax
import jax.numpy as jnp
import numpy as np


class BraxAdapter:
    """A Brax env (no wrappers) with expectjax's env API and a 1000-step time limit."""

    def __init__(self, name: str = "hopper", episode_length: int = 1000):
        from brax import envs as brax_envs

        from expectjax.envs import uncertainty_set

        self.env = brax_envs.get_environment(name)
        self.sys = self.env.sys
        self.episode_length = episode_length
        self.observation_size = self.env.observation_size
        self.action_size = self.env.action_size
        self.uset = uncertainty_set("hopper")  # the empty set: D = 0, apply is the identity

    def reset(self, key, omega=None):
        s = self.env.reset(key)
        info = {**s.info, "truncation": jnp.zeros(()), "steps": jnp.zeros((), jnp.int32), "omega": jnp.zeros((0,))}
        return s.replace(info=info)

    def step(self, state, action):
        s = self.env.step(state, action)
        steps = state.info["steps"] + 1
        trunc = (steps >= self.episode_length).astype(jnp.float32) * (1.0 - s.done)
        info = {**s.info, "steps": steps, "truncation": trunc, "omega": state.info["omega"]}
        return s.replace(done=jnp.maximum(s.done, trunc), info=info)


def time_ours(env, seeds: int, steps: int, num_envs: int, hidden) -> dict:
    from expectjax import config as config_lib
    from expectjax.train import make_train

    c = config_lib.make(env="hopper", algo="td3", seeds=seeds, steps=steps, num_envs=num_envs, learning_starts=1000,
                        hidden=hidden, progress=False, tensorboard=False)
    tr = make_train(c, env)
    keys = jnp.stack([jax.random.key(s) for s in range(seeds)])
    st = jax.jit(jax.vmap(tr.init))(keys, jnp.full((seeds,), 0.5))
    chunk = jax.jit(jax.vmap(tr.chunk, in_axes=(0, None, None)), donate_argnums=0)
    n_it = steps // c.train_freq
    t0 = time.perf_counter()
    compiled = chunk.lower(st, 0, n_it).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    st, m = compiled(st, 0, n_it)
    jax.block_until_ready(st)
    dt = time.perf_counter() - t0
    return {"engine": "expectjax td3", "num_envs": num_envs, "seeds": seeds, "steps": steps, "compile_s": round(compile_s, 1),
            "time_s": round(dt, 2), "env_steps_per_s_total": seeds * steps / dt,
            "final_return_mean": float(np.nanmean(np.asarray(m["return"])))}


def time_rejax(seeds: int, steps: int, hidden) -> dict:
    from rejax import TD3

    algo = TD3.create(env="brax/hopper", total_timesteps=steps, eval_freq=steps, skip_initial_evaluation=True,
                      num_envs=1, num_epochs=1, fill_buffer=1000, buffer_size=300_000, batch_size=100,
                      learning_rate=3e-4, exploration_noise=0.1, policy_delay=2)
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    train = jax.jit(jax.vmap(algo.train))
    t0 = time.perf_counter()
    compiled = train.lower(keys).compile()
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    ts, ev = compiled(keys)
    jax.block_until_ready(ts)
    dt = time.perf_counter() - t0
    ret = np.asarray(ev[1]) if isinstance(ev, (tuple, list)) else np.asarray(jax.tree_util.tree_leaves(ev)[-1])
    return {"engine": "rejax td3", "num_envs": 1, "seeds": seeds, "steps": steps, "compile_s": round(compile_s, 1),
            "time_s (incl. its one final 128-episode evaluation)": round(dt, 2), "env_steps_per_s_total": seeds * steps / dt,
            "final_eval_return_mean": float(ret.mean())}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=40)
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--num-envs", type=int, default=100)
    p.add_argument("--hidden", default="400,300")
    p.add_argument("--skip-rejax", action="store_true")
    p.add_argument("--out", default="experiments/results/rejax_compare.json")
    a = p.parse_args(argv)
    hidden = [int(x) for x in a.hidden.split(",")]
    rows = []

    def record(fn, *args):
        try:
            r = fn(*args)
        except Exception as e:  # keep going: one failure must not lose the other figures
            r = {"engine": getattr(fn, "__name__", "?"), "error": f"{type(e).__name__}: {str(e)[:400]}"}
        rows.append(r)
        print(json.dumps(r), flush=True)

    if not a.skip_rejax:
        record(time_rejax, a.seeds, a.steps, hidden)
    from expectjax import envs

    brax_hopper = BraxAdapter("hopper")
    for ne in (1, a.num_envs):
        record(lambda *x: {**time_ours(*x), "env": "brax hopper"}, brax_hopper, a.seeds, a.steps, ne, hidden)
    ours = envs.make("hopper")
    record(lambda *x: {**time_ours(*x), "env": "expectjax hopper (gym-v4 parity, MJX)"}, ours, a.seeds, a.steps, a.num_envs, hidden)
    meta = {"device": str(jax.devices()[0]), "jax": jax.__version__, "date": time.strftime("%Y-%m-%d")}
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    Path(a.out).write_text(json.dumps({"meta": meta, "rows": rows}, indent=2))
    print(f"\n{meta}")
    for r in rows:
        print(f"{r.get('engine', '?'):16} {r.get('env', 'brax hopper'):40} num_envs={r.get('num_envs', '-')!s:>4} "
              f"{r.get('env_steps_per_s_total', float('nan')):>12,.0f} steps/s  {r.get('error', '')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
