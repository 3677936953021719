"""experiments/common.py's two-sample power and equivalence statistics (no JAX programs):
welch_power and min_detectable_diff against G*Power / statsmodels textbook values and a
Monte-Carlo run of scipy's Welch test, tost_welch against scipy's one-sided Welch tests, and
peer_sb3's restat on the committed peer-comparison folders."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from experiments import common, peer_sb3

RESULTS = Path(__file__).resolve().parents[1] / "experiments" / "results"


def test_power_matches_textbook_values():
    # G*Power / statsmodels TTestIndPower (two-sided, alpha 0.05, equal SDs and n: Student's t)
    t = dict(method="t")
    assert common.welch_power(0.5, 1.0, 1.0, 64, 64, **t) == pytest.approx(0.8014596, abs=1e-6)
    assert common.welch_power(0.8, 1.0, 1.0, 26, 26, **t) == pytest.approx(0.8074866, abs=1e-6)
    assert common.welch_power(0.0, 1.0, 1.0, 5, 5, **t) == pytest.approx(0.05, abs=1e-9)  # no effect: the level
    # units: power depends on diff / SD only; the sign does not matter
    assert common.welch_power(50.0, 100.0, 100.0, 64, 64, **t) == pytest.approx(0.8014596, abs=1e-6)
    assert common.welch_power(-0.5, 1.0, 1.0, 64, 64, **t) == common.welch_power(0.5, 1.0, 1.0, 64, 64, **t)
    # the Welch test as run: at 64 a side it is Student's to 1e-3; at 5 a side conservative
    assert common.welch_power(0.5, 1.0, 1.0, 64, 64) == pytest.approx(0.8014596, abs=1e-3)
    assert common.welch_power(0.0, 1.0, 1.0, 5, 5) == pytest.approx(0.044, abs=1e-3)
    assert common.welch_power(-0.5, 2.0, 1.0, 6, 4) == pytest.approx(common.welch_power(0.5, 2.0, 1.0, 6, 4), abs=1e-12)
    with pytest.raises(ValueError):
        common.welch_power(0.5, 1.0, 1.0, 5, 5, method="z")


def test_min_detectable_diff_inverts_the_power():
    # n = 64 a side detects d = 0.5 with 80.15 % power, so the 80 % MDE is just below 0.5 SD
    for method in ("t", "welch"):
        d64 = common.min_detectable_diff(1.0, 1.0, 64, 64, method=method)
        assert 0.495 < d64 < 0.5
        assert common.welch_power(d64, 1.0, 1.0, 64, 64, method=method) == pytest.approx(0.8, abs=1e-8)
    # 5 seeds a side: 2.02 SDs by the t approximation (a z-test formula would give 1.77, the
    # central-t shortcut 1.83); 2.08 for Welch's test with its df estimated
    d5t = common.min_detectable_diff(1.0, 1.0, 5, 5, method="t")
    assert d5t == pytest.approx(2.0244, abs=5e-4)
    z = (stats.norm.ppf(0.975) + stats.norm.ppf(0.8)) * np.sqrt(2 / 5)
    t = (stats.t.ppf(0.975, 8) + stats.t.ppf(0.8, 8)) * np.sqrt(2 / 5)
    assert d5t > t > z and d5t == pytest.approx(t, rel=0.03)
    d5 = common.min_detectable_diff(1.0, 1.0, 5, 5)
    assert d5 == pytest.approx(2.084, abs=2e-3)
    # scale and the power argument
    assert common.min_detectable_diff(80.0, 80.0, 5, 5) == pytest.approx(80.0 * d5, rel=1e-8)
    assert common.min_detectable_diff(1.0, 1.0, 5, 5, power=0.9) > d5
    assert d5 > common.min_detectable_diff(1.0, 1.0, 5, 5, power=0.5)


def _welch_rejections(diff, sd_a, sd_b, n_a, n_b, reps=40_000, seed=0):
    rng = np.random.default_rng(seed)
    a = rng.normal(diff, sd_a, (reps, n_a))
    b = rng.normal(0.0, sd_b, (reps, n_b))
    return np.mean(stats.ttest_ind(a, b, axis=1, equal_var=False).pvalue < 0.05)


def test_power_at_the_mde_by_monte_carlo():
    """scipy's Welch test on normal samples rejects at the returned difference 80 % of the time
    (Monte-Carlo SE 0.002; unequal SDs and n, and 5 seeds a side, the peer comparisons' case);
    at the t approximation's difference it falls short at 5 a side."""
    for sd_a, sd_b, n_a, n_b in ((94.0, 76.0, 5, 5), (1.0, 1.0, 5, 5), (3.0, 1.0, 6, 4), (1.0, 2.0, 20, 12)):
        d = common.min_detectable_diff(sd_a, sd_b, n_a, n_b)
        assert _welch_rejections(d, sd_a, sd_b, n_a, n_b) == pytest.approx(0.80, abs=0.01)
        assert common.welch_power(0.7 * d, sd_a, sd_b, n_a, n_b) == pytest.approx(
            _welch_rejections(0.7 * d, sd_a, sd_b, n_a, n_b, seed=1), abs=0.01)
    dt = common.min_detectable_diff(1.0, 1.0, 5, 5, method="t")
    assert _welch_rejections(dt, 1.0, 1.0, 5, 5) == pytest.approx(0.777, abs=0.01)
    # a 110-point gap at a pooled SD of 85 and 5 seeds a side is found about 40 % of the time
    assert common.welch_power(110.0, 85.0, 85.0, 5, 5) == pytest.approx(0.41, abs=0.01)
    assert _welch_rejections(110.0, 85.0, 85.0, 5, 5) == pytest.approx(0.41, abs=0.01)


def test_tost_is_two_one_sided_welch_tests():
    rng = np.random.default_rng(3)
    a, b = rng.normal(105.0, 8.0, 7), rng.normal(100.0, 12.0, 5)
    m = 15.0
    r = common.tost_welch(a, b, m)
    lo = stats.ttest_ind(a + m, b, equal_var=False, alternative="greater")  # H0: diff <= -m
    hi = stats.ttest_ind(a - m, b, equal_var=False, alternative="less")  # H0: diff >= +m
    assert r["p_lower"] == pytest.approx(lo.pvalue, rel=1e-9) and r["p_upper"] == pytest.approx(hi.pvalue, rel=1e-9)
    assert r["p"] == max(lo.pvalue, hi.pvalue) and r["diff"] == pytest.approx(a.mean() - b.mean())
    ci = stats.ttest_ind(a, b, equal_var=False).confidence_interval(0.90)
    assert r["ci"] == pytest.approx([ci.low, ci.high], rel=1e-9)
    # p < alpha exactly when the 90 % interval lies inside (-m, m)
    for margin in (1.0, 5.0, 10.0, 15.0, 20.0, 40.0):
        t = common.tost_welch(a, b, margin)
        assert t["equivalent"] == (-margin < t["ci"][0] and t["ci"][1] < margin)
    # many tight seeds equal in law: equivalent; 5 wide seeds: not, whatever the difference
    assert common.tost_welch(rng.normal(0, 1, 200), rng.normal(0, 1, 200), 0.5)["equivalent"]
    assert not common.tost_welch(np.array([300.0, 250, 400, 350, 420]), np.array([320.0, 260, 380, 300, 430]),
                                 33.0)["equivalent"]


@pytest.mark.parametrize("folder,family", [("peer_sb3_hopper", "td3"), ("peer_sb3_hopper_sac", "sac"),
                                           ("peer_sb3_hopper_paper", "td3"), ("peer_sb3_hopper_paper_twin", "td3")])
def test_restat_from_the_committed_folders(tmp_path, folder, family):
    """restat recomputes every comparison from the committed summary.json and cross.json and
    writes the committed table.md again (figures untouched)."""
    res = tmp_path / folder
    res.mkdir()
    for f in ("summary.json", "cross.json"):
        shutil.copy(RESULTS / folder / f, res / f)
    assert peer_sb3.main(["restat", f"family={family}", f"results={res}"]) == 0
    assert (res / "table.md").read_text() == (RESULTS / folder / "table.md").read_text()
    assert json.loads((res / "summary.json").read_text()) == json.loads((RESULTS / folder / "summary.json").read_text())
    s = json.loads((res / "summary.json").read_text())
    for algo, d in s["cross"].items():
        c = d["mujoco"]
        assert c["mde"]["diff"] > abs(c["tost"]["diff"]) and not c["tost"]["equivalent"]
        assert c["tost"]["margin"] == pytest.approx(0.1 * c["b"]["mean"])
