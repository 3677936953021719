"""One record per MuJoCo env: everything the engine knows about it, in one place.

A record names the env (``"hopper"``), its Gymnasium counterpart (``"Hopper-v4"``, what
:mod:`expectjax.mujoco_c` steps), its class in :mod:`expectjax.envs.locomotion` (by name, so
that reading the records loads neither MuJoCo nor MJX), its constraint-solver defaults and the
robust benchmark's uncertainty sets that belong to it (M2TD3, Tanabe et al. 2022; the rows
and their quirks are described in :mod:`expectjax.envs.robust`, which builds the sets).

The tables other modules use are derived from :data:`RECORDS`: ``robust.BASE_ENV_NAMES``,
``robust.SETS``, ``registry.SOLVER_DEFAULTS``, ``locomotion.ENV_CLASSES`` and
``mujoco_c.GYM_IDS``. Adding an env is one record here and its class in ``locomotion``.
"""

from __future__ import annotations

import dataclasses
import types
from typing import Mapping

__all__ = ["EnvRecord", "RECORDS", "BY_NAME", "SOLVER_KEYS", "record"]

SOLVER_KEYS = ("solver_iterations", "ls_iterations")  # what every record's solver defaults give

# One coordinate of a set: (param name, model field, body/geom index or "all", low, high, reference).
Row = tuple[str, str, "int | str", float, float, float]


def _mass(name: str, body: int, low: float, high: float, reference: float) -> Row:
    return (name, "body_mass", body, low, high, reference)


def _friction(name: str, geom: "int | str", low: float, high: float, reference: float) -> Row:
    return (name, "geom_friction", geom, low, high, reference)


_FLOOR = 0  # geom 0 is the floor in every Gymnasium locomotion XML used here
_ALL = "all"  # every geom


@dataclasses.dataclass(frozen=True)
class EnvRecord:
    """What the engine knows of one MuJoCo env.

    Attributes:
      name: the base env name (``"hopper"``; its empty uncertainty set has this name too).
      gym_id: the Gymnasium id of the reference env (``"Hopper-v4"``).
      cls: the env's class name in :mod:`expectjax.envs.locomotion` (``"Hopper"``).
      solver: the constraint-solver defaults passed to the class (``solver_iterations``,
        ``ls_iterations``); see ``registry.SOLVER_DEFAULTS`` for how they were chosen.
      sets: ``(set name, rows)`` per uncertainty set of this env, rows as :data:`Row`.
    """

    name: str
    gym_id: str
    cls: str
    solver: Mapping[str, int]
    sets: tuple[tuple[str, tuple[Row, ...]], ...] = ()

    def __post_init__(self):
        object.__setattr__(self, "solver", types.MappingProxyType(dict(self.solver)))
        object.__setattr__(self, "sets", tuple((n, tuple(rows)) for n, rows in self.sets))

# Solver caps: see the comment at registry.SOLVER_DEFAULTS (chosen with experiments/probes/).
RECORDS: tuple[EnvRecord, ...] = (
    EnvRecord("ant", "Ant-v4", "Ant", dict(solver_iterations=16, ls_iterations=8), sets=(
        ("ant1", (_mass("torso_mass", 1, 0.1, 3.0, 0.33),)),
        ("ant2", (_mass("torso_mass", 1, 0.1, 3.0, 0.33),
                  _mass("front_left_leg_mass", 2, 0.01, 3.0, 0.04))),
        # body 4: the unnamed lower segment of the front-LEFT leg (M2TD3: "front right leg").
        ("ant3", (_mass("torso_mass", 1, 0.1, 3.0, 0.33),
                  _mass("front_left_leg_mass", 2, 0.01, 3.0, 0.04),
                  _mass("body4_mass", 4, 0.01, 3.0, 0.06))),
    )),
    EnvRecord("halfcheetah", "HalfCheetah-v4", "HalfCheetah", dict(solver_iterations=12, ls_iterations=8), sets=(
        ("halfcheetah1", (_friction("world_friction", _ALL, 0.1, 4.0, 0.4),)),
        ("halfcheetah2", (_friction("world_friction", _ALL, 0.1, 4.0, 0.4),
                          _mass("torso_mass", 1, 0.1, 7.0, 6.36))),
        ("halfcheetah3", (_friction("world_friction", _ALL, 0.1, 4.0, 0.4),
                          _mass("torso_mass", 1, 0.1, 7.0, 6.36),
                          _mass("bthigh_mass", 2, 0.1, 3.0, 1.53))),
    )),
    EnvRecord("hopper", "Hopper-v4", "Hopper", dict(solver_iterations=8, ls_iterations=8), sets=(
        ("hopper1", (_friction("world_friction", _FLOOR, 0.1, 3.0, 1.0),)),
        ("hopper2", (_friction("world_friction", _FLOOR, 0.1, 3.0, 1.0),
                     _mass("torso_mass", 1, 0.1, 3.0, 3.53))),
        ("hopper3", (_friction("world_friction", _FLOOR, 0.1, 3.0, 1.0),
                     _mass("torso_mass", 1, 0.1, 3.0, 3.53),
                     _mass("thigh_mass", 2, 0.1, 4.0, 3.93))),
    )),
    EnvRecord("walker2d", "Walker2d-v4", "Walker2d", dict(solver_iterations=12, ls_iterations=8), sets=(
        ("walker1", (_friction("world_friction", _FLOOR, 0.1, 4.0, 0.7),)),
        ("walker2", (_friction("world_friction", _FLOOR, 0.1, 4.0, 0.7),
                     _mass("torso_mass", 1, 0.1, 5.0, 3.53))),
        ("walker3", (_friction("world_friction", _FLOOR, 0.1, 4.0, 0.7),
                     _mass("torso_mass", 1, 0.1, 5.0, 3.53),
                     _mass("thigh_mass", 2, 0.1, 6.0, 3.93))),
    )),
    EnvRecord("humanoidstandup", "HumanoidStandup-v4", "HumanoidStandup",
              dict(solver_iterations=16, ls_iterations=8), sets=(
        ("humanoidstandup1", (_mass("torso_mass", 1, 0.1, 16.0, 8.32),)),
        ("humanoidstandup2", (_mass("torso_mass", 1, 0.1, 16.0, 8.32),
                              _mass("right_foot_mass", 6, 0.1, 8.0, 1.77))),
        # right-foot range [0.1, 5.0] here, [0.1, 8.0] in set 2: as in the paper and M2TD3.
        ("humanoidstandup3", (_mass("torso_mass", 1, 0.1, 16.0, 8.32),
                              _mass("right_foot_mass", 6, 0.1, 5.0, 1.77),
                              _mass("left_thigh_mass", 7, 0.1, 8.0, 4.53))),
    )),
)


def _check(records: tuple[EnvRecord, ...]) -> None:
    """Every record complete and every name (env or set) given once; raises ValueError."""
    seen: set[str] = set()
    for r in records:
        missing = [f for f in ("name", "gym_id", "cls") if not getattr(r, f)]
        if missing:
            raise ValueError(f"env record {r.name!r}: empty {', '.join(missing)}")
        if set(r.solver) != set(SOLVER_KEYS):
            raise ValueError(f"env record {r.name!r}: solver defaults must give exactly {SOLVER_KEYS}, "
                             f"got {sorted(r.solver)}")
        for n in (r.name, *(s for s, _ in r.sets)):
            if n in seen:
                raise ValueError(f"env or set name {n!r} given twice in the env records")
            seen.add(n)
        for s, rows in r.sets:
            if not rows or any(len(row) != 6 for row in rows):
                raise ValueError(f"set {s!r} of env record {r.name!r}: rows must be "
                                 f"(name, field, index, low, high, reference)")
    if len({r.gym_id for r in records}) != len(records):
        raise ValueError("two env records share a Gymnasium id")


_check(RECORDS)

BY_NAME: dict[str, EnvRecord] = {r.name: r for r in RECORDS}


def record(name: str) -> EnvRecord:
    """The record of the base env ``name`` (KeyError if there is none)."""
    return BY_NAME[name]
