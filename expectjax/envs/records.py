"""One record per env: everything the engine knows about it, in one place.

:data:`RECORDS` holds the MuJoCo envs (one record per base env, its robust sets inside it),
:data:`JAX_RECORDS` the envs written in JAX alone (the toy point mass: one record per name).
``expectjax.envs.registry.register`` adds a JAX record at run time (a plug-in env).

A record names the env (``"hopper"``), its Gymnasium counterpart (``"Hopper-v4"``, what
:mod:`expectjax.mujoco_c` steps), its class in :mod:`expectjax.envs.locomotion` (by name, so
that reading the records loads neither MuJoCo nor MJX), its constraint-solver defaults and the
robust benchmark's uncertainty sets that belong to it (M2TD3, Tanabe et al. 2022; the rows
and their quirks are described in :mod:`expectjax.envs.robust`, which builds the sets).

The tables other modules use are derived from :data:`RECORDS`: ``robust.BASE_ENV_NAMES``,
``robust.SETS``, ``registry.SOLVER_DEFAULTS``, ``locomotion.ENV_CLASSES`` and
``mujoco_c.GYM_IDS``. Adding a MuJoCo env is one record here and its class in ``locomotion``;
adding a JAX env is one record (here, or given to ``registry.register``) and its class.

What an env can do is asked of its record, not of a name list: :func:`capabilities` (an
uncertainty set, a Gymnasium counterpart for the MuJoCo C engine); an algorithm family's
registry entry names the capabilities it needs (``expectjax.algos.Entry.needs``).
"""

from __future__ import annotations

import dataclasses
import types
from typing import Any, Mapping, Optional

__all__ = ["EnvRecord", "RECORDS", "JAX_RECORDS", "BY_NAME", "SOLVER_KEYS", "LOCOMOTION", "UNCERTAINTY_SET",
           "GYM_REFERENCE", "CAPABILITIES", "record", "record_of", "capabilities", "all_records"]

LOCOMOTION = "expectjax.envs.locomotion"  # the module of the MuJoCo env classes
# What an env can do (an algorithm's registry entry needs some: expectjax.algos.Entry.needs)
UNCERTAINTY_SET = "uncertainty_set"
GYM_REFERENCE = "gym_reference"
CAPABILITIES = {UNCERTAINTY_SET: "an uncertainty set",  # a non-empty set: dr=true, M2TD3, the robust grid
                GYM_REFERENCE: "a Gymnasium counterpart"}  # a reference env MuJoCo C steps (evaluate engine=mujoco)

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
    """What the engine knows of one env.

    Attributes:
      name: the env name (a MuJoCo record's base env, ``"hopper"``; its empty uncertainty set
        has this name too).
      gym_id: the Gymnasium id of the reference env (``"Hopper-v4"``); None: none (a JAX env).
      cls: the env's class name in ``module`` (``"Hopper"``): a string, so that reading the
        records imports neither the class nor MuJoCo.
      solver: a MuJoCo env's constraint-solver defaults passed to the class
        (``solver_iterations``, ``ls_iterations``); see ``registry.SOLVER_DEFAULTS`` for how they
        were chosen. Empty for a JAX env.
      sets: a MuJoCo env's uncertainty sets, ``(set name, rows)`` per set, rows as :data:`Row`.
      module: the module holding ``cls`` (:data:`LOCOMOTION` for the MuJoCo envs).
      kwargs: a JAX env's constructor arguments for this name (the toy's ``set_dim``).
      capabilities: what a JAX env of this name can do (:data:`CAPABILITIES`); a MuJoCo
        record's follow from its fields (:func:`capabilities`).
    """

    name: str
    gym_id: Optional[str]
    cls: str
    solver: Mapping[str, int] = dataclasses.field(default_factory=dict)
    sets: tuple[tuple[str, tuple[Row, ...]], ...] = ()
    module: str = LOCOMOTION
    kwargs: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    capabilities: frozenset = frozenset()

    def __post_init__(self):
        object.__setattr__(self, "solver", types.MappingProxyType(dict(self.solver)))
        object.__setattr__(self, "sets", tuple((n, tuple(rows)) for n, rows in self.sets))
        object.__setattr__(self, "kwargs", types.MappingProxyType(dict(self.kwargs)))
        object.__setattr__(self, "capabilities", frozenset(self.capabilities))

    @property
    def mujoco(self) -> bool:
        """A MuJoCo env on MJX (a class of :data:`LOCOMOTION`), else an env written in JAX alone."""
        return self.module == LOCOMOTION

    @property
    def names(self) -> tuple[str, ...]:
        """Every env name this record serves: the base name, then its sets' names."""
        return (self.name, *(s for s, _ in self.sets))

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


# The envs written in JAX alone: the toy point mass (expectjax/envs/toy.py) with a 1-, 2- and 3-D
# uncertainty set (mass; drag; actuator gain), one record per name.
JAX_RECORDS: tuple[EnvRecord, ...] = tuple(
    EnvRecord(name, None, "PointMass", module="expectjax.envs.toy", kwargs=dict(set_dim=dim),
              capabilities={UNCERTAINTY_SET})
    for name, dim in (("pointmass", 1), ("pointmass2", 2), ("pointmass3", 3))
)


def _check(records: tuple[EnvRecord, ...]) -> None:
    """Every record complete and every name (env or set) given once; raises ValueError."""
    seen: set[str] = set()
    for r in records:
        required = ("name", "gym_id", "cls") if r.mujoco else ("name", "cls", "module")
        missing = [f for f in required if not getattr(r, f)]
        if missing:
            raise ValueError(f"env record {r.name!r}: empty {', '.join(missing)}")
        if r.mujoco and set(r.solver) != set(SOLVER_KEYS):
            raise ValueError(f"env record {r.name!r}: solver defaults must give exactly {SOLVER_KEYS}, "
                             f"got {sorted(r.solver)}")
        if not r.mujoco and (r.solver or r.sets):
            raise ValueError(f"env record {r.name!r}: solver defaults and set rows are a MuJoCo env's "
                             f"(module {LOCOMOTION}); a JAX env's set is its class's own")
        unknown = set(r.capabilities) - set(CAPABILITIES)
        if unknown:
            raise ValueError(f"env record {r.name!r}: unknown capabilities {sorted(unknown)}; known: {list(CAPABILITIES)}")
        for n in r.names:
            if n in seen:
                raise ValueError(f"env or set name {n!r} given twice in the env records")
            seen.add(n)
        for s, rows in r.sets:
            if not rows or any(len(row) != 6 for row in rows):
                raise ValueError(f"set {s!r} of env record {r.name!r}: rows must be "
                                 f"(name, field, index, low, high, reference)")
    gym_ids = [r.gym_id for r in records if r.gym_id is not None]
    if len(set(gym_ids)) != len(gym_ids):
        raise ValueError("two env records share a Gymnasium id")


_check(RECORDS + JAX_RECORDS)

BY_NAME: dict[str, EnvRecord] = {r.name: r for r in RECORDS + JAX_RECORDS}  # a record's own name -> record
_OF_NAME: dict[str, EnvRecord] = {n: r for r in RECORDS + JAX_RECORDS for n in r.names}  # every env name -> its record


def all_records() -> tuple[EnvRecord, ...]:
    """Every record, the MuJoCo ones first (JAX_RECORDS as it stands, registered ones included)."""
    return RECORDS + JAX_RECORDS


def record(name: str) -> EnvRecord:
    """The record whose own name is ``name`` (KeyError if there is none)."""
    return BY_NAME[name]


def record_of(name: str) -> EnvRecord:
    """The record serving the env name ``name``, a set name included (KeyError if none)."""
    return _OF_NAME[name]


def capabilities(name: str) -> frozenset:
    """What the env called ``name`` can do (:data:`CAPABILITIES`), from its record: a MuJoCo
    env has a Gymnasium counterpart, and an uncertainty set under its set names (the base name's
    set is empty); a JAX env has its record's ``capabilities``. KeyError for an unknown name."""
    r = record_of(name)
    if not r.mujoco:
        return r.capabilities
    return frozenset({GYM_REFERENCE} | ({UNCERTAINTY_SET} if name != r.name else set()) | r.capabilities)


def _add(r: EnvRecord) -> None:
    """Adds a JAX record (``registry.register``); checked with every other record first."""
    global JAX_RECORDS
    if r.mujoco:
        raise ValueError(f"env record {r.name!r}: a MuJoCo env's record goes into RECORDS (its per-env tables "
                         "are derived at import); register() takes JAX envs")
    _check(RECORDS + JAX_RECORDS + (r,))
    JAX_RECORDS = JAX_RECORDS + (r,)
    BY_NAME[r.name] = r
    _OF_NAME.update({n: r for n in r.names})


def _remove(name: str) -> None:
    global JAX_RECORDS
    r = BY_NAME[name]
    if r not in JAX_RECORDS:
        raise ValueError(f"env {name!r} is not a registered JAX env")
    JAX_RECORDS = tuple(x for x in JAX_RECORDS if x is not r)
    del BY_NAME[name]
    for n in r.names:
        _OF_NAME.pop(n, None)
