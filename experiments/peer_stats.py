"""The peer comparison's statistics: mean +- SE (``experiments/common.py``'s :func:`stat`), Welch's
t-test, the bootstrap interval of a difference of means, and :func:`compare` of two sides'
per-seed values (those, and common's minimum detectable difference and TOST). ``common`` is
imported when called: it imports JAX-side modules of the engine."""

from __future__ import annotations

from typing import Any, Dict

import numpy as np

EQUIV_MARGIN = 0.10  # the equivalence margin of the TOST, a fraction of the SB3 side's mean, fixed in advance
POWER = 0.80  # the power at which the minimum detectable difference is given (two-sided, alpha 0.05)


def returns_at(curves: Dict[str, Any], step: int) -> np.ndarray:
    """Each seed's evaluation return at env step ``step``, as measured (seeds in numeric order)."""
    i = curves["steps"].index(step)
    return np.asarray([v[i] for _, v in sorted(curves["per_seed"].items(), key=lambda kv: int(kv[0]))], np.float64)


def mean_se(x) -> tuple[float, float]:
    """Mean and standard error (ddof 1) of a 1-D sample, as floats (``common.stat``: ``plots.mean_se``)."""
    from experiments import common

    s = common.stat(x)
    return s["mean"], s["se"]


def welch(a, b) -> Dict[str, float]:
    """Welch's two-sample t-test of mean(a) - mean(b) (scipy)."""
    # scipy's test, not common's Welch pieces (_welch_se_df and the t distribution): those give the
    # same t, p and df to ~1e-15 but not bit for bit, and the committed summary.json files hold these
    from scipy import stats

    r = stats.ttest_ind(np.asarray(a, float), np.asarray(b, float), equal_var=False)
    return {"t": float(r.statistic), "p": float(r.pvalue), "df": float(getattr(r, "df", np.nan))}


def bootstrap_diff(a, b, n: int = 10_000, seed: int = 0, level: float = 0.95) -> Dict[str, float]:
    """Percentile bootstrap interval of mean(a) - mean(b), each sample resampled on its own."""
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    rng = np.random.default_rng(seed)
    da = a[rng.integers(0, len(a), (n, len(a)))].mean(1)
    db = b[rng.integers(0, len(b), (n, len(b)))].mean(1)
    d = da - db
    q = (1.0 - level) / 2.0
    return {"diff": float(a.mean() - b.mean()), "lo": float(np.quantile(d, q)), "hi": float(np.quantile(d, 1.0 - q)),
            "level": level, "n": n}


def compare(a_vals, b_vals, seed: int = 0) -> Dict[str, Any]:
    """mean +- SE of both samples, Welch's t-test and the bootstrap interval of mean(a) - mean(b);
    with 2 or more values a side also the smallest difference Welch's test detects with
    ``POWER`` at these SDs and seeds (``mde``) and the equivalence test (TOST, Welch) within
    ``EQUIV_MARGIN`` x mean(b), b the reference (SB3) side (``tost``)."""
    from experiments.common import min_detectable_diff, tost_welch

    a_vals, b_vals = np.asarray(a_vals, np.float64), np.asarray(b_vals, np.float64)
    ma, sa = mean_se(a_vals)
    mb, sb = mean_se(b_vals)
    out = {"a": {"mean": ma, "se": sa, "n": len(a_vals)}, "b": {"mean": mb, "se": sb, "n": len(b_vals)},
           "welch": welch(a_vals, b_vals), "bootstrap": bootstrap_diff(a_vals, b_vals, seed=seed)}
    if len(a_vals) > 1 and len(b_vals) > 1:
        sd_a, sd_b = float(a_vals.std(ddof=1)), float(b_vals.std(ddof=1))
        out["mde"] = {"power": POWER, "alpha": 0.05, "sd_a": sd_a, "sd_b": sd_b,
                      "diff": min_detectable_diff(sd_a, sd_b, len(a_vals), len(b_vals), power=POWER),
                      "test": "two-sided Welch t (df estimated), normal populations at the samples' SDs"}
        out["tost"] = {"margin_frac_of_b": EQUIV_MARGIN, **tost_welch(a_vals, b_vals, EQUIV_MARGIN * abs(mb))}
    return out
