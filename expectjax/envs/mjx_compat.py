"""Where MJX's JAX backend differs from MuJoCo's C engine in ways that change these envs.

**Plane-capsule contact frame.** Both engines align the first tangent of a plane-capsule
contact with the capsule axis projected on the plane. MuJoCo C (``mjc_PlaneCapsule`` then
``mju_makeFrame``) always uses that projection (falling back only when it is ~0); MJX
(``collision_primitive.plane_capsule``, mujoco-mjx 3.17) falls back to the world y axis
as soon as the projection is shorter than 0.5, i.e. whenever the capsule is steeper than
60 degrees. With the XMLs' pyramidal friction cones the tangent frame orients the friction
pyramid, so the two engines then apply different friction forces: an Ant landing on a
steep ankle left Gymnasium after 3 env steps (obs deviation 0.3). Hopper and Walker are
planar, where the two frames give the same pyramid (axes swapped).

:func:`c_compatible_collisions` swaps MJX's plane-capsule collider for one with the C
engine's frame while the env's physics functions are traced (the dispatch table is read
at trace time), and restores it afterwards, so other MJX users in the process see stock
MJX. It touches private MJX modules; if they move, it warns once and leaves MJX as it is.

**Subtree centre of mass after a runtime mass change.** MuJoCo C's ``mj_comPos`` divides
the subtree's mass moment by the *precomputed* ``body_subtreemass`` (set when the model
is compiled), so after ``model.body_mass[i] = x`` -- what Gymnasium users and M2TD3 do --
its ``subtree_com`` is ``sum(m_i xipos_i) / M_xml`` rather than the true centre of mass.
MJX divides by the current mass. The dynamics do not depend on this reference point, but
the com-based quantities ``cinert``, ``cvel`` and ``cfrc_ext`` are expressed about it, and
HumanoidStandup observes them (and its impact cost sums ``cfrc_ext**2``).
:class:`CComFrame` re-expresses MJX's quantities about MuJoCo C's point, exactly.

**Not reproduced: RK4 orientations.** MuJoCo 4.0 made RK4 fourth-order for free and ball
joint orientations (Runge-Kutta-Munthe-Kaas correction); MJX 3.17 and MuJoCo C up to 3.x
(the engines the benchmark was defined and run on) use the classical combination. We keep
MJX's; against Gymnasium on MuJoCo >= 4.0, Ant's and HumanoidStandup's orientations
differ slightly (4e-7 per 0.01 s step for a free body at 4 rad/s, more in the RK4 stages),
which contact onsets amplify: Ant's one-step observation can differ by 0.2 (docs/envs.md).
"""

from __future__ import annotations

import contextlib
import warnings

import jax
import jax.numpy as jnp
import numpy as np

__all__ = ["c_compatible_collisions", "plane_capsule_c", "PATCH_AVAILABLE", "CComFrame", "check_versions", "installed_versions"]


def _release(version: str) -> tuple[int, int]:
    parts = (version.split(".") + ["0"])[:2]
    return tuple(int("".join(ch for ch in p if ch.isdigit()) or 0) for p in parts)


def check_versions(mujoco_version: str, mjx_version: str | None) -> None:
    """Fails with a readable message on a MuJoCo / MJX pair that cannot load a model.

    ``mujoco-mjx`` 3.17 pairs with ``mujoco`` 4.0 (the pair the GPU runs used); ``mujoco`` 4.1's
    ``MjModel`` no longer has fields that ``mujoco-mjx`` 3.17 reads (``geom_solmix``), so the
    pair (4.1, 3.17) fails deep inside ``mjx.put_model`` with an AttributeError. pip's resolver
    picks a good pair on a fresh install; an upgrade of one package alone does not.
    """
    if mjx_version is None:
        return
    if _release(mujoco_version) >= (4, 1) and _release(mjx_version) < (4, 1):
        raise ImportError(
            f"expectjax.envs: mujoco {mujoco_version} needs mujoco-mjx >= 4.1, found mujoco-mjx {mjx_version}; "
            "run `pip install -U 'mujoco-mjx>=4.1'` or `pip install 'mujoco<4.1'` (tested pairs: mujoco 4.0.1 with "
            "mujoco-mjx 3.17.0, mujoco 4.1.0 with mujoco-mjx 4.1.0)")


def installed_versions() -> tuple[str, str | None]:
    """``(mujoco.__version__, mujoco-mjx's distribution version or None)``, for :func:`check_versions`."""
    from importlib import metadata

    import mujoco

    try:
        mjx_version = metadata.version("mujoco-mjx")
    except metadata.PackageNotFoundError:  # mjx vendored in mujoco itself, or a source tree
        mjx_version = None
    return mujoco.__version__, mjx_version

try:  # private MJX internals (mujoco-mjx 3.x)
    from mujoco.mjx._src import collision_driver as _driver
    from mujoco.mjx._src.collision_primitive import _plane_sphere, collider
    from mujoco.mjx._src.types import GeomType

    _KEY = (GeomType.PLANE, GeomType.CAPSULE)
    PATCH_AVAILABLE = _KEY in _driver._COLLISION_FUNC
except (ImportError, AttributeError):  # pragma: no cover - depends on the MJX version
    PATCH_AVAILABLE = False


def _c_frame(n: jax.Array, axis: jax.Array) -> jax.Array:
    """``mju_makeFrame`` with normal ``n`` and suggested tangent ``axis``."""
    b = axis - n * jnp.dot(n, axis)
    norm = jnp.linalg.norm(b)
    tiny = norm < 1e-10  # mju_normalize3's fallback to (1, 0, 0)
    b = jnp.where(tiny, jnp.array([1.0, 0.0, 0.0], b.dtype), b / jnp.where(tiny, 1.0, norm))
    return jnp.array([n, b, jnp.cross(n, b)])


if PATCH_AVAILABLE:

    @collider(ncon=2)
    def plane_capsule_c(plane, cap):
        """Two plane-capsule contacts with MuJoCo C's contact frame."""
        n, axis = plane.mat[:, 2], cap.mat[:, 2]
        frame = _c_frame(n, axis)[None]
        segment = axis * cap.size[1]
        collisions = []
        for offset in (segment, -segment):
            dist, pos = _plane_sphere(n, plane.pos, cap.pos + offset, cap.size[0])
            collisions.append((dist[None], pos[None], frame))
        return jax.tree_util.tree_map(lambda *x: jnp.concatenate(x), *collisions)

else:  # pragma: no cover
    plane_capsule_c = None

_warned = False


@contextlib.contextmanager
def c_compatible_collisions():
    """Within the block, MJX collides planes with capsules as MuJoCo C does."""
    global _warned
    if not PATCH_AVAILABLE:
        if not _warned:
            warnings.warn("expectjax.envs: MJX internals moved; plane-capsule contact frames "
                          "follow stock MJX, not MuJoCo C (parity may degrade)")
            _warned = True
        yield
        return
    table = _driver._COLLISION_FUNC
    saved = table[_KEY]
    table[_KEY] = plane_capsule_c
    try:
        yield
    finally:
        table[_KEY] = saved


class CComFrame:
    """Com-based quantities about MuJoCo C's ``subtree_com`` (see the module docstring).

    Built once per env from the compiled ``mujoco.MjModel`` (its ``body_subtreemass`` is
    the value MuJoCo C keeps dividing by).
    """

    def __init__(self, mj_model):
        nbody = mj_model.nbody
        parent = np.asarray(mj_model.body_parentid)
        subtree = np.zeros((nbody, nbody))  # [i, j] = 1 iff j is in i's subtree
        for j in range(nbody):
            i = j
            while True:
                subtree[i, j] = 1.0
                if i == 0:
                    break
                i = parent[i]
        self._subtree = subtree
        self._subtreemass = np.asarray(mj_model.body_subtreemass, np.float64)
        self._rootid = np.asarray(mj_model.body_rootid)

    def reference_points(self, body_mass: jax.Array, xipos: jax.Array) -> jax.Array:
        """MuJoCo C's ``subtree_com[body_rootid]``: (nbody, 3)."""
        dtype = xipos.dtype
        moment = jnp.asarray(self._subtree, dtype) @ (body_mass[:, None] * xipos)
        small = self._subtreemass < 1e-15  # mjMINVAL: C falls back to xipos
        denom = jnp.asarray(np.where(small, 1.0, self._subtreemass), dtype)
        com = jnp.where(small[:, None], xipos, moment / denom[:, None])
        return com[self._rootid]

    def quantities(self, sys, data):
        """``(cinert, cvel, cfrc_ext)`` of ``data`` about MuJoCo C's reference points.

        ``data.cfrc_ext`` must be up to date (``mjx.rne_postconstraint``).
        """
        ref = self.reference_points(sys.body_mass, data.xipos)
        delta = ref - data.subtree_com[self._rootid]
        offset = data.xipos - ref
        mass = sys.body_mass

        def inert_com(inert, ximat, off, m):  # as mjx.smooth.com_pos, about `ref`
            h = jnp.cross(off, -jnp.eye(3, dtype=off.dtype))
            full = (ximat * inert) @ ximat.T + (h @ h.T) * m
            tri = full[(np.array([0, 1, 2, 0, 0, 1]), np.array([0, 1, 2, 1, 2, 2]))]
            return jnp.concatenate([tri, off * m, m[None]])

        cinert = jax.vmap(inert_com)(sys.body_inertia, data.ximat, offset, mass)
        # motion (ang, lin): lin(p') = lin(p) + ang x (p' - p)
        cvel = data.cvel.at[:, 3:].add(jnp.cross(data.cvel[:, :3], delta))
        # force (torque, force): torque(p') = torque(p) - (p' - p) x force
        cfrc = data._impl.cfrc_ext
        cfrc_ext = cfrc.at[:, :3].add(-jnp.cross(delta, cfrc[:, 3:]))
        return cinert, cvel, cfrc_ext
