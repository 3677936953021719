"""``make(name)``: env names, set names and the per-env solver defaults."""

from __future__ import annotations

from expectjax.envs.locomotion import ENV_CLASSES, LocomotionEnv
from expectjax.envs.robust import BASE_ENV_NAMES, SET_NAMES, uncertainty_set

__all__ = ["ENV_NAMES", "SET_NAMES", "SOLVER_DEFAULTS", "make"]

ENV_NAMES: tuple[str, ...] = BASE_ENV_NAMES

# Constraint-solver settings per env (Newton). The XMLs ask for 100 iterations (PGS 50 for
# HumanoidStandup) and 50 line-search iterations; under vmap MJX pays for the worst slot of
# a batch and for every line-search iteration. Chosen with experiments/env_solver_probe.py
# (table in docs/envs.md): below Ant 8 / HalfCheetah 4 / Hopper 2 / Walker 4 /
# HumanoidStandup 8 iterations the Newton loop is cut before convergence; at or above,
# trajectories were bit-identical to the XML's settings. Defaults: twice that threshold;
# ls_iterations 8, twice the smallest value that was exact for Ant, HalfCheetah, Hopper and
# HumanoidStandup (Walker: within 1e-4 of ls=50 over 50 steps, 7e-4 from Gymnasium).
SOLVER_DEFAULTS: dict[str, dict[str, int]] = {
    "ant": dict(solver_iterations=16, ls_iterations=8),
    "halfcheetah": dict(solver_iterations=8, ls_iterations=8),
    "hopper": dict(solver_iterations=4, ls_iterations=8),
    "walker2d": dict(solver_iterations=8, ls_iterations=8),
    "humanoidstandup": dict(solver_iterations=16, ls_iterations=8),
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
