"""XLA:CPU's batched-Cholesky deadlock, and the flag expectjax sets against it (expectjax/xla_flags.py)."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

from expectjax import xla_flags

ROOT = Path(__file__).resolve().parents[1]

# Two independent batched Cholesky factorisations and triangular solves in one scan, as MJX's
# mass-matrix factor and Newton step are under vmap. Without the flag this hangs at 0% CPU on
# the 2-core CI machine (jax 0.10.2: 4 of 4 runs at batch 400, also at 128; batch 16 passes); a
# machine with many cores may not hang either way.
REPRO = """
import os
import expectjax
import jax, jax.numpy as jnp
print("XLA_FLAGS", os.environ.get("XLA_FLAGS"))
n, d = 400, 23
@jax.jit
def f(a, b, r):
    def body(c, _):
        a, b = c
        la = jax.scipy.linalg.cho_factor(a)[0]
        lb = jax.scipy.linalg.cho_factor(b)[0]
        xa = jax.scipy.linalg.solve_triangular(la, r, lower=False)
        xb = jax.scipy.linalg.solve_triangular(lb, r, lower=False)
        return (a + 1e-6 * xa.sum() * jnp.eye(d), b + 1e-6 * xb.sum() * jnp.eye(d)), None
    return jax.lax.scan(body, (a, b), None, 20)[0]
k = jax.random.normal(jax.random.key(0), (n, d, d))
a = k @ k.mT + d * jnp.eye(d)
out = (a, a + 1.0)
for _ in range(5):
    out = jax.block_until_ready(f(*out, jnp.ones((n, d, 4))))
print("finished", bool(jnp.isfinite(out[0]).all()))
"""


def test_batched_cholesky_pair_finishes_after_import_expectjax():
    env = {k: v for k, v in os.environ.items() if k not in ("XLA_FLAGS", "EXPECTJAX_NO_XLA_FLAGS")}
    env["JAX_PLATFORMS"] = "cpu"
    try:  # python -c puts its working directory, the repository, on sys.path
        r = subprocess.run([sys.executable, "-c", REPRO], env=env, cwd=ROOT, capture_output=True, text=True, timeout=150)
    except subprocess.TimeoutExpired:
        pytest.fail("two batched Cholesky solves did not finish in 150 s: the XLA:CPU deadlock is back")
    assert r.returncode == 0, r.stderr[-2000:]
    assert f"XLA_FLAGS {xla_flags.FLAG}" in r.stdout  # the import set it (where the hang does not reproduce too)
    assert "finished True" in r.stdout


def test_apply_adds_the_flag_once_and_respects_the_user(monkeypatch):
    monkeypatch.setattr(xla_flags, "_backends_started", lambda: False)
    monkeypatch.setattr(xla_flags, "jaxlib_knows", lambda name=xla_flags._NAME: True)
    monkeypatch.delenv("EXPECTJAX_NO_XLA_FLAGS", raising=False)
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
    assert xla_flags.apply() == xla_flags.FLAG
    assert os.environ["XLA_FLAGS"] == f"--xla_force_host_platform_device_count=2 {xla_flags.FLAG}"
    assert xla_flags.apply() is None  # already there: not added twice
    monkeypatch.setenv("XLA_FLAGS", "--xla_cpu_enable_concurrency_optimized_scheduler=true")
    assert xla_flags.apply() is None and os.environ["XLA_FLAGS"].endswith("=true")  # the user's choice stays
    monkeypatch.setenv("XLA_FLAGS", "")
    monkeypatch.setenv("EXPECTJAX_NO_XLA_FLAGS", "1")
    assert xla_flags.apply() is None and os.environ["XLA_FLAGS"] == ""


def test_apply_skips_an_unknown_flag_and_warns_when_jax_already_started(monkeypatch):
    monkeypatch.delenv("EXPECTJAX_NO_XLA_FLAGS", raising=False)
    monkeypatch.setenv("XLA_FLAGS", "")
    monkeypatch.setattr(xla_flags, "jaxlib_knows", lambda name=xla_flags._NAME: False)
    assert xla_flags.apply() is None and os.environ["XLA_FLAGS"] == ""  # an unknown flag would abort XLA
    monkeypatch.setattr(xla_flags, "jaxlib_knows", lambda name=xla_flags._NAME: True)
    monkeypatch.setattr(xla_flags, "_backends_started", lambda: True)
    with pytest.warns(RuntimeWarning, match="imported after jax started"):
        assert xla_flags.apply() is None
    assert os.environ["XLA_FLAGS"] == ""


def test_this_jaxlib_knows_the_flag_and_not_a_made_up_one():
    assert xla_flags.jaxlib_knows()
    assert not xla_flags.jaxlib_knows("xla_cpu_no_such_flag_anywhere")
