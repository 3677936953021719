"""experiments/probes/compare_evals.py: cells matched on (alpha, step), the final evaluation read
from eval.json at config.json's steps, seeds=common pairing, clear errors."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from experiments import common  # noqa: E402
from experiments.probes import compare_evals as ce  # noqa: E402


def _cell(folder: Path, steps: int, evals: dict, final: dict) -> Path:
    """evals: {(alpha, step): {seed: (nominal, rel_bias)}}; final: {(alpha, seed): (nominal, rel_bias)}."""
    folder.mkdir(parents=True)
    lines = [json.dumps({"step": st, "seed": s, "alpha": a, "nominal": v[0], "value_bias": {"rel_bias": v[1]}})
             for (a, st), per in evals.items() for s, v in per.items()]
    (folder / "evals.jsonl").write_text("\n".join(lines) + "\n")
    (folder / "config.json").write_text(json.dumps({"steps": steps}))
    (folder / "eval.json").write_text(json.dumps({"runs": [
        {"seed": s, "alpha": a, "nominal": {"mean": v[0]}, "value_bias": {"rel_bias": v[1]}}
        for (a, s), v in final.items()]}))
    return folder


def test_rows_match_alpha_and_step_and_read_the_final_evaluation(tmp_path):
    a = _cell(tmp_path / "a", 400, {(0.2, 200): {0: (10.0, 1.0), 1: (20.0, 3.0), 2: (30.0, 2.0)}},
              {(0.2, 0): (100.0, 0.5), (0.2, 1): (110.0, 0.5), (0.2, 2): (120.0, 0.5)})
    b = _cell(tmp_path / "b", 1000, {(0.2, 200): {0: (1.0, 0.0), 1: (2.0, 0.0)},
                                     (0.2, 400): {0: (50.0, 9.0), 1: (70.0, 7.0)},
                                     (0.5, 400): {0: (5.0, 1.0), 1: (6.0, 1.0)}},
              {(0.2, 0): (0.0, 0.0), (0.2, 1): (1.0, 0.0)})
    rows = ce.compare(ce.read_evals(a), ce.read_evals(b))
    assert [(r["alpha"], r["step"]) for r in rows] == [(0.2, 200), (0.2, 400)]  # 0.5 and 1000 one-sided
    r200, r400 = rows
    assert r200["nominal_a"]["mean"] == pytest.approx(20.0) and r200["nominal_b"]["mean"] == pytest.approx(1.5)
    assert r200["rel_bias_a"]["mean"] == pytest.approx(2.0)
    assert r400["nominal_a"]["mean"] == pytest.approx(110.0)  # A's eval.json at its 400 steps
    assert r400["nominal_b"]["mean"] == pytest.approx(60.0)  # B's evals.jsonl at 400
    assert r400["diff"] == pytest.approx(50.0)
    assert r400["rel_bias_b"]["mean"] == pytest.approx(8.0) and r400["rel_bias_b"]["se"] == pytest.approx(1.0)
    assert 0.0 < r400["welch_p"] < 1.0 and r400["mdd80"] > 0.0
    common = ce.compare(ce.read_evals(a), ce.read_evals(b), steps={200}, common_seeds=True)
    assert len(common) == 1 and common[0]["seeds_a"] == [0, 1]
    assert common[0]["nominal_a"]["mean"] == pytest.approx(15.0)
    md = ce.table(rows, "ten", "hundred")
    assert "nominal, ten" in md and "| 0.2 | 400 |" in md


def test_cli_writes_md_and_json_and_rejects_bad_input(tmp_path):
    per = {0: (1.0, 0.1), 1: (3.0, 0.3)}
    a = _cell(tmp_path / "a", 10, {(None, 5): per}, {})
    b = _cell(tmp_path / "b", 10, {(None, 5): {0: (2.0, 0.0), 1: (6.0, 0.0)}}, {})
    script = ROOT / "experiments" / "probes" / "compare_evals.py"
    out = tmp_path / "cmp" / "x.md"
    out.parent.mkdir()
    p = subprocess.run([sys.executable, str(script), f"A={a}", f"B={b}", f"out={out}"], capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    rows = json.loads(out.with_suffix(".json").read_text())["rows"]
    assert rows[0]["diff"] == pytest.approx(np.mean([1, 3]) - np.mean([2, 6]))
    assert out.read_text().startswith("| alpha |")
    for bad, msg in [([f"A={a}"], "give both cells"), ([f"A={a}", f"B={b}", "seeds=x"], "accepted all, common"),
                     ([f"A={a}", f"B={tmp_path}"], "no evals.jsonl"), ([f"A={a}", f"B={b}", "nope"], "expected key=value"),
                     ([f"A={a}", f"B={b}", "steps=7"], "share no"), ([f"A={a}", f"B={b}", "steps=x"], "integers")]:
        with pytest.raises(common.ArgError, match=msg):
            ce.main(bad)
    p = subprocess.run([sys.executable, str(script), f"A={a}"], capture_output=True, text=True)
    assert p.returncode == 2 and "give both cells" in p.stderr, p.stderr  # the CLI's exit status


def test_rows_of_an_unswept_cell_come_in_step_order(tmp_path):
    """A cell without a sweep (TD3, one alpha-free critic) keys its rows by step alone; they must
    come out by step, the final evaluation last, as a swept cell's do."""
    per = {0: (1.0, 0.1), 1: (3.0, 0.3)}
    evals = {(None, st): per for st in (300, 100, 200)}
    a = _cell(tmp_path / "a", 400, evals, {(None, 0): (5.0, 0.0), (None, 1): (6.0, 0.0)})
    b = _cell(tmp_path / "b", 400, evals, {(None, 0): (7.0, 0.0), (None, 1): (8.0, 0.0)})
    assert [r["step"] for r in ce.compare(ce.read_evals(a), ce.read_evals(b))] == [100, 200, 300, 400]


COMMITTED = sorted(p for p in (ROOT / "experiments" / "results").glob("**/*.json")
                   if p.with_suffix(".md").is_file() and '"label_a"' in p.read_text()[:2000])


@pytest.mark.parametrize("path", COMMITTED, ids=lambda p: str(p.relative_to(ROOT / "experiments" / "results")))
def test_committed_comparisons_come_again_from_their_cells(path):
    """Every committed comparison (its .json names the two cells, the labels and the seeds rule)
    is what compare_evals writes today from the committed cells: its rows and its .md table."""
    saved = json.loads(path.read_text())
    rows = ce.compare(ce.read_evals(ROOT / saved["A"]), ce.read_evals(ROOT / saved["B"]),
                      {r["step"] for r in saved["rows"]}, saved["seeds"] == "common")
    assert [(r.get("alpha"), r["step"]) for r in rows] == [(r.get("alpha"), r["step"]) for r in saved["rows"]]
    for new, old in zip(rows, saved["rows"]):
        assert new["diff"] == pytest.approx(old["diff"]) and new["welch_p"] == pytest.approx(old["welch_p"])
    assert ce.table(rows, saved["label_a"], saved["label_b"]) + "\n" == path.with_suffix(".md").read_text()


def test_the_committed_comparisons_are_found():
    assert len(COMMITTED) >= 5, COMMITTED  # the glob must not silently find none
