"""The same policy on MJX and on Gymnasium's C MuJoCo (expectjax.cross_engine, engine=mujoco).

Cheap by construction: no MJX program of a MuJoCo env is compiled here (the per-step and
full-episode agreement of a hopper policy on both engines is in tests/test_envs.py, on its
compiled hopper3); the policies are initial actors of the suite's small hopper1 trainer
(hidden [8]) and the C side is Gymnasium's Hopper-v4; the MJX side of mjx_returns is checked
on the toy env.
"""

from __future__ import annotations

import json
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import HOPPER1_DR, HOPPER1_RUNS
from expectjax import config as config_lib
from expectjax import cross_engine, envs, evaluate
from expectjax.mujoco_c import CEngine
from expectjax.train import make_train

pytestmark = pytest.mark.slow

SEED = 5


@pytest.fixture(scope="module")
def policy():
    """Two initial actors (seeds 0, 1) of the suite's small hopper1 trainer (conftest.HOPPER1_DR,
    hidden [8]; built without compiling its training program), stacked as a run folder holds
    them, and run 0's as obs (E, 11) -> action (E, 3) in [-1, 1] (jitted)."""
    env = envs.make("hopper1")
    config = config_lib.make(**HOPPER1_DR)
    trainer = make_train(config, env)
    obs = jnp.zeros((env.observation_size,), jnp.float32)
    actors = [trainer.actor.init(jax.random.key(s), obs) for s in HOPPER1_RUNS[0]]
    actor = jax.tree_util.tree_map(lambda *x: np.stack([np.asarray(v) for v in x]), *actors)
    fn = jax.jit(jax.vmap(lambda o: trainer.act(actors[0], o, 0)))
    comp = SimpleNamespace(config=config, env=env, trainer=trainer)
    return (lambda o: np.asarray(fn(jnp.asarray(o, jnp.float32)))), comp, actor, np.zeros(len(actors), np.int32)


def test_apply_mujoco_writes_what_apply_writes():
    """A grid point's parameters reach the C model: a heavier torso (and every other coordinate)
    changes Gymnasium's body_mass / geom_friction exactly as it changes the MJX model's."""
    for name, omega in (("hopper3", (2.8, 9.0, 2.0)), ("halfcheetah3", (1.6, 3.0, 2.6))):
        env = envs.make(name)
        g = CEngine(env).make()
        before = np.array(g.model.body_mass)
        env.uset.apply_mujoco(g.model, omega)
        sys = env.model(jnp.asarray(omega, jnp.float32))
        np.testing.assert_array_equal(np.asarray(g.model.body_mass, np.float32), np.asarray(sys.body_mass))
        np.testing.assert_array_equal(np.asarray(g.model.geom_friction, np.float32), np.asarray(sys.geom_friction))
        if name == "hopper3":
            assert g.model.body_mass[1] == pytest.approx(9.0) and before[1] == pytest.approx(3.6651914)
            assert np.array_equal(np.flatnonzero(g.model.body_mass != before), [1, 2])


def test_evaluate_engine_mujoco_writes_eval_mujoco_json(policy, tmp_path):
    """evaluate_runs(engine="mujoco") on stacked actors: eval_mujoco.json / eval_mujoco.csv (not
    eval.json), the set's grid, and the same returns as mujoco_returns with each run's actor."""
    fn, comp, actor, head = policy
    runs = [{"index": i, "seed": s, "alpha": a, "name": f"run{i}"} for i, (s, a) in enumerate(zip(*HOPPER1_RUNS))]
    loaded = evaluate.LoadedRuns(comp.config, comp.env, comp.trainer, runs, actor, head)
    res = evaluate.evaluate_runs(loaded, tmp_path, grid=2, episodes=2, seed=SEED, episode_length=30, progress=False,
                                 engine="mujoco")
    assert (tmp_path / "eval_mujoco.json").is_file() and (tmp_path / "eval_mujoco.csv").is_file()
    assert not (tmp_path / "eval.json").exists()
    assert json.loads((tmp_path / "eval_mujoco.json").read_text())["eval"]["engine"] == "mujoco"
    np.testing.assert_allclose(np.asarray(res["points"])[:, 0], [0.1, 3.0])
    r0 = res["runs"][0]
    nominal = cross_engine.mujoco_returns(fn, comp.env, 2, SEED, max_steps=30)
    assert r0["nominal"]["mean"] == pytest.approx(nominal.mean(), rel=1e-6)
    at_low = cross_engine.mujoco_returns(fn, comp.env, 2, SEED, omega=[0.1], max_steps=30)
    assert r0["per_point_mean"][0] == pytest.approx(at_low.mean(), rel=1e-6)
    assert r0["worst"] == pytest.approx(min(r0["per_point_mean"]))


def test_mjx_returns_are_the_evaluation_returns_of_the_same_actor(toy_td3):
    """mjx_returns with the engine's own actor as a plain JAX function gives the per-episode
    returns the MJX evaluation reports (same reset keys, same action scaling), on the toy env."""
    comp = toy_td3
    actor = jax.tree_util.tree_map(lambda x: x[0], jax.vmap(comp.trainer.policy_params)(comp.start([0])))
    ev = evaluate.make_evaluator(comp.env, evaluate.policy_fn(comp.trainer), 20)
    want = evaluate.evaluate_nominal(ev, actor, 0, episodes=3, key=jax.random.key(SEED)).returns
    fn = jax.vmap(lambda o: comp.trainer.act(actor, o, 0))
    got = cross_engine.mjx_returns(fn, comp.env, 3, SEED, max_steps=20)
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert np.ptp(got) > 0  # three different episodes
