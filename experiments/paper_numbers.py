"""The paper's own numbers, transcribed from the paper's tables.

Every value is ``(mean, standard error)`` over the paper's 10 training seeds, in the paper's
printed units: returns x 10^3, except HumanoidStandup, x 10^5 (``SCALE`` converts to raw
returns). Cells are copied as printed, typos included (see the comments); the paper's bold
marks are not kept. Keys are this project's env / set / algo names.
"""

from __future__ import annotations

SCALE = {
    "ant": 1e3, "halfcheetah": 1e3, "hopper": 1e3, "walker2d": 1e3, "humanoidstandup": 1e5,
}

#: set name -> base env name (for SCALE)
SET_ENV = {
    **{f"ant{i}": "ant" for i in (1, 2, 3)},
    **{f"halfcheetah{i}": "halfcheetah" for i in (1, 2, 3)},
    **{f"hopper{i}": "hopper" for i in (1, 2, 3)},
    **{f"walker{i}": "walker2d" for i in (1, 2, 3)},
    **{f"humanoidstandup{i}": "humanoidstandup" for i in (1, 2, 3)},
}

#: the row label the paper prints for each env / set
PAPER_ROW = {
    "ant": "Ant", "halfcheetah": "HalfCheetah", "hopper": "Hopper", "walker2d": "Walker",
    "humanoidstandup": "HumanoidStandup",
    **{f"ant{i}": f"Ant{i}" for i in (1, 2, 3)},
    **{f"halfcheetah{i}": f"Half{i}" for i in (1, 2, 3)},
    **{f"hopper{i}": f"Hopper {i}" for i in (1, 2, 3)},
    **{f"walker{i}": f"Walker {i}" for i in (1, 2, 3)},
    **{f"humanoidstandup{i}": f"Humanoid{i}" for i in (1, 2, 3)},
}


def scale(env: str) -> float:
    """The paper's unit for an env or set name (1 for anything else, e.g. the toy env)."""
    return SCALE.get(SET_ENV.get(env, env), 1.0)


# Table 1 (label "nominal"): "Expectile vs Twin-critic, Mean performance +/- standard error, on
# 10 train seed". Nominal training and evaluation (no uncertainty set), 3M steps, 30 evaluation
# episodes per seed. Columns: TD3 twin critic | TD3 1 critic | ExpectRL best expectile |
# AutoExpectRL. (The text says "mean and standard deviation"; the caption says standard error.)
TABLE1 = {
    "ant": {"td3": (3.65, 0.33), "td3_single": (1.90, 0.07), "expectrl": (4.46, 0.12), "auto": (4.27, 0.25)},
    "halfcheetah": {"td3": (10.91, 0.14), "td3_single": (10.36, 0.54), "expectrl": (10.42, 0.13), "auto": (10.40, 0.09)},
    "hopper": {"td3": (2.88, 0.10), "td3_single": (2.022, 0.09), "expectrl": (3.10, 0.05), "auto": (3.03, 0.11)},
    "walker2d": {"td3": (2.95, 0.12), "td3_single": (2.35, 0.25), "expectrl": (3.22, 0.11), "auto": (3.02, 0.09)},
    "humanoidstandup": {"td3": (1.101, 0.09), "td3_single": (1.087, 0.09), "expectrl": (1.197, 0.05), "auto": (1.143, 0.010)},
}


def _t2(td3_m, exp_m, auto_m, td3_w, exp_w, auto_w):
    return {"td3": {"mean": td3_m, "worst": td3_w}, "expectrl": {"mean": exp_m, "worst": exp_w},
            "auto": {"mean": auto_m, "worst": auto_w}}


# Table 2 (label "classical"): "Result on Robust Benchmark for TD3, ExpectRL and AutoExpectRL",
# trained on the nominal (reference) model, evaluated on the grid of each set: mean = average
# over the grid of R_k, worst = min_k R_k. Printed columns: TD3 mean | ExpectRL mean | Auto mean
# | TD3 worst | ExpectRL worst | Auto worst.
TABLE2 = {
    "ant1": _t2((2.76, 0.5), (3.55, 0.65), (3.55, 0.51), (2.22, 0.5), (2.65, 0.57), (2.71, 0.43)),
    "ant2": _t2((2.28, 0.09), (2.50, 0.89), (2.41, 0.77), (1.59, 0.08), (2.49, 0.94), (2.42, 0.51)),
    "ant3": _t2((0.31, 1.13), (0.54, 0.08), (0.53, 0.69), (-0.99, 1.13), (-0.94, 0.21), (-0.88, 0.34)),
    "halfcheetah1": _t2((2.79, 0.22), (3.05, 0.48), (2.98, 0.19), (-0.34, 0.04), (-0.27, 0.19), (-0.27, 0.21)),
    "halfcheetah2": _t2((2.63, 0.20), (2.51, 0.41), (2.58, 0.32), (-0.53, 0.06), (-0.223, 0.16), (-0.23, 0.10)),
    "halfcheetah3": _t2((2.47, 0.18), (2.45, 0.42), (2.39, 0.15), (-0.61, 0.08), (-0.557, 0.27), (-0.58, 0.09)),
    "hopper1": _t2((2.39, 0.14), (2.76, 0.04), (2.52, 0.11), (0.4, 0.02), (0.44, 0.01), (0.449, 0.15)),
    "hopper2": _t2((1.54, 0.17), (2.06, 0.01), (1.87, 0.02), (0.21, 0.04), (0.32, 0.03), (0.32, 0.03)),
    # Auto worst 2.42 exceeds Auto mean 1.433, impossible for min <= mean: a typo in the paper.
    "hopper3": _t2((1.15, 0.14), (1.43, 0.02), (1.433, 0.09), (0.14, 0.03), (0.25, 0.22), (2.42, 0.19)),
    "walker1": _t2((3.12, 0.2), (3.66, 0.68), (3.58, 0.27), (0.68, 0.12), (2.77, 0.15), (1.99, 0.13)),
    "walker2": _t2((2.70, 0.2), (3.98, 0.58), (3.88, 0.61), (0.28, 0.07), (1.36, 0.82), (1.11, 0.15)),
    "walker3": _t2((2.60, 0.18), (3.84, 0.45), (3.58, 0.15), (0.17, 0.06), (0.65, 0.12), (0.87, 0.09)),
    "humanoidstandup1": _t2((1.03, 0.4), (1.12, 0.25), (1.13, 0.26), (0.85, 0.07), (0.97, 0.23), (0.98, 0.24)),
    "humanoidstandup2": _t2((1.03, 0.3), (1.13, 0.15), (1.11, 0.12), (0.73, 0.07), (0.83, 0.23), (0.80, 0.18)),
    "humanoidstandup3": _t2((1.01, 0.3), (1.06, 0.13), (1.05, 0.18), (0.57, 0.04), (0.71, 0.21), (0.68, 0.09)),
}


def _t3(exp_m, m2_m, dr_m, exp_w, m2_w, dr_w):
    return {"expectrl_dr": {"mean": exp_m, "worst": exp_w}, "m2td3": {"mean": m2_m, "worst": m2_w},
            "td3_dr": {"mean": dr_m, "worst": dr_w}}


# Table 3 (label "benchmark:robust"): "Result on Robust Benchmark for ExpectRL + DR, M2TD3 and
# DR", (m) = average over the grid, (w) = worst case. Printed columns: DR+ExpectRL(m) |
# M2TD3(m) | DR(m) | DR+ExpectRL(w) | M2TD3(w) | DR(w). "DR" is TD3 with domain randomisation
# (this project: algo=td3 dr=true); M2TD3 is not implemented here (paper numbers only).
TABLE3 = {
    "ant1": _t3((4.84, 0.43), (4.51, 0.08), (5.25, 0.1), (3.36, 0.55), (3.84, 0.1), (3.51, 0.08)),
    "ant2": _t3((5.63, 0.43), (5.44, 0.05), (6.32, 0.09), (2.72, 0.42), (4.13, 0.11), (1.64, 0.13)),
    "ant3": _t3((2.86, 1.03), (2.66, 0.22), (3.62, 0.11), (0.28, 0.35), (0.10, 0.10), (-0.32, 0.03)),
    "halfcheetah1": _t3((5.3, 0.59), (3.89, 0.06), (5.93, 0.18), (2.86, 0.99), (3.14, 0.10), (3.19, 0.08)),
    "halfcheetah2": _t3((5.25, 0.32), (4.35, 0.05), (5.79, 0.15), (1.77, 0.31), (2.61, 0.16), (2.12, 0.13)),
    "halfcheetah3": _t3((4.52, 0.24), (3.79, 0.09), (5.54, 0.16), (1.02, 0.24), (0.93, 0.21), (1.09, 0.06)),
    "hopper1": _t3((2.58, 0.23), (2.68, 0.11), (2.57, 0.15), (0.64, 0.20), (0.62, 0.45), (0.53, 0.26)),
    "hopper2": _t3((2.53, 0.22), (2.51, 0.07), (1.89, 0.08), (0.55, 0.07), (0.53, 0.28), (0.47, 0.02)),
    "hopper3": _t3((2.21, 0.33), (0.85, 0.07), (1.5, 0.07), (0.39, 0.07), (0.28, 0.25), (0.21, 0.03)),
    "walker1": _t3((3.77, 0.89), (3.70, 0.31), (3.59, 0.26), (3.41, 0.05), (2.83, 0.39), (2.19, 0.42)),
    "walker2": _t3((4.75, 0.57), (4.72, 0.12), (4.54, 0.31), (2.74, 0.61), (3.14, 0.39), (2.31, 0.51)),
    "walker3": _t3((4.39, 0.37), (4.27, 0.21), (4.48, 0.16), (1.14, 0.79), (1.34, 0.43), (1.32, 0.34)),
    "humanoidstandup1": _t3((1.21, 0.23), (1.08, 0.04), (1.12, 0.05), (1.04, 0.86), (0.93, 0.07), (0.96, 0.06)),
    "humanoidstandup2": _t3((1.23, 0.22), (0.97, 0.04), (1.06, 0.04), (0.86, 0.28), (0.65, 0.07), (0.73, 0.78)),
    "humanoidstandup3": _t3((1.12, 0.35), (1.09, 0.06), (1.04, 0.07), (0.84, 0.26), (0.62, 0.06), (0.54, 0.34)),
}

# Appendix table (label "Best_expect"): "Best Expectile in DR for ExpectRL", columns Min | Mean,
# printed as 2, 3, 4: read as alpha = 0.2, 0.3, 0.4 (the arms are {0.2, 0.3, 0.4, 0.5}).
BEST_ALPHA_DR = {
    "ant1": {"worst": 0.3, "mean": 0.3},
    "ant2": {"worst": 0.2, "mean": 0.3},
    "ant3": {"worst": 0.2, "mean": 0.3},
    "halfcheetah1": {"worst": 0.3, "mean": 0.3},
    "halfcheetah2": {"worst": 0.3, "mean": 0.3},
    "halfcheetah3": {"worst": 0.3, "mean": 0.3},
    "hopper1": {"worst": 0.3, "mean": 0.4},
    "hopper2": {"worst": 0.3, "mean": 0.4},
    "hopper3": {"worst": 0.3, "mean": 0.3},
    "walker1": {"worst": 0.3, "mean": 0.4},
    "walker2": {"worst": 0.4, "mean": 0.4},
    "walker3": {"worst": 0.3, "mean": 0.3},
    "humanoidstandup1": {"worst": 0.3, "mean": 0.3},
    "humanoidstandup2": {"worst": 0.2, "mean": 0.3},
    "humanoidstandup3": {"worst": 0.2, "mean": 0.3},
}

#: training budgets of the protocol (ROBUST_BENCHMARK.md): nominal table, then by set dimension
NOMINAL_STEPS = 3_000_000
ROBUST_STEPS = {1: 2_000_000, 2: 4_000_000, 3: 5_000_000}
PAPER_SEEDS = 10
ALPHAS = (0.2, 0.3, 0.4, 0.5)
