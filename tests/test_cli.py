"""The command line: bad input fails cleanly; a tiny run writes a complete, readable folder."""

import json

import pytest

from expectjax import run

TINY = ["env=pointmass", "steps=2000", "learning_starts=500", "hidden=16,16", "num_envs=4",
        "chunk_steps=500", "buffer_size=5000", "batch_size=32", "progress=false"]


@pytest.mark.parametrize(
    "args, needle",
    [
        (["foo=1"], "unknown key 'foo'"),
        (["seeds=abc"], "seeds"),
        (["alpha=1.5"], "(0, 1)"),
        (["alpha=0"], "(0, 1)"),
        (["env=cartpole"], "accepted: ant"),
        (["algo=ppo"], "accepted: td3"),
        (["seeds=0"], "seeds must be >= 1"),
        (["hopper"], "malformed override"),
        (["algo=td3", "alpha=0.3"], "expectrl only"),
        (["algo=auto", "env=hopper3", "dr=true"], "Section 4.4"),
        (["algo=auto", "bandit=exp3"], "accepted: paper, top"),
        (["algo=expectrl", "bandit=top"], "bandit applies to algo=auto only"),
        (["algo=td3", "eta=0.5"], "eta applies to algo=auto only"),
        (["algo=sac", "eta=0.5"], "eta applies to algo=td3|td3_single|expectrl|auto only"),
        (["algo=expectrl", "ent_coef_init=0.5"], "ent_coef_init applies to algo=sac"),
        (["algo=td3", "env=hopper1", "m2td3_omega_hats=3"], "m2td3_omega_hats applies to algo=m2td3"),
        (["env=hopper", "dr=true"], "robust set"),
        (["preset=huge"], "accepted: paper, smoke"),
        (["train_freq=100", "num_envs=3"], "multiple of num_envs"),
        (["devices=64"], "local device"),  # checked when the run starts, before any file
    ],
)
def test_bad_input_exits_2_and_writes_nothing(tmp_path, capsys, args, needle):
    out = tmp_path / "out"
    assert run.main(args + [f"out={out}"]) == 2
    err = capsys.readouterr().err
    assert needle in err and err.count("\n") == 1, err
    assert not out.exists()


def test_resume_takes_only_placement_and_output_keys(tmp_path):
    from expectjax.config import ConfigError

    for argv, needle in [([f"resume={tmp_path}", "seeds=3"], r"only \['coordinator', 'devices'"),
                         ([f"resume={tmp_path}", "num_processes=two"], "num_processes"),
                         ([f"resume={tmp_path}", "progress=maybe"], "progress"),
                         ([f"resume={tmp_path}"], "not a run folder")]:
        with pytest.raises(ConfigError, match=needle):
            run._resume_config(argv)
    (tmp_path / "config.json").write_text(json.dumps({"env": "pointmass", "progress": True, "devices": "3"}))
    c, folder = run._resume_config([f"resume={tmp_path}", "progress=false", "devices=1"])
    assert folder == tmp_path and c.resume == str(tmp_path) and c.progress is False and c.devices == "1"
    c, _ = run._resume_config([f"resume={tmp_path}"])
    assert c.progress is True and c.devices == "all"  # saved output keys kept, the saved placement not


def test_existing_folder_needs_overwrite(tmp_path, capsys):
    (tmp_path / "keep.txt").write_text("x")
    assert run.main(TINY + [f"out={tmp_path}"]) == 2
    assert "overwrite=true" in capsys.readouterr().err
    assert run.main(TINY + [f"out={tmp_path}", "overwrite=true"]) == 2  # not a run folder: never deleted
    assert "not a run folder" in capsys.readouterr().err and (tmp_path / "keep.txt").exists()


def test_overwrite_starts_fresh(tmp_path):
    out = tmp_path / "again"
    assert run.main(TINY + [f"out={out}"]) == 0
    n = len((out / "metrics.jsonl").read_text().splitlines())
    assert run.main(TINY + [f"out={out}", "overwrite=true"]) == 0
    assert len((out / "metrics.jsonl").read_text().splitlines()) == n  # replaced, not appended


def test_help(capsys):
    assert run.main(["--help"]) == 0
    assert "  alpha=null  expectile level(s)" in capsys.readouterr().out


def test_console_entry_points(capsys):
    """pyproject's console scripts name the CLIs' main functions (what ``python -m`` runs)."""
    import importlib
    import tomllib

    from cli_helpers import ROOT

    scripts = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]["scripts"]
    assert scripts == {"expectjax-run": "expectjax.run:main", "expectjax-evaluate": "expectjax.evaluate:main"}
    for name, target in scripts.items():
        module, _, fn = target.partition(":")
        assert getattr(importlib.import_module(module), fn)(["--help"]) == 0
        assert name in capsys.readouterr().out


def test_sweep_writes_a_complete_folder(tmp_path):
    out = tmp_path / "sweep"
    assert run.main(TINY + ["alpha=0.2,0.5", "seeds=2", f"out={out}"]) == 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["alpha"] == [0.2, 0.5] and cfg["env"] == "pointmass"
    runs = json.loads((out / "runs.json").read_text())
    assert [(r["seed"], r["alpha"]) for r in runs] == [(0, 0.2), (1, 0.2), (0, 0.5), (1, 0.5)]
    rows = [json.loads(l) for l in (out / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 4 * 4  # 4 chunks x 4 runs
    assert rows[-1]["step"] == 2000 and rows[-1]["return"] is not None
    assert list((out / "tb").iterdir())
    params = sorted(p.name for p in (out / "params").iterdir())
    assert params == ["run0_seed0_alpha0.2.msgpack", "run1_seed1_alpha0.2.msgpack", "run2_seed0_alpha0.5.msgpack", "run3_seed1_alpha0.5.msgpack"]
    from flax import serialization

    blob = serialization.msgpack_restore((out / "params" / params[0]).read_bytes())
    assert {"actor", "critic", "head"} <= set(blob)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["runs"] == 4 and summary["steps_per_run"] == 2000


def test_eval_during_and_after_training(tmp_path, monkeypatch):
    from expectjax import evaluate

    out = tmp_path / "ev"
    args = TINY + ["eval=true", "eval_every=1000", "eval_grid=3", "eval_episodes=2", "seeds=2", f"out={out}"]

    def no_reload(*a, **k):
        raise AssertionError("eval=true must evaluate the trained state in memory, not reload the folder")

    with monkeypatch.context() as m:
        m.setattr(evaluate, "load_run_folder", no_reload)
        assert run.main(args) == 0
    rows = [json.loads(l) for l in (out / "evals.jsonl").read_text().splitlines()]
    assert [r["step"] for r in rows] == [1000, 1000]  # step 2000 is the final one: eval.json
    assert all(r["worst"] <= r["average"] for r in rows) and all(r["nominal"] is not None for r in rows)
    ev = json.loads((out / "eval.json").read_text())
    assert len(ev["runs"]) == 2 and len(ev["points"]) == 3 and ev["eval"]["episodes"] == 2
    assert (out / "eval.csv").read_text().count("\n") == 1 + 2 * 3
    # the same content as the evaluation of the finished folder (its files re-read)
    csv_mem = (out / "eval.csv").read_text()
    again = evaluate.evaluate_run_folder(out, grid=3, episodes=2, progress=False)
    volatile = ("wall_s", "compile_cache")
    strip = lambda d: {k: (strip(v) if isinstance(v, dict) else v) for k, v in d.items() if k not in volatile}  # noqa: E731
    assert strip(again) == strip(ev)
    assert (out / "eval.csv").read_text() == csv_mem


def test_help_has_one_line_per_key_grouped_by_family_with_accepted_values():
    from expectjax import config as config_lib

    text = run._help()
    lines = text.splitlines()
    for k in config_lib.FIELDS:
        mine = [ln for ln in lines if ln.startswith(f"  {k}=")]
        assert len(mine) == 1, k
        assert len(mine[0].split("  ")) >= 3, mine  # key=default, then what it does
    for k, values in config_lib.enumerated_keys().items():
        if k != "preset":
            assert f"[accepted: {', '.join(values)}]" in next(ln for ln in lines if ln.startswith(f"  {k}="))
    heads = [ln for ln in lines if ln.endswith(":") and " only " in ln]
    assert [h.split(" only")[0] for h in heads] == ["td3|td3_single|expectrl|auto", "m2td3|soft_m2td3", "sac|sac_single|expectsac"]
    assert "m2td3|soft_m2td3 -> preset=m2td3" in text and "sac|sac_single|expectsac -> preset=sac" in text
    assert next(ln for ln in lines if ln.startswith("  learning_starts=")).startswith("  learning_starts=70000 (m2td3: 100000, sac: 10000)")
