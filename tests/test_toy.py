"""The toy env's uncertainty sets: pointmass (1-D), pointmass2 and pointmass3 (2-D, 3-D)."""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from expectjax import envs


@pytest.mark.parametrize("name,dim", [("pointmass", 1), ("pointmass2", 2), ("pointmass3", 3)])
def test_sets_have_their_dimension_and_the_benchmarks_grid_order(name, dim):
    u = envs.make(name).uset
    assert u.dim == dim == len(u.low) == len(u.high) == len(u.reference)
    assert np.all(u.low <= u.reference) and np.all(u.reference <= u.high)
    g = np.asarray(u.grid(3))
    axes = [np.linspace(lo, hi, 3, dtype=np.float32) for lo, hi in zip(u.low, u.high)]
    np.testing.assert_allclose(g, np.array(list(itertools.product(*axes))), rtol=1e-6)  # last parameter fastest
    x = np.asarray(u.sample(jax.random.key(0), 500))
    assert x.shape == (500, dim) and np.all(x >= u.low) and np.all(x <= u.high)
    assert np.all(x.max(0) - x.min(0) > 0.8 * (u.high - u.low))  # spread over the box


def _rollout(env, omega, steps=20):
    s = env.reset(jax.random.key(3), None if omega is None else jnp.asarray(omega, jnp.float32))
    obs = []
    for t in range(steps):
        s = env.step(s, jnp.array([np.sin(t)], jnp.float32))
        obs.append(np.asarray(s.obs))
    return np.array(obs)


def test_the_reference_steps_as_the_1d_env_and_each_parameter_acts():
    one, three = envs.make("pointmass"), envs.make("pointmass3")
    ref = _rollout(three, None)
    np.testing.assert_allclose(ref, _rollout(one, None), rtol=1e-6, atol=1e-7)
    # drag slows the mass down, a weaker actuator moves it less, a heavier mass moves less
    for omega in ([1.0, 0.5, 1.0], [1.0, 0.0, 0.5], [3.0, 0.0, 1.0]):
        other = _rollout(three, omega)
        assert np.abs(other[:, 1]).sum() < np.abs(ref[:, 1]).sum(), omega
    # drag alone: v' = v + dt (a - drag v) / m, by hand for one step
    s = three.reset(jax.random.key(4), jnp.array([2.0, 0.4, 0.8]))
    x, v = np.asarray(s.obs, np.float64)
    n = np.asarray(three.step(s, jnp.array([0.5])).obs)
    v1 = v + 0.1 * (0.8 * 0.5 - 0.4 * v) / 2.0
    np.testing.assert_allclose(n, [x + 0.1 * v1, v1], rtol=1e-5)
