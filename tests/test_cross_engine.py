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
from expectjax import cross_engine, envs, evaluate, mujoco_c
from expectjax.mujoco_c import CEngine, initial_states
from expectjax.train import make_train

pytestmark = pytest.mark.slow

SEED = 5


@pytest.fixture(scope="module")
def policy():
    """Two initial actors (seeds 0, 1) of the suite's small hopper1 trainer (conftest.HOPPER1_DR,
    hidden [8]; built without compiling its training program), stacked as a run folder holds
    them, and run 0's as obs (E, 11) -> action (E, 3) in [-1, 1] (jitted); ``comp.fns``: every
    run's, the same way."""
    env = envs.make("hopper1")
    config = config_lib.make(**HOPPER1_DR)
    trainer = make_train(config, env)
    obs = jnp.zeros((env.observation_size,), jnp.float32)
    actors = [trainer.actor.init(jax.random.key(s), obs) for s in HOPPER1_RUNS[0]]
    actor = jax.tree_util.tree_map(lambda *x: np.stack([np.asarray(v) for v in x]), *actors)
    act = jax.jit(jax.vmap(trainer.act, in_axes=(None, 0, None)))
    fns = [(lambda o, a=a: np.asarray(act(a, jnp.asarray(o, jnp.float32), 0))) for a in actors]
    comp = SimpleNamespace(config=config, env=env, trainer=trainer, fns=fns)
    return fns[0], comp, actor, np.zeros(len(actors), np.int32)


def plain_gym_returns(fn, friction: float, qpos, qvel, max_steps: int) -> np.ndarray:
    """The C side of the protocol written plainly, one episode at a time: Gymnasium's Hopper-v4,
    the floor's sliding friction (geom 0, Gymnasium's XML) written by hand, the given initial
    states, stop at the first termination."""
    import gymnasium

    out = []
    for q, v in zip(qpos, qvel):
        g = gymnasium.make("Hopper-v4").unwrapped
        g.reset(seed=0)
        g.model.geom_friction[0, 0] = friction
        g.set_state(np.asarray(q, np.float64), np.asarray(v, np.float64))
        obs, ret = g._get_obs(), 0.0
        for _ in range(max_steps):
            obs, r, term, _, _ = g.step(np.asarray(fn(np.asarray(obs, np.float32)[None])[0], np.float64))
            ret += r
            if term:
                break
        out.append(ret)
    return np.asarray(out)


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
    eval.json), the set's grid, and for EVERY run at every grid point and at the reference the
    returns of that run's actor in a plain Gymnasium loop (friction written by hand, the
    engine's initial states); mujoco_returns gives the same. The grid's ends (friction 0.1 and
    3.0) give different returns at this budget, and so do the two actors: a grid point's
    friction left unwritten, or one actor playing for both runs, changes the numbers."""
    fn, comp, actor, head = policy
    runs = [{"index": i, "seed": s, "alpha": a, "name": f"run{i}"} for i, (s, a) in enumerate(zip(*HOPPER1_RUNS))]
    loaded = evaluate.LoadedRuns(comp.config, comp.env, comp.trainer, runs, actor, head)
    T, E = 30, 2
    res = evaluate.evaluate_runs(loaded, tmp_path, grid=2, episodes=E, seed=SEED, episode_length=T, progress=False,
                                 engine="mujoco")
    assert (tmp_path / "eval_mujoco.json").is_file() and (tmp_path / "eval_mujoco.csv").is_file()
    assert not (tmp_path / "eval.json").exists()
    assert json.loads((tmp_path / "eval_mujoco.json").read_text())["eval"]["engine"] == "mujoco"
    np.testing.assert_allclose(np.asarray(res["points"])[:, 0], [0.1, 3.0])
    qpos, qvel = initial_states(comp.env, jax.random.split(jax.random.key(SEED), E))
    assert not np.allclose(qpos[0], qpos[1])
    means = []
    for i, r in enumerate(res["runs"]):
        f = comp.fns[i]
        want = [plain_gym_returns(f, w, qpos, qvel, T).mean() for w in (0.1, 3.0)]
        np.testing.assert_allclose(r["per_point_mean"], want, rtol=1e-6, err_msg=f"run {i}")
        assert r["nominal"]["mean"] == pytest.approx(plain_gym_returns(f, 1.0, qpos, qvel, T).mean(), rel=1e-6)
        assert r["worst"] == pytest.approx(min(want)) and r["average"] == pytest.approx(np.mean(want))
        assert r["worst_point"] == [[0.1, 3.0][int(np.argmin(want))]]
        at_high = cross_engine.mujoco_returns(f, comp.env, E, SEED, omega=[3.0], max_steps=T)
        assert r["per_point_mean"][1] == pytest.approx(at_high.mean(), rel=1e-6)
        means.append(want)
        assert abs(want[0] - want[1]) > 0.1  # the grid points differ
    assert abs(means[0][0] - means[1][0]) > 0.1  # the runs differ
    nominal = cross_engine.mujoco_returns(fn, comp.env, E, SEED, max_steps=T)
    assert res["runs"][0]["nominal"]["mean"] == pytest.approx(nominal.mean(), rel=1e-6)
    # a chunk smaller than the slots of one policy (stepped in turns, the last one partial): the same
    again = evaluate.evaluate_runs(loaded, tmp_path, grid=2, episodes=E, seed=SEED, episode_length=T, progress=False,
                                   engine="mujoco", chunk=4, write=False)
    for a, b in zip(again["runs"], res["runs"]):
        np.testing.assert_allclose(a["per_point_mean"], b["per_point_mean"], rtol=1e-12)
        assert a["nominal"]["mean"] == pytest.approx(b["nominal"]["mean"], rel=1e-12)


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


def test_mjx_grid_returns_follow_omega(toy_td3):
    """mjx_grid_returns at two points (the toy's reference mass and 3.0) are the MJX evaluation's
    returns at those points: omega reaches the MJX model (the heavier point differs)."""
    comp = toy_td3
    actor = jax.tree_util.tree_map(lambda x: x[0], jax.vmap(comp.trainer.policy_params)(comp.start([0])))
    ev = evaluate.make_evaluator(comp.env, evaluate.policy_fn(comp.trainer), 20)
    omegas = np.asarray([[1.0], [3.0]], np.float32)
    want, _ = evaluate.run_slots(ev, actor, 0, omegas, jax.random.key(SEED), episodes=3)
    fn = jax.vmap(lambda o: comp.trainer.act(actor, o, 0))
    got = cross_engine.mjx_grid_returns(fn, comp.env, omegas, 3, SEED, max_steps=20)
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert np.all(np.abs(got[1] - got[0]) > 1e-3)


# --- c_returns' bookkeeping on a fake C engine (no MuJoCo): slots, policies, omegas, starts


class _FakeSet:
    dim, names = 1, ("w",)

    def apply_mujoco(self, model, omega):
        model.w = float(np.asarray(omega).reshape(-1)[0])


class _FakeGym:
    """x' = x + ctrl; reward x' + 10 w; terminated after int(w) steps of an episode."""

    def __init__(self):
        self.model = SimpleNamespace(w=None)
        self.ctrls = []

    def set_state(self, qpos, qvel):
        self.x, self.t = float(qpos[0] + qvel[0]), 0

    def _get_obs(self):
        return np.array([self.x, self.model.w], np.float64)

    def step(self, ctrl):
        self.ctrls.append(np.array(ctrl))
        self.x += float(ctrl[0])
        self.t += 1
        return self._get_obs(), self.x + 10.0 * self.model.w, self.t >= int(self.model.w), False, {}


class _FakeEngine:
    def __init__(self):
        self.uset = _FakeSet()
        self.env = SimpleNamespace(_reset_qpos_qvel=lambda rq, rv: (jax.random.uniform(rq, (1,)),
                                                                      jax.random.uniform(rv, (1,))))
        self.ctrlrange = np.array([[-0.4, 0.4]], np.float32)
        self.pool = []

    def envs(self, n):
        while len(self.pool) < n:
            self.pool.append(_FakeGym())
        return self.pool[:n]


def test_c_returns_bookkeeping_on_a_fake_engine():
    """Every (policy, point, episode) slot against the protocol written plainly: episode e starts
    from split(key(seed), E)[e] (its (q, v) keys split again), point k's omega is written before
    the episode, policy p's action is scaled to the control range [-0.4, 0.4], the episode stops
    at its first termination or max_steps; the same for every chunk size."""
    P, E, T, seed = 2, 3, 5, 7
    omegas = np.array([[2.0], [50.0], [3.0]], np.float32)  # terminate after 2, never, 3 steps
    policy = lambda obs: np.tanh(obs[..., :1] + np.arange(P)[:, None, None])  # noqa: E731  (P, N, 1)
    want = np.zeros((P, len(omegas), E))
    for e, k in enumerate(jax.random.split(jax.random.key(seed), E)):
        rq, rv = jax.random.split(k)
        x0 = float(jax.random.uniform(rq, (1,))[0] + jax.random.uniform(rv, (1,))[0])
        for p in range(P):
            for j, (w,) in enumerate(omegas):
                x, ret = x0, 0.0
                for t in range(T):
                    x += 0.4 * float(np.tanh(np.float32(x) + p))
                    ret += x + 10.0 * w
                    if t + 1 >= int(w):
                        break
                want[p, j, e] = ret
    assert len({round(v, 6) for v in want.ravel()}) == want.size  # every slot tells its own story
    for chunk in (None, 1, 4, 9, 20):
        got = mujoco_c.c_returns(policy, _FakeEngine(), omegas, E, seed, max_steps=T, n_policies=P, chunk=chunk)
        assert got.shape == (P, len(omegas), E)
        np.testing.assert_allclose(got, want, rtol=1e-5, err_msg=f"chunk {chunk}")
    one = mujoco_c.c_returns(lambda o: policy(o)[:1], _FakeEngine(), omegas, E, seed, max_steps=T)
    np.testing.assert_allclose(one[0], want[0], rtol=1e-5)


def test_mjx_returns_scale_actions_to_the_control_range():
    """A control range other than [-1, 1] (the toy's set to [-0.5, 0.5]; it clips at +-1 only):
    mjx_returns maps the policy's action a to lo + (a + 1) / 2 (hi - lo) before stepping."""
    import dataclasses

    from expectjax.envs.toy import PointMass

    env = PointMass(episode_length=20)
    env.sys = dataclasses.replace(env.sys, actuator_ctrlrange=jnp.array([[-0.5, 0.5]], jnp.float32))
    fn = lambda obs: jnp.ones((obs.shape[0], 1), jnp.float32)  # noqa: E731  (a = 1: pushes at hi)
    ev = evaluate.make_evaluator(env, lambda p, obs, head: jnp.full((1,), 0.5, jnp.float32), 20)
    want = evaluate.evaluate_nominal(ev, None, 0, episodes=2, key=jax.random.key(SEED)).returns
    unscaled = evaluate.make_evaluator(env, lambda p, obs, head: jnp.ones((1,), jnp.float32), 20)
    other = evaluate.evaluate_nominal(unscaled, None, 0, episodes=2, key=jax.random.key(SEED)).returns
    assert np.all(np.abs(want - other) > 1e-2)
    np.testing.assert_allclose(cross_engine.mjx_returns(fn, env, 2, SEED, max_steps=20), want, rtol=1e-6)
