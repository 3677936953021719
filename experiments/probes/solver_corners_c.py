"""Newton iterations the constraint solver needs at the corners and edges of every set's box.

The shipped Newton caps (``expectjax.envs.SOLVER_DEFAULTS``) were first chosen at the XMLs' own
parameters; robust evaluation decides worst cases at the box's extremes. For every env this
takes the extreme points of its sets 1, 2 and 3 (HumanoidStandup 2 and 3 have different
right-foot ranges): every corner (2**D points) and every edge midpoint (all coordinates but one
at a bound, that one at the middle of its range); coordinates outside a set stay at the XML's
values. At each point it runs episodes (a new one at termination) with uniform random actions
and with bang-bang actions (a random sign at full control per actuator, drawn every env step),
on Gymnasium's ``*-v4`` env (MuJoCo C, float64; Ant with contact forces) with the omega written
into its model by hand, Newton with the cap lifted to the XML's 100 and the line search at
``--ls`` (the shipped 8 by default). After every physics step it reads ``data.solver_niter``
(the iterations of that step's last solve: RK4's last stage) and reports, per env, set and
action kind, the largest count seen and its share of steps at each count.

    nice -n 10 python experiments/probes/solver_corners_c.py --steps 300 --seeds 2
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import sys
import time
import warnings

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", ".."))

import mujoco  # noqa: E402

from expectjax import envs, mujoco_c  # noqa: E402
from expectjax.envs.locomotion import load_mj_model  # noqa: E402

SETS = {"ant": ("ant1", "ant2", "ant3"), "halfcheetah": ("halfcheetah1", "halfcheetah2", "halfcheetah3"),
        "hopper": ("hopper1", "hopper2", "hopper3"), "walker2d": ("walker1", "walker2", "walker3"),
        "humanoidstandup": ("humanoidstandup1", "humanoidstandup2", "humanoidstandup3")}


def extreme_points(set_name: str, xml_values: dict) -> list[tuple[str, np.ndarray]]:
    """(label, omega of the 3-parameter env) for the corners and edge midpoints of the set's box."""
    uset = envs.uncertainty_set(set_name)
    lo, hi = uset.low.astype(np.float64), uset.high.astype(np.float64)
    d = uset.dim
    points = []
    for corner in itertools.product((0, 1), repeat=d):
        points.append(("corner " + "".join("lh"[c] for c in corner), np.where(np.array(corner) == 1, hi, lo)))
    if d > 1:
        for i in range(d):
            for rest in itertools.product((0, 1), repeat=d - 1):
                w = np.where(np.insert(np.array(rest), i, 0) == 1, hi, lo)
                w[i] = 0.5 * (lo[i] + hi[i])
                label = "".join("lh"[r] for r in rest)
                points.append(("edge " + label[:i] + "m" + label[i:], w))
    else:
        points.append(("edge m", np.array([0.5 * (lo[0] + hi[0])])))
    full = []
    for label, w in points:  # as a point of the env's 3-parameter set (set 3 writes every field)
        values = dict(xml_values)
        values.update(dict(zip(uset.names, w)))
        full.append((label, np.array([values[n] for n in xml_values], np.float32)))
    return full


ACTION_KINDS = ("random", "bang-bang")


def action(kind: str, u, lo, hi):
    """The action of ``kind`` from uniform draws ``u`` in [0, 1) (shape broadcasting with the
    control range ``lo``, ``hi``): ``random`` is uniform over the range, ``bang-bang`` a
    random sign at full control per actuator (the bound ``lo`` where ``u < 0.5``, else ``hi``)."""
    if kind not in ACTION_KINDS:
        raise ValueError(f"action kind must be one of {ACTION_KINDS}, got {kind!r}")
    return np.where(u < 0.5, lo, hi) if kind == "bang-bang" else lo + u * (hi - lo)


GYM_IDS = mujoco_c.GYM_IDS  # engine base env -> Gymnasium id


def xml_values(base: str) -> dict:
    uset = envs.uncertainty_set(SETS[base][2])
    m = load_mj_model(envs.locomotion.ENV_CLASSES[base].xml_file)
    return {p.name: float(m.body_mass[p.index]) if p.field == "body_mass" else
            float(m.geom_friction[0 if p.index == "all" else p.index, 0]) for p in uset.params}


def gym_env(base: str, omega, ls: int):
    import gymnasium

    kwargs = {"use_contact_forces": True} if base == "ant" else {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = gymnasium.make(GYM_IDS[base], **kwargs).unwrapped
    m = g.model
    m.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    m.opt.iterations, m.opt.ls_iterations = 100, ls
    envs.uncertainty_set(SETS[base][2]).apply_mujoco(m, omega)
    return g


def counts(base, omega, kind, seed, steps, ls):
    g = gym_env(base, omega, ls)
    rng = np.random.default_rng(seed)
    lo, hi = g.action_space.low, g.action_space.high
    g.reset(seed=seed)
    out = []
    for _ in range(steps):
        a = action(kind, rng.uniform(size=lo.shape), lo, hi)
        g.data.ctrl[:] = a
        for _ in range(g.frame_skip):
            mujoco.mj_step(g.model, g.data)
            out.append(int(g.data.solver_niter[0]))
        mujoco.mj_rnePostConstraint(g.model, g.data)
        if getattr(g, "terminated", False):
            g.reset(seed=int(rng.integers(1 << 30)))
    return np.asarray(out)


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", default=",".join(envs.ENV_NAMES))
    p.add_argument("--steps", type=int, default=300)
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--ls", type=int, default=8)
    p.add_argument("--out", default=os.path.join("experiments", "results", "solver_corners_c", "solver_corners_c.json"))
    a = p.parse_args(argv)
    rows = []
    for base in a.envs.split(","):
        t0 = time.time()
        xml = xml_values(base)
        for set_name in SETS[base]:
            for kind in ACTION_KINDS:
                worst, hist, where = 0, {}, None
                for label, omega in extreme_points(set_name, xml):
                    for s in range(a.seeds):
                        c = counts(base, omega, kind, s, a.steps, a.ls)
                        for k, n in zip(*np.unique(c, return_counts=True)):
                            hist[int(k)] = hist.get(int(k), 0) + int(n)
                        if c.max() > worst:
                            worst, where = int(c.max()), (label, [round(float(x), 3) for x in omega])
                total = sum(hist.values())
                rows.append(dict(env=base, set=set_name, actions=kind, largest=worst, at=where, physics_steps=total,
                                 share={k: round(v / total, 5) for k, v in sorted(hist.items())},
                                 shipped_cap=envs.SOLVER_DEFAULTS[base]["solver_iterations"],
                                 above_shipped_cap=round(sum(v for k, v in hist.items()
                                                             if k > envs.SOLVER_DEFAULTS[base]["solver_iterations"]) / total, 6)))
                print(json.dumps(rows[-1]), flush=True)
        print(f"{base}: {time.time() - t0:.0f} s", flush=True)
    result = dict(mujoco=mujoco.__version__, steps=a.steps, seeds=a.seeds, ls_iterations=a.ls, rows=rows)
    os.makedirs(os.path.dirname(os.path.abspath(a.out)), exist_ok=True)
    with open(a.out + ".tmp", "w") as f:
        json.dump(result, f, indent=1)
    os.replace(a.out + ".tmp", a.out)
    print(f"wrote {a.out}")


if __name__ == "__main__":
    main()
