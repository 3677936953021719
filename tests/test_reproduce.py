"""The reproduction campaign (experiments/reproduce.py) on the toy env: two cells, the first
finished, the second stopped mid-training at a chunk boundary, then resumed from its checkpoint;
the table with both, the orderings, the diagnostic and the figures; its refusals."""

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from cli_helpers import fault_command  # noqa: E402
from experiments import reproduce  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"


def argv(tmp_path, *more):
    return ["table=1", "envs=pointmass", "methods=td3,expectrl", "alphas=0.2,0.4", "seeds=2", "steps=600",
            "num_envs=4", "episodes=2", "eval_every=400", f"out={tmp_path / 'out'}", f"work={tmp_path / 'work'}",
            "progress=false", "run.learning_starts=300", "run.hidden=16,16", "run.chunk_steps=200",
            "run.buffer_size=2000", "run.batch_size=32", "run.gamma=0.8", *more]


@pytest.mark.slow
def test_campaign_interrupted_and_resumed(tmp_path, capfd, monkeypatch):
    out, work = tmp_path / "out", tmp_path / "work"
    # 1. one cell only: td3 finishes, expectrl waits
    assert reproduce.run(argv(tmp_path, "max_cells=1")) == reproduce.STOPPED_EXIT
    first = capfd.readouterr()
    assert (out / "cells" / "pointmass" / "td3" / "cell.json").is_file()
    assert not (out / "cells" / "pointmass" / "expectrl").exists()
    assert "| TD3 twin critic | done |" in first.out and "| ExpectRL | not started (max_cells) |" in first.out
    # 2. the expectrl cell stopped after its first chunk (the trainer's SIGTERM path): checkpointed
    run_child = reproduce.run_child

    def stop_after_one_chunk(cmd, deadline):  # the trainer through tests/fault_run.py
        if cmd[1:3] == ["-m", "expectjax.run"]:
            cmd = fault_command(cmd[3:], stop_after=1)
        return run_child(cmd, deadline)

    monkeypatch.setattr(reproduce, "run_child", stop_after_one_chunk)
    assert reproduce.run(argv(tmp_path)) == reproduce.STOPPED_EXIT
    err = capfd.readouterr().err
    assert "pointmass/td3: done (skipped)" in err and "stopped at a chunk boundary" in err
    assert not (out / "cells" / "pointmass" / "expectrl").exists()
    assert [p.name for p in (work / "pointmass" / "expectrl" / "checkpoints").iterdir() if p.name.isdigit()] == ["200"]
    # 3. resumed from that checkpoint and finished; the table holds both cells
    monkeypatch.setattr(reproduce, "run_child", run_child)
    assert reproduce.run(argv(tmp_path)) == 0
    cap = capfd.readouterr()
    assert "pointmass/td3: done (skipped)" in cap.err and "pointmass/expectrl: resuming" in cap.err
    assert "from step 200" in cap.err
    md = (out / "table1_reduced.md").read_text()
    assert md == cap.out.strip() + "\n" or cap.out.startswith(md[:200])
    assert "| TD3 twin critic | done |" in md and "| ExpectRL | done |" in md and "ExpectRL α=0.4" in md
    assert md.count("±") >= 6 and "ExpectRL (best α) >= TD3 twin critic" in md
    assert "| ExpectRL (best α < 0.5) > TD3 one critic | not in this campaign (td3_single) |" in md
    res = json.loads((out / "table1_reduced.json").read_text())
    claim = res["envs"]["pointmass"]["orderings"]["ExpectRL (best α) >= TD3 twin critic"]
    assert claim["holds"] in (True, False) and claim["se"] >= 0
    # the resumed cell is the whole run: every chunk logged once, the last at the full budget
    cell = out / "cells" / "pointmass" / "expectrl"
    steps = [int(line.split(",")[0]) for line in (cell / "curve.csv").read_text().splitlines()[1:]]
    assert sorted(steps) == sorted([s for s in (200, 400, 600) for _ in range(4)])
    c = json.loads((cell / "cell.json").read_text())
    assert len(c["runs"]) == 4 and {r["alpha"] for r in c["runs"]} == {0.2, 0.4}
    vb = c["runs"][0]["value_bias"]
    assert vb["critic"] == "the one critic" and vb["n_states"] > 0 and vb["bias"] == pytest.approx(vb["q"] - vb["g"])
    evals = [json.loads(x) for x in (cell / "evals.jsonl").read_text().splitlines()]
    assert {e["step"] for e in evals} == {400} and all(e["value_bias"]["g"] is not None for e in evals)
    td3 = json.loads((out / "cells" / "pointmass" / "td3" / "cell.json").read_text())
    assert td3["runs"][0]["value_bias"]["critic"].startswith("Q1")
    figs = sorted(p.name for p in (out / "figures").iterdir())
    assert figs == ["pointmass_learning_curves.png", "pointmass_nominal_vs_alpha.png", "pointmass_value_bias.png",
                    "pointmass_value_bias_along_training.png"]
    assert all((out / "figures" / f).read_bytes()[:8] == PNG for f in figs)
    # 4. other settings in the same out= are refused before anything runs
    with pytest.raises(reproduce.common.ArgError, match="other settings"):
        reproduce.run(argv(tmp_path, "seeds=3"))


@pytest.mark.parametrize("bad, msg", [
    ("table=3", "table='3' is not known"),
    ("budget=huge", "budget='huge' is not known"),
    ("methods=td3,sac", "not accepted"),
    ("run.num_envs=10", "run.num_envs is set by num_envs="),
    ("envs=hopper9", "unknown env"),
])
def test_bad_input_exits_2(bad, msg, tmp_path, capsys):
    assert reproduce.common.main_guard(reproduce.run, [bad, f"out={tmp_path / 'o'}"]) == 2
    assert msg in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_dry_run_lists_the_reduced_cells(capsys):
    assert reproduce.run(["table=1", "dry_run=true"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [x.split(":")[0] for x in lines] == [f"{e}/{m}" for e in ("hopper", "walker2d")
                                               for m in ("td3", "expectrl", "auto")]
    assert all("steps=1000000" in x and "seeds=5" in x and f"num_envs={reproduce.DEFAULT_NUM_ENVS}" in x for x in lines)
    assert "alpha=0.2,0.3,0.4,0.5" in lines[1] and "eval_episodes=30" in lines[0]
    assert reproduce.run(["table=2", "dry_run=true"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3 and all("env=hopper1" in x and "steps=2000000" in x and "eval_grid=10" in x for x in lines)
    assert reproduce.run(["table=numenvs", "dry_run=true"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert [x.split(":")[0] for x in lines] == ["hopper/expectrl_ne10", "hopper/expectrl_ne100"]
    assert reproduce.run(["table=1", "budget=cpu", "dry_run=true"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 3 and all("hidden=64,64" in x and "steps=300000" in x and "seeds=3" in x for x in lines)


def test_td3_one_critic_row_from_the_expectrl_cells_alpha_half():
    """Table 1's TD3-one-critic row is the ExpectRL cell's alpha 0.5 runs when the campaign has no
    td3_single cell; the ExpectRL view (its best alpha) keeps the alphas below 0.5 only."""
    kw = dict(table="1", env="hopper", seeds=2, steps=100, num_envs=1, episodes=1, grid=1, nominal_only=True,
              eval_every=50, run_args=())
    ex = reproduce.Cell(method="expectrl", algo="expectrl", alphas=(0.3, 0.5), **kw)
    td3 = reproduce.Cell(method="td3", algo="td3", alphas=(), **kw)
    runs = [{"alpha": a, "nominal": v} for a, v in ((0.3, 1.0), (0.3, 3.0), (0.5, 10.0), (0.5, 14.0))]
    loaded = {ex.id: {"runs": runs, "evals": [1], "eval": None}, td3.id: None}
    cells, view = reproduce.derived_single("1", {ex.id: ex, td3.id: td3}, loaded)
    d = cells["hopper/td3_single"]
    assert isinstance(d, reproduce.DerivedCell) and d.label == "TD3 1 critic (ExpectRL α = 0.5)" and d.source == ex.id
    assert reproduce.cell_stats(view[d.id], "nominal")["all"]["mean"] == 12.0
    st = reproduce.cell_stats(view[ex.id], "nominal")
    assert list(st["per_alpha"]) == [0.3] and st["all"]["mean"] == 2.0
    assert loaded[ex.id]["runs"] is runs and len(runs) == 4  # the inputs are not changed
    claims = reproduce.orderings("1", {"expectrl": {"nominal": st}, "td3_single": {"nominal": reproduce.cell_stats(
        view[d.id], "nominal")}}, {}, {c.method for c in cells.values()})
    assert claims["ExpectRL (best α < 0.5) > TD3 one critic"]["holds"] is False
    # a real td3_single cell, another table or a sweep without 0.5: nothing derived
    single = reproduce.Cell(method="td3_single", algo="td3_single", alphas=(), **kw)
    for table, cs in (("1", {ex.id: ex, single.id: single}), ("2", {ex.id: ex}),
                      ("1", {ex.id: dataclasses.replace(ex, alphas=(0.3,))})):
        assert reproduce.derived_single(table, cs, {**loaded, single.id: None}) == (cs, {**loaded, single.id: None})


def test_orderings_by_hand():
    s = lambda m, se: {"all": {"mean": m, "se": se, "n": 3}}  # noqa: E731
    stats = {"td3": {"nominal": s(2.0, 0.1)}, "td3_single": {"nominal": s(1.0, 0.1)},
             "expectrl": {"nominal": {**s(2.5, 0.2), "per_alpha": {0.2: {"mean": 2.5, "se": 0.2, "n": 3},
                                                                   0.4: {"mean": 1.05, "se": 0.1, "n": 3}}}}}
    paper = {"td3": (2.88, 0.1), "td3_single": (2.022, 0.09), "expectrl": (3.1, 0.05), "auto": (3.03, 0.11)}
    c = reproduce.orderings("1", stats, paper, {"td3", "td3_single", "expectrl"})
    one = c["ExpectRL (best α < 0.5) > TD3 one critic"]
    assert one["holds"] and one["diff"] == pytest.approx(1.5) and one["se"] == pytest.approx(np.hypot(0.2, 0.1))
    assert one["text"] == "yes (beyond 2 SE)" and one["paper"] == "yes"
    assert c["ExpectRL (best α) >= TD3 twin critic"]["text"] == "yes (beyond 2 SE)"
    assert c["ExpectRL α=0.4 > TD3 one critic"]["text"] == "yes (within 2 SE)"  # 0.05 < 2 x 0.14
    assert c["AutoExpectRL >= TD3 twin critic"]["text"] == "not in this campaign (auto)"
    stats["td3"]["nominal"] = s(3.0, 0.1)
    assert reproduce.orderings("1", stats, paper)["ExpectRL (best α) >= TD3 twin critic"]["text"] == "no (beyond 2 SE)"
    assert reproduce.orderings("1", stats, paper)["AutoExpectRL >= TD3 twin critic"]["text"] == "pending"
    w = reproduce.orderings("2", {"td3": {"worst": s(0.4, 0.02)}, "expectrl": {"worst": s(0.44, 0.01)}},
                            {"td3": {"worst": (0.4, 0.02)}, "expectrl": {"worst": (0.44, 0.01)}}, {"td3", "expectrl"})
    assert w["ExpectRL worst > TD3 worst"]["holds"] and w["ExpectRL worst > TD3 worst"]["paper"] == "yes"


def test_auto_cell_gets_its_arm_probabilities_figure(tmp_path, monkeypatch):
    """An AutoExpectRL cell's curve.csv (arm_probs per chunk) gives figures/<env>_auto_arm_probs.png,
    one panel per run, titled with the bandit's rule from the cell's config.json; a cell without
    arm probabilities gets none."""
    import matplotlib.figure

    args, _ = reproduce.parse(argv(tmp_path, "methods=auto"))
    _, cells = reproduce.make_cells(args, [])
    (cell,) = cells
    folder = Path(args.out) / "cells" / cell.id
    folder.mkdir(parents=True)
    (folder / "config.json").write_text(json.dumps({"arms": [0.2, 0.5], "eta": 0.2, "learning_starts": 300, "bandit": "top"}))
    rows = [reproduce.curve_csv([{"step": s, "run": r, "seed": r, "return": 1.0, "arm_probs": [p, 1 - p]}
                                 for s, p in ((200, 0.5), (400, 0.7)) for r in (0, 1)])]
    (folder / "curve.csv").write_text(rows[0])
    loaded = {cell.id: {"runs": [{"index": 0, "seed": 0}, {"index": 1, "seed": 1}], "evals": [], "eval": None}}
    titles = []
    real = matplotlib.figure.Figure.suptitle
    monkeypatch.setattr(matplotlib.figure.Figure, "suptitle", lambda self, t, **kw: (titles.append(t), real(self, t, **kw))[1])
    figs = reproduce.make_figures(args, "pointmass", {cell.id: cell}, loaded, {}, {}, tmp_path / "figures")
    assert [p.name for p in figs][-1] == "pointmass_auto_arm_probs.png"
    assert (tmp_path / "figures" / "pointmass_auto_arm_probs.png").read_bytes()[:8] == PNG
    assert any("bandit=top" in t for t in titles)
    (folder / "curve.csv").write_text(reproduce.curve_csv([{"step": 200, "run": 0, "seed": 0, "return": 1.0}]))
    figs = reproduce.make_figures(args, "pointmass", {cell.id: cell}, loaded, {}, {}, tmp_path / "figures2")
    assert "pointmass_auto_arm_probs.png" not in [p.name for p in figs]


def fake_finished_cell(out: Path, cell, q_scale: float = 1.0) -> None:
    """A finished cell's files as collect_cell writes them (cell.json, eval.json, evals.jsonl,
    curve.csv) with made-up scores: run r's nominal return 10 (r + 1), its critic's estimate
    q_scale x its return that followed."""
    folder = out / "cells" / cell.id
    folder.mkdir(parents=True)
    runs = [(i, s, a) for i, (a, s) in enumerate((a, s) for a in (cell.alphas or (None,)) for s in range(cell.seeds))]

    def vb(i, step):
        g = 5.0 + i + step / cell.steps
        return {"critic": "the one critic", "q": q_scale * g, "q_min": q_scale * g, "g": g, "bias": (q_scale - 1) * g,
                "bias_min": (q_scale - 1) * g, "rel_bias": q_scale - 1, "q0": q_scale * g, "g0": g}

    rows = [{"index": i, "seed": s, "alpha": a, "nominal": 10.0 * (i + 1), "worst": None, "average": None,
             "value_bias": vb(i, cell.steps)} for i, s, a in runs]
    (folder / "cell.json").write_text(json.dumps({"settings": cell.settings(), "status": "done", "finished": "now",
                                                  "device": "cpu", "runs": rows}))
    (folder / "eval.json").write_text(json.dumps({"eval": {"device": "cpu"}, "runs": rows}))
    steps = range(cell.eval_every, cell.steps, cell.eval_every)
    (folder / "evals.jsonl").write_text("".join(json.dumps({"step": t, "run": i, "seed": s, "alpha": a, "nominal": 1.0,
                                                            "value_bias": vb(i, t)}) + "\n" for t in steps for i, s, a in runs))
    chunks = range(200, cell.steps + 1, 200)
    (folder / "curve.csv").write_text(reproduce.curve_csv([{"step": t, "run": i, "seed": s, "alpha": a, "return": float(t),
                                                            "q": q_scale * t / 100} for t in chunks for i, s, a in runs]))


def test_one_report_over_the_invocations_of_one_out(tmp_path, monkeypatch):
    """A campaign run as one invocation per method gives one report: after a td3-only invocation
    (its cell already finished, so nothing trains), the table holds the ExpectRL cell of the
    earlier invocation, the orderings that need both and figures of both; cells stay in env,
    then METHODS order; finished cells of other settings are refused; a folder being written
    (.tmp) or of another table is not read."""
    from expectjax import plots

    args, extra = reproduce.parse(argv(tmp_path))
    _, (td3, ex) = reproduce.make_cells(args, extra)
    out = Path(args.out)
    fake_finished_cell(out, ex, q_scale=2.0)
    fake_finished_cell(out, td3)
    tmp = out / "cells" / "pointmass" / "auto.tmp"
    tmp.mkdir()
    (tmp / "cell.json").write_text(json.dumps({"settings": {**td3.settings(), "method": "auto", "algo": "auto"}}))
    other = out / "cells" / "pointmass" / "expectrl_ne10"
    other.mkdir()
    (other / "cell.json").write_text(json.dumps({"settings": {**ex.settings(), "table": "numenvs", "suffix": "_ne10"}}))
    curves = {}
    real = plots.learning_curves
    monkeypatch.setattr(plots, "learning_curves", lambda c, **kw: (curves.update(c), real(c, **kw))[1])
    assert reproduce.run(argv(tmp_path, "methods=td3")) == 0
    md = (out / "table1_reduced.md").read_text()
    assert "| TD3 twin critic | done |" in md and "| ExpectRL | done |" in md and "ExpectRL α=0.4" in md
    assert md.index("| TD3 twin critic |") < md.index("| ExpectRL |")  # METHODS order
    assert "ExpectRL alphas 0.2, 0.4" in md and "not in this campaign (expectrl)" not in md
    assert "| ExpectRL (best α) >= TD3 twin critic | yes (beyond 2 SE) |" in md  # 35 ± 5 vs 15 ± 5
    assert "| AutoExpectRL >= TD3 twin critic | not in this campaign (auto) |" in md
    assert "| ExpectRL α=0.2 | the one |" in md  # the diagnostic's rows of the earlier cell
    assert "| TD3 twin critic | Q1 |" in md  # the registry's critic_columns
    res = json.loads((out / "table1_reduced.json").read_text())
    assert list(res["cells"]) == ["pointmass/td3", "pointmass/expectrl"]
    assert res["envs"]["pointmass"]["orderings"]["ExpectRL (best α) >= TD3 twin critic"]["holds"] is True
    assert set(res["envs"]["pointmass"]["stats"]) == {"td3", "expectrl"}
    assert [Path(p).name for p in res["figures"]] == [
        "pointmass_nominal_vs_alpha.png", "pointmass_learning_curves.png", "pointmass_value_bias.png",
        "pointmass_value_bias_along_training.png"]
    assert set(curves) == {"TD3 twin critic", "ExpectRL α=0.2", "ExpectRL α=0.4"}
    # the next invocation of the same out= with other settings shared by the table is refused
    with pytest.raises(reproduce.common.ArgError, match=r"expectrl holds a finished cell of table=1 with other settings \(seeds\)"):
        reproduce.run(argv(tmp_path, "methods=auto", "seeds=3"))


def test_the_header_names_alphas_only_with_an_alpha_sweep(tmp_path):
    """A campaign with no method that sweeps alpha (methods=td3) has no "ExpectRL alphas" in its
    header; one with expectrl has."""
    args, extra = reproduce.parse(argv(tmp_path, "methods=td3"))
    _, (td3,) = reproduce.make_cells(args, extra)
    fake_finished_cell(Path(args.out), td3)
    assert reproduce.run(argv(tmp_path, "methods=td3")) == 0  # finished: trains nothing
    header = next(line for line in (Path(args.out) / "table1_reduced.md").read_text().splitlines()
                  if line.startswith("Budget:"))
    assert "alphas" not in header and header.startswith("Budget: 600 env steps per run, 2 seeds")


def test_value_bias_along_training_figure(tmp_path, monkeypatch):
    """figures/<env>_value_bias_along_training.png: a row per method / alpha, a line per seed of
    the evaluations' Q, G and relative bias (evals.jsonl, then eval.json at the cell's last step)
    and of the training batches' q (curve.csv)."""
    from expectjax import plots

    args, extra = reproduce.parse(argv(tmp_path))
    _, cells = reproduce.make_cells(args, extra)
    out = Path(args.out)
    for c in cells:
        fake_finished_cell(out, c, q_scale=2.0 if c.method == "expectrl" else 0.5)
    loaded = {c.id: reproduce.load_cell(out, c) for c in cells}
    got = {}
    real = plots.value_bias_along_training
    monkeypatch.setattr(plots, "value_bias_along_training", lambda p, **kw: (got.update(p), real(p, **kw))[1])
    figs = reproduce.make_figures(args, "pointmass", {c.id: c for c in cells}, loaded, {}, {}, tmp_path / "figures")
    p = tmp_path / "figures" / "pointmass_value_bias_along_training.png"
    assert p in figs and p.read_bytes()[:8] == PNG
    assert list(got) == ["TD3 twin critic", "ExpectRL α=0.2", "ExpectRL α=0.4"] and all(set(v) == {0, 1} for v in got.values())
    run = got["ExpectRL α=0.4"][1]  # run index 3
    np.testing.assert_array_equal(run["step"], [400, 600])
    np.testing.assert_allclose(run["g"], [5 + 3 + 400 / 600, 5 + 3 + 1])
    np.testing.assert_allclose(run["q"], 2 * run["g"])
    np.testing.assert_allclose(run["rel_bias"], [1.0, 1.0])
    np.testing.assert_array_equal(run["batch_step"], [200, 400, 600])
    np.testing.assert_allclose(run["batch_q"], [4.0, 8.0, 12.0])
    np.testing.assert_allclose(got["TD3 twin critic"][0]["rel_bias"], [-0.5, -0.5])
    fig = real(got)
    assert len(fig.axes) == 2 * 3


def test_reporting_rules_final_best_and_late_per_run():
    """final = cell.json's score, best = max over the evaluations and the final one, late = mean
    of those at >= 60 % of the steps; per alpha for a sweep."""
    from experiments import reproduce

    cell = {"settings": {"steps": 1000},
            "runs": [{"index": 0, "alpha": 0.2, "nominal": 10.0}, {"index": 1, "alpha": 0.2, "nominal": 30.0},
                     {"index": 2, "alpha": 0.5, "nominal": 99.0}],
            "evals": [{"run": 0, "step": 200, "nominal": 50.0}, {"run": 0, "step": 800, "nominal": 20.0},
                      {"run": 1, "step": 200, "nominal": 5.0}, {"run": 1, "step": 600, "nominal": 40.0},
                      {"run": 2, "step": 800, "nominal": 1.0}]}
    st = reproduce.reporting_rules(cell, 0.2)
    assert st["final"]["mean"] == 20.0 and st["final"]["n"] == 2
    assert st["best"]["mean"] == (50.0 + 40.0) / 2
    assert st["late"]["mean"] == ((20.0 + 10.0) / 2 + (40.0 + 30.0) / 2) / 2
    assert reproduce.reporting_rules(cell, 0.5)["best"]["mean"] == 99.0
