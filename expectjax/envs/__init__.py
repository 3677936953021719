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

from expectjax.envs.records import RECORDS, EnvRecord
from expectjax.envs.registry import ENV_NAMES, NAMES, SET_NAMES, SOLVER_DEFAULTS, TOY_ENV, TOY_ENVS, make, make_env
from expectjax.envs.robust import Param, UncertaintySet, UncertaintySetLike, UnknownNameError, uncertainty_set

_LAZY = ("LocomotionEnv", *(r.cls for r in RECORDS))  # the classes: Ant, HalfCheetah, ...

__all__ = [
    "ENV_NAMES",
    "SET_NAMES",
    "NAMES",
    "TOY_ENV",
    "TOY_ENVS",
    "SOLVER_DEFAULTS",
    "RECORDS",
    "EnvRecord",
    "make",
    "make_env",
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
        return getattr(importlib.import_module("expectjax.envs.locomotion"), name)
    if name in ("locomotion", "mjx_compat"):  # records, registry, robust: imported above
        return importlib.import_module(f"expectjax.envs.{name}")
    raise AttributeError(f"module 'expectjax.envs' has no attribute {name!r}")
