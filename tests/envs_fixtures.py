"""Shared helpers for the env tests: one compile of reset and step per env per session.

MJX compiles slowly on a CPU (10-40 s per function), so every env under test is built and
jitted once, through :func:`compiled`, whichever test module asks first; the fixtures below
only hand out those cached objects.
"""

from __future__ import annotations

import functools
import warnings

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from brax.envs.base import State
from mujoco import mjx

from expectjax import envs, mujoco_c

GYM_IDS = mujoco_c.GYM_IDS  # engine base env -> Gymnasium id

# The env compiled per base env: its 3-parameter set, which covers every parameter of sets
# 1 and 2 too (HumanoidStandup 2 and 3 write the same bodies; only the ranges differ).
UNDER_TEST = {"ant": "ant3", "halfcheetah": "halfcheetah3", "hopper": "hopper3",
              "walker2d": "walker3", "humanoidstandup": "humanoidstandup3"}

# What each coordinate of the set-3 omega writes, spelled out by hand for Gymnasium's model
# (literal indices from Gymnasium's XMLs; deliberately not read from expectjax's table).
GYM_WRITES = {
    "ant3": [("body_mass", 1), ("body_mass", 2), ("body_mass", 4)],
    "halfcheetah3": [("geom_friction", slice(None)), ("body_mass", 1), ("body_mass", 2)],
    "hopper3": [("geom_friction", 0), ("body_mass", 1), ("body_mass", 2)],
    "walker3": [("geom_friction", 0), ("body_mass", 1), ("body_mass", 2)],
    "humanoidstandup3": [("body_mass", 1), ("body_mass", 6), ("body_mass", 7)],
}


# XLA's default LLVM optimisation level, over the test session's -O0 (conftest.py): these programs
# run hundreds of MJX steps, ~20x slower at -O0 (hopper: 210 vs ~10 ms a step), and compile
# about as slowly either way (their compile time is XLA's HLO passes, not LLVM).
OPTIMISED = {"xla_backend_optimization_level": 3}


class CompiledEnv:
    """An env with jitted ``reset`` / ``step`` and a count of how often each was traced."""

    def __init__(self, name: str, integrator: int | None = None):
        self.name = name
        self.env = envs.make(name)
        self.integrator = integrator
        if integrator is not None:  # a test-only variant of the physics
            sys = self.env.sys
            self.env.sys = sys.replace(
                opt=sys.opt.replace(integrator=mjx.IntegratorType(integrator)))
        self.traces = {"reset": 0, "step": 0}

        def reset(key, omega):
            self.traces["reset"] += 1
            return self.env.reset(key, omega)

        def step(state, action):
            self.traces["step"] += 1
            return self.env.step(state, action)

        self.reset = jax.jit(reset, compiler_options=OPTIMISED)
        self.step = jax.jit(step, compiler_options=OPTIMISED)

    def omega(self, values=None) -> jax.Array:
        values = self.env.uset.reference if values is None else values
        return jnp.asarray(values, jnp.float32)

    def state_from_mujoco(self, mj_data, omega) -> State:
        """An env state whose physics is a copy of MuJoCo C data (e.g. Gymnasium's)."""
        zero = jnp.zeros((), jnp.float32)
        state = State(
            pipeline_state=mjx.put_data(self.env.sys.mj_model, mj_data),
            obs=jnp.zeros(self.env.observation_size, jnp.float32), reward=zero, done=zero,
            metrics={k: zero for k in self.env.metric_names},
            info={"steps": jnp.zeros((), jnp.int32), "truncation": zero,
                  "omega": self.omega(omega)})
        # uncommitted, like jit outputs (mjx.put_data commits its arrays to a device): one
        # signature for `step`, so it compiles once for reset- and copy-started states
        return jax.device_put(jax.tree.map(np.asarray, state))


@functools.lru_cache(maxsize=None)
def compiled(name: str, integrator: int | None = None) -> CompiledEnv:
    return CompiledEnv(name, integrator)


def make_gym(base: str, omega=None, set_name: str | None = None,
             integrator: int | None = None, contact_forces: bool | None = None):
    """Gymnasium's ``*-v4`` env (unwrapped), optionally with a set's omega set by hand.

    HumanoidStandup's XML solver PGS is replaced by Newton (MJX has no PGS), iterations as
    in the XML; every other option is Gymnasium's own. ``contact_forces`` (Ant only; None:
    as expectjax's default for ``set_name``) is Ant-v4's ``use_contact_forces``.
    """
    import gymnasium

    kwargs = {}
    if base == "ant":
        if contact_forces is None:
            contact_forces = envs.registry.contact_forces_default(set_name or base)
        kwargs["use_contact_forces"] = bool(contact_forces)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        g = gymnasium.make(GYM_IDS[base], **kwargs).unwrapped
    g.model.opt.solver = mujoco.mjtSolver.mjSOL_NEWTON
    if integrator is not None:
        g.model.opt.integrator = integrator
    if omega is not None:
        for (field, index), value in zip(GYM_WRITES[set_name], np.asarray(omega, np.float64)):
            if field == "body_mass":
                g.model.body_mass[index] = value
            else:
                g.model.geom_friction[index, 0] = value
    return g


@pytest.fixture(scope="session")
def compiled_env():
    """``compiled_env(name) -> CompiledEnv``; built and jitted once per session."""
    return compiled
