"""Gymnasium-v4-parity locomotion envs on MJX and the robust benchmark's uncertainty sets.

>>> from expectjax import envs
>>> env = envs.make("hopper3")               # Hopper-v4 + set 3 (friction, torso, thigh)
>>> state = env.reset(key, omega=None)        # None: the set's reference omega
>>> state = env.step(state, action)           # no auto-reset
>>> env.uset.grid(10)                         # (1000, 3) evaluation grid

See docs/envs.md for the definitions, the set table with its quirks and the solver choice.
"""

from expectjax.envs.locomotion import (Ant, HalfCheetah, Hopper, HumanoidStandup,
                                       LocomotionEnv, Walker2d)
from expectjax.envs.registry import ENV_NAMES, SET_NAMES, SOLVER_DEFAULTS, make
from expectjax.envs.robust import Param, UncertaintySet, UnknownNameError, uncertainty_set

__all__ = [
    "ENV_NAMES",
    "SET_NAMES",
    "SOLVER_DEFAULTS",
    "make",
    "uncertainty_set",
    "UncertaintySet",
    "Param",
    "UnknownNameError",
    "LocomotionEnv",
    "Ant",
    "HalfCheetah",
    "Hopper",
    "Walker2d",
    "HumanoidStandup",
]
