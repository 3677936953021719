"""expectjax.envs against Gymnasium's CPU ``*-v4`` envs, and the env API contract.

Each env is compiled once (tests/envs_fixtures.py): its 3-parameter set at the shipped
solver defaults, which also stands for the base env (omega = the XML's own values gives the
base env's model exactly; ``test_base_env_is_set_at_xml_values`` checks that).

Parity tolerances. MJX runs in float32; Gymnasium in float64 on MuJoCo C. One engine
difference remains on purpose (docs/envs.md): MuJoCo >= 4.0's RK4 orientation correction,
absent from MJX, moves Ant's and HumanoidStandup's free-joint orientation by ~1e-6 per
physics step; contacts amplify any difference, float32 rounding included. The tolerances
(TOL) are a few times the deviations measured; the negative controls show that changing any
one physics parameter on one side only breaks them.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from envs_fixtures import GYM_IDS, OPTIMISED, UNDER_TEST, compiled, make_gym
from expectjax import cross_engine, envs
from expectjax.envs.locomotion import load_mj_model
from expectjax.mujoco_c import CEngine, initial_states

BASES = tuple(GYM_IDS)
N_STEPS = 10          # env steps compared per scenario
WARMUP = 30           # Gymnasium random steps before the mid-episode copy

# Pass iff |mjx - gym| <= TOL * max(1, |gym|) for every observation entry and every reward
# of every step (Ant's velocities reach ~10, HumanoidStandup's cfrc_ext ~1e3).
# "resync": each step starts both engines from Gymnasium's current state (one-step error),
# for N_STEPS steps; "free": both run freely from the same start for FREE_STEPS steps
# (errors compound). Ant's one-step error reaches 0.2 where MuJoCo 4's RK4 orientation
# update differs from MJX's (contact onsets amplify it); with both engines on Euler it is
# 2e-5 (test_ant_is_exact_up_to_the_rk4_difference), so Ant's RK4 tolerance is wide and its
# free run short on purpose. Measured worst values (4 seeds x 2 starts x 2 omegas) in
# brackets.
TOL = {
    "resync": {"ant": 0.5,            # [0.2]
               "halfcheetah": 3e-3,   # [9e-4]
               "hopper": 3e-5,        # [4e-6]
               "walker2d": 2e-4,      # [5e-5]
               "humanoidstandup": 1e-2},  # [2e-3]
    "free": {"ant": 0.5,              # [0.1 over 3 steps]
             "halfcheetah": 5e-3,     # [1e-3]
             "hopper": 3e-5,          # [6e-6]
             "walker2d": 3e-4,        # [7e-5]
             "humanoidstandup": 3e-2},    # [8e-3]
}
FREE_STEPS = {"ant": 3, "halfcheetah": N_STEPS, "hopper": N_STEPS, "walker2d": N_STEPS,
              "humanoidstandup": N_STEPS}
TOL_ANT_EULER = 2e-4  # [2e-5 resync, free]

# A non-reference omega per set-3 env, inside the set and far from the XML values. Hopper's
# and Walker's floor friction must exceed their feet's own (2.0, 1.9) to matter at all.
OMEGA_TEST = {"ant3": (1.2, 0.6, 0.4), "halfcheetah3": (1.6, 3.0, 2.6),
              "hopper3": (2.8, 1.5, 2.0), "walker3": (3.5, 2.0, 5.0),
              "humanoidstandup3": (4.0, 4.0, 1.5)}


def xml_omega(name: str) -> np.ndarray:
    """The set's parameters as the XML has them: the base env's model."""
    uset = envs.uncertainty_set(name)
    m = load_mj_model(envs.locomotion.ENV_CLASSES[uset.env].xml_file)
    out = []
    for p in uset.params:
        if p.field == "body_mass":
            out.append(m.body_mass[p.index])
        else:
            out.append(m.geom_friction[0 if p.index == "all" else p.index, 0])
    return np.asarray(out, np.float32)


EULER = 0  # mujoco.mjtIntegrator.mjINT_EULER


def actions(base: str, n: int, seed: int) -> np.ndarray:
    g = make_gym(base)
    lo, hi = g.action_space.low, g.action_space.high
    return np.random.default_rng(seed).uniform(lo, hi, (n, lo.shape[0])).astype(np.float32)


def start(ce, base, omega, scenario, gym_omega=None, seed=0):
    """(mjx state under omega, gym env under gym_omega) in the same physical state."""
    gym_omega = omega if gym_omega is None else gym_omega
    g = make_gym(base, gym_omega, ce.name, integrator=ce.integrator)
    g.reset(seed=seed)
    if scenario == "reset":
        state = ce.reset(jax.random.PRNGKey(seed), ce.omega(omega))
        g.set_state(np.asarray(state.pipeline_state.qpos, np.float64),
                    np.asarray(state.pipeline_state.qvel, np.float64))
    else:
        for a in actions(base, WARMUP, seed + 100):
            g.step(a.astype(np.float64))
        state = ce.state_from_mujoco(g.data, omega)
    return state, g


def run_pair(ce, state, g, acts, resync=False):
    """Both engines through ``acts``; per-step obs, rewards and terminations of each."""
    omega = state.info["omega"]
    out = dict(obs=[], obs_ref=[], rew=[], rew_ref=[], term=[], term_ref=[])
    for a in acts:
        if resync:
            state = state.replace(pipeline_state=ce.state_from_mujoco(g.data, omega)
                                  .pipeline_state)
        state = ce.step(state, jnp.asarray(a))
        o, r, term, _, _ = g.step(a.astype(np.float64))
        out["obs"].append(np.asarray(state.obs)), out["obs_ref"].append(o)
        out["rew"].append(float(state.reward)), out["rew_ref"].append(r)
        terminated = float(state.done) * (1.0 - float(state.info["truncation"]))
        out["term"].append(bool(terminated)), out["term_ref"].append(bool(term))
    return {k: np.asarray(v) for k, v in out.items()}


def worst(res) -> float:
    """max |mjx - gym| / max(1, |gym|) over every obs entry and reward of every step."""
    rel = lambda x, ref: np.max(np.abs(x - ref) / np.maximum(1.0, np.abs(ref)))
    return max(float(rel(res["obs"], res["obs_ref"])), float(rel(res["rew"], res["rew_ref"])))


@pytest.mark.parametrize("base", BASES)
@pytest.mark.parametrize("scenario", ["reset", "warm"])
@pytest.mark.parametrize("which", ["xml", "test"])
def test_parity_with_gymnasium(base, scenario, which):
    """Same start, same actions: obs, reward and termination agree, resynced and free.

    ``which="xml"``: omega = the XML's own values, i.e. the base env against unmodified
    Gymnasium. ``which="test"``: OMEGA_TEST written by expectjax's ``apply`` on one side and
    by hand (GYM_WRITES, literal indices) into Gymnasium's model on the other.
    """
    ce = compiled(UNDER_TEST[base])
    omega = xml_omega(ce.name) if which == "xml" else np.asarray(OMEGA_TEST[ce.name])
    acts = actions(base, N_STEPS, seed=1)
    for mode in ("resync", "free"):
        state, g = start(ce, base, omega, scenario)
        if scenario == "reset":  # the reset observation itself
            np.testing.assert_allclose(np.asarray(state.obs), g._get_obs(), rtol=1e-5,
                                       atol=1e-5)
        steps = N_STEPS if mode == "resync" else FREE_STEPS[base]
        res = run_pair(ce, state, g, acts[:steps], resync=mode == "resync")
        print(f"\n{base} {scenario} {which} {mode}: worst {worst(res):.1e} "
              f"(tolerance {TOL[mode][base]:.0e})", end="")
        assert worst(res) <= TOL[mode][base]
        np.testing.assert_array_equal(res["term"], res["term_ref"])
    if base == "ant":
        check_ant_without_contact_forces(ce, omega, acts)


def check_ant_without_contact_forces(ce, omega, acts):
    """Ant-v4's default definition (``use_contact_forces=False``, env ``ant``) on the physics of
    the compiled contact-force env: its observation is the first 27 entries and its reward
    the reward without the contact cost; both against Gymnasium's default Ant-v4, one step
    from the same mid-episode state (reusing the compiled step: no compile of its own)."""
    assert ce.env.use_contact_forces and ce.env.observation_size == 111
    plain = envs.make("ant3", use_contact_forces=False)
    state, _ = start(ce, "ant", omega, "warm")
    g = make_gym("ant", omega, ce.name, integrator=ce.integrator, contact_forces=False)
    g.reset(seed=0)
    g.set_state(np.asarray(state.pipeline_state.qpos, np.float64), np.asarray(state.pipeline_state.qvel, np.float64))
    after = ce.step(state, jnp.asarray(acts[0]))
    o, r, *_ = g.step(acts[0].astype(np.float64))
    sys = plain.model(after.info["omega"])
    obs = np.asarray(plain._get_obs(sys, after.pipeline_state))
    reward, _, _ = plain._reward(sys, state.pipeline_state, after.pipeline_state, jnp.asarray(acts[0]))
    np.testing.assert_array_equal(obs, np.asarray(after.obs)[:27])
    np.testing.assert_allclose(float(reward), float(after.reward - after.metrics["reward_contact"]), rtol=1e-5, atol=1e-5)
    assert obs.shape == o.shape == (27,)
    assert worst(dict(obs=obs[None], obs_ref=o[None], rew=np.array([float(reward)]), rew_ref=np.array([r]))) <= TOL["resync"]["ant"]


@pytest.mark.parametrize("base", BASES)
def test_parity_at_the_corners_of_the_box(base):
    """Where worst cases are decided: the set-3 box's all-low and all-high corners (the compiled
    env, no compile of its own), resynced from a mid-episode state, obs and reward within the
    same tolerances as at the reference, terminations equal. Measured worst (2-core CPU): ant
    5.1e-4 / 9.2e-6, halfcheetah 2.7e-5 / 1.8e-5, hopper 7.4e-6 / 5.5e-6, walker2d 9.2e-6 /
    1.7e-5, humanoidstandup 5.2e-5 / 6.3e-3 (low / high corner; tolerance 1e-2)."""
    ce = compiled(UNDER_TEST[base])
    uset = ce.env.uset
    acts = actions(base, N_STEPS, seed=2)
    for omega in (uset.low, uset.high):
        state, g = start(ce, base, np.asarray(omega, np.float32), "warm", seed=3)
        res = run_pair(ce, state, g, acts, resync=True)
        print(f"\n{base} corner {np.round(omega, 2)}: worst {worst(res):.1e} (tolerance {TOL['resync'][base]:.0e})", end="")
        assert worst(res) <= TOL["resync"][base]
        np.testing.assert_array_equal(res["term"], res["term_ref"])
    assert ce.traces["step"] == 1


@pytest.mark.parametrize("base", [b for b in BASES if b != "ant"])  # Ant: the Euler test
def test_each_parameter_matters_within_the_parity_horizon(base):
    """Negative control: omega coordinate i changed on Gymnasium's side only breaks parity.

    For every coordinate, the free 10-step run from the same mid-episode state deviates by
    more than 3x the free-run tolerance. Together with the parity test under OMEGA_TEST this
    shows that each coordinate writes the body / geom Gymnasium's model gets by hand: a
    wrong index would either break that parity or have no effect here.
    """
    ce = compiled(UNDER_TEST[base])
    omega = np.asarray(OMEGA_TEST[ce.name], np.float32)
    uset = ce.env.uset
    worsts = []
    for i in range(uset.dim):
        other = omega.copy()
        other[i] = uset.low[i] if omega[i] > 0.5 * (uset.low[i] + uset.high[i]) else uset.high[i]
        state, g = start(ce, base, omega, "warm", gym_omega=other)
        worsts.append(worst(run_pair(ce, state, g, actions(base, N_STEPS, seed=1))))
    print(f"\n{base}: worst deviation per perturbed coordinate {np.round(worsts, 3)}", end="")
    assert min(worsts) > 3 * TOL["free"][base], dict(zip(uset.names, worsts))


def test_ant_is_exact_up_to_the_rk4_difference():
    """Ant with BOTH engines switched to Euler: parity at float32 rounding, and each omega
    coordinate, changed on Gymnasium's side only, breaks it (negative control)."""
    ce = compiled("ant3", EULER)
    acts = actions("ant", N_STEPS, seed=1)
    omega = np.asarray(OMEGA_TEST["ant3"], np.float32)
    for om in (xml_omega("ant3"), omega):
        for mode in ("resync", "free"):
            state, g = start(ce, "ant", om, "warm")
            res = run_pair(ce, state, g, acts, resync=mode == "resync")
            print(f"\nant euler {mode}: worst {worst(res):.1e}", end="")
            assert worst(res) <= TOL_ANT_EULER
            np.testing.assert_array_equal(res["term"], res["term_ref"])
    uset = ce.env.uset
    for i in range(uset.dim):
        other = omega.copy()
        other[i] = uset.low[i] if omega[i] > 0.5 * (uset.low[i] + uset.high[i]) else uset.high[i]
        state, g = start(ce, "ant", omega, "warm", gym_omega=other)
        w = worst(run_pair(ce, state, g, acts))
        print(f" | {uset.names[i]} perturbed: {w:.2f}", end="")
        assert w > 3 * TOL_ANT_EULER
    assert ce.traces["step"] == 1


def test_base_env_is_set_at_xml_values():
    """The base env's model equals the set env's model at omega = XML values."""
    for base in BASES:
        set_env = compiled(UNDER_TEST[base]).env
        base_env = envs.make(base)
        assert base_env.uset.dim == 0 and base_env.uset.apply(base_env.sys, jnp.zeros(0)) \
            is base_env.sys
        model = set_env.model(jnp.asarray(xml_omega(set_env.uset.name)))
        for f in ("body_mass", "geom_friction"):
            np.testing.assert_allclose(getattr(model, f), getattr(base_env.sys, f), rtol=1e-6)


@pytest.mark.parametrize("base", BASES)
def test_reset_step_compile_once_and_are_finite(base):
    ce = compiled(UNDER_TEST[base])
    env, uset = ce.env, ce.env.uset
    omegas = [uset.reference, uset.low, uset.high, uset.sample(jax.random.PRNGKey(3), 1)[0]]
    for k, omega in enumerate(omegas):
        state = ce.reset(jax.random.PRNGKey(k), ce.omega(omega))
        assert state.obs.shape == (env.observation_size,) and state.obs.dtype == jnp.float32
        assert float(state.done) == 0.0 and int(state.info["steps"]) == 0
        np.testing.assert_array_equal(state.info["omega"], ce.omega(omega))
        for a in actions(base, 3, seed=k):
            state = ce.step(state, jnp.asarray(a))
        for leaf in jax.tree.leaves((state.obs, state.reward, state.done, state.metrics,
                                     state.pipeline_state.qpos, state.pipeline_state.qvel)):
            assert np.all(np.isfinite(np.asarray(leaf)))
        assert state.info["steps"].dtype == jnp.int32 and int(state.info["steps"]) == 3
        assert state.done.dtype == jnp.float32 and state.info["omega"].dtype == jnp.float32
        np.testing.assert_array_equal(state.info["omega"], ce.omega(omega))
    assert ce.traces == {"reset": 1, "step": 1}, ce.traces
    assert set(state.metrics) == set(env.metric_names)


def test_omega_changes_physics_and_env_sys_stays_unmodified():
    ce = compiled("hopper3")
    xml = load_mj_model("hopper.xml")
    acts = actions("hopper", 15, seed=5)
    finals = []
    for omega in (ce.env.uset.reference, OMEGA_TEST["hopper3"]):
        state = ce.reset(jax.random.PRNGKey(0), ce.omega(omega))
        for a in acts:
            state = ce.step(state, jnp.asarray(a))
        finals.append(np.asarray(state.obs))
    assert np.abs(finals[0] - finals[1]).max() > 1e-2
    np.testing.assert_array_equal(ce.env.sys.body_mass, np.float32(xml.body_mass))
    np.testing.assert_array_equal(ce.env.sys.geom_friction, np.float32(xml.geom_friction))


def test_time_limit_truncates_and_termination_wins():
    ce = compiled("hopper3")
    state = ce.reset(jax.random.PRNGKey(0), ce.omega())
    a = jnp.zeros(ce.env.action_size)
    last = ce.step(state.replace(info={**state.info, "steps": jnp.int32(998)}), a)
    assert (int(last.info["steps"]), float(last.done), float(last.info["truncation"])) \
        == (999, 0.0, 0.0)
    last = ce.step(state.replace(info={**state.info, "steps": jnp.int32(999)}), a)
    assert (int(last.info["steps"]), float(last.done), float(last.info["truncation"])) \
        == (1000, 1.0, 1.0)
    # an unhealthy state at the time limit is a termination, not a truncation
    data = state.pipeline_state
    fallen = state.replace(pipeline_state=data.replace(qpos=data.qpos.at[1].set(0.5)),
                           info={**state.info, "steps": jnp.int32(999)})
    last = ce.step(fallen, a)
    assert (float(last.done), float(last.info["truncation"])) == (1.0, 0.0)
    # terminated before the limit; and no auto-reset: stepping on keeps counting
    early = ce.step(fallen.replace(info={**state.info, "steps": jnp.int32(10)}), a)
    assert (float(early.done), float(early.info["truncation"])) == (1.0, 0.0)
    assert int(ce.step(early, a).info["steps"]) == 12
    assert ce.env.episode_length == 1000


def test_vmapped_step_matches_single_and_batches_omega():
    """One compile of vmap(step) serves different omegas per slot; equals unbatched steps."""
    ce = compiled("halfcheetah3")
    uset = ce.env.uset
    omegas = jnp.stack([ce.omega(), ce.omega(OMEGA_TEST["halfcheetah3"])])
    keys = jax.random.split(jax.random.PRNGKey(7), 2)
    vstep = jax.jit(jax.vmap(ce.env.step), compiler_options=OPTIMISED)
    single = [ce.reset(k, o) for k, o in zip(keys, omegas)]
    batch = jax.tree.map(lambda *x: jnp.stack(x), *single)
    for a in actions("halfcheetah", 5, seed=2):
        a2 = jnp.stack([jnp.asarray(a), -jnp.asarray(a)])
        batch = vstep(batch, a2)
        single = [ce.step(s, a2[i]) for i, s in enumerate(single)]
    for i in range(2):
        np.testing.assert_allclose(batch.obs[i], single[i].obs, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(batch.info["omega"], omegas)
    assert uset.dim == 3


@pytest.mark.parametrize("base", BASES)
def test_reset_noise_matches_v4(base):
    """Distribution of the reset perturbation: uniform qpos; uniform or normal qvel."""
    env = compiled(UNDER_TEST[base]).env
    scale = {"ant": 0.1, "halfcheetah": 0.1, "hopper": 5e-3, "walker2d": 5e-3,
             "humanoidstandup": 1e-2}[base]
    normal_qvel = base in ("ant", "halfcheetah")
    keys = jax.random.split(jax.random.PRNGKey(0), 4000)
    noise = jax.jit(jax.vmap(lambda k: env._reset_qpos_qvel(*jax.random.split(k))))
    qpos, qvel = (np.asarray(x) for x in noise(keys))
    dq = qpos - env._init_qpos
    assert np.abs(dq).max() <= scale * (1 + 1e-5) and np.abs(dq).max() > 0.99 * scale
    np.testing.assert_allclose(dq.std(0), scale / np.sqrt(3), rtol=0.1)
    if normal_qvel:
        np.testing.assert_allclose(qvel.std(0), scale, rtol=0.1)
        assert np.abs(qvel).max() > 2.5 * scale
    else:
        assert np.abs(qvel).max() <= scale * (1 + 1e-5)
        np.testing.assert_allclose(qvel.std(0), scale / np.sqrt(3), rtol=0.1)


def test_make_every_name_and_api():
    expected = {"ant": (27, 8), "halfcheetah": (17, 6), "hopper": (11, 3),
                "walker2d": (17, 6), "humanoidstandup": (376, 17)}
    assert envs.ENV_NAMES == BASES
    assert len(envs.SET_NAMES) == 15
    for name in envs.ENV_NAMES + envs.SET_NAMES:
        env = envs.make(name)
        base = env.uset.env
        if name in ("ant1", "ant2", "ant3"):  # Ant-v4(use_contact_forces=True), as M2TD3's Ant-v2
            assert (env.observation_size, env.action_size) == (111, 8) and env.use_contact_forces
            assert "reward_contact" in env.metric_names
        else:
            assert (env.observation_size, env.action_size) == expected[base]
        assert env.uset == envs.uncertainty_set(name) and env.episode_length == 1000
        assert env.backend == "mjx"
        d = envs.SOLVER_DEFAULTS[base]
        assert (env.sys.opt.iterations, env.sys.opt.ls_iterations) == \
            (d["solver_iterations"], d["ls_iterations"])
        assert int(env.sys.opt.solver) == 2  # Newton, also for HumanoidStandup (XML: PGS)
    env = envs.make("hopper", solver_iterations=3, ls_iterations=5)
    assert (env.sys.opt.iterations, env.sys.opt.ls_iterations) == (3, 5)
    assert not envs.make("ant").use_contact_forces  # v4's default
    assert envs.make("ant", use_contact_forces=True).observation_size == 111
    assert envs.make("ant1", use_contact_forces=False).observation_size == 27
    with pytest.raises(TypeError, match="use_contact_forces applies to Ant only"):
        envs.make("hopper1", use_contact_forces=True)


def test_unknown_names_fail_with_the_listing():
    with pytest.raises(ValueError) as err:
        envs.make("hopper4")
    for name in envs.ENV_NAMES + envs.SET_NAMES:
        assert name in str(err.value)
    with pytest.raises(ValueError, match="walker3"):
        envs.uncertainty_set("Walker2d-v4")
    with pytest.raises(TypeError, match="solver_iterations"):
        envs.make("hopper", iterations=4)


def test_state_is_a_brax_state_with_mjx_data():
    from brax.envs.base import State
    from mujoco import mjx

    ce = compiled("hopper3")
    state = ce.reset(jax.random.PRNGKey(0), ce.omega())
    assert isinstance(state, State) and isinstance(state.pipeline_state, mjx.Data)
    assert dataclasses.is_dataclass(ce.env.uset)


def test_mujoco_mjx_version_pairs():
    """mujoco 4.1 with mujoco-mjx 3.17 fails deep in put_model (no geom_solmix): caught at
    import with a message naming the fix; the tested pairs and an unknown mjx pass."""
    from expectjax.envs.mjx_compat import check_versions

    for good in (("4.0.1", "3.17.0"), ("4.1.0", "4.1.0"), ("3.3.7", "3.3.7"), ("4.1.0", None), ("4.2.0.dev1", "4.2.0")):
        check_versions(*good)
    with pytest.raises(ImportError, match=r"mujoco 4\.1\.0 needs mujoco-mjx >= 4\.1.*found mujoco-mjx 3\.17\.0"):
        check_versions("4.1.0", "3.17.0")
    with pytest.raises(ImportError, match="mujoco<4.1"):
        check_versions("4.1.0rc1", "3.16.0")


# --- the cross-engine evaluation's building blocks (expectjax.mujoco_c) on the compiled hopper3
# hopper3 points, (floor friction, torso mass, thigh mass): the XML's own values (the base env
# hopper, = hopper1 at its reference), and a light torso on a slippery floor.
CROSS_OMEGAS = {"xml": tuple(xml_omega("hopper3").tolist()), "light_torso": (0.4, 3.0, 3.93)}
CROSS_EPISODES, CROSS_SEED, CROSS_CAP = 2, 5, 200
RETURN_RTOL = 1e-3  # full-episode returns, MJX vs C; measured 2e-5 (docs/evaluation.md)


def random_policy():
    """A random-init tanh MLP 11 -> 8 -> 3 (jitted, numpy in and out): actions in [-1, 1]."""
    k1, k2 = jax.random.split(jax.random.key(3))
    w1, w2 = jax.random.normal(k1, (11, 8)) / np.sqrt(11), jax.random.normal(k2, (8, 3)) / np.sqrt(8)
    fn = jax.jit(lambda o: jnp.tanh(jnp.tanh(o @ w1) @ w2))
    return lambda o: np.asarray(fn(jnp.asarray(o, jnp.float32)))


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


def test_cross_engine_episodes_agree_per_step_and_in_return():
    """A policy on MJX and on C MuJoCo (the cross-engine evaluation, docs/evaluation.md): same
    start (the engine's reset state, written into Gymnasium by set_state), closed loop on each
    engine: obs and reward within the free-run parity tolerance TOL for the first 10 steps,
    the same termination step, and full-episode returns within RETURN_RTOL; mujoco_returns (the
    library function, its batched C loop) gives the C episodes' returns."""
    fn = random_policy()
    ce = compiled("hopper3")
    engine = CEngine(ce.env)
    keys = jax.random.split(jax.random.key(CROSS_SEED), CROSS_EPISODES)
    qpos, qvel = initial_states(ce.env, keys)
    measured = {}
    for label, omega in CROSS_OMEGAS.items():
        c_ret = cross_engine.mujoco_returns(fn, engine, CROSS_EPISODES, CROSS_SEED, omega=omega, max_steps=CROSS_CAP)
        for e in range(CROSS_EPISODES):
            m_obs, m_rew, m_term = mjx_episode(ce, fn, keys[e], omega, CROSS_CAP)
            np.testing.assert_array_equal(m_obs[0], np.asarray(ce.reset(keys[e], ce.omega(omega)).obs))
            g_obs, g_rew, g_term = c_episode(engine, fn, qpos[e], qvel[e], omega, CROSS_CAP)
            n = min(10, len(m_rew), len(g_rew))
            rel = lambda x, r: np.max(np.abs(x - r) / np.maximum(1.0, np.abs(r)))  # noqa: E731
            assert max(rel(m_obs[:n + 1], g_obs[:n + 1]), rel(m_rew[:n], g_rew[:n])) <= TOL["free"]["hopper"]
            assert (len(m_rew), m_term) == (len(g_rew), g_term)
            # both C MuJoCo (float64); the float32 policy runs on a batch of E observations in
            # mujoco_returns and on one here, and XLA:CPU's matmul of another shape may round
            # the last bit of an action (~1e-7 relative) differently, which the capped episode's
            # contacts amplify (within 1e-6 on one 2-core machine, 1.2e-6 on another, with the same
            # packages): 1e-5, 100x
            # below RETURN_RTOL; a wrong omega or start moves a return by far more (checked below)
            assert c_ret[e] == pytest.approx(g_rew.sum(), rel=1e-5)
            measured[label, e] = (m_rew.sum(), g_rew.sum(), len(m_rew))
            assert m_rew.sum() == pytest.approx(g_rew.sum(), rel=RETURN_RTOL)
    print("\n(mjx return, c return, steps):", {k: tuple(round(float(x), 5) for x in v) for k, v in measured.items()})
    labels = list(CROSS_OMEGAS)
    for e in range(CROSS_EPISODES):  # the two omegas give returns that the tolerances above tell apart
        a, b = measured[labels[0], e][1], measured[labels[1], e][1]
        assert abs(a - b) > 10 * RETURN_RTOL * max(abs(a), abs(b)), (e, a, b)
