"""Newton iterations MJX needs at the corners and edges of every set's box, and the shipped caps' agreement there.

The MJX counterpart of ``experiments/probes/solver_corners_c.py`` (same points, same action kinds,
imported from it): for every env, the corners and edge midpoints of its sets 1, 2 and 3, as
omegas of the env's 3-parameter set (coordinates outside a set at the XML's values). All
points x action kinds (uniform random, bang-bang) x seeds run as one ``vmap`` batch, so each
line-search length is one compile per env. Episodes start from a jitted reset (key per slot)
and a slot whose episode terminates is reset in place (the same key in every setting). MJX on
the CPU in float32, the line search at the shipped ``ls_iterations`` (8):

(a) the Newton cap lifted to the XML's 100: after every env step it reads the largest Newton
    iteration count of any constraint solve in that env step (its ``frame_skip`` physics
    steps, and for RK4 each one's four stage solves). MJX's ``mjx.Data`` has a
    ``solver_niter`` field but its solver (mujoco-mjx 4.1) does not write it, so the solve
    runs through a copy of ``mujoco.mjx._src.solver.solve`` that also stores the running
    maximum of its loop counter in ``d._impl.solver_niter`` and takes its cap as a traced
    argument (so one program serves every cap); otherwise it is the installed solver line by
    line. ``--check-stock`` also runs the stock solver at the shipped cap (its own compile)
    and reports whether it is bit-identical to the copy at that cap.
(b) the shipped caps (``expectjax.envs.SOLVER_DEFAULTS``) on the same actions from the same
    states: per env, set and action kind, the largest |obs difference| and |reward
    difference| against (a) over all steps, the same at the last step, the share of slots
    bit-identical to (a) over the whole run, and terminations that differ.
``--xml-ls`` adds (c): 100 iterations with the XML's line search 50 (its own compile), the
XML's own settings, with the shipped caps' agreement against it.

    nice -n 10 python experiments/probes/solver_corners_mjx.py --envs hopper --steps 100 --seeds 2 --check-stock
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import sys
import time

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import mujoco  # noqa: E402
from mujoco.mjx._src import math as mjx_math  # noqa: E402
from mujoco.mjx._src import solver as mjx_solver  # noqa: E402
from mujoco.mjx._src.types import DisableBit, OptionJAX, SolverType  # noqa: E402

from expectjax import envs  # noqa: E402
from expectjax.envs.mjx_compat import installed_versions  # noqa: E402
from experiments.probes.solver_corners_c import ACTION_KINDS, SETS, action, extreme_points, xml_values  # noqa: E402

XML_ITERATIONS, XML_LS = 100, 50
DEFAULT_OUT = os.path.join("experiments", "results", "solver_corners_mjx", "solver_corners_mjx.json")


def _solve_counting(m, d, cap):
    """``mujoco.mjx._src.solver.solve`` (mujoco-mjx 4.1) with the cap ``min(cap, m.opt.iterations)``
    (``cap`` may be traced), which also writes max(``d._impl.solver_niter``, this solve's
    iteration count) into ``d._impl.solver_niter``."""
    S = mjx_solver
    if not isinstance(m.opt._impl, OptionJAX):
        raise ValueError("solve requires JAX backend implementation.")

    def cond(ctx):
        improvement = S._rescale(m, d, ctx.prev_cost - ctx.cost)
        gradient = S._rescale(m, d, mjx_math.norm(ctx.grad))
        done = (ctx.solver_niter >= m.opt.iterations) | (ctx.solver_niter >= cap)
        done |= improvement < m.opt.tolerance
        done |= gradient < m.opt.tolerance
        return ~done

    def body(ctx):
        ctx = S._linesearch(m, d, ctx)
        prev_grad, prev_Mgrad = ctx.grad, ctx.Mgrad  # noqa: N806
        ctx = S._update_constraint(m, d, ctx)
        ctx = S._update_gradient(m, d, ctx)
        if m.opt.solver == SolverType.NEWTON:
            search = -ctx.Mgrad
        else:
            beta = jnp.dot(ctx.grad, ctx.Mgrad - prev_Mgrad)
            beta = beta / jnp.maximum(mujoco.mjMINVAL, jnp.dot(prev_grad, prev_Mgrad))
            beta = jnp.maximum(0, beta)
            search = -ctx.Mgrad + beta * ctx.search
        return ctx.replace(search=search, solver_niter=ctx.solver_niter + 1)

    qacc = d.qacc_smooth
    if not m.opt.disableflags & DisableBit.WARMSTART:
        warm = S.Context.create(m, d.replace(qacc=d.qacc_warmstart), grad=False)
        smth = S.Context.create(m, d.replace(qacc=d.qacc_smooth), grad=False)
        qacc = jnp.where(warm.cost < smth.cost, d.qacc_warmstart, d.qacc_smooth)
    d = d.replace(qacc=qacc)
    ctx = S.Context.create(m, d)
    if m.opt.iterations == 1:
        ctx = body(ctx)
    else:
        ctx = jax.lax.while_loop(cond, body, ctx)
    niter = d._impl.solver_niter
    return d.tree_replace({
        "qfrc_constraint": ctx.qfrc_constraint,
        "qacc": ctx.qacc,
        "_impl.efc_force": ctx.efc_force,
        "_impl.solver_niter": jnp.maximum(niter, jnp.asarray(ctx.solver_niter, niter.dtype)),
    })


@contextlib.contextmanager
def counting_solver(cap):
    """While tracing: MJX's forward dynamics call :func:`_solve_counting` with ``cap`` (MJX
    looks ``solver.solve`` up when it traces)."""
    stock = mjx_solver.solve
    mjx_solver.solve = lambda m, d: _solve_counting(m, d, cap)
    try:
        yield
    finally:
        mjx_solver.solve = stock


def slots(base: str, seeds: int):
    """(set, label, omega, action kind, seed) for every point of the env's three sets."""
    xml = xml_values(base)
    out = []
    for set_name in SETS[base]:
        for label, omega in extreme_points(set_name, xml):
            for kind in ACTION_KINDS:
                for s in range(seeds):
                    out.append((set_name, label, omega, kind, s))
    return out


def _where(mask, a, b):
    return jax.tree.map(lambda x, y: jnp.where(mask.reshape(mask.shape + (1,) * (x.ndim - 1)) > 0, x, y), a, b)


def rollout(base, points, steps, iterations, ls, caps):
    """Obs, rewards, terminations and iteration counts of every slot over ``steps`` env steps,
    for each cap in ``caps`` (``None``: the stock solver at ``iterations``; else the counting
    copy under the cap, one program for every cap)."""
    env = envs.make(SETS[base][2], solver_iterations=iterations, ls_iterations=ls)
    omegas = jnp.asarray(np.stack([t[2] for t in points]), jnp.float32)
    n = len(points)
    ctrl = np.asarray(env.sys.mj_model.actuator_ctrlrange, np.float64)
    lo, hi = ctrl[:, 0], ctrl[:, 1]
    bang = np.array([t[3] == "bang-bang" for t in points])[:, None]
    base_keys = jax.vmap(lambda s, i: jax.random.fold_in(jax.random.PRNGKey(s), i))(
        jnp.asarray([t[4] for t in points]), jnp.arange(n))
    stock = caps == [None]
    solver = (lambda cap: contextlib.nullcontext()) if stock else counting_solver

    def first(keys, om, cap):
        with solver(cap):
            return jax.vmap(env.reset)(keys, om)

    def step(states, acts, keys, cap):
        states = states.replace(pipeline_state=states.pipeline_state.tree_replace(
            {"_impl.solver_niter": jnp.zeros_like(states.pipeline_state._impl.solver_niter)}))
        with solver(cap):
            nxt = jax.vmap(env.step)(states, acts)
            fresh = jax.vmap(env.reset)(keys, nxt.info["omega"])
        terminated = nxt.done * (1.0 - nxt.info["truncation"])
        niter = nxt.pipeline_state._impl.solver_niter
        return _where(terminated, fresh, nxt), nxt.obs, nxt.reward, terminated, niter

    t0 = time.perf_counter()
    cap0 = jnp.int32(iterations)
    first_c = jax.jit(first).lower(base_keys, omegas, cap0).compile()
    states0 = first_c(base_keys, omegas, cap0)
    keys = jax.vmap(jax.random.fold_in, (0, None))(base_keys, 1)
    acts0 = jnp.zeros((n, lo.shape[0]), jnp.float32)
    step_c = jax.jit(step).lower(states0, acts0, keys, cap0).compile()
    compile_s = time.perf_counter() - t0
    results = []
    for cap in caps:
        c = jnp.int32(iterations if cap is None else cap)
        states = first_c(base_keys, omegas, c)
        rng = np.random.default_rng(12345)
        out = dict(obs=[], rew=[], term=[], niter=[])
        t0 = time.perf_counter()
        for k in range(steps):
            u = rng.uniform(size=(n, lo.shape[0]))
            acts = np.where(bang, action("bang-bang", u, lo, hi), action("random", u, lo, hi)).astype(np.float32)
            keys = jax.vmap(jax.random.fold_in, (0, None))(base_keys, k + 1)
            states, obs, rew, term, niter = step_c(states, jnp.asarray(acts), keys, c)
            for name, v in zip(("obs", "rew", "term", "niter"), (obs, rew, term, niter)):
                out[name].append(np.asarray(v))
        run_s = time.perf_counter() - t0
        res = {k: np.stack(v, 1) for k, v in out.items()}  # (slots, steps, ...)
        res.update(compile_s=round(compile_s, 1), run_s=round(run_s, 1))
        print(f"{base} iterations={iterations} ls={ls} cap={'stock' if cap is None else cap}: {n} slots x {steps} "
              f"steps, compile {compile_s:.0f} s, run {run_s:.0f} s", flush=True)
        results.append(res)
    return results


def agreement(a, b, idx):
    """How far rollout ``a`` is from ``b`` on the slots ``idx``."""
    do = np.abs(a["obs"][idx].astype(np.float64) - b["obs"][idx])
    rel = do / np.maximum(1.0, np.abs(b["obs"][idx]))
    dr = np.abs(a["rew"][idx].astype(np.float64) - b["rew"][idx])
    same = [bool(np.array_equal(a["obs"][i], b["obs"][i]) and np.array_equal(a["rew"][i], b["rew"][i])) for i in idx]
    return dict(max_obs_diff=float(do.max()), max_obs_rel_diff=float(rel.max()), max_reward_diff=float(dr.max()),
                last_step_max_obs_diff=float(do[:, -1].max()), last_step_max_reward_diff=float(dr[:, -1].max()),
                bit_identical_slots=f"{sum(same)}/{len(same)}",
                termination_mismatches=int((a["term"][idx] != b["term"][idx]).sum()))


C_RESULTS = os.path.join("experiments", "results", "solver_corners_c", "solver_corners_c.json")


def table(result: dict, c_path: str = C_RESULTS) -> str:
    """The docs' table: per env and set, MJX's and MuJoCo C's largest counts (random / bang-bang),
    the shipped cap (today's; in brackets the cap of the run where it differs), its margin over
    the larger count, and the run's cap's agreement with 100."""
    with open(c_path) as f:
        c_rows = {(r["env"], r["set"], r["actions"]): r["largest"] for r in json.load(f)["rows"]}
    by = {}
    for r in result["rows"]:
        by.setdefault((r["env"], r["set"]), {})[r["actions"]] = r
    lines = ["| env | set | MJX random / bang-bang | MuJoCo C random / bang-bang | cap | margin | "
             "run's cap vs 100: bit-identical slots, max abs obs / reward diff |", "|---|---|---|---|---|---|---|"]
    for (env, set_name), rs in by.items():
        mjx_n = [rs[k]["largest"] for k in ACTION_KINDS]
        c_n = [c_rows.get((env, set_name, k)) for k in ACTION_KINDS]
        cap, run_cap = envs.SOLVER_DEFAULTS[env]["solver_iterations"], rs[ACTION_KINDS[0]]["shipped_cap"]
        worst = max(mjx_n + [n for n in c_n if n is not None])
        ag = [rs[k]["shipped_vs_100"] for k in ACTION_KINDS]
        same = [tuple(int(x) for x in g["bit_identical_slots"].split("/")) for g in ag]
        lines.append(f"| {env} | {set_name} | {mjx_n[0]} / {mjx_n[1]} | "
                     f"{' / '.join('-' if n is None else str(n) for n in c_n)} | {cap}{'' if cap == run_cap else f' (run at {run_cap})'} | "
                     f"{cap - worst:+d} ({cap / worst:.1f}x) | {sum(a for a, _ in same)}/{sum(b for _, b in same)}, "
                     f"{max(g['max_obs_diff'] for g in ag):.1e} / {max(g['max_reward_diff'] for g in ag):.1e} |")
    return "\n".join(lines)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default=",".join(envs.ENV_NAMES))
    p.add_argument("--steps", type=int, default=100, help="env steps per slot")
    p.add_argument("--seeds", type=int, default=1)
    p.add_argument("--xml-ls", action="store_true", help="also run the XML's own settings (100 / 50) and compare")
    p.add_argument("--check-stock", action="store_true",
                   help="also run the stock MJX solver at the shipped cap: bit-identical to the counting copy?")
    p.add_argument("--out", default=DEFAULT_OUT)
    p.add_argument("--merge", nargs="+", default=None, metavar="JSON",
                   help="merge per-env result files into --out and print the docs' table (runs nothing)")
    p.add_argument("--raw", default=None, help="also save every run's arrays to this .npz (one env only)")
    a = p.parse_args(argv)
    if a.merge:
        parts = [_read_part(p, path) for path in a.merge]
        result = {**{k: v for k, v in parts[0].items() if k not in ("steps", "seeds", "xml_ls")},
                  "rows": [r for q in parts for r in q["rows"]],
                  "timing": {k: v for q in parts for k, v in q["timing"].items()},
                  "checks": {k: v for q in parts for k, v in q["checks"].items()},
                  "runs": [{k: q[k] for k in ("steps", "seeds", "xml_ls")} | {"envs": sorted(q["timing"])}
                           for q in parts]}
        _write(result, a.out)
        print(table(result))
        return
    for base in a.envs.split(","):
        if base not in SETS:
            p.error(f"unknown env {base!r}; valid: {','.join(SETS)}")
    rows, timing, checks = [], {}, {}
    for base in a.envs.split(","):
        points = slots(base, a.seeds)
        cap = envs.SOLVER_DEFAULTS[base]["solver_iterations"]
        cap_ls = envs.SOLVER_DEFAULTS[base]["ls_iterations"]
        ref, shipped = rollout(base, points, a.steps, XML_ITERATIONS, cap_ls, [XML_ITERATIONS, cap])
        runs = {"counting (100 and the cap)": ref}
        xml = stock = None
        if a.xml_ls:
            xml, = rollout(base, points, a.steps, XML_ITERATIONS, XML_LS, [XML_ITERATIONS])
            runs["xml (100 / 50)"] = xml
        if a.check_stock:
            stock, = rollout(base, points, a.steps, cap, cap_ls, [None])
            runs["stock solver at the cap"] = stock
            checks[base] = dict(stock_vs_copy_at_cap=agreement(stock, shipped, list(range(len(points)))))
            print(json.dumps(checks[base]), flush=True)
        if a.raw:
            np.savez_compressed(a.raw, **{f"{run}_{k}": r[k] for run, r in
                                          (("counting", ref), ("shipped", shipped), ("xml", xml), ("stock", stock))
                                          if r is not None for k in ("obs", "rew", "term", "niter")})
        timing[base] = {k: dict(compile_s=r["compile_s"], run_s=r["run_s"]) for k, r in runs.items()}
        timing[base]["shipped cap (same program)"] = dict(run_s=shipped["run_s"])
        for set_name in SETS[base]:
            for kind in ACTION_KINDS:
                idx = [i for i, t in enumerate(points) if t[0] == set_name and t[3] == kind]
                niter = ref["niter"][idx]
                worst = int(niter.max())
                i, _ = np.unravel_index(int(np.argmax(niter)), niter.shape)
                where = (points[idx[i]][1], [round(float(x), 3) for x in points[idx[i]][2]])
                ks, ns = np.unique(niter, return_counts=True)
                row = dict(env=base, set=set_name, actions=kind, points=len(idx) // a.seeds, largest=worst, at=where,
                           env_steps=int(niter.size),
                           share={int(k): round(int(c) / niter.size, 5) for k, c in zip(ks, ns)},
                           shipped_cap=cap, above_shipped_cap=round(float((niter > cap).mean()), 6),
                           shipped_vs_100=agreement(shipped, ref, idx))
                if xml is not None:
                    row["shipped_vs_xml"] = agreement(shipped, xml, idx)
                    row["ls%d_vs_xml" % cap_ls] = agreement(ref, xml, idx)
                rows.append(row)
                print(json.dumps(row), flush=True)
    result = dict(mujoco=mujoco.__version__, mjx=installed_versions()[1], jax=jax.__version__,
                  machine=f"{platform.machine()}, {os.cpu_count()} CPU cores", backend=jax.default_backend(),
                  steps=a.steps, seeds=a.seeds, xml_ls=a.xml_ls, timing=timing, checks=checks, rows=rows)
    _write(result, a.out)
    print(table(result))


def _read_part(parser, path):
    """One per-env result file of ``--merge``; a missing, unreadable or foreign file exits 2 in one line."""
    try:
        with open(path) as f:
            part = json.load(f)
    except FileNotFoundError:
        _fail(parser, f"--merge: no such file: {path}")
    except (OSError, ValueError) as e:
        _fail(parser, f"--merge: cannot read {path}: {e}")
    missing = [k for k in ("rows", "timing", "checks", "steps", "seeds", "xml_ls") if not isinstance(part, dict) or k not in part]
    if missing:
        _fail(parser, f"--merge: {path} is not a result of this script (no {', '.join(missing)})")
    return part


def _fail(parser, msg):
    print(f"{parser.prog}: error: {msg}", file=sys.stderr)
    sys.exit(2)


def _write(result, out):
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    with open(out + ".tmp", "w") as f:
        json.dump(result, f, indent=1)
    os.replace(out + ".tmp", out)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
