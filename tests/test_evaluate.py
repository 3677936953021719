"""Robust grid evaluation: equality with a plain Python loop, the protocol's statistics,
chunking invariance, vmapped runs, changed physics, the CLI and its refusals; one MJX check."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from cli_helpers import cli

from expectjax import compile_cache
from expectjax import config as config_lib
from expectjax import evaluate
from expectjax.envs.toy import PointMass
from expectjax.train import make_train

TINY = dict(env="pointmass", steps=1000, learning_starts=500, hidden=[16, 16], num_envs=4, chunk_steps=500,
            progress=False, tensorboard=False)


@pytest.fixture(scope="module")
def toy():
    env = PointMass()
    trainer = make_train(config_lib.make(**{k: v for k, v in TINY.items()}), env)
    ev = evaluate.make_evaluator(env, evaluate.policy_fn(trainer))
    obs = jnp.zeros((env.observation_size,), jnp.float32)
    actors = [trainer.actor.init(jax.random.key(s), obs) for s in (1, 2)]
    return env, trainer, ev, actors


def python_loop(env, act, params, head, omegas, episodes, key, T):
    """The protocol written plainly: one episode at a time, stop at the first done."""
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    keys = evaluate.episode_keys(key, episodes)
    out = np.zeros((len(omegas), episodes))
    for k, omega in enumerate(np.asarray(omegas)):
        for e in range(episodes):
            s = reset(keys[e], jnp.asarray(omega))
            ret = 0.0
            for _ in range(T):
                s = step(s, act(params, s.obs, head))
                ret += float(s.reward)
                if float(s.done) > 0:
                    break
            out[k, e] = ret
    return out


def test_grid_equals_python_loop(toy):
    env, trainer, ev, actors = toy
    key = jax.random.key(7)
    omegas = env.uset.grid(3)
    got = evaluate.evaluate_grid(ev, actors[0], 0, points_per_dim=3, episodes=2, key=key)
    want = python_loop(env, jax.jit(evaluate.policy_fn(trainer)), actors[0], 0, omegas, 2, key, env.episode_length)
    np.testing.assert_allclose(got.returns, want, rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(got.points, np.asarray(omegas))
    # the protocol's statistics on the per-point means
    np.testing.assert_allclose(got.mean, want.mean(1), rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(got.worst, want.mean(1).min(), rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(got.average, want.mean(1).mean(), rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(got.worst_point, np.asarray(omegas)[want.mean(1).argmin()])


def test_early_termination_stops_counting():
    """A policy pushing right leaves |x| < 2 well before 50 steps: the return is the sum of the
    rewards up to and including the terminating step, and the episode_length cap cuts it."""
    env = PointMass()
    push = lambda p, obs, h: jnp.ones((1,), jnp.float32)  # noqa: E731
    key = jax.random.key(0)
    omegas = jnp.asarray([[0.5], [3.0]])
    full = evaluate.make_evaluator(env, push).returns(None, 0, omegas, key, episodes=2, chunk_size=4)
    want = python_loop(env, push, None, 0, omegas, 2, key, env.episode_length)
    np.testing.assert_allclose(full, want, rtol=1e-5, atol=1e-4)
    s = env.reset(evaluate.episode_keys(key, 2)[0], omegas[0])
    steps, rewards = 0, []
    while float(s.done) == 0:
        s = env.step(s, jnp.ones((1,)))
        rewards.append(float(s.reward))
        steps += 1
    assert steps < env.episode_length and s.info["truncation"] == 0  # a true termination
    np.testing.assert_allclose(full[0, 0], sum(rewards), rtol=1e-5)
    capped = evaluate.make_evaluator(env, push, episode_length=3).returns(None, 0, omegas, key, episodes=2, chunk_size=4)
    np.testing.assert_allclose(capped[0, 0], sum(rewards[:3]), rtol=1e-5)


def test_value_bias_equals_python_loop():
    """The diagnostic's in-loop sums (Q over counted states, the discounted return that followed
    by the trace trick, the counted-state rule) against the definitions written plainly: per
    step Q and rewards recorded, G_t summed backwards. Twin critics (Q1 and the min differ), a
    policy that terminates and one cut by the cap; gamma 0.8 and T = 30 put the cut at t = 9."""
    env = PointMass()
    trainer = make_train(config_lib.make(**{**TINY, "algo": "td3"}), env)
    obs0 = jnp.zeros((env.observation_size,), jnp.float32)
    act0 = jnp.zeros((env.action_size,), jnp.float32)
    from expectjax import networks

    critic = networks.init_critics(trainer.critic, jax.random.key(4), 2, obs0, act0)
    actor = trainer.actor.init(jax.random.key(5), obs0)
    pushing = jax.tree_util.tree_map(lambda x: x, actor)
    pushing["params"]["Dense_0"]["bias"] = jnp.full_like(actor["params"]["Dense_0"]["bias"], 5.0)  # a = +1: falls off
    still = jax.tree_util.tree_map(lambda x: x, actor)
    still["params"]["Dense_0"]["kernel"] = jnp.zeros_like(actor["params"]["Dense_0"]["kernel"])  # a = 0: stays, cut at T
    still["params"]["Dense_0"]["bias"] = jnp.zeros_like(actor["params"]["Dense_0"]["bias"])
    gamma, T = 0.8, 30
    H = evaluate.value_horizon(gamma)
    assert H == 21 and 0.8 ** H <= evaluate.VALUE_TAIL < 0.8 ** (H - 1)
    ev = evaluate.make_evaluator(env, evaluate.policy_fn(trainer), episode_length=T,
                                 value_fn=evaluate.value_fn(trainer), gamma=gamma)
    plain = evaluate.make_evaluator(env, evaluate.policy_fn(trainer), episode_length=T)
    key = jax.random.key(9)
    omegas = jnp.asarray([[0.5], [3.0]])
    qf = jax.jit(evaluate.value_fn(trainer))
    act = jax.jit(evaluate.policy_fn(trainer))
    step, reset = jax.jit(env.step), jax.jit(env.reset)
    terminated_seen = set()
    for a in (pushing, still):
        (ret, stats), _ = evaluate.run_slots(ev, (a, critic), 0, omegas, key, episodes=2, chunk_size=3)
        np.testing.assert_allclose(ret, evaluate.run_slots(plain, a, 0, omegas, key, episodes=2)[0], rtol=1e-6)
        assert stats.shape == (len(evaluate.VALUE_STATS), 2, 2)
        for k, om in enumerate(np.asarray(omegas)):
            for e in range(2):
                s = reset(evaluate.episode_keys(key, 2)[e], jnp.asarray(om))
                q1s, qms, rs, term = [], [], [], False
                for t in range(T):
                    q1, qm = qf(critic, a, s.obs, s.info["omega"], 0)
                    q1s.append(float(q1)), qms.append(float(qm))
                    s = step(s, act(a, s.obs, 0))
                    rs.append(float(s.reward))
                    if float(s.done) > 0:
                        term = float(s.info["truncation"]) == 0
                        break
                G = np.zeros(len(rs))
                acc = 0.0
                for t in reversed(range(len(rs))):
                    acc = rs[t] + gamma * acc
                    G[t] = acc
                counted = [t for t in range(len(rs)) if term or t < T - H]
                want = [sum(q1s[t] for t in counted), sum(qms[t] for t in counted), sum(G[t] for t in counted),
                        len(counted), q1s[0], qms[0], G[0], float(term)]
                np.testing.assert_allclose(stats[:, k, e], want, rtol=2e-5, atol=2e-4, err_msg=f"point {k} ep {e}")
                terminated_seen.add(term)
    assert terminated_seen == {True, False}
    v = evaluate.summarize_value(stats[:, 0, :], gamma, T, "td3")
    assert v["n_states"] == int(stats[3, 0].sum()) and v["horizon"] == H and v["critic"].startswith("Q1")
    np.testing.assert_allclose(v["bias"], (stats[0, 0].sum() - stats[2, 0].sum()) / stats[3, 0].sum(), rtol=1e-6)
    assert v["q_min"] <= v["q"] + 1e-6  # the min of two critics


def test_summarize_by_hand():
    r = np.array([[[1.0, 3.0], [5.0, 7.0], [0.0, 2.0]]])  # 1 run, K = 3 points, E = 2
    s = evaluate.summarize(r)
    np.testing.assert_array_equal(s["mean"], [[2.0, 6.0, 1.0]])  # R_k
    np.testing.assert_array_equal(s["std"], [[1.0, 1.0, 1.0]])  # ddof 0
    np.testing.assert_array_equal(s["worst"], [1.0])  # min_k R_k
    np.testing.assert_array_equal(s["average"], [3.0])  # mean_k R_k
    np.testing.assert_array_equal(s["worst_index"], [2])


def test_chunking_does_not_change_results(toy):
    env, trainer, ev, actors = toy
    key = jax.random.key(3)
    omegas = env.uset.grid(5)  # 5 points x 3 episodes = 15 slots
    ref = evaluate.run_slots(ev, actors[0], 0, omegas, key, episodes=3, chunk_size=15)[0]
    for c in (1, 4, 7, 64):  # 4 and 7 need padding; 64 > the slots
        got = evaluate.run_slots(ev, actors[0], 0, omegas, key, episodes=3, chunk_size=c)[0]
        np.testing.assert_allclose(got, ref, rtol=1e-6, atol=1e-5, err_msg=f"chunk {c}")
    pure = jax.jit(lambda p, o, k: ev.returns(p, 0, o, k, episodes=3, chunk_size=4))(actors[0], omegas, key)
    np.testing.assert_allclose(pure, ref, rtol=1e-6, atol=1e-5)


def test_vmapped_runs_equal_single_runs(toy):
    env, trainer, ev, actors = toy
    key = jax.random.key(5)
    omegas = env.uset.grid(3)
    stacked = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *actors)
    both = evaluate.evaluate_grid(ev, stacked, jnp.zeros(2, jnp.int32), omegas=omegas, episodes=2, key=key, chunk_size=4)
    assert both.returns.shape == (2, 3, 2) and both.worst.shape == (2,)
    for i, a in enumerate(actors):
        one = evaluate.evaluate_grid(ev, a, 0, omegas=omegas, episodes=2, key=key)
        np.testing.assert_allclose(both.returns[i], one.returns, rtol=1e-6, atol=1e-5)
    pure = ev.returns_runs(stacked, jnp.zeros(2, jnp.int32), omegas, key, episodes=2, chunk_size=5)
    np.testing.assert_allclose(pure, both.returns, rtol=1e-6, atol=1e-5)
    assert not np.allclose(both.returns[0], both.returns[1])  # two policies, two answers


def test_evaluate_runs_scores_every_run_with_its_own_actor(tmp_path):
    """evaluate_runs (the eval.json path) on two stacked hand-made policies a = tanh(k . obs + b):
    each run's per-point means, worst, worst point, average and nominal are those of
    evaluate_grid / evaluate_nominal with that run's policy alone. One pushes right (the light
    mass falls off first: worst at 0.5), one steers back to 0 (the heavy mass is slowest: worst
    at 3.0), so every per-run number tells the runs apart."""
    env = PointMass()
    act = lambda p, obs, head: jnp.tanh(obs @ p["k"] + p["b"])[None]  # noqa: E731
    ev = evaluate.make_evaluator(env, act)
    policies = [{"k": np.zeros(2, np.float32), "b": np.float32(1.0)},
                {"k": np.array([-3.0, -3.0], np.float32), "b": np.float32(0.0)}]
    stacked = jax.tree_util.tree_map(lambda *x: np.stack(x), *policies)
    runs = [{"index": i, "seed": i, "alpha": 0.5, "name": f"run{i}"} for i in range(2)]
    loaded = evaluate.LoadedRuns(config_lib.make(**TINY), env, None, runs, stacked, np.zeros(2, np.int32))
    arrays = {}
    res = evaluate.evaluate_runs(loaded, tmp_path, grid=3, episodes=2, seed=4, progress=False, write=False,
                                 evaluator=ev, chunk=4, arrays=arrays)
    key = jax.random.key(4)
    worst_points = []
    for i, r in enumerate(res["runs"]):
        g = evaluate.evaluate_grid(ev, policies[i], 0, points_per_dim=3, episodes=2, key=key, chunk_size=4)
        n = evaluate.evaluate_nominal(ev, policies[i], 0, episodes=2, key=key, chunk_size=4)
        np.testing.assert_allclose(r["per_point_mean"], g.mean, rtol=1e-6, atol=1e-5, err_msg=f"run {i}")
        np.testing.assert_allclose(r["per_point_std"], g.std, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(arrays["grid"][i], g.returns, rtol=1e-6, atol=1e-5)
        np.testing.assert_allclose(arrays["nominal"][i], n.returns, rtol=1e-6, atol=1e-5)
        assert r["worst"] == pytest.approx(float(g.worst), rel=1e-6, abs=1e-5)
        assert r["average"] == pytest.approx(float(g.average), rel=1e-6, abs=1e-5)
        assert r["worst_point"] == pytest.approx(np.asarray(g.worst_point).tolist())
        assert r["nominal"]["mean"] == pytest.approx(float(n.mean), rel=1e-6, abs=1e-5)
        assert r["nominal"]["std"] == pytest.approx(float(n.std), rel=1e-5, abs=1e-5)
        assert np.ptp(g.mean) > 1e-2  # the grid's points differ
        worst_points.append(r["worst_point"])
    assert worst_points == [[0.5], [3.0]]
    a, b = res["runs"]
    assert abs(a["nominal"]["mean"] - b["nominal"]["mean"]) > 1e-2


def test_omega_changes_the_physics(toy):
    env, trainer, ev, actors = toy
    key = jax.random.key(11)
    ref = evaluate.evaluate_nominal(ev, actors[0], 0, episodes=3, key=key)
    np.testing.assert_allclose(ref.omega, env.uset.reference)
    heavy = evaluate.evaluate_grid(ev, actors[0], 0, omegas=jnp.asarray([[1.0], [3.0]]), episodes=3, key=key)
    np.testing.assert_allclose(heavy.returns[0], ref.returns, rtol=1e-6)  # omega = reference: same episodes
    assert np.all(np.abs(heavy.returns[1] - ref.returns) > 1e-3)  # same initial states, other mass


def test_default_chunk_respects_the_memory_budget():
    env = PointMass()
    b = evaluate.bytes_per_slot(env)
    assert b > 0
    assert evaluate.default_chunk_size(env, 1000, n_runs=4, memory_bytes=40 * b) == 10
    assert evaluate.default_chunk_size(env, 1000, n_runs=1, memory_bytes=35 * b) == 35  # ceil(1000/29) chunks of 35
    assert evaluate.default_chunk_size(env, 30, n_runs=1, memory_bytes=1 << 40) == 30  # never beyond the slots
    assert evaluate.balanced_chunk(10, 4) == 4 and evaluate.balanced_chunk(9, 4) == 3


# ---------------------------------------------------------------------------- CLI
@pytest.fixture(scope="module")
def toy_folder(tmp_path_factory):
    from expectjax import run

    out = tmp_path_factory.mktemp("toyrun") / "run"
    args = [f"{k}={config_lib._dump(v)}" for k, v in TINY.items()]
    assert run.main(args + ["algo=expectrl", "alpha=0.2,0.4", "seeds=2", f"out={out}"]) == 0
    return out


def test_cli_writes_eval_json_and_csv(toy_folder):
    # without JAX_COMPILATION_CACHE_DIR: only the CLI's enable() can set it
    res = cli([f"run={toy_folder}", "grid=4", "episodes=3", "chunk=5", "progress=false"], module="expectjax.evaluate",
              unset=("JAX_COMPILATION_CACHE_DIR",))
    assert res.returncode == 0, res.stderr
    ev = json.loads((toy_folder / "eval.json").read_text())
    runs = json.loads((toy_folder / "runs.json").read_text())
    assert [r["name"] for r in ev["runs"]] == [r["name"] for r in runs] and len(runs) == 4
    assert ev["eval"]["grid"] == 4 and ev["eval"]["episodes"] == 3 and ev["eval"]["chunk"] == 5
    # the CLI turns the compilation cache on, in the folder the environment names (conftest's)
    assert ev["eval"]["compile_cache"]["folder"] == compile_cache.resolve()
    assert len(ev["points"]) == 4 and ev["set"]["names"] == ["mass"]
    for r in ev["runs"]:
        assert r["worst"] == pytest.approx(min(r["per_point_mean"]))
        assert r["average"] == pytest.approx(np.mean(r["per_point_mean"]))
        assert r["nominal"]["episodes"] == 3 and np.isfinite(r["nominal"]["mean"])
    lines = (toy_folder / "eval.csv").read_text().strip().splitlines()
    assert lines[0] == "run,seed,alpha,mass,mean_return,std_return"
    rows = [line.split(",") for line in lines[1:]]
    assert len(rows) == 4 * 4  # runs x points
    assert {(r[1], r[2]) for r in rows} == {("0", "0.2"), ("1", "0.2"), ("0", "0.4"), ("1", "0.4")}
    by_run = {}
    for r in rows:
        by_run.setdefault(int(r[0]), []).append(float(r[4]))
    for r in ev["runs"]:
        np.testing.assert_allclose(by_run[r["index"]], r["per_point_mean"], rtol=1e-5)
    # the same numbers from the function the training CLI will call
    again = evaluate.evaluate_run_folder(toy_folder, 4, 3, chunk=7, progress=False, write=False)
    for a, b in zip(again["runs"], ev["runs"]):
        np.testing.assert_allclose(a["per_point_mean"], b["per_point_mean"], rtol=1e-5)
        assert a["nominal"]["mean"] == pytest.approx(b["nominal"]["mean"], rel=1e-5)


@pytest.mark.parametrize("bad", [
    ["run=/nonexistent/folder"],
    ["run={folder}", "grid=1"],
    ["run={folder}", "episodes=0"],
    ["run={folder}", "colour=red"],
    ["run={folder}", "grid=ten"],
    ["grid=3"],
    ["run={empty}"],
    ["run={folder}", "engine=bullet"],
    ["run={folder}", "engine=mujoco"],  # the toy has no C MuJoCo model
])
def test_cli_bad_input_exits_2_writing_nothing(bad, toy_folder, tmp_path, capsys):
    folder = tmp_path / "copy"
    import shutil

    shutil.copytree(toy_folder, folder, ignore=shutil.ignore_patterns("eval.*"))
    before = sorted(p.name for p in folder.rglob("*"))
    argv = [a.format(folder=folder, empty=tmp_path) for a in bad]
    assert evaluate.main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("expectjax.evaluate: error:")
    assert sorted(p.name for p in folder.rglob("*")) == before


def test_cli_engine_errors_name_the_accepted_values(toy_folder, capsys):
    """engine=: an unknown value lists the accepted ones; mujoco / both on the toy (no Gymnasium
    counterpart) names the envs that have one."""
    assert evaluate.main([f"run={toy_folder}", "engine=bullet"]) == 2
    assert capsys.readouterr().err.strip().endswith("engine='bullet' is not known; accepted: mjx, mujoco, both")
    for engine in ("mujoco", "both"):
        assert evaluate.main([f"run={toy_folder}", f"engine={engine}"]) == 2
        err = capsys.readouterr().err
        assert f"engine={engine} needs a MuJoCo env" in err and "hopper" in err and "'pointmass'" in err


def test_cli_exit_code_through_python_m():
    res = cli(["run=/nonexistent", "grid=3"], module="expectjax.evaluate")
    assert res.returncode == 2 and "no such folder" in res.stderr


# The evaluation on an MJX set (hopper1's grid): tests/test_m2td3.py's hopper1 CLI test, which
# evaluates its trained policy with python -m expectjax.evaluate (one MJX evaluation program).


def test_auto_evaluates_every_head_and_reports_the_best(tmp_path):
    """algo=auto: auto_eval=best_return (default) evaluates the 4 heads of each run on the same
    slots and reports the best head's scores (highest grid average), with every head's scores
    beside; best_weight evaluates the bandit's head only and gives that head's numbers."""
    from expectjax import run

    out = tmp_path / "auto"
    args = [f"{k}={config_lib._dump(v)}" for k, v in TINY.items()]
    assert run.main(args + ["algo=auto", "seeds=2", f"out={out}"]) == 0
    best = evaluate.evaluate_run_folder(out, 3, 2, progress=False, write=False)
    weight = evaluate.evaluate_run_folder(out, 3, 2, progress=False, write=False, auto_eval="best_weight")
    assert best["eval"]["auto_eval"] == "best_return" and best["eval"]["runs_per_program"] == 2 * 4
    assert weight["eval"]["runs_per_program"] == 2
    for b, w in zip(best["runs"], weight["runs"]):
        heads = b["heads"]
        assert [h["head"] for h in heads] == [0, 1, 2, 3] and [h["alpha"] for h in heads] == [0.2, 0.3, 0.4, 0.5]
        averages = [h["average"] for h in heads]
        assert b["head"] == int(np.argmax(averages)) and sum(h["best"] for h in heads) == 1
        assert b["average"] == pytest.approx(max(averages), rel=1e-6)
        assert b["worst"] == pytest.approx(heads[b["head"]]["worst"], rel=1e-6)
        assert b["nominal"]["mean"] == pytest.approx(heads[b["head"]]["nominal"], rel=1e-6)
        assert b["worst"] == pytest.approx(min(b["per_point_mean"]))
        assert len({round(a, 4) for a in averages}) > 1  # the heads are different policies
        # best_weight: the bandit's head, the same numbers as that head under best_return
        assert w["head"] == w["bandit_head"] == b["bandit_head"] and "heads" not in w
        assert w["average"] == pytest.approx(heads[w["head"]]["average"], rel=1e-5, abs=1e-5)
        assert w["nominal"]["mean"] == pytest.approx(heads[w["head"]]["nominal"], rel=1e-5, abs=1e-5)
        # the value diagnostic follows the reported head: the same as best_weight's where they agree
        assert b["value_bias"]["critic"].startswith("the critic head") and b["value_bias"]["q0"] is not None
        if w["head"] == b["head"]:
            assert b["value_bias"]["q0"] == pytest.approx(w["value_bias"]["q0"], rel=1e-5, abs=1e-5)
    assert evaluate.main([f"run={out}", "auto_eval=mean"]) == 2


def test_compare_engines_puts_both_engines_side_by_side():
    """eval_engines.json (engine=both) from two hand-made results: differences are MuJoCo C minus
    MJX per run and per point, per-episode differences only where both engines report one head."""
    from expectjax.evaluate import compare_engines

    def res(nominal, worst, average, per_point, heads, physics):
        runs = [{"index": i, "seed": i, "alpha": None, "name": f"r{i}", "head": h,
                 "nominal": {"mean": n}, "worst": w, "average": a, "per_point_mean": pp, "worst_point": [0.1]}
                for i, (n, w, a, pp, h) in enumerate(zip(nominal, worst, average, per_point, heads))]
        ev = {"grid": 2, "episodes": 2, "seed": 0, "episode_length": 5, "points": 2, "physics": physics}
        return {"run_folder": "f", "env": "hopper1", "algo": "td3", "points": 2, "set": "hopper1", "eval": ev,
                "runs": runs}

    m = res([10.0, 20.0], [8.0, 15.0], [9.0, 18.0], [[8.0, 10.0], [15.0, 21.0]], [0, 1], "mjx f32")
    c = res([11.0, 19.0], [8.5, 15.0], [9.5, 17.0], [[8.5, 10.5], [15.0, 19.0]], [0, 2], "c f64")
    arr = lambda off: {"nominal": np.array([[10.0, 10.0], [20.0, 20.0]]) + off,  # noqa: E731
                       "grid": np.array([[[8.0, 8.0], [10.0, 10.0]], [[15.0, 15.0], [21.0, 21.0]]]) + off}
    out = compare_engines(m, c, arr(0.0), {"nominal": arr(0.0)["nominal"] + [[1.0, 1.0], [0.0, 0.0]],
                                           "grid": arr(0.0)["grid"] + [[[0.5, 0.5], [0.5, 0.5]], [[0.0, 0.0], [0.0, 0.0]]]})
    r0, r1 = out["runs"]
    assert r0["nominal"] == {"mjx": 10.0, "mujoco": 11.0, "difference": 1.0,
                             "episodes": {"mean": 1.0, "mean_abs": 1.0, "max_abs": 1.0, "rel_mean_abs": 0.1}}
    assert r0["worst"]["difference"] == 0.5 and r0["average"]["difference"] == 0.5
    assert r0["per_point_mean"]["difference"] == [0.5, 0.5] and r0["grid_episodes"]["mean"] == 0.5
    assert r1["nominal"]["difference"] == -1.0 and r1["per_point_mean"]["difference"] == [0.0, -2.0]
    assert r1["head"] == {"mjx": 1, "mujoco": 2} and "episodes" not in r1["nominal"] and "grid_episodes" not in r1
    assert out["physics"] == {"mjx": "mjx f32", "mujoco": "c f64"} and out["eval"]["episode_length"] == 5


def test_the_shell_reexports_the_core_and_the_runner():
    """expectjax.evaluate (the shell) hands out the pure core's and the runner's own objects, so
    ``from expectjax.evaluate import X`` and the new homes are one thing."""
    from expectjax.evaluation import core, runner

    for name in core.__all__:
        if name not in ("set_dim", "json_float"):
            assert getattr(evaluate, name) is getattr(core, name), name
    for name in runner.__all__:
        assert getattr(evaluate, name) is getattr(runner, name), name


def test_which_runs_choose_among_heads():
    """The one per-family question (auto_eval= applies): AutoExpectRL's runs, with one head per
    arm, even a single one; every other algorithm's runs have one policy."""
    assert evaluate.bandit_heads(config_lib.make(env="pointmass", algo="auto")) == 4
    assert evaluate.bandit_heads(config_lib.make(env="pointmass", algo="auto", arms=[0.3])) == 1
    for kw in (dict(algo="td3"), dict(algo="td3_single"), dict(algo="expectrl", alpha=[0.3]), dict(algo="sac")):
        assert evaluate.bandit_heads(config_lib.make(env="pointmass", **kw)) is None
