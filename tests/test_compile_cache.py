"""The persistent compilation cache: where it lives, how to turn it off, and that a second run of
the same program loads it from disk and computes exactly what a compiled one computes."""

import json

from cli_helpers import cli, param_bytes
from expectjax import compile_cache

TINY = ["env=pointmass", "steps=1500", "learning_starts=500", "hidden=16,16", "num_envs=4", "chunk_steps=500",
        "buffer_size=5000", "batch_size=32", "progress=false", "tensorboard=false", "seeds=2"]


def test_folder_from_the_environment(monkeypatch, tmp_path):
    for var in (compile_cache.ENV, "JAX_COMPILATION_CACHE_DIR"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert compile_cache.resolve() == str(tmp_path / "xdg" / "expectjax" / "xla")
    monkeypatch.setenv("JAX_COMPILATION_CACHE_DIR", str(tmp_path / "jax"))  # jax's own variable
    assert compile_cache.resolve() == str(tmp_path / "jax")
    monkeypatch.setenv(compile_cache.ENV, str(tmp_path / "ours"))  # ours wins
    assert compile_cache.resolve() == str(tmp_path / "ours")
    monkeypatch.setenv("HOME", str(tmp_path / "home"))
    monkeypatch.setenv(compile_cache.ENV, "~/c")
    assert compile_cache.resolve() == str(tmp_path / "home" / "c")
    for off in ("off", "0", "FALSE", "no", ""):
        monkeypatch.setenv(compile_cache.ENV, off)
        assert compile_cache.resolve() is None


def _run(out, cache, jax_dir):
    """A CLI run with our variable at ``cache`` and jax's own at ``jax_dir`` (the test session's
    folder must not leak in through either)."""
    r = cli(TINY + [f"out={out}"], {compile_cache.ENV: cache, "JAX_COMPILATION_CACHE_DIR": jax_dir})
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads((out / "summary.json").read_text())


def test_second_run_loads_its_programs_and_computes_the_same(tmp_path):
    cache = tmp_path / "cache"
    first, second = _run(tmp_path / "a", str(cache), str(cache)), _run(tmp_path / "b", str(cache), str(cache))
    assert first["compile_cache"]["folder"] == str(cache)
    assert first["compile_cache"]["programs_loaded"] == 0 and first["compile_cache"]["programs_stored"] >= 1
    assert any(p.name.startswith("jit_") for p in cache.iterdir())
    assert second["compile_cache"]["programs_loaded"] >= first["compile_cache"]["programs_stored"]
    assert second["compile_cache"]["programs_stored"] == 0
    assert second["final_return"] == first["final_return"]
    assert param_bytes(tmp_path / "a") == param_bytes(tmp_path / "b")
    jax_dir = tmp_path / "jax_dir"  # off wins over jax's own variable too
    off = _run(tmp_path / "c", "off", str(jax_dir))
    assert off["compile_cache"] == {"folder": None, "programs_loaded": 0, "programs_stored": 0, "compile_s_saved": 0.0}
    assert not jax_dir.exists() or not any(jax_dir.iterdir())
    assert off["final_return"] == first["final_return"]
