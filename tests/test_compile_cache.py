"""The persistent compilation cache: where it lives, how to turn it off, and that a second run of
the same program loads it from disk and computes exactly what a compiled one computes."""

import json
import os
import time

import pytest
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


def _run(out, cache, jax_dir, extra=None):
    """A CLI run with our variable at ``cache`` and jax's own at ``jax_dir`` (the test session's
    folder must not leak in through either)."""
    r = cli(TINY + [f"out={out}"], {compile_cache.ENV: cache, "JAX_COMPILATION_CACHE_DIR": jax_dir, **(extra or {})})
    assert r.returncode == 0, r.stderr[-2000:]
    return json.loads((out / "summary.json").read_text())


def test_second_run_loads_its_programs_and_computes_the_same(tmp_path):
    cache = tmp_path / "cache"
    first = _run(tmp_path / "a", str(cache), str(cache))
    # old entries, and a bound that the first run's programs alone fit: the stale ones must go
    # first and the programs stay, however long ago the first run wrote them
    real_bytes = sum(p.stat().st_size for p in cache.iterdir() if p.is_file())
    stale = _plant(cache, 3, age_s=7200)
    bound_gb = repr((real_bytes + 512) / 2**30)
    second = _run(tmp_path / "b", str(cache), str(cache), {compile_cache.MAX_ENV: bound_gb})
    assert first["compile_cache"]["entries_pruned"] == 0 and second["compile_cache"]["entries_pruned"] == 3
    assert not any(p.exists() for p in stale)
    assert first["compile_cache"]["folder"] == str(cache)
    assert first["compile_cache"]["programs_loaded"] == 0 and first["compile_cache"]["programs_stored"] >= 1
    assert any(p.name.startswith("jit_") for p in cache.iterdir())
    assert second["compile_cache"]["programs_loaded"] >= first["compile_cache"]["programs_stored"]
    assert second["compile_cache"]["programs_stored"] == 0
    assert second["final_return"] == first["final_return"]
    assert param_bytes(tmp_path / "a") == param_bytes(tmp_path / "b")
    jax_dir = tmp_path / "jax_dir"  # off wins over jax's own variable too
    off = _run(tmp_path / "c", "off", str(jax_dir))
    assert off["compile_cache"] == {"folder": None, "programs_loaded": 0, "programs_stored": 0, "compile_s_saved": 0.0,
                                    "entries_pruned": 0}
    assert not jax_dir.exists() or not any(jax_dir.iterdir())
    assert off["final_return"] == first["final_return"]


def _plant(folder, n, age_s, size=1024, now=None):
    """``n`` files of ``size`` bytes in ``folder``, last used and written ``age_s`` seconds ago
    (the i-th one i seconds earlier still)."""
    now = time.time() if now is None else now
    paths = []
    for i in range(n):
        p = folder / f"planted_{age_s}_{i}-cache"
        p.write_bytes(b"x" * size)
        os.utime(p, (now - age_s - i, now - age_s - i))
        paths.append(p)
    return paths


def test_prune_deletes_the_least_recently_used_down_to_the_bound(tmp_path):
    now = 1_000_000.0
    old = _plant(tmp_path, 4, age_s=3600, now=now)       # old[3] is the oldest
    recent = _plant(tmp_path, 2, age_s=600, now=now)
    young = _plant(tmp_path, 2, age_s=10, now=now)       # being written, perhaps: never deleted
    (tmp_path / "sub").mkdir()                           # folders are not entries
    assert compile_cache.prune(str(tmp_path), 8 * 1024, now=now) == 0           # fits: nothing deleted
    assert compile_cache.prune(str(tmp_path), 5 * 1024, now=now) == 3           # 8 KiB -> 5 KiB
    assert [p.exists() for p in old] == [True, False, False, False]
    assert all(p.exists() for p in recent + young)
    assert compile_cache.prune(str(tmp_path), 0, now=now) == 3                  # all but the young ones
    assert [p.exists() for p in old + recent + young] == [False] * 6 + [True] * 2
    assert (tmp_path / "sub").is_dir()
    assert compile_cache.prune(str(tmp_path / "missing"), 0, now=now) == 0


def test_a_file_read_lately_counts_as_used(tmp_path):
    now = 1_000_000.0
    a, b = _plant(tmp_path, 2, age_s=3600, now=now)   # b written earlier than a
    os.utime(b, (now - 100, now - 3601))               # ... but read 100 s ago
    assert compile_cache.prune(str(tmp_path), 1024, now=now) == 1
    assert b.exists() and not a.exists()


def test_size_bound_from_the_environment(monkeypatch):
    monkeypatch.delenv(compile_cache.MAX_ENV, raising=False)
    assert compile_cache.max_cache_bytes() == 4 * 2**30
    for value, expected in (("0.5", 2**29), ("0", None), ("inf", None), (" 2 ", 2 * 2**30)):
        monkeypatch.setenv(compile_cache.MAX_ENV, value)
        assert compile_cache.max_cache_bytes() == expected
    for bad in ("four", "-1", "nan", "4GB"):
        monkeypatch.setenv(compile_cache.MAX_ENV, bad)
        with pytest.raises(ValueError, match="GiB"):
            compile_cache.max_cache_bytes()
