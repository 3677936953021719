"""The env registry: every env name, what builds it, and the per-env solver defaults (from the
env records, :mod:`expectjax.envs.records`).

``make(name)`` builds any registered env: the five base envs (empty set, D = 0), the 15 set
names, and the JAX envs of ``records.JAX_RECORDS``: the toy ``pointmass``
(:class:`expectjax.envs.toy.PointMass`; ``pointmass2`` / ``pointmass3``: the same with a 2-D /
3-D set) and any env given to :func:`register`. :func:`make_env` builds a config's env. The
names are known without importing MJX (the physics modules are imported when an env is built),
so parsing and validating a config stays cheap. What an env can do is its record's:
:func:`capabilities`, :func:`names_with`.
"""

from __future__ import annotations

import importlib
from typing import Any, Callable

from expectjax.envs import records
from expectjax.envs.records import CAPABILITIES, GYM_REFERENCE, RECORDS, UNCERTAINTY_SET, EnvRecord, capabilities  # noqa: F401
from expectjax.envs.robust import BASE_ENV_NAMES, SET_NAMES, UnknownNameError, uncertainty_set

__all__ = ["ENV_NAMES", "SET_NAMES", "TOY_ENV", "TOY_ENVS", "NAMES", "REGISTRY", "SOLVER_DEFAULTS", "make", "make_env",
           "register", "unregister", "capabilities", "names_with", "set_names_of", "UNCERTAINTY_SET", "GYM_REFERENCE",
           "CAPABILITIES"]

ENV_NAMES: tuple[str, ...] = BASE_ENV_NAMES
TOY_ENV = "pointmass"  # a seconds-to-compile env for tests and demos (expectjax.envs.toy)
TOY_ENVS = tuple(r.name for r in records.JAX_RECORDS if r.module == "expectjax.envs.toy")  # its 1-, 2- and 3-D sets

# Constraint-solver settings per env (Newton). The XMLs ask for 100 iterations (PGS 50 for
# HumanoidStandup) and 50 line-search iterations; under vmap MJX pays for the worst slot of
# a batch and for every line-search iteration. First chosen with experiments/probes/env_solver_probe.py
# at the XMLs' own parameters (below Ant 8 / HalfCheetah 4 / Hopper 2 / Walker 4 /
# HumanoidStandup 8 iterations the Newton loop is cut before convergence); then checked at the
# corners and edges of every set's box with experiments/probes/solver_corners_c.py (MuJoCo C) and
# experiments/probes/solver_corners_mjx.py (MJX, every solve of a physics step, RK4 stages included),
# where the largest count seen (the larger of the two engines') was Ant 8, HalfCheetah 8,
# Hopper 5, Walker 7, HumanoidStandup 9 (docs/envs.md). Caps: the larger of the previous cap
# and max(1.5 x that count, count + 2), rounded up to even.
# ls_iterations 8, twice the smallest value that was exact for Ant, HalfCheetah, Hopper and
# HumanoidStandup (Walker: within 1e-4 of ls=50 over 50 steps, 7e-4 from Gymnasium).
# The values are in the env records (expectjax/envs/records.py).
SOLVER_DEFAULTS: dict[str, dict[str, int]] = {r.name: dict(r.solver) for r in RECORDS}

_OVERRIDES = ("solver_iterations", "ls_iterations", "solver", "episode_length", "use_contact_forces")


def contact_forces_default(name: str) -> bool:
    """Ant's ``use_contact_forces`` when not given: on for the robust sets ant1..3 (M2TD3 ran
    gym's Ant-v2, whose observation and reward have them), off for ``ant`` (v4's default)."""
    return uncertainty_set(name).env == "ant" and name != "ant"


def _check_overrides(overrides: dict) -> None:
    unknown = set(overrides) - set(_OVERRIDES)
    if unknown:
        raise TypeError(f"unknown overrides {sorted(unknown)}; valid: {list(_OVERRIDES)}")


def _make_locomotion(name: str, **overrides):
    """A MuJoCo env (Gymnasium v4 parity) with the uncertainty set ``name``."""
    from expectjax.envs.locomotion import ENV_CLASSES  # one class per env record, checked at its import

    uset = uncertainty_set(name)
    _check_overrides(overrides)
    if "use_contact_forces" in overrides and uset.env != "ant":
        raise TypeError(f"use_contact_forces applies to Ant only (ant, ant1..3), not {name!r}")
    kwargs = {**SOLVER_DEFAULTS[uset.env], **overrides}
    if uset.env == "ant":
        kwargs.setdefault("use_contact_forces", contact_forces_default(name))
    return ENV_CLASSES[uset.env](uset, **kwargs)


def _make_jax(name: str, **overrides):
    """A JAX env from its record: its class with the record's ``kwargs``. It has no constraint
    solver, so only ``episode_length`` of the overrides applies to it."""
    r = records.record_of(name)
    _check_overrides(overrides)
    cls = getattr(importlib.import_module(r.module), r.cls)
    return cls(**{k: v for k, v in overrides.items() if k == "episode_length"}, **r.kwargs)


REGISTRY: dict[str, Callable[..., Any]] = {
    **{n: _make_locomotion for n in ENV_NAMES + SET_NAMES},
    **{r.name: _make_jax for r in records.JAX_RECORDS},
}
NAMES: tuple[str, ...] = tuple(REGISTRY)  # every name make() accepts (register() rebinds it)


def names_with(capability: str) -> tuple[str, ...]:
    """The env names whose record gives ``capability`` (``records.CAPABILITIES``), in NAMES order."""
    return tuple(n for n in NAMES if capability in capabilities(n))


def set_names_of(name: str) -> tuple[str, ...]:
    """The set names of the MuJoCo env record serving ``name`` (``()`` for a JAX env)."""
    return tuple(s for s, _ in records.record_of(name).sets)


def register(record: EnvRecord) -> EnvRecord:
    """Adds a JAX env (a plug-in): its record, checked against every other, and its name in
    :data:`NAMES` (``make`` builds it: ``record.cls`` of ``record.module`` with ``record.kwargs``).
    Returns the record."""
    global NAMES
    records._add(record)
    REGISTRY[record.name] = _make_jax
    NAMES = tuple(REGISTRY)
    return record


def unregister(name: str) -> None:
    """Removes the JAX env ``name`` added by :func:`register`."""
    global NAMES
    records._remove(name)
    del REGISTRY[name]
    NAMES = tuple(REGISTRY)


def make(name: str, **overrides):
    """The env ``name``: a base env (empty set, D = 0), one of the 15 set names, or the toy.

    Overrides: ``solver_iterations``, ``ls_iterations`` (written into the MuJoCo model's
    options before conversion; ``None`` keeps the XML's), ``solver`` (``"newton"`` or
    ``"cg"``), ``episode_length`` (default 1000; the toy's 50) and, for Ant only,
    ``use_contact_forces`` (default :func:`contact_forces_default`: on for ant1..3, off for ``ant``).
    """
    if name not in REGISTRY:
        uncertainty_set(name)  # raises UnknownNameError listing the valid names
        raise UnknownNameError(f"unknown env {name!r}; valid names: {', '.join(NAMES)}")
    return REGISTRY[name](name, **overrides)


def make_env(c):
    """The env of a config (:class:`expectjax.config.Config`: its ``env`` and solver keys)."""
    overrides = {}
    if c.solver_iterations is not None:
        overrides["solver_iterations"] = c.solver_iterations
    if c.ls_iterations is not None:
        overrides["ls_iterations"] = c.ls_iterations
    return make(c.env, **overrides)
