"""The table scripts on the toy env at a tiny budget, the plotting functions, the paper's numbers."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from expectjax import plots  # noqa: E402
from experiments import paper_numbers as paper  # noqa: E402

PNG = b"\x89PNG\r\n\x1a\n"
TINY_RUN = ["run.learning_starts=500", "run.hidden=16,16", "run.num_envs=4", "run.chunk_steps=500"]


def is_png(p: Path) -> bool:
    return p.is_file() and p.read_bytes()[:8] == PNG


# ----------------------------------------------------------------------- table scripts
def test_table2_on_the_toy(tmp_path, capfd):
    from experiments import table2_robust

    out = tmp_path / "t2"
    argv = ["envs=pointmass", "seeds=2", "steps=1000", "grid=3", "episodes=2", "alphas=0.2,0.5",
            "algos=td3,expectrl", f"out={out}", "progress=false", *TINY_RUN]
    assert table2_robust.run(argv) == 0
    md = (out / "table2.md").read_text()
    assert "| env | TD3 mean | ExpectRL mean | Auto mean | TD3 worst | ExpectRL worst | Auto worst |" in md
    assert "**pointmass** (ours)" in md and "pointmass (paper)" in md and "Reduced budget" in md
    ours = next(line for line in md.splitlines() if line.startswith("| **pointmass** (ours)"))
    assert ours.count("±") == 4 and ours.count("not run") == 2 and "(α=" in ours  # Auto not run here
    assert "| pointmass | ExpectRL | worst |" in md  # the per-expectile table
    res = json.loads((out / "table2.json").read_text())
    cell = res["stats"]["pointmass"]["td3"]["cells"]["worst"]
    ev = json.loads((out / "runs" / "pointmass" / "td3" / "eval.json").read_text())
    worst = [r["worst"] for r in ev["runs"]]
    assert cell["n"] == 2 and cell["mean"] == pytest.approx(np.mean(worst))
    assert cell["se"] == pytest.approx(np.std(worst, ddof=1) / np.sqrt(2))
    best = res["stats"]["pointmass"]["expectrl"]["cells"]["worst"]
    per_alpha = res["stats"]["pointmass"]["expectrl"]["per_alpha"]
    assert best["mean"] == pytest.approx(max(v["worst"]["mean"] for v in per_alpha.values()))
    figs = {p.name for p in (out / "figures").iterdir()}
    assert figs == {"pointmass_return_vs_mass.png", "pointmass_learning_curves.png",
                    "pointmass_worst_vs_alpha.png", "pointmass_average_vs_alpha.png"}
    assert all(is_png(out / "figures" / f) for f in figs)
    # the same command again reuses the trained and evaluated folders
    capfd.readouterr()
    assert table2_robust.run(argv) == 0
    err = capfd.readouterr().err
    assert err.count("reusing") == 4 and "training" not in err


def test_table1_on_the_toy_nominal_only(tmp_path):
    from experiments import table1_nominal

    out = tmp_path / "t1"
    assert table1_nominal.run(["envs=pointmass", "seeds=1", "steps=1000", "episodes=3", "alphas=0.2,0.5",
                               "algos=expectrl", f"out={out}", "progress=false", *TINY_RUN]) == 0
    md = (out / "table1.md").read_text()
    assert "| env | TD3 twin critic | TD3 1 critic | ExpectRL best expectile | AutoExpectRL |" in md
    ev = json.loads((out / "runs" / "pointmass" / "expectrl" / "eval.json").read_text())
    assert ev["nominal_only"] and ev["points"] == []
    assert {p.name for p in (out / "figures").iterdir()} == {"pointmass_learning_curves.png",
                                                             "pointmass_nominal_vs_alpha.png"}


def test_dry_run_prints_the_protocol_commands(capsys):
    from experiments import table1_nominal, table3_dr

    assert table3_dr.run(["envs=hopper3,walker1", "dry_run=true", "out=/tmp/never"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    m2td3 = [x for x in lines if "algo=m2td3" in x]  # the engine's M2TD3 column, at the reference's settings
    assert len(m2td3) == 2 and all("preset=m2td3" in x and "dr=false" in x and "seeds=10" in x for x in m2td3)
    lines = [x for x in lines if "algo=m2td3" not in x]
    assert len(lines) == 4 and all("dr=true" in x and "seeds=10" in x for x in lines)
    assert "steps=5000000" in lines[0] and "alpha=0.2,0.3,0.4,0.5" in lines[0] and "steps=2000000" in lines[2]
    assert table1_nominal.run(["dry_run=true", "out=/tmp/never"]) == 0
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 5 * 4 and all("steps=3000000" in x for x in lines)
    assert not Path("/tmp/never").exists()


@pytest.mark.parametrize("argv", [["envs=nowhere"], ["seeds=0"], ["grid=1"], ["colour=red"], ["run.env=hopper"],
                                  ["algos=m2td3"], ["engine=bullet"]])
def test_scripts_refuse_bad_arguments(argv, capsys):
    from experiments import common, table2_robust

    assert common.main_guard(table2_robust.run, argv + ["dry_run=true"]) == 2
    assert "error:" in capsys.readouterr().err


# ------------------------------------------------------------------------------ plots
def test_plots_write_pngs(tmp_path):
    x = np.linspace(0.1, 3.0, 10)
    plots.return_vs_param({"TD3": (x, np.sin(x), 0.1 * np.ones(10)), "ExpectRL": (x, np.cos(x), None)}, "friction",
                          reference=1.0, path=tmp_path / "curve.png")
    g = np.stack(np.meshgrid(np.linspace(0, 1, 4), np.linspace(2, 3, 5), indexing="ij"), -1).reshape(-1, 2)
    plots.heatmaps(g, {"a": g[:, 0] + g[:, 1], "b": g[:, 0] * g[:, 1]}, ["p0", "p1"], path=tmp_path / "heat2.png")
    g3 = np.array([(a, b, c) for a in range(3) for b in range(2) for c in range(4)], float)
    plots.heatmaps(g3, {"m": g3.sum(1)}, ["p0", "p1", "p2"], path=tmp_path / "heat3.png")
    rows = [{"step": s, "run": r, "alpha": a, "return": None if (s == 100 and r == 0) else s * (r + 1)}
            for s in (100, 200) for r in (0, 1) for a in (0.2, None)]
    curves = plots.curves_from_metrics(rows)
    assert set(curves) == {"alpha=0.2", "all"}
    steps, m, se = curves["all"]
    np.testing.assert_array_equal(steps, [100, 200])
    np.testing.assert_allclose(m, [200, 300])  # step 100: run 0 has no finished episode, only run 1 counts
    np.testing.assert_allclose(se, [0, np.std([200, 400], ddof=1) / np.sqrt(2)])
    plots.learning_curves(curves, path=tmp_path / "learn.png")
    plots.perf_vs_alpha([0.2, 0.3, 0.4, 0.5], {"ExpectRL": ([1, 2, 3, 2], [0.1, 0.2, 0.1, 0.3])},
                        baselines={"TD3": (1.5, 0.2)}, path=tmp_path / "alpha.png")
    arm_rows = [{"step": s, "run": r, "arm_probs": [0.25] * 4 if s == 100 else [0.7, 0.1, 0.1, 0.1]}
                for s in (200, 100) for r in (0, 1)]
    fig = plots.arm_probabilities(arm_rows, [{"index": 0, "seed": 0}, {"index": 1, "seed": 1}], [0.2, 0.3, 0.4, 0.5],
                                  learning_starts=150, path=tmp_path / "arms.png")
    line = fig.axes[0].lines[0]  # alpha=0.2 of run 0, sorted by step
    np.testing.assert_array_equal(line.get_xdata(), [100, 200])
    np.testing.assert_allclose(line.get_ydata(), [0.25, 0.7])
    for name in ("curve", "heat2", "heat3", "learn", "alpha", "arms"):
        assert is_png(tmp_path / f"{name}.png"), name


def test_grid_2d_averages_over_the_third_parameter():
    g3 = np.array([(a, b, c) for a in (0.0, 1.0) for b in (5.0, 6.0, 7.0) for c in (10.0, 20.0)])
    x0, x1, z = plots.grid_2d(g3, g3[:, 0] + g3[:, 1] + g3[:, 2])
    np.testing.assert_array_equal(x0, [0, 1])
    np.testing.assert_array_equal(x1, [5, 6, 7])
    np.testing.assert_allclose(z, np.add.outer(x0, x1) + 15.0)  # mean over c of c is 15


def test_mean_se():
    m, se = plots.mean_se([1.0, 2.0, 3.0, np.nan])
    assert m == pytest.approx(2.0) and se == pytest.approx(1.0 / np.sqrt(3))
    m, se = plots.mean_se([4.0])
    assert m == 4.0 and se == 0.0


# ----------------------------------------------------------------------- paper numbers
def test_paper_numbers_cover_every_cell():
    assert set(paper.TABLE1) == {"ant", "halfcheetah", "hopper", "walker2d", "humanoidstandup"}
    assert all(set(v) == {"td3", "td3_single", "expectrl", "auto"} for v in paper.TABLE1.values())
    sets = {f"{e}{i}" for e in ("ant", "halfcheetah", "hopper", "walker", "humanoidstandup") for i in (1, 2, 3)}
    assert set(paper.TABLE2) == set(paper.TABLE3) == set(paper.BEST_ALPHA_DR) == sets
    for table, methods in ((paper.TABLE2, {"td3", "expectrl", "auto"}), (paper.TABLE3, {"expectrl_dr", "m2td3", "td3_dr"})):
        for cells in table.values():
            assert set(cells) == methods
            for c in cells.values():
                assert set(c) == {"mean", "worst"} and all(len(v) == 2 and v[1] >= 0 for v in c.values())
    # spot checks against the LaTeX
    assert paper.TABLE1["hopper"]["expectrl"] == (3.10, 0.05)
    assert paper.TABLE2["walker1"]["expectrl"]["worst"] == (2.77, 0.15)
    assert paper.TABLE3["ant3"]["td3_dr"]["worst"] == (-0.32, 0.03)
    assert paper.scale("humanoidstandup2") == 1e5 and paper.scale("hopper1") == 1e3 and paper.scale("pointmass") == 1.0
    from expectjax import envs

    assert sets == set(envs.SET_NAMES)


def test_precompile_workers_report_rows_and_errors(tmp_path):
    """A worker's JSON line becomes its row; a worker that prints none (a crash, with more
    output on stderr than a pipe holds) becomes an error row with its stderr's tail."""
    from experiments.probes import precompile

    worker = tmp_path / "worker.py"
    worker.write_text(
        "import json, sys\n"
        "i = int(sys.argv[-1])\n"
        "if i == 1:\n"
        "    sys.stderr.write('x' * 200_000 + 'THE END')\n"
        "    sys.exit(3)\n"
        "print(json.dumps({'kind': 'compile', 'only': i}))\n"
    )
    rows, wall = precompile.run_workers(str(worker), ["--precompile", "2"], 3, 2)
    ok = sorted(r["only"] for r in rows if "only" in r)
    errors = [r["error"] for r in rows if "error" in r]
    assert ok == [0, 2] and len(errors) == 1
    assert errors[0].startswith("worker exit 3:") and errors[0].endswith("THE END")
    assert wall >= 0


def test_precompile_worker_argv_and_bench_variants():
    from experiments.probes import bench, precompile

    argv = ["--envs", "hopper3", "--precompile", "3", "--iters=5", "--precompile=2", "--out", "x.json"]
    assert precompile.drop_option(argv, "--precompile") == ["--envs", "hopper3", "--iters=5", "--out", "x.json"]
    assert bench._parse_variant("base") == {}
    assert bench._parse_variant("update_unroll=5,fused_adam=true") == {"update_unroll": 5, "fused_adam": True}
    from expectjax.config import ConfigError

    with pytest.raises(ConfigError):
        bench._parse_variant("update_unroll=0")  # validated like the command line
    # the larger-batch rows of gpu_suite.sh (the same replay ratio, whole delay cycles)
    assert bench._parse_variant("gradient_steps=20,batch_size=500") == {"gradient_steps": 20, "batch_size": 500}
    with pytest.raises(ConfigError, match="must be a multiple of policy_delay"):
        bench._parse_variant("gradient_steps=25,batch_size=400")


def test_precompile_workers_die_with_their_parent(tmp_path):
    """A parent stopped by SIGTERM (``timeout``) kills its compile workers: left running, they
    keep compiling and slow whatever runs next on the machine (docs/performance.md)."""
    import os
    import signal
    import subprocess
    import time

    worker = tmp_path / "worker.py"  # stands in for a script run as --compile-only --only I
    worker.write_text(
        "import os, sys, time\n"
        f"open(os.path.join({str(tmp_path)!r}, 'pid%s' % sys.argv[-1]), 'w').write(str(os.getpid()))\n"
        "time.sleep(120)\n"
    )
    parent = subprocess.Popen(
        [sys.executable, "-c", f"from experiments.probes import precompile; precompile.run_workers({str(worker)!r}, [], 4, 2)"],
        cwd=REPO,
    )
    pid_files = [tmp_path / "pid0", tmp_path / "pid1"]
    deadline = time.time() + 60
    while not all(p.exists() and p.read_text() for p in pid_files) and time.time() < deadline:
        time.sleep(0.2)
    pids = [int(p.read_text()) for p in pid_files]
    parent.send_signal(signal.SIGTERM)
    rc = parent.wait(timeout=30)

    def alive(pid):
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True

    deadline = time.time() + 10
    while any(alive(p) for p in pids) and time.time() < deadline:
        time.sleep(0.2)
    assert not any(alive(p) for p in pids), "compile workers outlived their parent"
    assert rc == 128 + signal.SIGTERM


# ----------------------------------------------------------------------- the GPU suite script
def test_gpu_suite_needs_out_and_a_known_phase(tmp_path):
    """experiments/probes/gpu_suite.sh: one-line errors with exit code 2, and (with PY=echo standing in
    for python) the commands it would run, with no time limit unless BUDGET_S is given."""
    import os
    import subprocess

    script = str(REPO / "experiments" / "probes" / "gpu_suite.sh")

    def suite(*args, **env):
        base = {k: v for k, v in os.environ.items() if k not in ("OUT", "BUDGET_S")}
        return subprocess.run(["bash", script, *args], env={**base, "PY": "echo", **env},
                              capture_output=True, text=True, timeout=60)

    r = suite("bench")
    assert r.returncode == 2 and "OUT is not set" in r.stderr and not r.stdout
    r = suite("fast", OUT=str(tmp_path / "o"))
    assert r.returncode == 2 and "unknown phase 'fast'" in r.stderr
    r = suite("update", OUT=str(tmp_path / "o"), BUDGET_S="ten")
    assert r.returncode == 2 and "BUDGET_S" in r.stderr
    assert not (tmp_path / "o").exists()  # nothing created before the arguments are checked
    r = suite("envstep", "--envs", "humanoidstandup", OUT=str(tmp_path / "o"))
    assert r.returncode == 0, r.stderr
    line = next(x for x in r.stdout.splitlines() if "env_solver_probe.py" in x)
    assert line.endswith(f"--out {tmp_path / 'o'}/env_step.json --envs humanoidstandup")
    r = suite("bench", OUT=str(tmp_path / "o"))
    scripts = [x.split()[0].rsplit("/", 1)[-1] for x in r.stdout.splitlines() if ".py" in x]
    assert r.returncode == 0 and scripts == ["bench.py", "bench.py", "rejax_compare.py", "bench.py"]
    paths = {x.split()[0] for x in r.stdout.splitlines() if ".py" in x}  # the suite runs its neighbours
    assert paths == {str(REPO / "experiments" / "probes" / s) for s in ("bench.py", "rejax_compare.py")}
    assert all(Path(p).is_file() for p in paths)


def test_gpu_suite_refuses_a_card_another_process_holds(tmp_path):
    """A card held by another process (JAX preallocates most of it) is said before any row runs,
    with exit 3 and no result file; one that frees up lets the rows run; one taken between rows
    skips the later rows with a message instead of writing out-of-memory rows."""
    import os
    import subprocess

    script = str(REPO / "experiments" / "probes" / "gpu_suite.sh")
    smi, held = tmp_path / "nvidia-smi", tmp_path / "held"
    smi.write_text("#!/usr/bin/env bash\n"
                   "case \"$*\" in *query-gpu*) echo 'NVIDIA H100 80GB HBM3, 81559 MiB';;\n"
                   f"  *process_name*) [ -s {held} ] && echo \"4242, python, $(cat {held}) MiB\";;\n"
                   f"  *) [ -s {held} ] && echo \"4242, $(cat {held})\";; esac\n")
    smi.chmod(0o755)
    # stands in for python: prints its command; the first row "takes the card" for the later ones
    py = tmp_path / "py"
    py.write_text(f"#!/usr/bin/env bash\necho \"$@\"\necho 61000 > {held}\n")
    py.chmod(0o755)
    env = {**{k: v for k, v in os.environ.items() if k not in ("OUT", "BUDGET_S")}, "NVIDIA_SMI": str(smi),
           "PY": str(py), "OUT": str(tmp_path / "o")}
    held.write_text("61000")
    r = subprocess.run(["bash", script, "bench"], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 3 and "held by other processes (61000 MiB" in r.stderr and ".py" not in r.stdout
    assert sorted(p.name for p in (tmp_path / "o").iterdir()) == ["gpu.txt"]
    held.write_text("")
    r = subprocess.run(["bash", script, "bench"], env=env, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0
    assert [x.split()[0].rsplit("/", 1)[-1] for x in r.stdout.splitlines() if ".py" in x] == ["bench.py"]
    assert r.stderr.count("held by other processes") == 3 and "rejax_compare.py not run" in r.stderr


# ------------------------------------------------------------------- the env-step timing loop
def test_env_step_timing_loop_on_the_toy():
    """The one timing loop of env_solver_probe.py and ant_contact_cost.py: the rollout is
    scan_steps batched env steps at uniform random actions (its reward sum equals stepping by
    hand with the same keys), and the timing reports a compile time, mean and best of the repeats."""
    import jax
    import jax.numpy as jnp

    from expectjax.envs.toy import PointMass
    from experiments.probes.env_solver_probe import rollout_programs, time_rollouts

    env = PointMass()
    reset, rollout, keys, omegas = rollout_programs(env, 3, 4)
    states = reset(keys, omegas)
    _, total = rollout(states, jax.random.PRNGKey(1))
    s, want = states, 0.0
    for k in jax.random.split(jax.random.PRNGKey(1), 4):
        s = jax.vmap(env.step)(s, jax.random.uniform(k, (3, 1), minval=-1.0, maxval=1.0))
        want += float(jnp.sum(s.reward))
    np.testing.assert_allclose(float(total), want, rtol=1e-5)
    t = time_rollouts(env, 3, 4, repeats=2)
    assert set(t) == {"compile_and_first_s", "mean_s", "best_s", "finite"} and t["finite"]
    assert 0 < t["best_s"] <= t["mean_s"]


# ------------------------------------------------------------- update_probe's memory floor
def test_update_probe_floor_counts_float32_master_weights_under_bfloat16_compute():
    """update_probe's floor reads its bytes from the learner state: with compute_dtype=bfloat16
    the parameters, targets and Adam moments stay float32, so the floor is float32's (4 bytes x
    the passes over n_critic and n_actor parameters per run). No compile: shapes only."""
    import jax
    import jax.numpy as jnp

    from conftest import toy_config
    from expectjax.envs.toy import PointMass
    from expectjax.train import make_train
    from experiments.probes.update_probe import floor_bytes_per_grad_step

    got = {}
    for dtype in ("float32", "bfloat16"):
        c = toy_config(algo="expectrl", compute_dtype=dtype)
        tr = make_train(c, PointMass())
        keys = jnp.stack([jax.random.key(s) for s in range(2)])
        st = jax.eval_shape(jax.vmap(tr.init), keys, tr.hyper([0.3, 0.3]))
        got[dtype] = floor_bytes_per_grad_step(st.learner, 2, c.policy_delay)
    n_c, n_a = (sum(x.size for x in jax.tree_util.tree_leaves(t)) // 2 for t in (st.learner.critic, st.learner.actor))
    want = int(4 * (8 * n_c + (n_c + n_a) + (8 * n_a + 3 * (n_a + n_c)) / c.policy_delay))
    assert got["float32"] == got["bfloat16"] == (want, "float32")


# ------------------------------------------------------------ solver_corners_mjx --merge
def test_solver_corners_merge_refuses_a_missing_or_foreign_file_in_one_line(tmp_path, capsys):
    from experiments.probes import solver_corners_mjx as sc

    part = Path(__file__).resolve().parents[1] / "experiments" / "results" / "solver_corners_mjx" / "walker2d_xml_ls.json"
    out = tmp_path / "merged.json"
    (tmp_path / "foreign.json").write_text('{"rows": []}')
    for bad, needle in ((tmp_path / "nowhere.json", f"no such file: {tmp_path / 'nowhere.json'}"),
                        (tmp_path / "foreign.json", "is not a result of this script (no timing, checks, steps")):
        with pytest.raises(SystemExit) as e:
            sc.main(["--merge", str(part), str(bad), "--out", str(out)])
        err = capsys.readouterr().err.strip()
        assert e.value.code == 2 and needle in err and len(err.splitlines()) == 1, err
        assert not out.exists()  # nothing written
    sc.main(["--merge", str(part), "--out", str(out)])  # a per-env result merges
    merged = json.loads(out.read_text())
    assert merged["rows"] == json.loads(part.read_text())["rows"] and merged["runs"][0]["envs"] == ["walker2d"]
