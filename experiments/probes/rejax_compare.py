"""Side by side with Rejax's TD3 (pure JAX, vmapped): same seeds, same steps, same Brax hopper.

    python experiments/probes/rejax_compare.py --seeds 40 --steps 100000 --out $OUT/rejax.json

Rejax (`rejax` from PyPI, with distrax, gymnax, tfp-nightly) steps `brax.envs.create("hopper")`
(Brax's own hopper model and default pipeline, not MJX); its TD3 collects one transition per
env and takes one gradient step per transition (UTD 1), bootstrapping with (1 - done) where done
includes time-outs. We run our trainer on the SAME Brax env through a small adapter (our API:
reset(key, omega), no auto-reset, truncation flagged so time-outs bootstrap), and on our
Gymnasium-parity MJX hopper, all at UTD 1: on the Brax hopper at num_envs 1 (the paper's
sequencing) and at --num-envs (the fast setting), on ours at --num-envs. Rejax's TD3 fixes its
networks at 64 x 64 (swish), so ours default to --hidden 64,64 here. Compile time is reported
apart from the timed run; ``--precompile N`` compiles the rows first in N processes (keep N
small: experiments/probes/precompile.py). Needs, beside expectjax: rejax 0.1.3, gymnax 0.0.9
(1.0 breaks rejax), distrax, tfp-nightly, dm-tree, gast, decorator, six; as wheels:
``pip download --no-deps -d .whl_extra --python-version 3.12 --only-binary=:all: rejax==0.1.3
gymnax==0.0.9 distrax tfp-nightly dm-tree gast decorator six``, then install from ``.whl_extra``
on a machine without network access.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
from experiments.probes import precompile  # noqa: E402

if precompile.wants_cache(sys.argv):  # before jax is imported
    precompile.enable_cache()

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


def time_ours(env, seeds: int, steps: int, num_envs: int, hidden, compile_only: bool = False) -> dict:
    from expectjax import config as config_lib
    from expectjax.train import make_train

    c = config_lib.make(env="hopper", algo="td3", seeds=seeds, steps=steps, num_envs=num_envs, learning_starts=1000,
                        hidden=hidden, progress=False, tensorboard=False)
    tr = make_train(c, env)
    keys = jnp.stack([jax.random.key(s) for s in range(seeds)])
    alphas = tr.hyper([None] * seeds)  # td3 sweeps nothing: {}
    init = jax.jit(jax.vmap(tr.init))
    chunk = jax.jit(jax.vmap(tr.chunk, in_axes=(0, None, None)), donate_argnums=0)
    n_it = steps // c.train_freq
    t0 = time.perf_counter()
    if compile_only:
        init.lower(keys, alphas).compile()
        chunk.lower(jax.eval_shape(init, keys, alphas), 0, n_it).compile()
        return {"compile_s": round(time.perf_counter() - t0, 1)}
    st = init(keys, alphas)
    compiled = chunk.lower(jax.eval_shape(init, keys, alphas), 0, n_it).compile()  # as the precompile worker lowers it
    compile_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    st, m = compiled(st, 0, n_it)
    jax.block_until_ready(st)
    dt = time.perf_counter() - t0
    return {"engine": "expectjax td3", "num_envs": num_envs, "seeds": seeds, "steps": steps, "hidden": list(hidden),
            "compile_s (cache load if precompiled)": round(compile_s, 1),
            "time_s": round(dt, 2), "env_steps_per_s_total": seeds * steps / dt,
            "last_chunk_return_mean": float(np.nanmean(np.asarray(m["return"])))}


def _import_rejax_td3():
    """rejax's TD3, importable on a machine without seaborn: gymnax 0.0.9 imports it at package
    import for its Pong renderer, which TD3 on a Brax env never uses; where seaborn is missing,
    an empty module stands in (six, which tfp needs for real, is carried as a wheel)."""
    import importlib.util
    import types

    if "seaborn" not in sys.modules and importlib.util.find_spec("seaborn") is None:
        sys.modules["seaborn"] = types.ModuleType("seaborn")
    from rejax import TD3

    return TD3


def time_rejax(seeds: int, steps: int, hidden, compile_only: bool = False) -> dict:
    TD3 = _import_rejax_td3()

    # Rejax's TD3 fixes its networks at 64 x 64 (swish); UTD 1: one env, one gradient step per step
    algo = TD3.create(env="brax/hopper", total_timesteps=steps, eval_freq=steps, skip_initial_evaluation=True,
                      num_envs=1, num_epochs=1, fill_buffer=1000, buffer_size=300_000, batch_size=100,
                      learning_rate=3e-4, exploration_noise=0.1, policy_delay=2)
    keys = jax.random.split(jax.random.PRNGKey(0), seeds)
    # Timed: training only. Rejax evaluates inside train() (128 episodes of up to 1000 sequential
    # steps per eval_freq); ours evaluates outside its timed chunks, so Rejax's callback is a
    # no-op in the timed program and its own evaluation runs once afterwards, untimed.
    timed = algo.replace(eval_callback=lambda a, ts, rng: jnp.zeros(()))
    train = jax.jit(jax.vmap(timed.train))
    t0 = time.perf_counter()
    compiled = train.lower(keys).compile()
    compile_s = time.perf_counter() - t0
    if compile_only:
        return {"compile_s": round(compile_s, 1)}
    t0 = time.perf_counter()
    ts, _ = compiled(keys)
    jax.block_until_ready(ts)
    dt = time.perf_counter() - t0
    _, returns = jax.jit(jax.vmap(lambda t, k: algo.eval_callback(algo, t, k)))(ts, keys)  # (lengths, returns)
    return {"engine": "rejax td3", "num_envs": 1, "seeds": seeds, "steps": steps, "hidden": [64, 64],
            "compile_s (cache load if precompiled)": round(compile_s, 1),
            "time_s (training only)": round(dt, 2), "env_steps_per_s_total": seeds * steps / dt,
            "final_eval_return_mean (128 episodes, rejax's evaluate)": float(np.asarray(returns).mean())}


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, default=40)
    p.add_argument("--steps", type=int, default=100_000)
    p.add_argument("--num-envs", type=int, default=100)
    p.add_argument("--hidden", default="64,64", help="ours; Rejax's TD3 is fixed at 64,64")
    p.add_argument("--skip-rejax", action="store_true")
    p.add_argument("--precompile", type=int, default=0, metavar="N",
                   help="compile every row first in N parallel processes into a persistent compilation cache")
    p.add_argument("--wait-file", default=None, help="after compiling, wait until this file exists before timing")
    p.add_argument("--compile-only", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--only", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--out", default="experiments/results/rejax_compare.json")
    a = p.parse_args(argv)
    hidden = [int(x) for x in a.hidden.split(",")]
    from expectjax import envs

    specs = [] if a.skip_rejax else [("rejax td3 (brax hopper)", lambda co: time_rejax(a.seeds, a.steps, hidden, co))]
    for ne in (1, a.num_envs):
        specs.append((f"ours brax hopper ne={ne}", lambda co, ne=ne: {**time_ours(BraxAdapter("hopper"), a.seeds, a.steps, ne, hidden, co),
                                                                      "env": "brax hopper"}))
    specs.append(("ours mjx hopper", lambda co: {**time_ours(envs.make("hopper"), a.seeds, a.steps, a.num_envs, hidden, co),
                                                 "env": "expectjax hopper (gym-v4 parity, MJX)"}))
    if a.compile_only:
        print(json.dumps({"name": specs[a.only][0], **specs[a.only][1](True)}), flush=True)
        return 0
    meta = {"device": str(jax.devices()[0]), "jax": jax.__version__, "date": time.strftime("%Y-%m-%d %H:%M"), "argv": argv}
    rows = []

    def save():
        from expectjax.io import write_json_atomic

        write_json_atomic(a.out, {"meta": meta, "rows": rows})

    if a.precompile:
        pre, wall = precompile.run_workers(__file__, argv, len(specs), a.precompile)
        meta["precompile"] = {"workers": a.precompile, "wall_s": wall, "rows": pre}
        print(f"precompiled {len(specs)} rows in {meta['precompile']['wall_s']} s", flush=True)
        save()
    precompile.wait_for(a.wait_file)
    for name, fn in specs:
        try:
            r = {"name": name, **fn(False)}
        except Exception as e:  # keep going: one failure must not lose the other figures
            r = {"name": name, "error": f"{type(e).__name__}: {str(e)[:400]}"}
        rows.append(r)
        print(json.dumps(r), flush=True)
        save()
    print(f"\n{meta}")
    for r in rows:
        print(f"{r['name']:28} {r.get('env', 'brax hopper'):40} num_envs={r.get('num_envs', '-')!s:>4} "
              f"{r.get('env_steps_per_s_total', float('nan')):>12,.0f} steps/s  {r.get('error', '')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
