"""experiments/peer_sb3.py without SB3 or torch: the settings' translation for the engine, the
statistics, the actor layout shared by both sides, the report on synthetic result files.
(The SB3 keyword check skips where stable-baselines3 is not installed; nothing here imports torch.)"""

import inspect
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
if str(REPO) not in sys.path:
    sys.path.insert(0, str(REPO))

from experiments import peer_sb3  # noqa: E402


def test_the_table_reaches_the_engine_config_unchanged():
    from expectjax import config as config_lib

    s = peer_sb3.SETTINGS
    for algo in peer_sb3.ALGOS:
        c = config_lib.parse(peer_sb3.engine_overrides(algo, 5, "/tmp/x", s))
        assert (c.algo, c.seeds, c.steps, c.num_envs) == (algo, 5, s["steps"], 1)
        assert c.actor_lr == c.critic_lr == s["lr"]
        for k in ("learning_starts", "batch_size", "buffer_size", "train_freq", "gradient_steps", "policy_delay",
                  "tau", "gamma", "expl_noise", "target_noise", "target_noise_clip", "init", "eval_every",
                  "eval_episodes"):
            assert getattr(c, k) == s[k], k
        assert list(c.hidden) == list(s["hidden"])
    kw = peer_sb3.sb3_kwargs("td3_single", s)
    assert kw["policy_kwargs"] == {"net_arch": list(s["hidden"]), "n_critics": 1}
    assert kw["train_freq"] == (s["train_freq"], "step") and kw["gradient_steps"] == s["gradient_steps"]
    assert peer_sb3.sb3_kwargs("td3", s)["policy_kwargs"]["n_critics"] == 2
    with pytest.raises(ValueError, match="policy_delay"):
        peer_sb3.engine_overrides("td3", 1, "/tmp/x", {**s, "gradient_steps": 25})
    with pytest.raises(ValueError, match="accepted"):
        peer_sb3.sb3_kwargs("expectsac", s)
    # importing the script and building both sides' settings imports neither torch nor SB3 (a fresh
    # interpreter: this one's modules depend on the other tests)
    code = ("import sys; sys.path.insert(0, %r); from experiments import peer_sb3; s = peer_sb3.settings_of("
            "peer_sb3.parse_args([])); peer_sb3.sb3_kwargs('td3', s); peer_sb3.engine_overrides('td3', 1, '/tmp/x', s); "
            "s = peer_sb3.settings_of(peer_sb3.parse_args(['family=sac'])); peer_sb3.sb3_kwargs('sac', s); "
            "peer_sb3.engine_overrides('sac_single', 1, '/tmp/x', s); "
            "assert not {'torch', 'stable_baselines3'} & set(sys.modules)" % str(REPO))
    subprocess.run([sys.executable, "-c", code], check=True)


def test_sac_table_reaches_the_engine_config_and_learner():
    """SAC_SETTINGS -> the engine's Config (the keys both sides read) and the SAC learner it
    builds (the temperature's learning rate, target entropy -dim(A), critics), and SB3's kwargs."""
    from expectjax import config as config_lib
    from expectjax.algos import sac

    s = peer_sb3.SAC_SETTINGS
    assert (s["ent_coef_init"], s["target_entropy"], s["target_update_interval"], s["log_prob"]) == (1.0, "auto", 1, "sb3")
    for algo in peer_sb3.SAC_ALGOS:
        c = config_lib.parse(peer_sb3.engine_overrides(algo, 5, "/tmp/x"))
        assert (c.algo, c.preset, c.seeds, c.steps, c.num_envs) == (algo, "sac", 5, s["steps"], 1)
        assert c.actor_lr == c.critic_lr == s["lr"]  # the temperature's Adam runs at actor_lr (sac.make)
        assert (c.ent_coef_init, c.target_entropy, c.sac_log_prob) == (1.0, None, "sb3")
        for k in ("learning_starts", "batch_size", "buffer_size", "train_freq", "gradient_steps", "tau", "gamma",
                  "init", "eval_every", "eval_episodes"):
            assert getattr(c, k) == s[k], k
        assert list(c.hidden) == list(s["hidden"])
        up = sac.make_update(hidden=c.hidden, act_dim=3, n_critics=sac.n_critics(algo), kind=sac.critic_kind(algo),
                             actor_lr=c.actor_lr, critic_lr=c.critic_lr, temp_lr=c.actor_lr, gamma=c.gamma, tau=c.tau,
                             ent_coef_init=c.ent_coef_init, target_entropy=c.target_entropy, weight_init=c.init,
                             log_prob=c.sac_log_prob)
        assert up.target_entropy == -3.0 and up.kind == "l2" and up.n_critics == (2 if algo == "sac" else 1)
        kw = peer_sb3.sb3_kwargs(algo)
        assert kw["policy_kwargs"] == {"net_arch": list(s["hidden"]), "n_critics": up.n_critics}
        assert (kw["learning_rate"], kw["ent_coef"], kw["target_entropy"], kw["target_update_interval"]) == (
            s["lr"], "auto", "auto", 1)
        assert kw["train_freq"] == (s["train_freq"], "step") and kw["gradient_steps"] == s["gradient_steps"]
        assert not {"policy_delay", "target_policy_noise", "action_noise"} & set(kw)
    c = config_lib.parse(peer_sb3.engine_overrides("sac", 1, "/tmp/x", {**s, "ent_coef_init": 0.1, "target_entropy": -1.5}))
    assert (c.ent_coef_init, c.target_entropy) == (0.1, -1.5)
    assert peer_sb3.sb3_kwargs("sac", {**s, "ent_coef_init": 0.1})["ent_coef"] == "auto_0.1"
    with pytest.raises(ValueError, match="target_update_interval"):
        peer_sb3.engine_overrides("sac", 1, "/tmp/x", {**s, "target_update_interval": 2})
    with pytest.raises(ValueError, match="log_prob=sb3"):
        peer_sb3.sb3_kwargs("sac", {**s, "log_prob": "exact"})


def test_sb3_kwargs_are_td3_and_sac_arguments():
    sb3 = pytest.importorskip("stable_baselines3")
    assert set(peer_sb3.sb3_kwargs("td3")) <= set(inspect.signature(sb3.TD3.__init__).parameters)
    assert set(peer_sb3.sb3_kwargs("sac")) <= set(inspect.signature(sb3.SAC.__init__).parameters)


def test_statistics():
    a = np.array([1.0, 2.0, 3.0, 4.0])
    b = np.array([0.0, 0.5, 1.0])
    m, se = peer_sb3.mean_se(a)
    assert m == 2.5 and se == pytest.approx(np.std(a, ddof=1) / 2)
    w = peer_sb3.welch(a, b)
    va, vb = a.var(ddof=1) / 4, b.var(ddof=1) / 3  # Welch's t and Satterthwaite's df by hand
    assert w["t"] == pytest.approx((a.mean() - b.mean()) / np.sqrt(va + vb))
    assert w["df"] == pytest.approx((va + vb) ** 2 / (va ** 2 / 3 + vb ** 2 / 2))
    bs = peer_sb3.bootstrap_diff(a, b, n=2000, seed=1)
    assert bs["diff"] == pytest.approx(2.0) and bs["lo"] < 2.0 < bs["hi"]
    assert bs["lo"] >= a.min() - b.max() and bs["hi"] <= a.max() - b.min()
    same = peer_sb3.bootstrap_diff(a, a + 10.0, n=500)
    assert same["hi"] < 0  # a shift larger than the spread: the interval excludes 0


def test_engine_actor_in_the_shared_layout_computes_the_engine_actor():
    import jax
    import jax.numpy as jnp

    from expectjax import networks

    actor = networks.Actor((8, 6), 3, 1, weight_init="torch")
    obs = jax.random.normal(jax.random.key(1), (4, 11))
    params = actor.init(jax.random.key(0), obs[0])
    w = peer_sb3.flax_actor_weights(jax.tree_util.tree_map(np.asarray, params))
    assert [w[f"W{i}"].shape for i in range(3)] == [(11, 8), (8, 6), (6, 3)]
    want = np.asarray(actor.apply(params, obs))[:, 0, :]
    np.testing.assert_allclose(peer_sb3.mlp_actor_numpy(w)(np.asarray(obs)), want, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(peer_sb3.mlp_actor_jax(w)(obs)), want, rtol=1e-5, atol=1e-6)
    assert np.abs(want).max() <= 1.0 and not np.allclose(want, jnp.zeros_like(want))


def test_sac_actor_in_the_shared_layout_computes_the_deterministic_action():
    """The engine's Gaussian actor: the body and the mean head, tanh last, is its tanh(mean)."""
    import jax

    from expectjax.algos import sac

    up = sac.make_update(hidden=(8, 6), act_dim=3, n_critics=2, kind="l2", actor_lr=1e-3, critic_lr=1e-3,
                         temp_lr=1e-3, gamma=0.99, tau=0.005, weight_init="torch")
    params = up.actor.init(jax.random.key(0), np.zeros(11, np.float32))
    obs = jax.random.normal(jax.random.key(1), (4, 11))
    w = peer_sb3.flax_actor_weights(jax.tree_util.tree_map(np.asarray, params))
    assert [w[f"W{i}"].shape for i in range(3)] == [(11, 8), (8, 6), (6, 3)] and "W3" not in w
    want = np.asarray(up.act(params, obs))
    np.testing.assert_allclose(peer_sb3.mlp_actor_numpy(w)(np.asarray(obs)), want, rtol=1e-5, atol=1e-6)
    # not the log-std head: the layout differs from the one built with Dense_1 as the last layer
    p = params["params"]
    wrong = peer_sb3.flax_actor_weights({"params": {"_Body_0": p["_Body_0"], "Dense_0": p["Dense_1"]}})
    assert not np.allclose(peer_sb3.mlp_actor_numpy(wrong)(np.asarray(obs)), want, atol=1e-3)


def _fake_results(root: Path, finals: dict):
    """SB3 seed files and an engine run folder's evals.jsonl / summary.json, as the two sides write them."""
    steps = [25_000, 50_000]
    for algo, (sb, en) in finals.items():
        d = root / "sb3" / algo
        d.mkdir(parents=True)
        for seed, v in enumerate(sb):
            rec = {"seed": seed, "evals": [{"step": st, "mean": v * st / steps[-1]} for st in steps],
                   "wall_s": 10.0, "eval_wall_s": 1.0}
            (d / f"seed{seed}.json").write_text(json.dumps(rec))
        e = root / "expectjax" / algo
        e.mkdir(parents=True)
        rows = [{"step": st, "run": s, "seed": s, "nominal": v * st / steps[-1]} for st in steps for s, v in enumerate(en)]
        (e / "evals.jsonl").write_text("\n".join(json.dumps(r) for r in rows) + "\n")
        (e / "summary.json").write_text(json.dumps({"wall_s": 20.0, "first_chunk_s (compile + 1 chunk)": 5.0}))


def test_report_on_synthetic_results(tmp_path):
    finals = {"td3": ([1000.0, 1100.0, 1200.0], [1500.0, 1600.0, 1700.0]), "td3_single": ([800.0, 900.0], [850.0, 950.0])}
    _fake_results(tmp_path / "runs", finals)
    res = tmp_path / "res"
    assert peer_sb3.main(["report", f"root={tmp_path / 'runs'}", f"results={res}"]) == 0
    s = json.loads((res / "summary.json").read_text())
    td3 = s["methods"]["td3"]
    assert td3["sb3"]["mean"] == pytest.approx(1100.0) and td3["expectjax"]["mean"] == pytest.approx(1600.0)
    assert td3["expectjax_minus_sb3"]["bootstrap"]["diff"] == pytest.approx(500.0)
    assert td3["expectjax_minus_sb3"]["welch"]["p"] < 0.05
    assert s["methods"]["td3_single"]["expectjax_minus_sb3"]["welch"]["p"] > 0.5
    table = (res / "table.md").read_text()
    assert "| td3 | sb3 (C MuJoCo (Gymnasium Hopper-v4)) | 3 | 50000 | 1100 +- 58 |" in table and "pending" in table
    assert (res / "curves_td3.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert len((res / "curves.csv").read_text().splitlines()) == 1 + 2 * (3 + 3 + 2 + 2)


def test_bad_arguments_exit_2(capsys):
    assert peer_sb3.main(["report", "algos=sac"]) == 2
    assert "accepted: td3, td3_single" in capsys.readouterr().err
    assert peer_sb3.main(["report", "family=sac", "algos=td3"]) == 2
    assert "family=sac; accepted: sac, sac_single" in capsys.readouterr().err
    assert peer_sb3.main(["report", "family=ddpg"]) == 2
    assert "accepted: td3, sac" in capsys.readouterr().err
    assert peer_sb3.main(["bogus"]) == 2


def test_family_picks_its_methods_table_and_folder(tmp_path):
    a = peer_sb3.parse_args(["family=sac"])
    assert a.algos == ["sac", "sac_single"] and a.results == str(peer_sb3.SAC_RESULTS)
    assert peer_sb3.settings_of(a)["lr"] == 3e-4 and "policy_delay" not in peer_sb3.settings_of(a)
    assert peer_sb3.parse_args([]).results == str(peer_sb3.RESULTS) and peer_sb3.parse_args([]).algos == ["td3", "td3_single"]
    _fake_results(tmp_path / "runs", {"sac": ([1000.0, 1200.0], [900.0, 1300.0])})
    res = tmp_path / "res"
    assert peer_sb3.main(["report", "family=sac", f"root={tmp_path / 'runs'}", f"results={res}"]) == 0
    s = json.loads((res / "summary.json").read_text())
    assert s["family"] == "sac" and s["residual_differences"] == list(peer_sb3.SAC_RESIDUAL_DIFFERENCES)
    assert s["settings"]["ent_coef_init"] == 1.0 and list(s["methods"]) == ["sac"]
    assert s["methods"]["sac"]["expectjax_minus_sb3"]["bootstrap"]["diff"] == pytest.approx(0.0)


def test_report_compares_a_running_engine_at_the_last_common_step(tmp_path):
    _fake_results(tmp_path / "runs", {"td3": ([1000.0, 1200.0], [2000.0, 2400.0])})
    e = tmp_path / "runs" / "expectjax" / "td3"
    (e / "summary.json").unlink()  # still running: its evaluations at 25k only, one more being written
    rows = [json.loads(x) for x in (e / "evals.jsonl").read_text().splitlines()]
    (e / "evals.jsonl").write_text("\n".join(json.dumps(r) for r in rows[:3]) + "\n")
    (e / "metrics.jsonl").write_text(json.dumps({"step": 25_000, "time": 42.0}) + "\n")
    (tmp_path / "runs" / "cpu.log").write_text("1 7 30 /venv/python experiments/peer_sb3.py sb3 algos=td3 seeds=5 root=x\n"
                                               "2 7 55 /venv/python experiments/peer_sb3.py sb3 algos=td3 seeds=5 root=x\n")
    res = tmp_path / "res"
    assert peer_sb3.main(["report", f"root={tmp_path / 'runs'}", f"results={res}", "algos=td3"]) == 0
    s = json.loads((res / "summary.json").read_text())["methods"]["td3"]
    assert s["expectjax"]["finished"] is False and s["expectjax"]["wall_s"] == 42.0
    assert s["expectjax"]["last_step"] == 25_000 and s["sb3"]["last_step"] == 50_000 and s["sb3"]["cpu_s"] == 55.0
    assert s["expectjax_minus_sb3"]["step"] == 25_000
    assert s["expectjax_minus_sb3"]["bootstrap"]["diff"] == pytest.approx((1000.0 + 1200.0) / 2 - (500.0 + 600.0) / 2)


def test_cross_scores_saved_actors_on_c_mujoco_and_merges(tmp_path, capsys):
    """The cross step on a saved (random, [8, 8]) actor, C MuJoCo only: a second call skips the
    scored cell, and the report shows the cross table."""
    _fake_results(tmp_path / "runs", {"td3": ([1000.0, 1200.0], [2000.0, 2400.0])})
    (tmp_path / "runs" / "expectjax" / "td3" / "summary.json").unlink()  # the engine side not finished: SB3 only
    rng = np.random.default_rng(0)
    for seed in (0, 1):
        w = {"W0": rng.normal(0, 0.3, (11, 8)), "b0": np.zeros(8), "W1": rng.normal(0, 0.3, (8, 8)), "b1": np.zeros(8),
             "W2": rng.normal(0, 0.3, (8, 3)), "b2": np.zeros(3)}
        np.savez(tmp_path / "runs" / "sb3" / "td3" / f"actor_seed{seed}.npz", **{k: v.astype(np.float32) for k, v in w.items()})
    args = ["cross", f"root={tmp_path / 'runs'}", "algos=td3", "episodes=2", "sims=mujoco"]
    assert peer_sb3.main(args) == 0
    cross = json.loads((tmp_path / "runs" / "cross.json").read_text())
    assert [(r["trained_on"], r["seed"], r["scored_on"], len(r["returns"])) for r in cross["rows"]] == [
        ("sb3", 0, "mujoco", 2), ("sb3", 1, "mujoco", 2)]
    assert all(np.isfinite(r["mean"]) and r["mean"] > 0 for r in cross["rows"])  # healthy reward 1 per step
    assert peer_sb3.main(args) == 0 and "0 cells scored, 2 in all" in capsys.readouterr().out
    assert peer_sb3.main(args[:-2] + ["episodes=3"]) == 2  # a different protocol is refused
    assert peer_sb3.main(["report", f"root={tmp_path / 'runs'}", f"results={tmp_path / 'res'}", "algos=td3"]) == 0
    assert "| td3 | sb3 |" in (tmp_path / "res" / "table.md").read_text()


def test_engine_final_point_from_the_cross_step(tmp_path):
    """eval_every leaves out the last step: the report takes the final policies' MJX cells."""
    _fake_results(tmp_path / "runs", {"td3": ([1000.0, 1200.0], [2000.0, 2400.0])})
    e = tmp_path / "runs" / "expectjax" / "td3"
    (e / "summary.json").write_text(json.dumps({"wall_s": 20.0, "steps_per_run": 75_000}))
    rows = [{"algo": "td3", "trained_on": "expectjax", "seed": s, "scored_on": "mjx", "mean": v, "returns": [v]}
            for s, v in ((0, 3000.0), (1, 3100.0))]
    (tmp_path / "runs" / "cross.json").write_text(json.dumps({"episodes": 1, "rows": rows}))
    res = tmp_path / "res"
    assert peer_sb3.main(["report", f"root={tmp_path / 'runs'}", f"results={res}", "algos=td3"]) == 0
    s = json.loads((res / "summary.json").read_text())["methods"]["td3"]["expectjax"]
    assert s["steps"] == [25_000, 50_000, 75_000] and s["at_last_step"] == [3000.0, 3100.0]
    assert s["final_point_source"].startswith("cross.json")
