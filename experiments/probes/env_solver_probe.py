"""Constraint-solver settings of the MJX envs: parity deviation vs Gymnasium and step speed.

(a) Deviation: for each env and each (iterations, ls_iterations), start MJX and Gymnasium's
    CPU env (at the XML's solver settings; HumanoidStandup with Newton instead of PGS) from
    the same MuJoCo state, apply the same uniform-random actions for ``--steps`` env steps
    and report max |obs diff| and max |reward diff| (max over seeds and start states: right
    after reset, and after ``--warmup`` random steps in Gymnasium, which for Hopper/Walker
    usually means lying on the floor with many contacts), both against Gymnasium and
    against MJX at the XML's settings (same engine, same float32: only the solver differs).
(b) Timing: the jitted ``lax.scan`` of ``--scan-steps`` env steps of ``vmap(env.step)``
    over N envs (after a warm-up call, ``block_until_ready``) at the XML's settings and at
    the shipped defaults (``expectjax.envs.SOLVER_DEFAULTS``).

Prints both tables and writes JSON to ``--out``. On a CPU use ``--quick`` (two settings
per env, few steps, N in {1, 4}). Examples::

    python experiments/probes/env_solver_probe.py --quick
    python experiments/probes/env_solver_probe.py --skip-timing              # full deviation grid
    python experiments/probes/env_solver_probe.py --skip-deviation --envs hopper,ant   # on a GPU
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import platform
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))
from experiments.probes import precompile  # noqa: E402

if precompile.wants_cache(sys.argv):  # before jax is imported
    precompile.enable_cache()

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
from brax.envs.base import State  # noqa: E402
from mujoco import mjx  # noqa: E402

from expectjax import envs, mujoco_c  # noqa: E402

GYM_IDS = mujoco_c.GYM_IDS  # engine base env -> Gymnasium id
DEFAULT_OUT = os.path.join("experiments", "results", "env_solver_probe.json")


def xml_settings(name: str) -> tuple[int, int]:
    """(iterations, ls_iterations) of the Gymnasium XML."""
    cls = envs.locomotion.ENV_CLASSES[name]
    m = mujoco.MjModel.from_xml_path(envs.locomotion.gym_asset_path(cls.xml_file))
    return int(m.opt.iterations), int(m.opt.ls_iterations)


def make_gym(name: str, pgs: bool = False):
    """Gymnasium's env at the XML's settings; HumanoidStandup's PGS -> Newton unless pgs."""
    import gymnasium

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = gymnasium.make(GYM_IDS[name])
    if not pgs:
        g.unwrapped.model.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    return g


def state_from_mujoco(env, mj_data) -> State:
    """An env state whose physics is a copy of a MuJoCo ``MjData`` (reference omega)."""
    data = mjx.put_data(env.sys.mj_model, mj_data)
    omega = jnp.asarray(env.uset.reference, jnp.float32)
    zero = jnp.zeros((), jnp.float32)
    state = State(pipeline_state=data, obs=jnp.zeros(env.observation_size), reward=zero,
                  done=zero, metrics={k: zero for k in env.metric_names},
                  info={"steps": jnp.zeros((), jnp.int32), "truncation": zero, "omega": omega})
    # uncommitted like jit outputs (put_data commits its arrays), so jit(step) compiles once
    return jax.device_put(jax.tree.map(np.asarray, state))


def deviation(name, settings, *, steps, seeds, warmup, pgs_reference=False):
    """One row per (iterations, ls_iterations): max deviations from Gymnasium and from MJX
    at the XML's own settings (the latter isolates the effect of the solver settings from
    the engine differences, float32 included)."""
    g = make_gym(name, pgs=pgs_reference)
    u = g.unwrapped
    # reference trajectories, recorded once: start data, actions, obs, rewards
    starts = []
    for seed, w in itertools.product(seeds, warmup):
        rng = np.random.default_rng(1000 * seed + w)
        g.reset(seed=seed)
        for _ in range(w):
            g.step(rng.uniform(g.action_space.low, g.action_space.high))
        start = mujoco.MjData(u.model)
        mujoco.mj_copyData(start, u.model, u.data)
        acts, obs, rews = [], [], []
        for _ in range(steps):
            a = rng.uniform(g.action_space.low, g.action_space.high).astype(np.float32)
            o, r, *_ = g.step(a.astype(np.float64))
            acts.append(a), obs.append(o), rews.append(r)
        starts.append((seed, w, start, np.array(acts), np.array(obs), np.array(rews)))
    def trajectories(it, ls):
        env = envs.make(name, solver_iterations=it, ls_iterations=ls)
        step = jax.jit(env.step)
        out = []
        for _, _, start, acts, _, _ in starts:
            s = state_from_mujoco(env, start)
            obs, rews = [], []
            for a in acts:
                s = step(s, jnp.asarray(a))
                obs.append(np.asarray(s.obs)), rews.append(float(s.reward))
            out.append((np.array(obs), np.array(rews)))
        return out

    xml = xml_settings(name)
    t0 = time.perf_counter()
    cache = {xml: trajectories(*xml)}
    xml_seconds = time.perf_counter() - t0
    rows = []
    for it, ls in settings:
        t0 = time.perf_counter()
        traj = cache[(it, ls)] if (it, ls) in cache else trajectories(it, ls)
        seconds = xml_seconds if (it, ls) == xml else time.perf_counter() - t0
        dev = dict(obs_dev=0.0, reward_dev=0.0, obs_dev_vs_xml=0.0, reward_dev_vs_xml=0.0,
                   obs_scale=0.0)
        for (_, _, _, _, obs, rews), (m_obs, m_rews), (x_obs, x_rews) in zip(
                starts, traj, cache[xml]):
            dev["obs_dev"] = max(dev["obs_dev"], float(np.abs(m_obs - obs).max()))
            dev["reward_dev"] = max(dev["reward_dev"], float(np.abs(m_rews - rews).max()))
            dev["obs_dev_vs_xml"] = max(dev["obs_dev_vs_xml"], float(np.abs(m_obs - x_obs).max()))
            dev["reward_dev_vs_xml"] = max(dev["reward_dev_vs_xml"],
                                           float(np.abs(m_rews - x_rews).max()))
            dev["obs_scale"] = max(dev["obs_scale"], float(np.abs(obs).max()))
        rows.append(dict(env=name, iterations=it, ls_iterations=ls, **dev, steps=steps,
                         seeds=list(seeds), warmup=list(warmup),
                         reference="gymnasium-" + ("pgs" if pgs_reference else "newton"),
                         xml_settings=list(xml), seconds=seconds))
        print(f"  {name:16s} it={it:3d} ls={ls:3d}  vs gym: obs {dev['obs_dev']:.2e} "
              f"reward {dev['reward_dev']:.2e} | vs mjx@xml {xml}: obs "
              f"{dev['obs_dev_vs_xml']:.2e} reward {dev['reward_dev_vs_xml']:.2e}  "
              f"(obs scale {dev['obs_scale']:.1f}, {seconds:.0f}s)", flush=True)
    return rows


def rollout_programs(env, n, scan_steps):
    """``(reset, rollout, keys, omegas)`` of the timing: ``reset`` = jit(vmap(env.reset)) of ``n``
    slots at the set's reference omega (``reset(keys, omegas)``), ``rollout(states, key) ->
    (states, sum of rewards)`` = the jitted ``lax.scan`` of ``scan_steps`` batched steps of
    ``vmap(env.step)`` at uniform random actions over the control range."""
    lo, hi = (np.asarray(x, np.float32) for x in np.asarray(env.sys.actuator_ctrlrange).T)
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    omegas = jnp.broadcast_to(jnp.asarray(env.uset.reference), (n, env.uset.dim))
    reset = jax.jit(jax.vmap(env.reset))

    @jax.jit
    def rollout(states, key):
        def body(s, k):
            a = jax.random.uniform(k, (n, env.action_size), minval=lo, maxval=hi)
            s = jax.vmap(env.step)(s, a)
            return s, s.reward
        s, r = jax.lax.scan(body, states, jax.random.split(key, scan_steps))
        return s, r.sum()

    return reset, rollout, keys, omegas


def time_rollouts(env, n, scan_steps, repeats) -> dict:
    """Times :func:`rollout_programs`'s rollout on ``env``: one call to compile and warm (reset
    included), then ``repeats`` timed calls, each after ``block_until_ready``, continuing from the
    last states. Returns ``compile_and_first_s``, ``mean_s`` and ``best_s`` (seconds per scan of
    ``scan_steps`` batched steps, mean and min over the repeats), ``finite`` (the last reward sum)."""
    reset, rollout, keys, omegas = rollout_programs(env, n, scan_steps)
    t0 = time.perf_counter()
    states = jax.block_until_ready(reset(keys, omegas))
    out = jax.block_until_ready(rollout(states, jax.random.PRNGKey(1)))  # compile + warm
    compile_s = time.perf_counter() - t0
    seconds = []
    for r in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(rollout(out[0], jax.random.PRNGKey(2 + r)))
        seconds.append(time.perf_counter() - t0)
    return dict(compile_and_first_s=compile_s, mean_s=sum(seconds) / len(seconds), best_s=min(seconds),
                finite=bool(np.isfinite(float(out[1]))))


def _solver_env(name, it, ls):
    return envs.make(name, solver_iterations=it, ls_iterations=ls)


def compile_timing(name, it, ls, n, scan_steps):
    """Ahead-of-time compile of one timing configuration (into the persistent cache)."""
    t0 = time.perf_counter()
    reset, rollout, keys, omegas = rollout_programs(_solver_env(name, it, ls), n, scan_steps)
    reset.lower(keys, omegas).compile()
    rollout.lower(jax.eval_shape(reset, keys, omegas), jax.random.PRNGKey(1)).compile()
    return dict(kind="compile", env=name, iterations=it, ls_iterations=ls, num_envs=n,
                compile_s=round(time.perf_counter() - t0, 2))


def timing(name, it, ls, *, num_envs, scan_steps, repeats):
    rows = []
    for n in num_envs:
        t = time_rollouts(_solver_env(name, it, ls), n, scan_steps, repeats)
        sec, compile_s = t["mean_s"], t["compile_and_first_s"]
        rows.append(dict(env=name, iterations=it, ls_iterations=ls, num_envs=n,
                         scan_steps=scan_steps, seconds_per_scan=sec,
                         env_steps_per_second=n * scan_steps / sec,
                         ms_per_env_step=1e3 * sec / scan_steps,
                         compile_and_first_seconds=compile_s,
                         finite=t["finite"]))
        print(f"  {name:16s} it={it:3d} ls={ls:3d} N={n:5d}: {sec * 1e3:9.1f} ms / "
              f"{scan_steps} steps = {n * scan_steps / sec:11.0f} env-steps/s "
              f"(compile+first {compile_s:.0f}s)", flush=True)
    return rows


def _ints(text):
    return [int(x) for x in text.split(",") if x]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default=",".join(envs.ENV_NAMES))
    p.add_argument("--quick", action="store_true", help="tiny counts, for a CPU")
    p.add_argument("--iterations", default="1,2,4,8,100")
    p.add_argument("--ls-iterations", default="4,8,50")
    p.add_argument("--steps", type=int, default=20, help="env steps per deviation run")
    p.add_argument("--seeds", default="0,1")
    p.add_argument("--warmup", default="0,50", help="gym random steps before the copy")
    p.add_argument("--num-envs", default="1,400,4096")
    p.add_argument("--scan-steps", type=int, default=50)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--skip-deviation", action="store_true")
    p.add_argument("--skip-timing", action="store_true")
    p.add_argument("--pgs", action="store_true",
                   help="also compare HumanoidStandup against Gymnasium's own PGS solver")
    p.add_argument("--out", default=DEFAULT_OUT)
    p.add_argument("--precompile", type=int, default=0, metavar="N",
                   help="compile every timing configuration first, in N parallel processes, into a persistent "
                        "compilation cache (JAX_COMPILATION_CACHE_DIR); the timings then run one at a time")
    p.add_argument("--wait-file", default=None, help="after compiling, wait until this file exists before timing")
    p.add_argument("--compile-only", action="store_true", help=argparse.SUPPRESS)
    p.add_argument("--only", type=int, default=None, help=argparse.SUPPRESS)
    argv = list(sys.argv[1:] if argv is None else argv)
    a = p.parse_args(argv)
    names = [n for n in a.envs.split(",") if n]
    for n in names:
        if n not in envs.ENV_NAMES:
            p.error(f"unknown env {n!r}; valid: {', '.join(envs.ENV_NAMES)}")
    if a.quick:
        a.steps, a.seeds, a.warmup = min(a.steps, 10), "0", "0,20"
        a.num_envs, a.scan_steps, a.repeats = "1,4", min(a.scan_steps, 5), 1

    result = dict(device=str(jax.devices()[0]), platform=platform.platform(),
                  jax=jax.__version__, mujoco=mujoco.__version__, quick=a.quick,
                  solver_defaults=envs.SOLVER_DEFAULTS, deviation=[], timing=[])
    if not a.skip_deviation:
        print("== deviation vs Gymnasium (max over steps, seeds and start states)")
        for name in names:
            xml = xml_settings(name)
            d = envs.SOLVER_DEFAULTS[name]
            proposed = (d["solver_iterations"], d["ls_iterations"])
            if a.quick:
                settings = sorted({proposed, xml})
            else:
                settings = sorted(set(itertools.product(_ints(a.iterations),
                                                        _ints(a.ls_iterations))) | {proposed})
            kw = dict(steps=a.steps, seeds=_ints(a.seeds), warmup=_ints(a.warmup))
            result["deviation"] += deviation(name, settings, **kw)
            if a.pgs and name == "humanoidstandup":
                result["deviation"] += deviation(name, sorted({proposed, xml}),
                                                 pgs_reference=True, **kw)
    def save():
        from expectjax.io import write_text_atomic

        write_text_atomic(a.out, json.dumps(result, indent=1))

    if not a.skip_timing:
        jobs = []  # (env, iterations, ls_iterations): the shipped defaults and the XML's settings
        for name in names:
            xml = xml_settings(name)
            d = envs.SOLVER_DEFAULTS[name]
            jobs += [(name, it, ls) for it, ls in sorted({xml, (d["solver_iterations"], d["ls_iterations"])})]
        if a.compile_only:  # a precompile worker
            name, it, ls, n = [(j + (n,)) for j in jobs for n in _ints(a.num_envs)][a.only]
            print(json.dumps(compile_timing(name, it, ls, n, a.scan_steps)), flush=True)
            return None
        if a.precompile:
            pre, wall = precompile.run_workers(__file__, argv, len(jobs) * len(_ints(a.num_envs)), a.precompile)
            result["precompile"] = dict(workers=a.precompile, wall_s=wall, rows=pre)
            print(f"precompiled {len(pre)} timing programs in {result['precompile']['wall_s']} s", flush=True)
            save()
        precompile.wait_for(a.wait_file)
        print(f"== timing on {result['device']}")
        for name, it, ls in jobs:
            result["timing"] += timing(name, it, ls, num_envs=_ints(a.num_envs),
                                       scan_steps=a.scan_steps, repeats=a.repeats)
            save()
        print(f"\n{'env':16s} {'iterations/ls':>13s} " + " ".join(f"{'N=' + str(n):>16s}" for n in _ints(a.num_envs))
              + "   (ms per batched env step, env steps/s)")
        for name, it, ls in jobs:
            cells = [r for r in result["timing"] if (r["env"], r["iterations"], r["ls_iterations"]) == (name, it, ls)]
            print(f"{name:16s} {f'{it}/{ls}':>13s} " + " ".join(
                f"{r['ms_per_env_step']:7.2f} {r['env_steps_per_second']:8,.0f}" for r in cells))
    save()
    print(f"wrote {a.out}")
    return result


if __name__ == "__main__":
    main()
