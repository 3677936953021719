"""The 15 uncertainty sets: the table (as literal numbers), grid, sample, apply under vmap."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from expectjax import envs
from expectjax.envs import robust

# (names, low, high, reference, [(field, index)]) -- from the paper's appendix table, typed in
# by hand.
M, F = "body_mass", "geom_friction"
TABLE = {
    "ant1": (["torso_mass"], [0.1], [3.0], [0.33], [(M, 1)]),
    "ant2": (["torso_mass", "front_left_leg_mass"], [0.1, 0.01], [3.0, 3.0], [0.33, 0.04],
             [(M, 1), (M, 2)]),
    "ant3": (["torso_mass", "front_left_leg_mass", "body4_mass"], [0.1, 0.01, 0.01],
             [3.0, 3.0, 3.0], [0.33, 0.04, 0.06], [(M, 1), (M, 2), (M, 4)]),
    "halfcheetah1": (["world_friction"], [0.1], [4.0], [0.4], [(F, "all")]),
    "halfcheetah2": (["world_friction", "torso_mass"], [0.1, 0.1], [4.0, 7.0], [0.4, 6.36],
                     [(F, "all"), (M, 1)]),
    "halfcheetah3": (["world_friction", "torso_mass", "bthigh_mass"], [0.1, 0.1, 0.1],
                     [4.0, 7.0, 3.0], [0.4, 6.36, 1.53], [(F, "all"), (M, 1), (M, 2)]),
    "hopper1": (["world_friction"], [0.1], [3.0], [1.0], [(F, 0)]),
    "hopper2": (["world_friction", "torso_mass"], [0.1, 0.1], [3.0, 3.0], [1.0, 3.53],
                [(F, 0), (M, 1)]),
    "hopper3": (["world_friction", "torso_mass", "thigh_mass"], [0.1, 0.1, 0.1],
                [3.0, 3.0, 4.0], [1.0, 3.53, 3.93], [(F, 0), (M, 1), (M, 2)]),
    "walker1": (["world_friction"], [0.1], [4.0], [0.7], [(F, 0)]),
    "walker2": (["world_friction", "torso_mass"], [0.1, 0.1], [4.0, 5.0], [0.7, 3.53],
                [(F, 0), (M, 1)]),
    "walker3": (["world_friction", "torso_mass", "thigh_mass"], [0.1, 0.1, 0.1],
                [4.0, 5.0, 6.0], [0.7, 3.53, 3.93], [(F, 0), (M, 1), (M, 2)]),
    "humanoidstandup1": (["torso_mass"], [0.1], [16.0], [8.32], [(M, 1)]),
    "humanoidstandup2": (["torso_mass", "right_foot_mass"], [0.1, 0.1], [16.0, 8.0],
                         [8.32, 1.77], [(M, 1), (M, 6)]),
    "humanoidstandup3": (["torso_mass", "right_foot_mass", "left_thigh_mass"],
                         [0.1, 0.1, 0.1], [16.0, 5.0, 8.0], [8.32, 1.77, 4.53],
                         [(M, 1), (M, 6), (M, 7)]),
}
ENV_OF = {"ant": "ant", "halfcheetah": "halfcheetah", "hopper": "hopper",
          "walker": "walker2d", "humanoidstandup": "humanoidstandup"}


@pytest.fixture(scope="module")
def systems():
    """The unmodified model of each base env (built, not compiled)."""
    return {name: envs.make(name).sys for name in envs.ENV_NAMES}


def test_set_names():
    assert envs.SET_NAMES == tuple(TABLE)
    assert envs.ENV_NAMES == ("ant", "halfcheetah", "hopper", "walker2d", "humanoidstandup")


@pytest.mark.parametrize("name", list(TABLE))
def test_table(name):
    names, low, high, ref, writes = TABLE[name]
    s = envs.uncertainty_set(name)
    assert s.name == name and s.env == ENV_OF[name.rstrip("123")]
    assert s.names == tuple(names) and s.dim == len(names)
    for got, want in ((s.low, low), (s.high, high), (s.reference, ref)):
        assert got.dtype == np.float32 and got.shape == (len(names),)
        np.testing.assert_array_equal(got, np.float32(want))
    assert [(p.field, p.index) for p in s.params] == writes


def test_quirks(systems):
    ant = systems["ant"].mj_model
    assert ant.body(4).name == "" and ant.body(2).name == "front_left_leg"
    assert ant.body(5).name == "front_right_leg"  # not the one Ant 3 writes
    assert systems["hopper"].mj_model.geom(0).name == "floor"
    assert systems["walker2d"].mj_model.geom(0).name == "floor"
    hs = systems["humanoidstandup"].mj_model
    assert (hs.body(6).name, hs.body(7).name) == ("right_foot", "left_thigh")
    assert envs.uncertainty_set("humanoidstandup2").high[1] == np.float32(8.0)
    assert envs.uncertainty_set("humanoidstandup3").high[1] == np.float32(5.0)
    # references are MuJoCo 1.50 masses, not today's XML masses
    assert abs(float(systems["hopper"].body_mass[1]) - 3.53) > 0.1
    # Hopper 2/3: the torso reference lies above the range
    assert envs.uncertainty_set("hopper2").reference[1] > envs.uncertainty_set("hopper2").high[1]


@pytest.mark.parametrize("name", envs.ENV_NAMES)
def test_base_sets_are_empty(name, systems):
    s = envs.uncertainty_set(name)
    assert s.dim == 0 and s.env == name and s.names == ()
    assert s.grid(10).shape == (1, 0) and s.sample(jax.random.PRNGKey(0), 5).shape == (5, 0)
    assert s.apply(systems[name], jnp.zeros(0)) is systems[name]


def test_grid_size_order_and_endpoints():
    s = envs.uncertainty_set("hopper3")
    g = np.asarray(s.grid())
    assert g.shape == (1000, 3) and g.dtype == np.float32
    np.testing.assert_array_equal(g[0], s.low)
    np.testing.assert_array_equal(g[-1], s.high)
    axes = [np.linspace(lo, hi, 10, dtype=np.float32) for lo, hi in zip(s.low, s.high)]
    for k in (0, 1, 9, 10, 99, 100, 123, 999):  # last parameter fastest
        np.testing.assert_array_equal(g[k], [axes[0][k // 100], axes[1][(k // 10) % 10],
                                             axes[2][k % 10]])
    np.testing.assert_array_equal(g[1] - g[0], [0, 0, axes[2][1] - axes[2][0]])
    assert len({tuple(r) for r in g}) == 1000
    for name, size in (("ant1", 10), ("walker2", 100), ("humanoidstandup3", 1000)):
        assert envs.uncertainty_set(name).grid(10).shape == (size, envs.uncertainty_set(name).dim)
    g3 = np.asarray(envs.uncertainty_set("ant2").grid(3))
    np.testing.assert_allclose(g3[:, 1], np.tile([0.01, 1.505, 3.0], 3), rtol=1e-6)
    np.testing.assert_allclose(g3[:, 0], np.repeat([0.1, 1.55, 3.0], 3), rtol=1e-6)


def test_sample_uniform_in_box():
    s = envs.uncertainty_set("halfcheetah3")
    x = np.asarray(s.sample(jax.random.PRNGKey(0), 20000))
    assert x.shape == (20000, 3) and x.dtype == np.float32
    assert np.all(x >= s.low) and np.all(x <= s.high)
    np.testing.assert_allclose(x.mean(0), (s.low + s.high) / 2, rtol=0.02)
    np.testing.assert_allclose(x.std(0), (s.high - s.low) / np.sqrt(12), rtol=0.02)
    np.testing.assert_array_equal(s.sample(jax.random.PRNGKey(1), 4),
                                  s.sample(jax.random.PRNGKey(1), 4))
    assert not np.array_equal(s.sample(jax.random.PRNGKey(1), 4),
                              s.sample(jax.random.PRNGKey(2), 4))


@pytest.mark.parametrize("name", list(TABLE))
def test_apply_under_vmap_writes_only_the_intended_entries(name, systems):
    s = envs.uncertainty_set(name)
    sys = systems[s.env]
    omegas = s.sample(jax.random.PRNGKey(4), 3)
    # out_axes None everywhere but the written fields: vmap raises if anything else batches
    models, axes = s.apply_batch(sys, omegas)
    plain = jax.vmap(s.apply, in_axes=(None, 0))(sys, omegas)  # default out_axes: all 0
    leaves = jax.tree_util.tree_flatten_with_path(models)[0]
    orig = dict((jax.tree_util.keystr(p), x) for p, x in jax.tree_util.tree_flatten_with_path(sys)[0])
    batched = {jax.tree_util.keystr(p) for p, x in leaves
               if np.ndim(x) == np.ndim(orig[jax.tree_util.keystr(p)]) + 1}
    assert batched == {f".{f}" for f in s.fields}
    for path, x in leaves:
        key = jax.tree_util.keystr(path)
        if key not in batched:
            np.testing.assert_array_equal(x, orig[key])
    want_mass = np.repeat(np.asarray(sys.body_mass)[None], 3, 0)
    want_fric = np.repeat(np.asarray(sys.geom_friction)[None], 3, 0)
    for i, (field, index) in enumerate(TABLE[name][4]):
        if field == M:
            want_mass[:, index] = omegas[:, i]
        else:
            want_fric[:, slice(None) if index == "all" else index, 0] = omegas[:, i, None] \
                if index == "all" else omegas[:, i]
    np.testing.assert_array_equal(plain.body_mass, want_mass)
    np.testing.assert_array_equal(plain.geom_friction, want_fric)
    if M in s.fields:
        np.testing.assert_array_equal(models.body_mass, want_mass)
    if F in s.fields:
        np.testing.assert_array_equal(models.geom_friction, want_fric)
    # only friction's sliding coefficient changes; inertia is never touched
    np.testing.assert_array_equal(plain.geom_friction[:, :, 1:], want_fric[:, :, 1:])
    np.testing.assert_array_equal(plain.body_inertia[0], sys.body_inertia)


def test_apply_is_pure_and_checks_shape(systems):
    s = envs.uncertainty_set("walker3")
    sys = systems["walker2d"]
    before = np.asarray(sys.body_mass).copy()
    out = jax.jit(s.apply)(sys, jnp.asarray([2.0, 1.0, 1.5]))
    np.testing.assert_array_equal(sys.body_mass, before)
    np.testing.assert_array_equal(np.asarray(out.body_mass)[[1, 2]], [1.0, 1.5])
    assert float(out.geom_friction[0, 0]) == 2.0
    np.testing.assert_array_equal(out.geom_friction[1:], sys.geom_friction[1:])
    with pytest.raises(ValueError, match="shape"):
        s.apply(sys, jnp.zeros(2))


def test_sets_are_immutable_and_hashable():
    s = envs.uncertainty_set("ant3")
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.name = "x"
    with pytest.raises(ValueError):
        s.low[0] = 5.0
    assert hash(s) == hash(envs.uncertainty_set("ant3")) and s == envs.uncertainty_set("ant3")
    assert s != envs.uncertainty_set("ant2")
    traces = []

    def f(uset, x):
        traces.append(uset.name)
        return x * uset.dim

    g = jax.jit(f, static_argnums=0)
    assert float(g(s, 2.0)) == 6.0 and float(g(envs.uncertainty_set("ant3"), 3.0)) == 9.0
    assert traces == ["ant3"]


def test_unknown_set_name_lists_the_valid_ones():
    with pytest.raises(ValueError) as err:
        envs.uncertainty_set("ant4")
    assert isinstance(err.value, robust.UnknownNameError)
    for name in envs.ENV_NAMES + envs.SET_NAMES:
        assert name in str(err.value)


def test_env_records_are_the_tables():
    """One record per base env; the old per-env tables are derived from the records."""
    from expectjax import mujoco_c
    from expectjax.envs import records, registry

    names = tuple(r.name for r in records.RECORDS)
    assert robust.BASE_ENV_NAMES == envs.ENV_NAMES == names
    assert mujoco_c.GYM_IDS == {r.name: r.gym_id for r in records.RECORDS}
    assert registry.SOLVER_DEFAULTS == {r.name: dict(r.solver) for r in records.RECORDS}
    assert robust.SET_NAMES == tuple(s for r in records.RECORDS for s, _ in r.sets)
    assert all(robust.SETS[s].env == r.name for r in records.RECORDS for s, _ in r.sets)


def test_env_record_check_refuses_incomplete_or_repeated_records():
    from expectjax.envs import records

    hopper = records.record("hopper")
    records._check(records.RECORDS)
    for bad in (dataclasses.replace(hopper, gym_id=""),
                dataclasses.replace(hopper, solver=dict(solver_iterations=8)),
                dataclasses.replace(hopper, name="hopper_b", gym_id="Hopper-b", sets=(("hopper1", hopper.sets[0][1]),)),
                dataclasses.replace(hopper, name="hopper_b", sets=())):
        with pytest.raises(ValueError):
            records._check(records.RECORDS + (bad,))
