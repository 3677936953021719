"""Uncertainty sets of the M2TD3 robust MuJoCo benchmark (Tanabe et al., NeurIPS 2022).

An uncertainty set Omega is a box ``[low, high]`` in R^D. A point ``omega`` of the box is a
small float32 vector carried in each env slot's state; :meth:`UncertaintySet.apply` writes
it into the physics model with ``.at[].set``, so that under ``jax.vmap`` only the written
leaves (``body_mass`` / ``geom_friction``) are batched, never the whole model.

The table (its rows in :data:`expectjax.envs.records.RECORDS`, one record per env) follows the
paper's appendix table (which agrees with the configs of M2TD3's public repository, Tanabe et
al. 2022), quirks included on purpose:

* values are absolute (not scales); a mass writes ``body_mass`` only, the inertia is left
  as it is (as M2TD3 does);
* Ant 3's third parameter is body 4, the unnamed lower segment of the front-LEFT leg, which
  M2TD3 calls "front right leg" (its reference 0.06 is that body's mass in MuJoCo 1.50);
* "world friction" is the first (sliding) friction coefficient: every geom for HalfCheetah
  (they all inherit the XML default), the floor geom only for Hopper and Walker (their body
  geoms set their own; MuJoCo takes the element-wise max over a contact pair, so Hopper's
  foot friction 2.0 dominates below 2.0);
* the reference values come from MuJoCo 1.50 and differ slightly from the masses today's
  MuJoCo computes from the XML (Hopper torso 3.53 vs 3.665): "nominal" means the set's
  reference, applied to the model;
* the right-foot range is [0.1, 8.0] in HumanoidStandup 2 but [0.1, 5.0] in
  HumanoidStandup 3;
* Hopper 2/3's torso reference 3.53 lies OUTSIDE its range [0.1, 3.0]: nominal training
  runs at a point the robust evaluation grid never visits (kept as the table has it).
"""

from __future__ import annotations

import dataclasses
import itertools
from typing import Any, Protocol, runtime_checkable

import jax
import jax.numpy as jnp
import numpy as np

from expectjax.envs.records import RECORDS

__all__ = [
    "Param",
    "UncertaintySet",
    "UncertaintySetLike",
    "UnknownNameError",
    "SETS",
    "SET_NAMES",
    "uncertainty_set",
]

BODY_MASS = "body_mass"
GEOM_FRICTION = "geom_friction"
ALL_GEOMS = "all"


@runtime_checkable
class UncertaintySetLike(Protocol):
    """What training and evaluation use of an env's uncertainty set (``env.uset``).

    Met by :class:`UncertaintySet` (the benchmark's sets) and by the toy env's
    :class:`expectjax.envs.toy.ToySet`. ``D`` is the number of parameters (0: no set).
    """

    name: str  # the set's name ("hopper3"; a base env's empty set: the env name)
    names: tuple[str, ...]  # one name per coordinate, D of them
    low: np.ndarray  # (D,) float32 lower corner of the box
    high: np.ndarray  # (D,) float32 upper corner
    reference: np.ndarray  # (D,) float32 nominal omega

    def grid(self, points_per_dim: int = 10) -> jax.Array:
        """The evaluation grid, float32 ``(points_per_dim**D, D)``."""

    def sample(self, key: jax.Array, n: int) -> jax.Array:
        """``n`` points drawn uniformly from the box, float32 ``(n, D)``."""

    def apply(self, sys: Any, omega: jax.Array) -> Any:
        """``sys`` with omega's values written in (pure)."""


class UnknownNameError(ValueError):
    """An env or uncertainty-set name that is not registered."""


@dataclasses.dataclass(frozen=True)
class Param:
    """What one coordinate of omega writes into the model.

    Attributes:
      name: the parameter's name, e.g. ``"torso_mass"``.
      field: ``"body_mass"`` (writes ``body_mass[index]``) or ``"geom_friction"`` (writes the
        sliding coefficient ``geom_friction[index, 0]``).
      index: the body or geom index (Gymnasium XML numbering), or ``"all"`` for every geom.
    """

    name: str
    field: str
    index: int | str

    def __post_init__(self):
        if self.field not in (BODY_MASS, GEOM_FRICTION):
            raise ValueError(f"unknown field {self.field!r}")
        if self.index == ALL_GEOMS and self.field != GEOM_FRICTION:
            raise ValueError("index 'all' is only for geom_friction")


def _frozen_f32(values) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float32).reshape(-1)
    arr.setflags(write=False)
    return arr


@dataclasses.dataclass(frozen=True, eq=False)
class UncertaintySet:
    """A box of physics parameters and how each coordinate is written into the model.

    Hashable and immutable, so it can be a static argument of ``jax.jit``.

    Attributes:
      name: the set's name (``"hopper3"``) or, for the empty set of a base env, the env name.
      env: the base env name (``"hopper"``).
      params: one :class:`Param` per coordinate.
      low, high, reference: read-only float32 arrays of shape ``(D,)``.
    """

    name: str
    env: str
    params: tuple[Param, ...]
    low: np.ndarray
    high: np.ndarray
    reference: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "params", tuple(self.params))
        for attr in ("low", "high", "reference"):
            object.__setattr__(self, attr, _frozen_f32(getattr(self, attr)))
        d = len(self.params)
        if not (self.low.shape == self.high.shape == self.reference.shape == (d,)):
            raise ValueError(f"{self.name}: low/high/reference must have length {d}")
        if np.any(self.low > self.high):
            raise ValueError(f"{self.name}: low > high")
        # No check that low <= reference <= high: Hopper 2/3's torso reference 3.53 lies
        # above its range [0.1, 3.0] in the paper's table and M2TD3's configs.

    def _key(self):
        return (self.name, self.env, self.params, tuple(self.low.tolist()),
                tuple(self.high.tolist()), tuple(self.reference.tolist()))

    def __hash__(self):
        return hash(self._key())

    def __eq__(self, other):
        if not isinstance(other, UncertaintySet):
            return NotImplemented
        return self._key() == other._key()

    @property
    def dim(self) -> int:
        """D, the number of parameters (0 for a base env's empty set)."""
        return len(self.params)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.params)

    def grid(self, points_per_dim: int = 10) -> jax.Array:
        """The evaluation grid: ``linspace(low, high, points_per_dim)`` per dimension.

        Returns the Cartesian product as a float32 array of shape ``(points_per_dim**D, D)``
        in row-major order: the LAST parameter varies fastest (row ``k`` of a 3-D grid is
        ``(x0[k // P**2], x1[(k // P) % P], x2[k % P])``). The empty set gives one row of
        width 0.
        """
        if points_per_dim < 1:
            raise ValueError("points_per_dim must be >= 1")
        axes = [np.linspace(lo, hi, points_per_dim, dtype=np.float32)
                for lo, hi in zip(self.low, self.high)]
        rows = list(itertools.product(*axes))
        return jnp.asarray(np.array(rows, dtype=np.float32).reshape(len(rows), self.dim))

    def sample(self, key: jax.Array, n: int) -> jax.Array:
        """``n`` points drawn uniformly from the box: float32 ``(n, D)``."""
        return jax.random.uniform(key, (n, self.dim), jnp.float32,
                                  minval=self.low, maxval=self.high)

    def apply(self, sys: Any, omega: jax.Array) -> Any:
        """Returns ``sys`` with omega's values written in (absolute values, pure).

        Only ``body_mass`` and/or ``geom_friction`` are replaced, so
        ``jax.vmap(apply, in_axes=(None, 0))`` batches only those leaves. For ``D = 0`` this
        is the identity. ``sys`` is a ``brax.base.System`` (an ``mjx.Model``).
        """
        omega = jnp.asarray(omega)
        if omega.shape[-1:] != (self.dim,):
            raise ValueError(f"{self.name}: omega must have shape ({self.dim},), "
                             f"got {omega.shape}")
        if self.dim == 0:
            return sys
        updates = {}
        for i, p in enumerate(self.params):
            value = omega[i]
            if p.field == BODY_MASS:
                mass = updates.get(BODY_MASS, sys.body_mass)
                updates[BODY_MASS] = mass.at[p.index].set(value.astype(mass.dtype))
            else:
                fr = updates.get(GEOM_FRICTION, sys.geom_friction)
                rows = slice(None) if p.index == ALL_GEOMS else p.index
                updates[GEOM_FRICTION] = fr.at[rows, 0].set(value.astype(fr.dtype))
        return sys.replace(**updates)

    def apply_mujoco(self, model: Any, omega) -> Any:
        """Writes omega's values into a MuJoCo C ``mujoco.MjModel`` in place (what M2TD3 and
        Gymnasium users do: ``model.body_mass[i] = x``, ``model.geom_friction[i, 0] = x``), the
        same fields and indices :meth:`apply` writes into an ``mjx.Model``; derived constants
        (``body_subtreemass``, ...) stay at their compiled values, as in MJX. Returns ``model``.
        """
        omega = np.asarray(omega, np.float64).reshape(-1)
        if omega.shape != (self.dim,):
            raise ValueError(f"{self.name}: omega must have shape ({self.dim},), got {omega.shape}")
        for value, p in zip(omega, self.params):
            if p.field == BODY_MASS:
                model.body_mass[p.index] = value
            else:
                model.geom_friction[slice(None) if p.index == ALL_GEOMS else p.index, 0] = value
        return model

    @property
    def fields(self) -> tuple[str, ...]:
        """The model fields ``apply`` writes, e.g. ``("geom_friction", "body_mass")``."""
        return tuple(dict.fromkeys(p.field for p in self.params))

    def batch_axes(self, sys: Any) -> Any:
        """A pytree like ``sys``: 0 at the fields ``apply`` writes, None elsewhere.

        Use it as ``out_axes`` of ``jax.vmap(apply, in_axes=(None, 0))`` (or as the
        ``in_axes`` of a function vmapped over such models): vmap then batches only those
        leaves and refuses (raises) if any other leaf came out batched.
        """
        axes = jax.tree_util.tree_map(lambda _: None, sys)
        return axes.replace(**{f: 0 for f in self.fields})

    def apply_batch(self, sys: Any, omegas: jax.Array) -> tuple[Any, Any]:
        """``(models, axes)`` for ``omegas (n, D)``: only the written leaves get a batch axis."""
        axes = self.batch_axes(sys)
        models = jax.vmap(self.apply, in_axes=(None, 0), out_axes=axes)(sys, omegas)
        return models, axes

    def describe(self) -> str:
        """One line per parameter: name, field[index], range, reference."""
        lines = [f"{self.name} (env {self.env}, D={self.dim})"]
        for p, lo, hi, ref in zip(self.params, self.low, self.high, self.reference):
            where = f"{p.field}[{p.index}]" if p.field == BODY_MASS else \
                f"{p.field}[{p.index}, 0]"
            lines.append(f"  {p.name}: {where} in [{lo:g}, {hi:g}], reference {ref:g}")
        return "\n".join(lines)


# --- the benchmark's sets ---------------------------------------------------------------
# The rows live in the env records (expectjax/envs/records.py), one record per base env.

BASE_ENV_NAMES: tuple[str, ...] = tuple(r.name for r in RECORDS)


def _build(name, env, rows) -> UncertaintySet:
    return UncertaintySet(
        name=name, env=env,
        params=tuple(Param(pname, field, index) for pname, field, index, *_ in rows),
        low=[r[3] for r in rows], high=[r[4] for r in rows], reference=[r[5] for r in rows])


SETS: dict[str, UncertaintySet] = {name: _build(name, r.name, rows) for r in RECORDS for name, rows in r.sets}
SET_NAMES: tuple[str, ...] = tuple(SETS)
_EMPTY = {env: _build(env, env, []) for env in BASE_ENV_NAMES}


def uncertainty_set(name: str) -> UncertaintySet:
    """The set called ``name`` (``"hopper3"``); a base env name gives its empty set (D = 0)."""
    if name in SETS:
        return SETS[name]
    if name in _EMPTY:
        return _EMPTY[name]
    raise UnknownNameError(
        f"unknown env or uncertainty set {name!r}; valid names: envs "
        f"{', '.join(BASE_ENV_NAMES)}; sets {', '.join(SET_NAMES)}")
