"""Gymnasium-v4-parity locomotion envs on MJX and the robust benchmark's uncertainty sets.

>>> from expectjax import envs
>>> env = envs.make("hopper3")               # Hopper-v4 + set 3 (friction, torso, thigh)
>>> state = env.reset(key, omega=None)        # None: the set's reference omega
>>> state = env.step(state, action)           # no auto-reset
>>> env.uset.grid(10)                         # (1000, 3) evaluation grid

The names, the sets and the registry import without MJX; the env classes (and MJX with them)
load on first use (``envs.Hopper``, ``envs.make``). See docs/envs.md for the definitions, the
set table with its quirks and the solver choice.
"""

from expectjax.envs.records import JAX_RECORDS, RECORDS, EnvRecord, capabilities
from expectjax.envs.registry import (ENV_NAMES, SET_NAMES, SOLVER_DEFAULTS, TOY_ENV, TOY_ENVS, make, make_env, register,
                                     unregister)
from expectjax.envs.robust import Param, UncertaintySet, UncertaintySetLike, UnknownNameError, uncertainty_set

# the classes (Ant, HalfCheetah, ..., PointMass) and their modules, loaded on first use
_LAZY = {"LocomotionEnv": "expectjax.envs.locomotion", **{r.cls: r.module for r in RECORDS + JAX_RECORDS}}

__all__ = [
    "ENV_NAMES",
    "SET_NAMES",
    "NAMES",
    "TOY_ENV",
    "TOY_ENVS",
    "SOLVER_DEFAULTS",
    "RECORDS",
    "JAX_RECORDS",
    "EnvRecord",
    "capabilities",
    "make",
    "make_env",
    "register",
    "unregister",
    "uncertainty_set",
    "UncertaintySet",
    "UncertaintySetLike",
    "Param",
    "UnknownNameError",
    *_LAZY,
]


def __getattr__(name):  # PEP 562: the MJX modules load on first use
    import importlib

    if name in _LAZY:
        return getattr(importlib.import_module(_LAZY[name]), name)
    if name == "NAMES":  # every env name, registered ones included (registry.register rebinds it)
        return importlib.import_module("expectjax.envs.registry").NAMES
    if name in ("locomotion", "mjx_compat", "toy"):  # records, registry, robust: imported above
        return importlib.import_module(f"expectjax.envs.{name}")
    raise AttributeError(f"module 'expectjax.envs' has no attribute {name!r}")
