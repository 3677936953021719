"""The TD3 family's arithmetic is pinned: parameters after a fixed number of iterations match a
recorded digest (tests/fixtures/algo_digests.json), on the toy env and on one MJX env.

What is compared. Each config trains two runs (seeds 0 and 1) for ``ITERS`` iterations from
iteration 0 (toy: 10 warm-up iterations, then 2 learning iterations of 100 gradient steps);
the state is cut into named groups (actor, critic, their targets and optimiser states, the
replay contents, the env slots' observations and omegas, the bandit) and each group's leaves are
hashed (sha256 of the raw bytes, in tree order). A refactoring that keeps the arithmetic keeps
every hash.

Floats are bit-exact only for the same program from the same compiler on the same processor:
the digests were recorded with the package versions, XLA_FLAGS (the test session's -O0, see
conftest.py), processor and core count stored beside them (``signature``). The same versions on
another x86-64 machine give other last bits (measured: the toy TD3 run's parameter sums agree to
~1e-8 relative, not bit for bit, between two 2-core machines with the same jax 0.10.2, flax,
optax and mujoco: XLA:CPU's code and Eigen's thread partition follow the host), and a newer
optax, flax or mujoco may round differently too. Where the signature differs, the test says
which entries differ and compares stored float summaries instead (per group: sum, sum of squares
and max |x| over the leaves, rtol 1e-3): loose enough for another compiler's or processor's
rounding over ~200 gradient steps (measured ~1e-6 between -O0 and -O3), tight enough to catch a
changed update, a changed key split or a dropped step.

``EXPECTJAX_WRITE_DIGESTS=1 python -m pytest tests/test_algo_digests.py`` rewrites the fixture;
do that only for a deliberate change of the arithmetic, and say so in the commit.
"""

from __future__ import annotations

import hashlib
import json
import os
import platform
from pathlib import Path

import jax
import numpy as np
import pytest

from conftest import HOPPER1_RUNS, Compiled, toy_config

FIXTURE = Path(__file__).parent / "fixtures" / "algo_digests.json"
WRITE = os.environ.get("EXPECTJAX_WRITE_DIGESTS") == "1"
ITERS = 12
SEEDS, ALPHAS = [0, 1], [0.3, 0.3]
HOPPER_ITERS = 4  # conftest.HOPPER1_DR: 2 warm-up and 2 learning iterations


#: the packages whose code is in the compiled programs (the toy's, and hopper1's physics)
SIGNATURE_PACKAGES = ("jax", "jaxlib", "flax", "optax", "chex", "numpy", "mujoco", "mujoco-mjx", "brax")


def _cpu() -> dict:
    """The processor as XLA:CPU sees it: model, instruction-set flags (hashed) and core count."""
    model, flags = platform.processor(), ""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name") and not model:
                model = line.split(":", 1)[1].strip()
            if line.startswith("flags"):
                flags = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    flags_sha = hashlib.sha256(" ".join(sorted(flags.split())).encode()).hexdigest()[:16] if flags else ""
    return {"cpu": model, "cpu_flags_sha256": flags_sha, "cpu_count": os.cpu_count()}


def _env_signature() -> dict:
    from importlib import metadata

    versions = {}
    for p in SIGNATURE_PACKAGES:
        try:
            versions[p] = metadata.version(p)
        except metadata.PackageNotFoundError:
            versions[p] = None
    return {**versions, "xla_flags": os.environ.get("XLA_FLAGS", ""), "machine": platform.machine(),
            "backend": jax.default_backend(), **_cpu()}


def signature_difference(recorded: dict, here: dict) -> list[str]:
    """'key: recorded -> here' for every entry of the signature that differs."""
    return [f"{k}: {recorded.get(k)!r} -> {here.get(k)!r}" for k in sorted(set(recorded) | set(here))
            if recorded.get(k) != here.get(k)]


def groups(st) -> dict:
    """The state cut into named groups of arrays (leading axis: the runs)."""
    ls = st.learner
    rb = st.replay
    return {
        "actor": ls.actor,
        "critic": ls.critic,
        "actor_targ": ls.actor_targ,
        "critic_targ": ls.critic_targ,
        "actor_opt": ls.actor_opt,
        "critic_opt": ls.critic_opt,
        "bandit_w": ls.bandit.w,
        "replay": (rb.obs, rb.act, rb.rew, rb.next_obs, rb.term, rb.ptr, rb.size),
        "env_obs": st.env_state.obs,
        "env_omega": st.env_state.info["omega"],
        "counters": (st.steps, ls.n_updates, ls.n_actor_updates),
    }


def digest(tree) -> dict:
    leaves = [np.asarray(x) for x in jax.tree_util.tree_leaves(tree)]
    h = hashlib.sha256()
    for x in leaves:
        h.update(str(x.dtype).encode() + str(x.shape).encode())
        h.update(np.ascontiguousarray(x).tobytes())
    f = [x.astype(np.float64).ravel() for x in leaves]
    cat = np.concatenate(f) if f else np.zeros(0)
    return {"sha256": h.hexdigest(), "sum": float(cat.sum()), "sumsq": float(np.square(cat).sum()),
            "maxabs": float(np.abs(cat).max()) if cat.size else 0.0}


def _train(compiled: Compiled, iters: int) -> dict:
    st = compiled.start(SEEDS, ALPHAS)
    st, _ = compiled.chunk(st, 0, iters)
    st = jax.device_get(st)
    return {name: digest(tree) for name, tree in groups(st).items()}


@pytest.fixture(scope="module")
def recorded():
    if WRITE:
        return {"signature": _env_signature(), "configs": {}}
    return json.loads(FIXTURE.read_text())


@pytest.fixture(scope="module", autouse=True)
def _write(recorded):
    yield
    if WRITE:
        FIXTURE.parent.mkdir(exist_ok=True)
        FIXTURE.write_text(json.dumps(recorded, indent=1, sort_keys=True) + "\n")


def check(recorded, name: str, got: dict) -> None:
    if WRITE:
        recorded["configs"][name] = got
        return
    want = recorded["configs"][name]
    assert set(got) == set(want), f"{name}: state groups changed: {sorted(got)} vs {sorted(want)}"
    differ = signature_difference(recorded["signature"], _env_signature())
    where = ("recorded with another setup (" + "; ".join(differ) + "): float summaries compared, rtol 1e-3"
             if differ else "same versions, flags and processor as the recording: bit-exact")
    for g in want:
        if not differ:
            assert got[g]["sha256"] == want[g]["sha256"], f"{name}: group {g!r} is not bit-identical ({where})"
        else:  # another compiler, processor or library: close summaries (module docstring)
            for k in ("sum", "sumsq", "maxabs"):
                np.testing.assert_allclose(got[g][k], want[g][k], rtol=1e-3, atol=1e-6, err_msg=f"{name}: {g}.{k} ({where})")


def test_signature_names_what_differs():
    here = _env_signature()
    assert {"jax", "optax", "mujoco", "mujoco-mjx", "xla_flags", "cpu_flags_sha256", "cpu_count"} <= set(here)
    assert signature_difference(here, dict(here)) == []
    assert signature_difference({**here, "optax": "0.0.1"}, here) == [f"optax: '0.0.1' -> {here['optax']!r}"]


@pytest.fixture(scope="module")
def toy_single_dr():
    return Compiled(toy_config(algo="td3_single", dr=True, num_envs=1))


@pytest.mark.parametrize("fixture", ["toy_td3", "toy_expectrl", "toy_auto", "toy_single_dr"])
def test_toy_parameters_match_the_recorded_digest(fixture, request, recorded):
    check(recorded, fixture, _train(request.getfixturevalue(fixture), ITERS))


@pytest.mark.slow
def test_hopper_parameters_match_the_recorded_digest(recorded, hopper1_expectrl_dr):
    """One MJX env (hopper1, expectrl with DR, two slots, tiny nets: conftest.HOPPER1_DR): 2
    warm-up and 2 learning iterations of 2 gradient steps."""
    assert (SEEDS, ALPHAS) == HOPPER1_RUNS
    check(recorded, "hopper1_expectrl_dr", _train(hopper1_expectrl_dr, HOPPER_ITERS))
