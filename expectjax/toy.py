"""A tiny pure-JAX env with the API of :mod:`expectjax.envs`, for fast tests and notebooks.

A 1-D point mass that must be pushed to the origin: obs (x, v), action a force in [-1, 1],
reward ``1 - x**2 - 0.1 a**2`` per step, termination when |x| > 1.5, truncation after
``episode_length`` steps. Its one uncertain parameter is the mass (reference 1, set [0.5, 3]).
Compiles in seconds on a CPU, so learning, determinism and DR tests stay cheap; the physics
envs are tested on their own.
"""

from __future__ import annotations

import dataclasses

import expectjax._mjx_import  # noqa: F401  (first: MJX's import-time prints go to stderr)
import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import State
from flax import struct

__all__ = ["PointMass", "ToySet", "ToySys"]


@struct.dataclass
class ToySys:
    mass: jax.Array
    actuator_ctrlrange: jax.Array


@dataclasses.dataclass(frozen=True, eq=False)
class ToySet:
    name: str = "pointmass1"
    names: tuple = ("mass",)
    low: np.ndarray = dataclasses.field(default_factory=lambda: np.array([0.5], np.float32))
    high: np.ndarray = dataclasses.field(default_factory=lambda: np.array([3.0], np.float32))
    reference: np.ndarray = dataclasses.field(default_factory=lambda: np.array([1.0], np.float32))

    def grid(self, points_per_dim: int = 10):
        return jnp.linspace(self.low, self.high, points_per_dim)

    def sample(self, key, n):
        return jax.random.uniform(key, (n, 1), minval=self.low, maxval=self.high)

    def apply(self, sys: ToySys, omega):
        return sys.replace(mass=omega[0])


class PointMass:
    observation_size = 2
    action_size = 1
    dt = 0.1

    def __init__(self, episode_length: int = 50):
        self.episode_length = episode_length
        self.uset = ToySet()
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
        v = v + self.dt * a / sys.mass
        x = x + self.dt * v
        s = jnp.stack([x, v])
        reward = 1.0 - x**2 - 0.1 * a**2
        steps = state.info["steps"] + 1
        terminated = (jnp.abs(x) > 1.5).astype(jnp.float32)
        truncated = (steps >= self.episode_length).astype(jnp.float32) * (1.0 - terminated)
        info = {**state.info, "steps": steps, "truncation": truncated}
        return state.replace(pipeline_state=s, obs=s, reward=reward, done=jnp.maximum(terminated, truncated), info=info)
