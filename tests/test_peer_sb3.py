"""experiments/peer_sb3.py without SB3 or torch: the settings' translation for the engine, the
statistics, the actor layout shared by both sides, the report on synthetic result files.
(SB3's keywords and defaults are written here, its classes, callback and torch layers faked: nothing
here imports torch or SB3; the check against the installed signature skips where SB3 is absent.)"""

import dataclasses
import functools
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

from experiments import peer_runner, peer_sb3  # noqa: E402  (peer_runner: where the SB3 and cross steps look names up)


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
            "s = peer_sb3.settings_of(peer_sb3.parse_args(['table=paper'])); peer_sb3.sb3_kwargs('td3_single', s); "
            "peer_sb3.engine_overrides('td3_single', 1, '/tmp/x', s); "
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
    kw = peer_sb3.sb3_kwargs("td3_single", peer_sb3.PAPER_SETTINGS)
    assert set(kw) - {"critic_learning_rate"} <= set(inspect.signature(sb3.TD3.__init__).parameters)


def test_paper_table_is_the_papers_with_the_warm_up_cut():
    """table=paper: the paper's hyperparameters for td3 and td3_single, the engine's Config at
    its paper preset but for the warm-up (70 000 cut to 10 000, on both sides; the command line's
    learning_starts= gives it back), its own results folder and run root; SAC has no such table."""
    from expectjax import config as config_lib

    s = peer_sb3.PAPER_SETTINGS
    assert (s["lr"], s["critic_lr"], s["batch_size"], s["hidden"], s["buffer_size"]) == (3e-4, 3e-3, 100, [400, 300], 300_000)
    assert (s["train_freq"], s["gradient_steps"], s["tau"], s["policy_delay"]) == (100, 100, 0.005, 2)
    assert (s["target_noise"], s["target_noise_clip"], s["expl_noise"], s["init"]) == (0.2, 0.5, 0.1, "torch")
    assert s["learning_starts"] == 10_000 and peer_sb3.PAPER_LEARNING_STARTS == config_lib.Config.learning_starts
    a = peer_sb3.parse_args(["table=paper"])
    assert a.algos == ["td3", "td3_single"] and peer_sb3.settings_of(a) == s
    assert a.results == str(peer_sb3.PAPER_RESULTS) and a.root != peer_sb3.parse_args([]).root
    paper = dataclasses.asdict(config_lib.parse(["algo=td3", "preset=paper"]))
    for algo in peer_sb3.ALGOS:
        c = dataclasses.asdict(config_lib.parse(peer_sb3.engine_overrides(algo, 5, "/tmp/x", s)))
        assert (c["actor_lr"], c["critic_lr"]) == (3e-4, 3e-3)
        differ = {k for k in ("actor_lr", "critic_lr", "batch_size", "buffer_size", "train_freq", "gradient_steps",
                              "hidden", "tau", "gamma", "policy_delay", "target_noise", "target_noise_clip",
                              "expl_noise", "init", "learning_starts") if c[k] != paper[k]}
        assert differ == {"learning_starts"}, differ
        kw = peer_sb3.sb3_kwargs(algo, s)
        assert (kw["learning_rate"], kw["critic_learning_rate"], kw["learning_starts"]) == (3e-4, 3e-3, 10_000)
        assert kw["policy_kwargs"] == {"net_arch": [400, 300], "n_critics": 1 if algo == "td3_single" else 2}
    assert peer_sb3.settings_of(peer_sb3.parse_args(["table=paper", "learning_starts=70000"]))["learning_starts"] == 70_000
    assert "critic_learning_rate" not in peer_sb3.sb3_kwargs("td3")  # the budget table: plain TD3, one rate
    with pytest.raises(ValueError, match="one learning rate"):
        peer_sb3.sb3_kwargs("sac", {**peer_sb3.SAC_SETTINGS, "critic_lr": 3e-3})
    with pytest.raises(ValueError, match="one learning rate"):
        peer_sb3.engine_overrides("sac", 1, "/tmp/x", {**peer_sb3.SAC_SETTINGS, "critic_lr": 3e-3})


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


def test_env_halfcheetah_translates_both_sides_and_its_folders(tmp_path, monkeypatch):
    """env=halfcheetah: Gymnasium HalfCheetah-v4 on the SB3 side, the engine's halfcheetah env (its
    record's gym id, so the two name the same model), its own results folders and run roots per
    family; hopper (the default) keeps every name it had; an unknown env fails naming the accepted ones."""
    from expectjax import config as config_lib
    from expectjax.envs.records import record

    for env in peer_sb3.ENVS:
        assert record(env).gym_id == peer_sb3.gym_id(env)
    a = peer_sb3.parse_args(["env=halfcheetah"])
    assert (a.env, a.results, a.root) == ("halfcheetah", str(peer_sb3.REPO_ROOT / "experiments" / "results"
                                                              / "peer_sb3_halfcheetah"), "runs/peer_runs_halfcheetah")
    a = peer_sb3.parse_args(["env=halfcheetah", "family=sac"])
    assert a.results.endswith("/experiments/results/peer_sb3_halfcheetah_sac") and a.root == "runs/peer_runs_halfcheetah_sac"
    assert peer_sb3.parse_args(["env=halfcheetah", "table=paper"]).results.endswith("/peer_sb3_halfcheetah_paper")
    a = peer_sb3.parse_args([])
    assert (a.env, a.results, a.root) == ("hopper", str(peer_sb3.RESULTS), "runs/peer_runs")
    assert peer_sb3.parse_args(["family=sac"]).results == str(peer_sb3.SAC_RESULTS)
    for algo in ("td3", "sac"):
        s = peer_sb3.family_of(algo).settings
        c = config_lib.parse(peer_sb3.engine_overrides(algo, 8, "/tmp/x", s, "halfcheetah"))
        assert (c.env, c.algo, c.seeds) == ("halfcheetah", algo, 8)
        assert config_lib.parse(peer_sb3.engine_overrides(algo, 8, "/tmp/x", s)).env == "hopper"
    # the physics line names the env's own solver caps
    diff = peer_sb3.residual_differences("td3", "halfcheetah")
    solver = record("halfcheetah").solver
    assert f"halfcheetah default of {solver['solver_iterations']} solver and {solver['ls_iterations']}" in diff[0]
    assert sum("same qpos + U(+-0.1), qvel + N(0, 0.1^2) law" in x for x in diff) == 1
    assert not any("0.005" in x or "hopper" in x for x in diff)
    assert peer_sb3.residual_differences("sac") == list(peer_sb3.SAC_RESIDUAL_DIFFERENCES)
    # the report's curves and summary say which env
    _fake_results(tmp_path / "runs", {"td3": ([1000.0, 1200.0], [2000.0, 2400.0])})
    res = tmp_path / "res"
    assert peer_sb3.main(["report", "env=halfcheetah", f"root={tmp_path / 'runs'}", f"results={res}", "algos=td3"]) == 0
    summ = json.loads((res / "summary.json").read_text())
    assert summ["env"] == "halfcheetah" and summ["residual_differences"] == diff
    assert summ["methods"]["td3"]["sb3"]["simulator"] == "C MuJoCo (Gymnasium HalfCheetah-v4)"
    # the SB3 side makes and evaluates on HalfCheetah-v4 (a fake SB3 and torch from here on)
    log = {"predict": []}
    _fake_sb3(monkeypatch, log)
    seen = []
    monkeypatch.setattr(peer_runner, "gym_eval", lambda policy, episodes, seed, gym_env: seen.append(gym_env) or [0.0])
    import gymnasium

    made = []
    real_make = gymnasium.make
    monkeypatch.setattr(gymnasium, "make", lambda name, **kw: made.append(name) or real_make("Hopper-v4"))
    s = {**peer_sb3.SETTINGS, "steps": 400, "learning_starts": 100, "train_freq": 100, "gradient_steps": 2,
         "eval_every": 200, "eval_episodes": 1}
    rec = peer_sb3.train_sb3("td3", 0, s, tmp_path / "td3", "halfcheetah")
    assert made == ["HalfCheetah-v4"] and set(seen) == {"HalfCheetah-v4"} and rec["env"] == "HalfCheetah-v4"
    with pytest.raises(ValueError, match="unknown env 'walker'; accepted: hopper, halfcheetah"):
        peer_sb3.gym_id("walker")


def test_unknown_env_exits_2_naming_the_accepted_ones(capsys):
    assert peer_sb3.main(["settings", "env=walker"]) == 2
    assert "unknown env 'walker'; accepted: hopper, halfcheetah" in capsys.readouterr().err


def test_only_seeds_trains_those_seeds_in_range(tmp_path, monkeypatch, capsys):
    """sb3 only_seeds=k (one process per seed): those seeds of range(seeds), in that order; a seed
    outside range(seeds) exits 2."""
    done = []

    def fake_train(algo, seed, s, folder, env):
        done.append((algo, seed, env))
        return {"evals": [{"mean": 1.0}], "wall_s": 1.0, "train_steps_per_s": 1.0}

    monkeypatch.setattr(peer_runner, "train_sb3", fake_train)
    assert peer_sb3.main(["sb3", "env=halfcheetah", "algos=td3", "seeds=8", "only_seeds=[5,2]", f"root={tmp_path}"]) == 0
    assert done == [("td3", 5, "halfcheetah"), ("td3", 2, "halfcheetah")]
    assert peer_sb3.main(["sb3", "seeds=8", "only_seeds=8", f"root={tmp_path}"]) == 2
    assert "only_seeds [8] outside range(seeds=8)" in capsys.readouterr().err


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
    from expectjax import cross_engine  # each seed's own actor, the cross step's episodes, the engine's starts

    for r in cross["rows"]:
        w = dict(np.load(tmp_path / "runs" / "sb3" / "td3" / f"actor_seed{r['seed']}.npz"))
        want = cross_engine.mujoco_returns(peer_sb3.mlp_actor_numpy(w), "hopper", 2, peer_sb3.CROSS_SEED)
        np.testing.assert_allclose(r["returns"], want, rtol=1e-9)
        assert r["mean"] == pytest.approx(np.mean(want))
    assert cross["rows"][0]["returns"] != cross["rows"][1]["returns"] and cross["seed"] == peer_sb3.CROSS_SEED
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


# --------------------------------------------------------------------------- SB3 without SB3
# stable_baselines3 2.x's documented constructor parameters and their defaults (TD3 and SAC),
# written here so the translation is checked where SB3 is not installed (always in the suite).
_OFF_POLICY = dict(learning_rate=None, buffer_size=1_000_000, learning_starts=100, batch_size=256, tau=0.005,
                   gamma=0.99, train_freq=1, gradient_steps=1, action_noise=None, replay_buffer_class=None,
                   replay_buffer_kwargs=None, optimize_memory_usage=False, n_steps=1, stats_window_size=100,
                   tensorboard_log=None, policy_kwargs=None, verbose=0, seed=None, device="auto",
                   _init_setup_model=True)
SB3_TD3 = {**_OFF_POLICY, "learning_rate": 1e-3, "policy_delay": 2, "target_policy_noise": 0.2, "target_noise_clip": 0.5}
SB3_SAC = {**_OFF_POLICY, "learning_rate": 3e-4, "ent_coef": "auto", "target_update_interval": 1,
           "target_entropy": "auto", "use_sde": False, "sde_sample_freq": -1, "use_sde_at_warmup": False}
SB3_POLICY_KWARGS = {"net_arch", "n_critics", "activation_fn", "share_features_extractor"}  # TD3Policy / SACPolicy
SB3_TD3_CRITIC_RATE = {**SB3_TD3, "critic_learning_rate": None}  # peer_sb3.td3_with_critic_rate's class

# table key -> (SB3 keyword, the value SB3 gets); "policy_kwargs.x" is a key of policy_kwargs
_COMMON_SB3 = {"lr": ("learning_rate", float), "buffer_size": ("buffer_size", int),
               "learning_starts": ("learning_starts", int), "batch_size": ("batch_size", int),
               "tau": ("tau", float), "gamma": ("gamma", float), "train_freq": ("train_freq", lambda v: (v, "step")),
               "gradient_steps": ("gradient_steps", int), "hidden": ("policy_kwargs.net_arch", list)}
SB3_TRANSLATION = {
    "td3": {**_COMMON_SB3, "policy_delay": ("policy_delay", int), "target_noise": ("target_policy_noise", float),
            "target_noise_clip": ("target_noise_clip", float)},
    "sac": {**_COMMON_SB3, "ent_coef_init": ("ent_coef", lambda v: "auto" if v == 1.0 else f"auto_{v}"),
            "target_entropy": ("target_entropy", lambda v: v), "target_update_interval": ("target_update_interval", int)},
}
# the paper table: lr is the actor's (SB3's learning_rate), critic_lr the critics' (the subclass's keyword)
SB3_TRANSLATION["td3_paper"] = {**SB3_TRANSLATION["td3"], "critic_lr": ("critic_learning_rate", float)}
SB3_SIGNATURE = {"td3": SB3_TD3, "sac": SB3_SAC, "td3_paper": SB3_TD3_CRITIC_RATE}
TABLES = [("td3", "budget"), ("td3", "paper"), ("sac", "budget")]  # (family, table): every table of the script
# the table's keys that reach SB3 elsewhere: train_sb3 (steps -> learn, expl_noise -> NormalActionNoise,
# eval_every / eval_episodes -> its callback) or that only one value of is accepted (init, log_prob)
SB3_ELSEWHERE = {"td3": {"steps", "expl_noise", "eval_every", "eval_episodes", "init"},
                 "sac": {"steps", "eval_every", "eval_episodes", "init", "log_prob"}}
SB3_ELSEWHERE["td3_paper"] = SB3_ELSEWHERE["td3"]
_OTHER_VALUE = {"lr": 7e-4, "buffer_size": 12_345, "learning_starts": 321, "batch_size": 96, "tau": 0.02,
                "gamma": 0.97, "train_freq": 17, "gradient_steps": 9, "hidden": [7, 5], "policy_delay": 3,
                "target_noise": 0.3, "target_noise_clip": 0.4, "ent_coef_init": 0.3, "target_entropy": -1.5,
                "target_update_interval": 2, "critic_lr": 2e-3}


def _spec_name(family, table):
    return family if table == "budget" else f"{family}_{table}"


def _get(kw, name):
    return kw["policy_kwargs"][name.split(".")[1]] if name.startswith("policy_kwargs.") else kw[name]


@pytest.mark.parametrize("family,table", TABLES)
def test_sb3_kwargs_translate_every_key_of_the_table(family, table):
    """sb3_kwargs against SB3's documented names and defaults (no SB3 import): exactly the
    translated keys, every key of the table accounted for, each key's value reaching its SB3
    keyword (also where the table equals SB3's default: each key set to another value moves
    that keyword, and only it), n_critics from the method. The paper table's critic_lr is the
    keyword of td3_with_critic_rate's class, which sb3_algorithm picks for it alone."""
    fam = peer_sb3.FAMILIES[family]
    s = fam.table(table).settings
    name = _spec_name(family, table)
    spec, sig = SB3_TRANSLATION[name], SB3_SIGNATURE[name]
    assert set(s) == set(spec) | SB3_ELSEWHERE[name]
    for algo in fam.algos:
        kw = peer_sb3.sb3_kwargs(algo, s)
        assert set(kw) <= set(sig) and set(kw["policy_kwargs"]) <= SB3_POLICY_KWARGS
        want = {"replay_buffer_kwargs": {"handle_timeout_termination": True},
                "policy_kwargs": {"n_critics": 1 if algo.endswith("_single") else 2}}
        if family == "sac":
            want["use_sde"] = False
        for key, (name, f) in spec.items():
            if name.startswith("policy_kwargs."):
                want["policy_kwargs"][name.split(".")[1]] = f(s[key])
            else:
                want[name] = f(s[key])
        assert kw == want
        for key, (name, f) in spec.items():
            other = peer_sb3.sb3_kwargs(algo, {**s, key: _OTHER_VALUE[key]})
            assert _get(other, name) == f(_OTHER_VALUE[key]) != _get(kw, name), key
            changed = {k for k in kw if other[k] != kw[k]}
            assert changed == {name.split(".")[0]}, key
        assert ("critic_learning_rate" in kw) == (table == "paper")
    # what the table sets away from SB3's defaults (the budget's keys) is passed, not left to them
    td3 = peer_sb3.sb3_kwargs(fam.algos[0], s)
    assert td3["learning_starts"] != sig["learning_starts"] and td3["buffer_size"] != sig["buffer_size"]
    assert td3["train_freq"] != sig["train_freq"] and td3["gradient_steps"] != sig["gradient_steps"]


class _FakeTensor:
    def __init__(self, a):
        self.a = np.asarray(a, np.float32)

    def detach(self):
        return self

    def cpu(self):
        return self

    def numpy(self):
        return self.a


class _Linear:
    def __init__(self, rng, n_in, n_out):
        self.weight = _FakeTensor(rng.normal(0, 0.5, (n_out, n_in)))  # torch's (out, in)
        self.bias = _FakeTensor(rng.normal(0, 0.5, n_out))

    def __call__(self, x):
        return x @ self.weight.a.T + self.bias.a


class _ReLU:
    def __call__(self, x):
        return np.maximum(x, 0.0)


class _Tanh:
    def __call__(self, x):
        return np.tanh(x)


def _fake_torch():
    import types

    torch = types.ModuleType("torch")
    torch.nn = types.SimpleNamespace(Linear=_Linear)
    torch.set_num_threads = lambda n: None
    torch.__version__ = "fake"
    return torch


def _fake_actor(kind, rng, hidden=(8, 6), obs_dim=11, act_dim=3):
    """SB3's actor modules: TD3's mu = Sequential(Linear, ReLU, ..., Linear, Tanh); SAC's
    latent_pi = Sequential(Linear, ReLU, ...), then the Linear mean head mu and log_std; and its
    deterministic action by hand."""
    from types import SimpleNamespace

    sizes = (obs_dim, *hidden)
    body = []
    for a, b in zip(sizes[:-1], sizes[1:]):
        body += [_Linear(rng, a, b), _ReLU()]
    if kind == "td3":
        actor = SimpleNamespace(mu=body + [_Linear(rng, sizes[-1], act_dim), _Tanh()])
        forward = lambda x: _seq(actor.mu, x)  # noqa: E731
    else:
        actor = SimpleNamespace(latent_pi=body, mu=_Linear(rng, sizes[-1], act_dim),
                                log_std=_Linear(rng, sizes[-1], act_dim))
        forward = lambda x: np.tanh(actor.mu(_seq(actor.latent_pi, x)))  # noqa: E731
    return actor, forward


def _seq(layers, x):
    for layer in layers:
        x = layer(x)
    return x


@pytest.mark.parametrize("kind", ["td3", "sac"])
def test_sb3_actor_weights_give_the_sb3_actors_deterministic_action(kind, monkeypatch):
    """sb3_actor_weights on SB3's module layout (a fake torch: Linear layers holding (out, in)
    weights): the shared layout's MLP is the SB3 actor's deterministic action, the log-std head
    left out."""
    from types import SimpleNamespace

    monkeypatch.setitem(sys.modules, "torch", _fake_torch())
    rng = np.random.default_rng(1)
    actor, forward = _fake_actor(kind, rng)
    w = peer_sb3.sb3_actor_weights(SimpleNamespace(actor=actor))
    assert sorted(w) == ["W0", "W1", "W2", "b0", "b1", "b2"]
    assert [w[f"W{i}"].shape for i in range(3)] == [(11, 8), (8, 6), (6, 3)]
    obs = rng.normal(0, 1, (5, 11)).astype(np.float32)
    want = forward(obs)
    np.testing.assert_allclose(peer_sb3.mlp_actor_numpy(w)(obs), want, rtol=1e-5, atol=1e-6)
    assert np.ptp(want) > 0.1


def test_gym_eval_seeds_each_episode_and_stops_at_termination_or_truncation(monkeypatch):
    """gym_eval on a fake Gymnasium env: episode k resets with seed + k, the policy sees a batch
    of one observation, an episode ends at its termination or its truncation (stepping past
    either fails), rewards are summed."""
    import gymnasium

    made = []

    class Env:
        def __init__(self, name):
            self.name, self.seeds, self.closed, self.done = name, [], False, True

        def reset(self, seed=None):
            self.seeds.append(seed)
            self.t, self.done = 0, False
            return np.full(11, float(seed)), {}

        def step(self, a):
            assert not self.done and np.shape(a) == (3,)
            self.t += 1
            term = self.seeds[-1] % 2 == 0 and self.t >= 3  # even seeds fall at step 3
            trunc = self.t >= 5  # the time limit
            self.done = term or trunc
            return np.full(11, float(self.seeds[-1])), float(self.t), term, trunc and not term, {}

        def close(self):
            self.closed = True

    def make(name, **kw):
        made.append(Env(name))
        return made[-1]

    monkeypatch.setattr(gymnasium, "make", make)
    shapes = []

    def policy(obs):
        shapes.append(np.shape(obs))
        return np.zeros((len(obs), 3))

    rets = peer_sb3.gym_eval(policy, 3, seed=10)
    assert rets == [6.0, 15.0, 6.0]  # 1 + 2 + 3 (terminated), 1 + ... + 5 (truncated)
    env, = made
    assert env.name == peer_sb3.GYM_ENV and env.seeds == [10, 11, 12] and env.closed
    assert set(shapes) == {(1, 11)} and len(shapes) == 3 + 5 + 3


class _FakeAdam:
    """torch.optim.Adam as far as SB3's learning-rate code touches it: param_groups (one group,
    its "lr"); step() logs (name, the rate it stepped at)."""

    def __init__(self, name, lr, log):
        self.name, self.log, self.param_groups = name, log, [{"lr": lr, "params": []}]

    def step(self):
        self.log.setdefault("steps", []).append((self.name, self.param_groups[0]["lr"]))


def _fake_sb3(monkeypatch, log):
    """stable_baselines3's TD3 / SAC, BaseCallback and NormalActionNoise as far as train_sb3 uses
    them; learn() runs SB3's off-policy loop: callback.on_rollout_start, train_freq env steps
    (on_step after each, which sets num_timesteps), then an update phase once past
    learning_starts, until total_timesteps."""
    import types

    class BaseCallback:
        def __init__(self, verbose=0):
            self.n_calls, self.num_timesteps, self.model = 0, 0, None

        def init_callback(self, model):
            self.model = model

        def on_training_start(self, locals_, globals_):
            self.num_timesteps = self.model.num_timesteps

        def on_rollout_start(self):
            self._on_rollout_start()

        def _on_rollout_start(self):
            pass

        def on_step(self):
            self.n_calls += 1
            self.num_timesteps = self.model.num_timesteps
            return self._on_step()

    class NormalActionNoise:
        def __init__(self, mean, sigma):
            self.mean, self.sigma = np.asarray(mean), np.asarray(sigma)

    class Logger:
        def record(self, key, value, exclude=None):
            log.setdefault("logged", []).append((key, value))

    class Algo:
        # as SB3's: one learning_rate, both networks' Adam built at lr_schedule(1) in _setup_model
        # (TD3Policy / SACPolicy), both reset to lr_schedule(progress) at the start of every train()
        def __init__(self, policy, env, learning_rate=1e-3, _init_setup_model=True, **kw):
            log["init"] = dict(cls=type(self).__name__, policy=policy, learning_rate=learning_rate, **kw)
            log["model"] = self
            self.learning_rate, self.num_timesteps, self.updates, self._n_updates = learning_rate, 0, 0, 0
            self.lr_schedule = learning_rate if callable(learning_rate) else (lambda _: float(learning_rate))
            self._current_progress_remaining, self.logger, self.seed = 1.0, Logger(), kw["seed"]
            if _init_setup_model:
                self._setup_model()

        def _setup_model(self):
            actor, _ = _fake_actor(self.kind, np.random.default_rng(self.seed))
            actor.optimizer = _FakeAdam("actor", self.lr_schedule(1), log)
            crng = np.random.default_rng(self.seed + 100)  # ContinuousCritic: q_networks on concat[obs, act]
            q_networks = [[_Linear(crng, 14, 8), _ReLU(), _Linear(crng, 8, 6), _ReLU(), _Linear(crng, 6, 1)]
                          for _ in range(log["init"].get("policy_kwargs", {}).get("n_critics", 2))]
            critic = types.SimpleNamespace(optimizer=_FakeAdam("critic", self.lr_schedule(1), log), q_networks=q_networks)
            self.policy = types.SimpleNamespace(actor=actor, critic=critic)
            self.actor, self.critic = self.policy.actor, self.policy.critic  # _create_aliases

        def _update_learning_rate(self, optimizers):  # BaseAlgorithm._update_learning_rate
            self.logger.record("train/learning_rate", self.lr_schedule(self._current_progress_remaining))
            for optimizer in optimizers if isinstance(optimizers, list) else [optimizers]:
                for group in optimizer.param_groups:  # common.utils.update_learning_rate
                    group["lr"] = self.lr_schedule(self._current_progress_remaining)

        def train(self, gradient_steps, batch_size=100):  # TD3.train / SAC.train: the rates, then the steps
            self._update_learning_rate([self.actor.optimizer, self.critic.optimizer])
            for _ in range(gradient_steps):
                self._n_updates += 1
                self.critic.optimizer.step()
                if self._n_updates % log["init"].get("policy_delay", 1) == 0:
                    self.actor.optimizer.step()

        def learn(self, total_timesteps, callback=None):
            log["total_timesteps"] = total_timesteps
            kw = log["init"]
            callback.init_callback(self)
            callback.on_training_start({}, {})
            while self.num_timesteps < total_timesteps:
                callback.on_rollout_start()
                for _ in range(kw["train_freq"][0]):
                    self.num_timesteps += 1
                    callback.on_step()
                self._current_progress_remaining = 1.0 - self.num_timesteps / total_timesteps
                if self.num_timesteps > kw["learning_starts"]:
                    self.updates += 1
                    self.train(kw["gradient_steps"], kw["batch_size"])
            return self

        def predict(self, obs, deterministic=False):
            log["predict"].append((self.num_timesteps, self.updates, deterministic))
            return np.zeros((len(obs), 3), np.float32), None

    sb3 = types.ModuleType("stable_baselines3")
    sb3.__version__ = "fake"
    sb3.TD3 = type("TD3", (Algo,), {"kind": "td3"})
    sb3.SAC = type("SAC", (Algo,), {"kind": "sac"})
    common = types.ModuleType("stable_baselines3.common")
    callbacks = types.ModuleType("stable_baselines3.common.callbacks")
    callbacks.BaseCallback = BaseCallback
    noise = types.ModuleType("stable_baselines3.common.noise")
    noise.NormalActionNoise = NormalActionNoise
    sb3.common, common.callbacks, common.noise = common, callbacks, noise
    for name, mod in (("stable_baselines3", sb3), ("stable_baselines3.common", common),
                      ("stable_baselines3.common.callbacks", callbacks), ("stable_baselines3.common.noise", noise),
                      ("torch", _fake_torch())):
        monkeypatch.setitem(sys.modules, name, mod)


@pytest.mark.parametrize("algo", ["td3_single", "sac"])
def test_train_sb3_builds_learns_evaluates_and_saves(algo, tmp_path, monkeypatch):
    """train_sb3 on a fake SB3 (no torch): the class of the family with sb3_kwargs, seed, CPU and
    (TD3) NormalActionNoise(0, expl_noise); learn for the table's steps; a deterministic
    evaluation of eval_episodes episodes (the run's fixed evaluation seed) at the first rollout
    start at or past each multiple of eval_every, after the update phase of that step, and one at
    the end; the SB3 actor's weights in actor_seed{seed}.npz and the curve in seed{seed}.json."""
    log = {"predict": []}
    _fake_sb3(monkeypatch, log)
    evals = []

    def fake_gym_eval(policy, episodes, seed, gym_env):
        assert gym_env == "Hopper-v4"  # env's default
        policy(np.zeros((1, 11), np.float32))
        evals.append((episodes, seed, log["predict"][-1]))
        return [float(len(evals))] * episodes

    monkeypatch.setattr(peer_runner, "gym_eval", fake_gym_eval)
    fam = peer_sb3.family_of(algo)
    s = {**fam.settings, "steps": 1000, "learning_starts": 150, "train_freq": 100, "eval_every": 300,
         "eval_episodes": 2}
    rec = peer_sb3.train_sb3(algo, 3, s, tmp_path / algo)
    init = log["init"]
    assert init.pop("cls") == fam.sb3_class and init.pop("policy") == "MlpPolicy"
    assert (init.pop("seed"), init.pop("device")) == (3, "cpu")
    init.pop("verbose", None)
    noise = init.pop("action_noise", None)
    if fam.action_noise:
        np.testing.assert_array_equal(noise.mean, np.zeros(3))
        np.testing.assert_array_equal(noise.sigma, np.full(3, s["expl_noise"]))
    else:
        assert noise is None
    assert init == peer_sb3.sb3_kwargs(algo, s) and log["total_timesteps"] == 1000
    # after step 300's collection and its update phase (phases after 200, 300: past learning_starts)
    assert [e[2] for e in evals] == [(300, 2, True), (600, 5, True), (900, 8, True), (1000, 9, True)]
    assert {(e[0], e[1]) for e in evals} == {(2, 10_000 * 4)}
    assert [e["step"] for e in rec["evals"]] == [300, 600, 900, 1000]
    assert [e["mean"] for e in rec["evals"]] == [1.0, 2.0, 3.0, 4.0] and rec["steps"] == 1000
    saved = json.loads((tmp_path / algo / "seed3.json").read_text())
    assert saved["evals"] == rec["evals"] and saved["algo"] == algo and saved["seed"] == 3
    w = dict(np.load(tmp_path / algo / "actor_seed3.npz"))
    _, forward = _fake_actor(fam.name, np.random.default_rng(3))
    obs = np.random.default_rng(0).normal(0, 1, (4, 11)).astype(np.float32)
    np.testing.assert_allclose(peer_sb3.mlp_actor_numpy(w)(obs), forward(obs), rtol=1e-5, atol=1e-6)


def test_sb3_side_keeps_the_critics_own_rate(tmp_path, monkeypatch):
    """The paper table through train_sb3 on a fake SB3 whose TD3 does what SB3's does with its
    one learning_rate (both Adams built at lr_schedule(1); every train() first resets both to
    lr_schedule(progress)): td3_with_critic_rate's class trains the critic at critic_lr and the
    actor at lr at every gradient step, and holds the rates between train() calls too."""
    log = {"predict": []}
    _fake_sb3(monkeypatch, log)
    monkeypatch.setattr(peer_runner, "gym_eval", lambda policy, episodes, seed, gym_env: [0.0] * episodes)
    import stable_baselines3 as sb3

    s = {**peer_sb3.PAPER_SETTINGS, "steps": 600, "learning_starts": 150, "train_freq": 100, "gradient_steps": 4,
         "eval_every": 300, "eval_episodes": 1}
    for algo in peer_sb3.ALGOS:
        log.pop("steps", None), log.pop("logged", None)
        peer_sb3.train_sb3(algo, 0, s, tmp_path / algo)
        model = log["model"]
        assert isinstance(model, sb3.TD3) and type(model).__name__ == "TD3CriticRate"
        assert log["init"]["learning_rate"] == 3e-4 and "critic_learning_rate" not in log["init"]  # the subclass's
        # 5 update phases (after steps 200, 300, ..., 600) x 4 critic steps, every 2nd with an actor step
        assert sorted(set(log["steps"])) == [("actor", 3e-4), ("critic", 3e-3)]
        assert [n for n, _ in log["steps"]].count("critic") == 20 and [n for n, _ in log["steps"]].count("actor") == 10
        assert model.critic.optimizer.param_groups[0]["lr"] == 3e-3 and model.actor.optimizer.param_groups[0]["lr"] == 3e-4
        assert log["logged"].count(("train/critic_learning_rate", 3e-3)) == 5
        # the critics saved for the value-bias diagnostic: critic_seed0.npz computes every q_network
        q = peer_sb3.mlp_critics(dict(np.load(tmp_path / algo / "critic_seed0.npz")))
        obs, act = np.random.default_rng(1).normal(0, 1, (5, 11)), np.random.default_rng(2).uniform(-1, 1, (5, 3))
        want = np.stack([_seq(net, np.concatenate([obs, act], -1))[:, 0] for net in model.critic.q_networks])
        assert want.shape == (1 if algo == "td3_single" else 2, 5)
        np.testing.assert_allclose(q(obs, act), want, rtol=1e-5, atol=1e-5)
    # constructed directly: the rate holds before any train(), and after a train() that SB3's
    # update resets to the one learning_rate (the base class alone does reset it: the control)
    cls = peer_sb3.td3_with_critic_rate(sb3.TD3)
    m = cls("MlpPolicy", None, learning_rate=1e-4, critic_learning_rate=5e-3, seed=0)
    assert m.critic.optimizer.param_groups[0]["lr"] == 5e-3 and m.actor.optimizer.param_groups[0]["lr"] == 1e-4
    m.critic.optimizer.param_groups[0]["lr"] = 1.0
    m.train(2)
    assert m.critic.optimizer.param_groups[0]["lr"] == 5e-3 and m.actor.optimizer.param_groups[0]["lr"] == 1e-4
    plain = sb3.TD3("MlpPolicy", None, learning_rate=1e-4, seed=0)
    plain.critic.optimizer.param_groups[0]["lr"] = 5e-3
    plain.train(2)
    assert plain.critic.optimizer.param_groups[0]["lr"] == 1e-4  # SB3's train() alone: one rate for both
    none = cls("MlpPolicy", None, learning_rate=1e-4, seed=0)  # critic_learning_rate=None: SB3's behaviour
    none.train(1)
    assert none.critic.optimizer.param_groups[0]["lr"] == 1e-4
    # the budget table (no critic_lr) trains with SB3's own TD3 and its one rate
    log.pop("steps")
    peer_sb3.train_sb3("td3", 0, {**peer_sb3.SETTINGS, **{k: s[k] for k in ("steps", "learning_starts", "train_freq",
                                                                           "gradient_steps", "eval_every",
                                                                           "eval_episodes")}}, tmp_path / "budget")
    assert type(log["model"]) is sb3.TD3 and sorted(set(log["steps"])) == [("actor", 1e-3), ("critic", 1e-3)]


def test_mjx_scores_play_every_policy_at_the_reference(monkeypatch):
    """mjx_scores on the toy (make_env replaced; it asks for the engine's env): each of two MLP
    actors in the shared layout gets the returns mjx_returns gives it alone (same episodes, the
    reference omega), and the two differ."""
    from expectjax import cross_engine
    from expectjax.envs import registry
    from expectjax.envs.toy import PointMass

    asked = []
    env = PointMass(episode_length=20)
    monkeypatch.setattr(registry, "make_env", lambda c: asked.append(c.env) or env)
    rng = np.random.default_rng(2)
    weights = [{"W0": rng.normal(0, 1, (2, 4)).astype(np.float32), "b0": rng.normal(0, 1, 4).astype(np.float32),
                "W1": rng.normal(0, 1, (4, 1)).astype(np.float32), "b1": np.float32([b])} for b in (-1.0, 1.0)]
    got = peer_sb3.mjx_scores(weights, 3, 8)
    assert got.shape == (2, 3) and asked == [peer_sb3.ENGINE_ENV]
    for w, g in zip(weights, got):
        np.testing.assert_allclose(g, cross_engine.mjx_returns(peer_sb3.mlp_actor_jax(w), env, 3, 8), rtol=1e-5)
    assert not np.allclose(got[0], got[1])


def test_cross_mjx_rows_are_each_policys_scores(tmp_path, monkeypatch):
    """The cross step's MJX cells (mjx_scores replaced by a fake that reads the weights): SB3's
    saved actors and the engine folder's final actors (params/*.msgpack, as flax_actor_weights
    reads them) each get their own row with their own scores."""
    import jax
    from flax import serialization

    from expectjax import networks
    from expectjax.layout import RunFolder

    _fake_results(tmp_path / "runs", {"td3": ([1000.0, 1200.0], [2000.0, 2400.0])})
    rng = np.random.default_rng(0)
    sb3_w = {}
    for seed in (0, 1):
        sb3_w[seed] = {"W0": rng.normal(0, 0.3, (11, 4)), "b0": rng.normal(0, 1, 4), "W1": rng.normal(0, 0.3, (4, 3)),
                       "b1": rng.normal(0, 1, 3)}
        np.savez(tmp_path / "runs" / "sb3" / "td3" / f"actor_seed{seed}.npz", **sb3_w[seed])
    rf = RunFolder(tmp_path / "runs" / "expectjax" / "td3")
    actor = networks.Actor((4,), 3, 1)
    runs = [{"index": i, "seed": s, "alpha": None, "name": f"td3_s{s}"} for i, s in enumerate((5, 6))]
    rf.runs.write_text(json.dumps(runs))
    rf.params_dir.mkdir()
    eng_w = {}
    for r in runs:
        p = actor.init(jax.random.key(r["seed"]), np.zeros(11, np.float32))
        eng_w[r["seed"]] = peer_sb3.flax_actor_weights(jax.tree_util.tree_map(np.asarray, p))
        rf.params(r["index"], r["name"]).write_bytes(serialization.msgpack_serialize({"actor": p, "critic": {}, "head": 0}))
    score = lambda w, episodes: [float(w["W0"].sum() + w["b1"][0])] * episodes  # noqa: E731
    monkeypatch.setattr(peer_runner, "mjx_scores",
                        lambda ws, episodes, seed, env: np.asarray([score(w, episodes) for w in ws]))
    assert peer_sb3.main(["cross", f"root={tmp_path / 'runs'}", "algos=td3", "episodes=2", "sims=mjx"]) == 0
    rows = json.loads((tmp_path / "runs" / "cross.json").read_text())["rows"]
    assert sorted((r["trained_on"], r["seed"]) for r in rows) == [("expectjax", 5), ("expectjax", 6), ("sb3", 0), ("sb3", 1)]
    for r in rows:
        w = (sb3_w if r["trained_on"] == "sb3" else eng_w)[r["seed"]]
        assert r["scored_on"] == "mjx" and r["returns"] == pytest.approx(score(w, 2)) and r["mean"] == pytest.approx(score(w, 1)[0])
    assert len({r["mean"] for r in rows}) == 4


# table key -> the engine Config fields it sets (the engine side of the translation)
_COMMON_ENGINE = {"steps": ("steps",), "learning_starts": ("learning_starts",), "hidden": ("hidden",),
                  "lr": ("actor_lr", "critic_lr"), "batch_size": ("batch_size",), "buffer_size": ("buffer_size",),
                  "train_freq": ("train_freq",), "gradient_steps": ("gradient_steps",), "tau": ("tau",),
                  "gamma": ("gamma",), "init": ("init",), "eval_every": ("eval_every", "chunk_steps"),
                  "eval_episodes": ("eval_episodes",)}
ENGINE_TRANSLATION = {
    "td3": {**_COMMON_ENGINE, "policy_delay": ("policy_delay",), "expl_noise": ("expl_noise",),
            "target_noise": ("target_noise",), "target_noise_clip": ("target_noise_clip",)},
    "sac": {**_COMMON_ENGINE, "ent_coef_init": ("ent_coef_init",), "target_entropy": ("target_entropy",),
            "log_prob": ("sac_log_prob",)},
}
# the paper table: lr is the actor's rate, critic_lr the critics'
ENGINE_TRANSLATION["td3_paper"] = {**ENGINE_TRANSLATION["td3"], "lr": ("actor_lr",), "critic_lr": ("critic_lr",)}
_OTHER_ENGINE = {"steps": 60_000, "learning_starts": 321, "hidden": [7, 5], "lr": 7e-4, "critic_lr": 2e-3,
                 "batch_size": 96, "buffer_size": 12_345, "train_freq": 250, "gradient_steps": 60, "tau": 0.02, "gamma": 0.97,
                 "init": "flax", "eval_every": 400, "eval_episodes": 3, "policy_delay": 5, "expl_noise": 0.3,
                 "target_noise": 0.3, "target_noise_clip": 0.4, "ent_coef_init": 0.3, "target_entropy": -1.5,
                 "log_prob": "exact"}


@pytest.mark.parametrize("family,table", TABLES)
def test_engine_overrides_translate_every_key_of_the_table(family, table):
    """engine_overrides: each key of the table set to another value moves its Config fields to
    that value, and no other field (a key dropped from the translation fails even where the
    table equals the engine's default); target_update_interval has one accepted value."""
    import dataclasses

    from expectjax import config as config_lib

    fam = peer_sb3.FAMILIES[family]
    s, spec = fam.table(table).settings, ENGINE_TRANSLATION[_spec_name(family, table)]
    assert set(s) == set(spec) | ({"target_update_interval"} if family == "sac" else set())
    for algo in fam.algos:
        base = dataclasses.asdict(config_lib.parse(peer_sb3.engine_overrides(algo, 2, "/tmp/x", s)))
        for key, fields in spec.items():
            c = dataclasses.asdict(config_lib.parse(peer_sb3.engine_overrides(algo, 2, "/tmp/x",
                                                                              {**s, key: _OTHER_ENGINE[key]})))
            for f in fields:
                got = list(c[f]) if key == "hidden" else c[f]
                assert got == _OTHER_ENGINE[key] != base[f], (key, f)
            assert {k for k in c if c[k] != base[k]} == set(fields), key


# --------------------------------------------------------------------------- value bias (peer_value)
@functools.lru_cache(maxsize=None)
def _toy_trainer(algo, hidden=(8, 6)):
    """The engine's learner of ``algo`` on the toy (tiny networks, torch init), with one actor and
    its critics drawn at random (the output layers' biases set apart); built once per algo (not
    to be modified)."""
    import jax
    import jax.numpy as jnp

    from expectjax import config as config_lib
    from expectjax import networks
    from expectjax.envs.toy import PointMass
    from expectjax.train import make_train

    env = PointMass(episode_length=20)
    trainer = make_train(config_lib.make(env="pointmass", algo=algo, hidden=list(hidden), init="torch",
                                         progress=False, tensorboard=False), env)
    obs0, act0 = jnp.zeros((env.observation_size,)), jnp.zeros((env.action_size,))
    n = 1 if algo.endswith("_single") else 2
    critic = networks.init_critics(trainer.critic, jax.random.key(3), n, obs0, act0)
    critic["params"]["Dense_0"]["bias"] = 3.0 * jnp.arange(n - 1.0, -1.0, -1.0).reshape(n, 1)  # 3, 0
    actor = trainer.actor.init(jax.random.key(4), obs0)
    return env, trainer, jax.tree_util.tree_map(np.asarray, actor), jax.tree_util.tree_map(np.asarray, critic)


@pytest.mark.parametrize("algo", ["td3", "td3_single", "sac"])
def test_engine_critics_in_the_shared_layout_compute_the_engines_value(algo):
    """flax_critic_weights: the engine's stacked critics in SB3's npz layout; mlp_critics of it is
    networks.apply_critics, and peer_value's value_fn (the MLP actor's action) is the engine
    learner's value (Q1 and the min) on random observations."""
    import jax

    from experiments import peer_value
    from expectjax import evaluate, networks

    env, trainer, actor, critic = _toy_trainer(algo)
    w = peer_value.flax_critic_weights(critic)
    n = 1 if algo.endswith("_single") else 2
    assert peer_value.n_critics(w) == n and sorted(w) == sorted(f"Q{j}_{x}{i}" for j in range(n) for x in "Wb"
                                                               for i in range(3))
    assert [w[f"Q0_W{i}"].shape for i in range(3)] == [(3, 8), (8, 6), (6, 1)]
    rng = np.random.default_rng(0)
    obs, act = rng.normal(0, 1, (5, 2)).astype(np.float32), rng.uniform(-1, 1, (5, 1)).astype(np.float32)
    want = np.asarray(networks.apply_critics(trainer.critic, critic, obs, act))[..., 0]  # (C, 5)
    np.testing.assert_allclose(peer_sb3.mlp_critics(w)(obs, act), want, rtol=1e-5, atol=1e-5)
    aw = peer_sb3.flax_actor_weights(actor)
    mine, theirs = jax.jit(peer_value.mlp_value_fn()), jax.jit(evaluate.value_fn(trainer))
    omega = np.asarray(env.uset.reference, np.float32).reshape(-1)
    for o in obs:
        np.testing.assert_allclose(mine(w, aw, o, omega, 0), theirs(critic, actor, o, omega, 0), rtol=1e-5, atol=1e-5)
    if n == 2:
        q1, qm = theirs(critic, actor, obs[0], omega, 0)
        assert float(qm) < float(q1)  # twin critics: the min is not Q1 here (output biases 3 and 0)
    with pytest.raises(ValueError, match="one-head"):
        peer_value.flax_critic_weights({"params": {"_Body_0": {}, "Dense_0": {"kernel": np.zeros((2, 6, 4)),
                                                                              "bias": np.zeros((2, 4))}}})


def test_sb3_critic_npz_layout_evaluates_as_mlp_critics_says(tmp_path, monkeypatch):
    """sb3_critic_weights on SB3's ContinuousCritic layout (fake torch: q_networks of Linear,
    ReLU, ..., Linear to 1 on concat[obs, action]), saved as critic_seed<k>.npz and read back by
    peer_value.sb3_critics: mlp_critics gives each q_network's output; pad_critics repeats critic
    0 (Q1 and the min of one critic unchanged)."""
    from types import SimpleNamespace

    from experiments import peer_value

    monkeypatch.setitem(sys.modules, "torch", _fake_torch())
    rng = np.random.default_rng(5)
    q_nets = [[_Linear(rng, 14, 8), _ReLU(), _Linear(rng, 8, 6), _ReLU(), _Linear(rng, 6, 1)] for _ in range(2)]
    np.savez(tmp_path / "critic_seed3.npz",
             **peer_sb3.sb3_critic_weights(SimpleNamespace(critic=SimpleNamespace(q_networks=q_nets))))
    w = peer_value.sb3_critics(tmp_path, 3)
    assert peer_value.sb3_critics(tmp_path, 4) is None and peer_value.n_critics(w) == 2
    assert [w[f"Q1_W{i}"].shape for i in range(3)] == [(14, 8), (8, 6), (6, 1)]
    obs, act = rng.normal(0, 1, (4, 11)).astype(np.float32), rng.uniform(-1, 1, (4, 3)).astype(np.float32)
    want = np.stack([_seq(q, np.concatenate([obs, act], -1))[:, 0] for q in q_nets])
    np.testing.assert_allclose(peer_sb3.mlp_critics(w)(obs, act), want, rtol=1e-5, atol=1e-5)
    one = {k: v for k, v in w.items() if k.startswith("Q0_")}
    padded = peer_value.pad_critics(one, 2)
    assert peer_value.n_critics(padded) == 2 and peer_value.pad_critics(w, 2) == w
    np.testing.assert_allclose(peer_sb3.mlp_critics(padded)(obs, act), np.stack([want[0], want[0]]), rtol=1e-6)
    with pytest.raises(ValueError):
        peer_value.pad_critics(w, 1)


def test_value_scores_play_the_nominal_episodes_with_each_policys_critics(monkeypatch):
    """value_scores on the toy (make_env replaced): a twin and a (padded) one-critic engine policy
    in one program give the returns mjx_scores gives (the same episodes), and VALUE_STATS equal to
    the engine's own evaluator with its own critics at the same reset keys."""
    import jax
    import jax.numpy as jnp

    from experiments import peer_value
    from expectjax import evaluate
    from expectjax.envs import registry

    twin, single = _toy_trainer("td3"), _toy_trainer("td3_single")
    env = twin[0]
    monkeypatch.setattr(registry, "make_env", lambda c: env)
    pol = [(peer_sb3.flax_actor_weights(t[2]), peer_value.pad_critics(peer_value.flax_critic_weights(t[3]), 2))
           for t in (twin, single)]
    rets, stats, T = peer_value.value_scores(pol, 3, 8, peer_sb3.ENGINE_ENV, 0.5)  # states t < 13 count
    assert rets.shape == (2, 3) and stats.shape == (2, len(evaluate.VALUE_STATS), 3) and T == 20
    np.testing.assert_allclose(rets, peer_sb3.mjx_scores([p[0] for p in pol], 3, 8), rtol=1e-5)
    ref = jnp.asarray(env.uset.reference, jnp.float32).reshape(1, -1)
    for (_, trainer, actor, critic), st in zip((twin, single), stats):
        ev = evaluate.make_evaluator(env, evaluate.policy_fn(trainer), value_fn=evaluate.value_fn(trainer), gamma=0.5)
        r, s = ev.returns((actor, critic), 0, ref, jax.random.key(8), episodes=3, chunk_size=3)
        np.testing.assert_allclose(st, np.asarray(s)[:, 0, :], rtol=2e-5, atol=2e-4)
    q1, qm = (evaluate.VALUE_STATS.index(k) for k in ("q_sum", "q_min_sum"))
    assert np.all(stats[0, qm] < stats[0, q1]) and np.allclose(stats[1, qm], stats[1, q1])  # one critic: min = Q1
    assert stats[0, 3].sum() > 0 and not np.allclose(stats[0, q1], stats[1, q1])


def test_cross_value_rows_use_each_policys_own_critics_and_report(tmp_path, monkeypatch):
    """The cross step's value rows (value_scores replaced by a fake reading the weights): SB3's
    critic_seed<k>.npz and the engine's params/*.msgpack critics, each policy's own, td3 and
    td3_single padded into one program; the rows go to cross.json's value_rows, the report adds the
    value table; a second call skips them; a cross.json without value rows reports without it."""
    import jax
    from flax import serialization

    from experiments import peer_value
    from expectjax import evaluate
    from expectjax.layout import RunFolder

    root = tmp_path / "runs"
    _fake_results(root, {"td3": ([1000.0, 1200.0], [2000.0, 2400.0]), "td3_single": ([900.0, 950.0], [800.0, 850.0])})
    mine = {}
    for algo in ("td3", "td3_single"):
        _, _, actor, critic = _toy_trainer(algo)
        aw, cw = peer_sb3.flax_actor_weights(actor), peer_value.flax_critic_weights(critic)
        for seed in (0, 1):
            sc = {k: v + 0.01 * seed for k, v in cw.items()}
            np.savez(root / "sb3" / algo / f"actor_seed{seed}.npz", **aw)
            np.savez(root / "sb3" / algo / f"critic_seed{seed}.npz", **sc)
            mine[(algo, "sb3", seed)] = sc
        rf = RunFolder(root / "expectjax" / algo)
        runs = [{"index": i, "seed": s, "alpha": None, "name": f"{algo}_s{s}"} for i, s in enumerate((0, 1))]
        rf.runs.write_text(json.dumps(runs))
        rf.params_dir.mkdir()
        for r in runs:
            c = jax.tree_util.tree_map(lambda x: x - 0.02 * (r["seed"] + 1), critic)
            mine[(algo, "expectjax", r["seed"])] = peer_value.flax_critic_weights(c)
            rf.params(r["index"], r["name"]).write_bytes(serialization.msgpack_serialize(
                {"actor": actor, "critic": c, "head": 0}))
    (root / "sb3" / "td3_single" / "critic_seed1.npz").unlink()  # a run saved without critics: no value row
    F = len(evaluate.VALUE_STATS)

    def fake_stats(cw, episodes):  # Q from the critic's biases, G fixed: bias per policy
        q, qm = float(cw["Q0_b2"][0]), min(float(cw[f"Q{j}_b2"][0]) for j in range(2))
        st = np.zeros((F, episodes))
        st[:4] = np.asarray([[10 * q], [10 * qm], [10 * 4.0], [10.0]])
        return st

    calls = []

    def fake_value_scores(policies, episodes, seed, env, gamma):
        calls.append((len(policies), {peer_value.n_critics(c) for _, c in policies}, seed, gamma))
        return (np.full((len(policies), episodes), 7.0), np.stack([fake_stats(c, episodes) for _, c in policies]), 1000)

    monkeypatch.setattr(peer_value, "value_scores", fake_value_scores)
    monkeypatch.setattr(peer_runner, "mjx_scores",  # the nominal MJX cells: distinct returns per policy
                        lambda ws, episodes, seed, env: 7.0 + np.arange(len(ws) * episodes).reshape(len(ws), episodes))
    args = ["cross", f"root={root}", "episodes=2", "sims=mjx"]
    assert peer_sb3.main(args) == 0
    assert calls == [(7, {2}, peer_sb3.CROSS_SEED, 0.99)]  # 8 policies, one without critics; one program
    cross = json.loads((root / "cross.json").read_text())
    vr = cross["value_rows"]
    assert len(vr) == 7 and len(cross["rows"]) == 8
    for r in vr:
        cw = mine[(r["algo"], r["trained_on"], r["seed"])]
        assert r["critics"] == (1 if r["algo"] == "td3_single" else 2) and r["returns"] == [7.0, 7.0]
        assert r["value_bias"]["q"] == pytest.approx(float(cw["Q0_b2"][0])) and r["value_bias"]["g"] == 4.0
        assert r["value_bias"]["rel_bias"] == pytest.approx((r["value_bias"]["q"] - 4.0) / 4.0)
        if r["algo"] == "td3_single":
            assert r["value_bias"]["bias_min"] == pytest.approx(r["value_bias"]["bias"])
    assert peer_sb3.main(args) == 0 and len(calls) == 1  # every value row present: nothing scored again
    res = tmp_path / "res"
    assert peer_sb3.main(["report", f"root={root}", f"results={res}"]) == 0
    table, s = (res / "table.md").read_text(), json.loads((res / "summary.json").read_text())
    assert "Value-estimation bias of each final policy's own critics" in table and "| td3_single | sb3 | 1 |" in table
    vb = s["value_bias"]["td3"]
    rel = lambda tr: [r["value_bias"]["rel_bias"] for r in sorted(vr, key=lambda r: r["seed"])  # noqa: E731
                      if r["algo"] == "td3" and r["trained_on"] == tr]
    assert vb["sb3"]["rel_bias"] == pytest.approx(rel("sb3")) and vb["sb3"]["seeds"] == [0, 1]
    d = vb["rel_bias_expectjax_minus_sb3"]
    assert d["bootstrap"]["diff"] == pytest.approx(np.mean(rel("expectjax")) - np.mean(rel("sb3")))
    assert d["welch"] == peer_sb3.welch(rel("expectjax"), rel("sb3"))
    assert "rel_bias_expectjax_minus_sb3" not in s["value_bias"]["td3_single"]  # one SB3 seed: no test
    # restat from the results folder: the same table; without value rows no value table at all
    assert json.loads((res / "cross.json").read_text()) == cross  # report put root's cross.json beside summary.json
    assert peer_sb3.main(["restat", f"results={res}"]) == 0 and (res / "table.md").read_text() == table
    (res / "cross.json").write_text(json.dumps({k: v for k, v in cross.items() if k != "value_rows"}))
    assert peer_sb3.main(["restat", f"results={res}"]) == 0
    plain = (res / "table.md").read_text()
    assert "Value-estimation" not in plain and plain.startswith(table.split("Value-estimation")[0].rstrip("\n"))
    assert "value_bias" not in json.loads((res / "summary.json").read_text())
    assert peer_sb3.main(args + ["value=false", "rescore=true"]) == 0 and len(calls) == 1
    assert len(json.loads((root / "cross.json").read_text())["value_rows"]) == 7  # value=false keeps the rows
