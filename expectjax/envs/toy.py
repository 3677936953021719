"""A tiny pure-JAX env with the API of :mod:`expectjax.envs`, for fast tests and notebooks.

Registered like any env: its three records (``pointmass``, ``pointmass2``, ``pointmass3``) are
in :data:`expectjax.envs.records.JAX_RECORDS`, each naming :class:`PointMass` and its
``set_dim``.

A 1-D point mass that must be pushed to the origin: obs (x, v), action a force in [-1, 1],
reward ``1 - x**2 - 0.1 a**2`` per step, termination when |x| > 1.5, truncation after
``episode_length`` steps. Its one uncertain parameter is the mass (reference 1, set [0.5, 3]).
Compiles in seconds on a CPU, so learning, determinism and DR tests stay cheap; the physics
envs are tested on their own.

``pointmass2`` and ``pointmass3`` are the same point mass with a 2-D and a 3-D uncertainty set,
so that code which depends on the set's dimension (omega-conditioned critics, M2TD3's
omega-hats, the product grids of the evaluation) is tested in seconds too: a linear drag
(reference 0, set [0, 0.5]) and an actuator gain (reference 1, set [0.5, 1.5]) join the mass,
``v' = v + dt (gain a - drag v) / mass``. At the reference omega they step exactly as the 1-D
env does.
"""

from __future__ import annotations

import dataclasses

import expectjax._mjx_import  # noqa: F401  (first: MJX's import-time prints go to stderr)
import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from flax import struct

__all__ = ["PointMass", "ToySet", "ToySys", "toy_set"]

_PARAMS = (("mass", 0.5, 3.0, 1.0), ("drag", 0.0, 0.5, 0.0), ("gain", 0.5, 1.5, 1.0))  # name, low, high, reference


@struct.dataclass
class ToySys:
    mass: jax.Array
    actuator_ctrlrange: jax.Array
    drag: jax.Array = 0.0
    gain: jax.Array = 1.0


@dataclasses.dataclass(frozen=True, eq=False)
class ToySet:
    name: str = "pointmass1"
    names: tuple = ("mass",)
    low: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.5], np.float32))
    high: np.ndarray = dataclasses.field(default_factory=lambda: np.array([3.0], np.float32))
    reference: np.ndarray = dataclasses.field(default_factory=lambda: np.array([1.0], np.float32))

    @property
    def dim(self) -> int:
        return len(self.names)

    def grid(self, points_per_dim: int = 10):
        """``(points_per_dim**D, D)``, the last parameter varying fastest (as the benchmark's sets)."""
        if self.dim == 1:
            return jnp.linspace(self.low, self.high, points_per_dim)
        axes = [jnp.linspace(lo, hi, points_per_dim, dtype=jnp.float32) for lo, hi in zip(self.low, self.high)]
        return jnp.stack([g.ravel() for g in jnp.meshgrid(*axes, indexing="ij")], -1)

    def sample(self, key, n):
        return jax.random.uniform(key, (n, self.dim), minval=self.low, maxval=self.high)

    def apply(self, sys: ToySys, omega):
        fields = dict(zip(("mass", "drag", "gain"), (omega[i] for i in range(self.dim))))
        return sys.replace(**fields)


def toy_set(dim: int = 1) -> ToySet:
    """The toy's uncertainty set of ``dim`` (1-3) parameters: mass, then drag, then gain."""
    if dim not in (1, 2, 3):
        raise ValueError(f"the toy set has 1, 2 or 3 parameters, not {dim}")
    if dim == 1:
        return ToySet()
    names, lo, hi, ref = zip(*_PARAMS[:dim])
    f32 = lambda x: np.array(x, np.float32)  # noqa: E731
    return ToySet(name=f"pointmass{dim}", names=names, low=f32(lo), high=f32(hi), reference=f32(ref))


class PointMass:
    observation_size = 2
    action_size = 1
    dt = 0.1

    def __init__(self, episode_length: int = 50, set_dim: int = 1):
        self.episode_length = episode_length
        self.uset = toy_set(set_dim)
        self.sys = ToySys(mass=jnp.float32(1.0), actuator_ctrlrange=jnp.array([[-1.0, 1.0]], jnp.float32))

    def reset(self, key, omega=None) -> State:
        omega = jnp.asarray(self.uset.reference if omega is None else omega, jnp.float32)
        x = jax.random.uniform(key, (2,), minval=-1.0, maxval=1.0) * jnp.array([1.0, 0.1])
        zero = jnp.zeros((), jnp.float32)
        info = {"omega": omega, "truncation": zero, "steps": jnp.zeros((), jnp.int32)}
        return State(pipeline_state=x, obs=x, reward=zero, done=zero, metrics={}, info=info)

    def step(self, state: State, action) -> State:
        sys = self.uset.apply(self.sys, state.info["omega"])
        x, v = state.pipeline_state
        a = jnp.clip(action[0], -1.0, 1.0)
        if self.uset.dim == 1:
            v = v + self.dt * a / sys.mass
        else:
            v = v + self.dt * (sys.gain * a - sys.drag * v) / sys.mass
        x = x + self.dt * v
        s = jnp.stack([x, v])
        reward = 1.0 - x**2 - 0.1 * a**2
        steps = state.info["steps"] + 1
        terminated = (jnp.abs(x) > 1.5).astype(jnp.float32)
        truncated = (steps >= self.episode_length).astype(jnp.float32) * (1.0 - terminated)
        info = {**state.info, "steps": steps, "truncation": truncated}
        return state.replace(pipeline_state=s, obs=s, reward=reward, done=jnp.maximum(terminated, truncated), info=info)
