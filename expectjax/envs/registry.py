"""``make(name)``: env names, set names and the per-env solver defaults."""

from __future__ import annotations

from expectjax.envs.locomotion import ENV_CLASSES, LocomotionEnv
from expectjax.envs.robust import BASE_ENV_NAMES, SET_NAMES, uncertainty_set

__all__ = ["ENV_NAMES", "SET_NAMES", "SOLVER_DEFAULTS", "make"]

ENV_NAMES: tuple[str, ...] = BASE_ENV_NAMES

# Constraint-solver settings per env (Newton). The XMLs ask for 100 iterations (50 and PGS
# for HumanoidStandup) and 50 line-search iterations; MJX pays for the worst slot of a
# vmapped batch, so fewer is much faster. These values were chosen from the parity probe
# (experiments/env_solver_probe.py, table in docs/envs.md): the fewest iterations whose
# deviation from Gymnasium at the XML settings stays small over 20 random-action steps.
SOLVER_DEFAULTS: dict[str, dict[str, int]] = {
    "ant": dict(solver_iterations=100, ls_iterations=50),
    "halfcheetah": dict(solver_iterations=100, ls_iterations=50),
    "hopper": dict(solver_iterations=100, ls_iterations=50),
    "walker2d": dict(solver_iterations=100, ls_iterations=50),
    "humanoidstandup": dict(solver_iterations=50, ls_iterations=50),
}

_OVERRIDES = ("solver_iterations", "ls_iterations", "solver", "episode_length")


def make(name: str, **overrides) -> LocomotionEnv:
    """The env ``name``: a base env (empty set, D = 0) or one of the 15 set names.

    Overrides: ``solver_iterations``, ``ls_iterations`` (written into the MuJoCo model's
    options before conversion; ``None`` keeps the XML's), ``solver`` (``"newton"`` or
    ``"cg"``) and ``episode_length`` (default 1000).
    """
    uset = uncertainty_set(name)  # raises UnknownNameError listing the valid names
    unknown = set(overrides) - set(_OVERRIDES)
    if unknown:
        raise TypeError(f"unknown overrides {sorted(unknown)}; valid: {list(_OVERRIDES)}")
    kwargs = {**SOLVER_DEFAULTS[uset.env], **overrides}
    return ENV_CLASSES[uset.env](uset, **kwargs)


def _check_registry():
    assert set(ENV_CLASSES) == set(ENV_NAMES) == set(SOLVER_DEFAULTS)


_check_registry()
