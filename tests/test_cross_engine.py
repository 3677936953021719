"""The same policy on MJX and on Gymnasium's C MuJoCo (expectjax.cross_engine, engine=mujoco).

Cheap by construction: the MJX side steps the session's compiled hopper3 (tests/envs_fixtures.py,
also compiled by tests/test_envs.py) in a Python loop, the policy is the initial actor of the
suite's small hopper1 trainer (tests/conftest.py, hidden [8]), and the C side is Gymnasium's
Hopper-v4. No MJX rollout program is compiled here.
"""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import HOPPER1_RUNS
from envs_fixtures import compiled
from expectjax import cross_engine, envs, evaluate
from expectjax.mujoco_c import CEngine, initial_states
from test_envs import TOL, xml_omega

pytestmark = pytest.mark.slow

# hopper3 points, (floor friction, torso mass, thigh mass): the XML's own values (the base env
# hopper, = hopper1 at its reference), and a light torso on a slippery floor.
OMEGAS = {"xml": tuple(xml_omega("hopper3").tolist()), "light_torso": (0.4, 3.0, 3.93)}
EPISODES, SEED, CAP = 2, 5, 200
RETURN_RTOL = 1e-3  # full-episode returns; measured (2-core CPU): see test_episode_returns_agree


@pytest.fixture(scope="module")
def policy(hopper1_expectrl_dr):
    """The initial actor of run 0 of the small hopper1 trainer, as obs (E, 11) -> action (E, 3) in
    [-1, 1] (jitted), with its (trainer, stacked actors, heads)."""
    comp = hopper1_expectrl_dr
    st = comp.start(*HOPPER1_RUNS)
    actor = jax.device_get(jax.vmap(comp.trainer.policy_params)(st))
    head = np.asarray(jax.vmap(comp.trainer.policy_head)(st), np.int32)
    a0 = jax.tree_util.tree_map(lambda x: x[0], actor)
    fn = jax.jit(jax.vmap(lambda o: comp.trainer.act(a0, o, 0)))
    return (lambda obs: np.asarray(fn(jnp.asarray(obs, jnp.float32)))), comp, actor, head


def mjx_episode(ce, policy, key, omega, cap):
    """One MJX episode through the compiled single-slot step: (obs per step, rewards, terminated)."""
    state = ce.reset(key, ce.omega(omega))
    obs, rew = [np.asarray(state.obs)], []
    for _ in range(cap):
        state = ce.step(state, jnp.asarray(policy(np.asarray(state.obs)[None])[0]))
        obs.append(np.asarray(state.obs)), rew.append(float(state.reward))
        if float(state.done) and not float(state.info["truncation"]):
            return np.asarray(obs), np.asarray(rew), True
    return np.asarray(obs), np.asarray(rew), False


def c_episode(engine, policy, qpos, qvel, omega, cap):
    g = engine.envs(1)[0]
    engine.uset.apply_mujoco(g.model, omega)
    g.set_state(qpos.astype(np.float64), qvel.astype(np.float64))
    obs, rew = [g._get_obs()], []
    for _ in range(cap):
        o, r, term, _, _ = g.step(policy(np.asarray(obs[-1], np.float32)[None])[0].astype(np.float64))
        obs.append(o), rew.append(r)
        if term:
            return np.asarray(obs), np.asarray(rew), True
    return np.asarray(obs), np.asarray(rew), False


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


def test_episodes_agree_per_step_and_in_return(policy):
    """Same start (the engine's reset state), same policy, closed loop on each engine: obs and
    reward within the env parity tolerance (tests/test_envs.py, free run) for the first 10 steps,
    the same termination step, and full-episode returns within RETURN_RTOL; mujoco_returns (the
    library function, its batched C loop) gives the C episodes' returns."""
    fn, _, _, _ = policy
    ce = compiled("hopper3")
    engine = CEngine(ce.env)
    keys = jax.random.split(jax.random.key(SEED), EPISODES)
    qpos, qvel = initial_states(ce.env, keys)
    measured = {}
    for label, omega in OMEGAS.items():
        c_ret = cross_engine.mujoco_returns(fn, engine, EPISODES, SEED, omega=omega, max_steps=CAP)
        for e in range(EPISODES):
            m_obs, m_rew, m_term = mjx_episode(ce, fn, keys[e], omega, CAP)
            np.testing.assert_array_equal(m_obs[0], np.asarray(ce.reset(keys[e], ce.omega(omega)).obs))
            g_obs, g_rew, g_term = c_episode(engine, fn, qpos[e], qvel[e], omega, CAP)
            n = min(10, len(m_rew), len(g_rew))
            rel = lambda x, r: np.max(np.abs(x - r) / np.maximum(1.0, np.abs(r)))  # noqa: E731
            assert max(rel(m_obs[:n + 1], g_obs[:n + 1]), rel(m_rew[:n], g_rew[:n])) <= TOL["free"]["hopper"]
            assert (len(m_rew), m_term) == (len(g_rew), g_term)
            assert c_ret[e] == pytest.approx(g_rew.sum(), rel=1e-6)  # float32 policy: batch of E vs 1
            measured[label, e] = (m_rew.sum(), g_rew.sum(), len(m_rew))
            assert m_rew.sum() == pytest.approx(g_rew.sum(), rel=RETURN_RTOL)
    print("\n(mjx return, c return, steps):", {k: tuple(round(float(x), 5) for x in v) for k, v in measured.items()})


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
