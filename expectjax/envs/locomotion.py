"""Gymnasium-v4 locomotion envs on the MJX backend, with the physics model as data.

Each env equals Gymnasium's ``*-v4`` env in definition (same XML from the installed
``gymnasium`` wheel, frame skip, reset noise, observation, reward terms, termination) and
adds the 1000-step time limit with Brax's ``EpisodeWrapper`` conventions:

* ``state.done`` is 1.0 when the episode is over for any reason (termination or time-out);
* ``state.info["truncation"]`` is 1.0 iff the time limit ended it and it did not terminate,
  so ``terminated = done * (1 - truncation)``;
* ``state.info["steps"]`` counts env steps (int32); ``state.info["omega"]`` is the physics
  parameter vector of the episode, fixed at :meth:`LocomotionEnv.reset`.

``step`` never auto-resets: the caller resets the slots it wants (drawing a new omega).
Every ``step`` builds the model as ``self.uset.apply(self.sys, state.info["omega"])``, so
any omega runs under one compile, and ``self.sys`` is never modified.

Loading goes through ``mujoco.MjModel.from_xml_path`` and then ``brax.io.mjcf.load_model``
(not ``brax.io.mjcf.load``, which fuses joint-less bodies such as Ant's ``front_left_leg``
into their parents and so would renumber the bodies the uncertainty sets write to).
Physics runs under :func:`expectjax.envs.mjx_compat.c_compatible_collisions`, which gives
plane-capsule contacts MuJoCo C's friction frame (see that module for why).
"""

from __future__ import annotations

import os
import types
import warnings
from typing import ClassVar

import expectjax._mjx_import  # noqa: F401  (first: MJX's import-time prints go to stderr)
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from brax.envs.base import PipelineEnv, State
from mujoco import mjx

from expectjax.envs.mjx_compat import CComFrame, c_compatible_collisions, check_versions, installed_versions
from expectjax.envs.records import RECORDS
from expectjax.envs.robust import UncertaintySet

check_versions(*installed_versions())

__all__ = [
    "LocomotionEnv",
    "Ant",
    "HalfCheetah",
    "Hopper",
    "Walker2d",
    "HumanoidStandup",
    "gym_asset_path",
    "load_mj_model",
]

EPISODE_LENGTH = 1000

_SOLVERS = {
    "newton": mujoco.mjtSolver.mjSOL_NEWTON,
    "cg": mujoco.mjtSolver.mjSOL_CG,
}


def gym_asset_path(xml_file: str) -> str:
    """Path of ``xml_file`` in the installed Gymnasium's MuJoCo assets."""
    import gymnasium  # only for the asset folder; no gymnasium code runs here

    return os.path.join(os.path.dirname(gymnasium.__file__), "envs", "mujoco", "assets",
                        xml_file)


def load_mj_model(xml_file: str, *, solver: str = "newton", iterations: int | None = None,
                  ls_iterations: int | None = None) -> mujoco.MjModel:
    """The Gymnasium XML as a ``mujoco.MjModel``, with MJX-compatible solver options.

    MJX has no PGS (HumanoidStandup's XML asks for it): ``solver`` replaces it. ``None``
    iterations keep the XML's value.
    """
    m = mujoco.MjModel.from_xml_path(gym_asset_path(xml_file))
    if solver not in _SOLVERS:
        raise ValueError(f"solver must be one of {sorted(_SOLVERS)}, got {solver!r}")
    m.opt.solver = _SOLVERS[solver]
    if iterations is not None:
        m.opt.iterations = int(iterations)
    if ls_iterations is not None:
        m.opt.ls_iterations = int(ls_iterations)
    return m


def _to_system(mj_model: mujoco.MjModel):
    from brax.io import mjcf

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "Brax System ... not maintained"
        return mjcf.load_model(mj_model)


class LocomotionEnv(PipelineEnv):
    """Shared machinery; subclasses define the XML, noise, observation and reward.

    Args:
      uset: the uncertainty set whose ``apply`` writes omega into the model (its ``env``
        must be this env's name).
      solver_iterations, ls_iterations: written into the MuJoCo model before conversion;
        ``None`` keeps the XML's values.
      solver: ``"newton"`` or ``"cg"``.
      episode_length: the time limit (1000 in the benchmark).
    """

    env_name: ClassVar[str]
    xml_file: ClassVar[str]
    frame_skip: ClassVar[int]
    obs_size: ClassVar[int]
    metric_names: ClassVar[tuple[str, ...]]

    def __init__(self, uset: UncertaintySet, *, solver_iterations: int | None = None,
                 ls_iterations: int | None = None, solver: str = "newton",
                 episode_length: int = EPISODE_LENGTH):
        if uset.env != self.env_name:
            raise ValueError(f"set {uset.name!r} is for env {uset.env!r}, not {self.env_name!r}")
        if episode_length < 1:
            raise ValueError("episode_length must be >= 1")
        mj_model = load_mj_model(self.xml_file, solver=solver, iterations=solver_iterations,
                                 ls_iterations=ls_iterations)
        super().__init__(sys=_to_system(mj_model), backend="mjx", n_frames=self.frame_skip)
        self.uset = uset
        self.episode_length = int(episode_length)
        self.timestep = float(mj_model.opt.timestep)
        self.env_dt = self.timestep * self.frame_skip  # Gymnasium's `dt`
        self._init_qpos = np.asarray(mj_model.qpos0, np.float32)  # Gymnasium's init_qpos
        self._init_qvel = np.zeros(mj_model.nv, np.float32)
        self._setup(mj_model)

    def _setup(self, mj_model: mujoco.MjModel) -> None:
        """Per-env constants taken from the compiled model."""

    # --- physics ------------------------------------------------------------------------

    def pipeline_init(self, q, qd, act=None, ctrl=None, sys=None) -> mjx.Data:
        """``mjx.Data`` at ``(q, qd)`` after ``mjx.forward`` (Gymnasium's ``set_state``)."""
        sys = self.sys if sys is None else sys
        data = mjx.make_data(sys).replace(qpos=q, qvel=qd)
        if act is not None:
            data = data.replace(act=act)
        if ctrl is not None:
            data = data.replace(ctrl=ctrl)
        with c_compatible_collisions():
            return mjx.forward(sys, data)

    def pipeline_step(self, pipeline_state: mjx.Data, action: jax.Array,
                      sys=None) -> mjx.Data:
        """``frame_skip`` calls of ``mjx.step`` with ``ctrl = action`` (``do_simulation``)."""
        sys = self.sys if sys is None else sys
        data = pipeline_state.replace(ctrl=action)
        with c_compatible_collisions():
            return jax.lax.fori_loop(0, self._n_frames, lambda _, d: mjx.step(sys, d), data)

    # --- Brax API -------------------------------------------------------------------------

    @property
    def observation_size(self) -> int:
        return self.obs_size

    @property
    def action_size(self) -> int:
        return int(self.sys.nu)

    def model(self, omega: jax.Array):
        """The physics model under ``omega`` (``self.sys`` is left as it is)."""
        return self.uset.apply(self.sys, omega)

    def reset(self, rng: jax.Array, omega: jax.Array | None = None) -> State:
        """A new episode under ``omega`` (the set's reference when ``None``)."""
        if omega is None:
            omega = self.uset.reference
        omega = jnp.asarray(omega, jnp.float32)
        if omega.shape != (self.uset.dim,):
            raise ValueError(f"omega must have shape ({self.uset.dim},), got {omega.shape}")
        rng_q, rng_v = jax.random.split(rng)
        qpos, qvel = self._reset_qpos_qvel(rng_q, rng_v)
        sys = self.model(omega)
        data = self.pipeline_init(qpos, qvel, sys=sys)
        zero = jnp.zeros((), jnp.float32)
        return State(
            pipeline_state=data,
            obs=self._get_obs(sys, data),
            reward=zero,
            done=zero,
            metrics={k: zero for k in self.metric_names},
            info={"steps": jnp.zeros((), jnp.int32), "truncation": zero, "omega": omega},
        )

    def step(self, state: State, action: jax.Array) -> State:
        """One env step (``frame_skip`` physics steps) under ``state.info["omega"]``."""
        sys = self.model(state.info["omega"])
        action = jnp.asarray(action, jnp.float32)
        data0 = state.pipeline_state
        data = self.pipeline_step(data0, action, sys=sys)
        data = self._post_step(sys, data)
        reward, terminated, metrics = self._reward(sys, data0, data, action)
        steps = state.info["steps"] + 1
        time_up = (steps >= self.episode_length).astype(jnp.float32)
        terminated = terminated.astype(jnp.float32)
        info = {**state.info, "steps": steps, "truncation": time_up * (1.0 - terminated)}
        return state.replace(
            pipeline_state=data,
            obs=self._get_obs(sys, data),
            reward=reward.astype(jnp.float32),
            done=jnp.maximum(terminated, time_up),
            metrics={k: jnp.asarray(metrics[k], jnp.float32) for k in self.metric_names},
            info=info,
        )

    def render(self, trajectory, height: int = 240, width: int = 320, camera=None):
        """Renders ``mjx.Data`` states with the MuJoCo renderer (needs an OpenGL context)."""
        states = trajectory if isinstance(trajectory, list) else [trajectory]
        adapted = [types.SimpleNamespace(q=np.asarray(d.qpos), qd=np.asarray(d.qvel))
                   for d in states]
        frames = super().render(adapted, height=height, width=width, camera=camera)
        return frames if isinstance(trajectory, list) else frames[0]

    # --- per-env definition -----------------------------------------------------------------

    def _reset_qpos_qvel(self, rng_q, rng_v):
        raise NotImplementedError

    def _get_obs(self, sys, data: mjx.Data) -> jax.Array:
        raise NotImplementedError

    def _reward(self, sys, data0: mjx.Data, data: mjx.Data, action: jax.Array):
        """Returns ``(reward, terminated, metrics)`` for the step ``data0 -> data``."""
        raise NotImplementedError

    def _post_step(self, sys, data: mjx.Data) -> mjx.Data:
        return data

    def _uniform_noise(self, rng_q, rng_v, scale):
        nq, nv = self._init_qpos.shape[0], self._init_qvel.shape[0]
        qpos = self._init_qpos + jax.random.uniform(rng_q, (nq,), minval=-scale, maxval=scale)
        qvel = self._init_qvel + jax.random.uniform(rng_v, (nv,), minval=-scale, maxval=scale)
        return qpos, qvel

    def _uniform_normal_noise(self, rng_q, rng_v, scale):
        nq, nv = self._init_qpos.shape[0], self._init_qvel.shape[0]
        qpos = self._init_qpos + jax.random.uniform(rng_q, (nq,), minval=-scale, maxval=scale)
        qvel = self._init_qvel + scale * jax.random.normal(rng_v, (nv,))
        return qpos, qvel


class _PlanarRunner(LocomotionEnv):
    """Hopper-v4 / Walker2d-v4: forward reward from qpos[0], healthy reward, ctrl cost.

    ``terminate_when_unhealthy=True`` makes the healthy reward 1.0 at every step (also the
    terminal one), as in v4.
    """

    forward_reward_weight = 1.0
    ctrl_cost_weight = 1e-3
    healthy_reward = 1.0
    reset_noise_scale = 5e-3
    metric_names = ("reward_forward", "reward_ctrl", "reward_healthy", "x_position",
                    "x_velocity")

    def _reset_qpos_qvel(self, rng_q, rng_v):
        return self._uniform_noise(rng_q, rng_v, self.reset_noise_scale)

    def _get_obs(self, sys, data):
        # exclude_current_positions_from_observation=True; qvel clipped to [-10, 10]
        return jnp.concatenate([data.qpos[1:], jnp.clip(data.qvel, -10.0, 10.0)])

    def _is_healthy(self, data):
        raise NotImplementedError

    def _reward(self, sys, data0, data, action):
        x_velocity = (data.qpos[0] - data0.qpos[0]) / self.env_dt
        forward = self.forward_reward_weight * x_velocity
        ctrl_cost = self.ctrl_cost_weight * jnp.sum(jnp.square(action))
        healthy = jnp.float32(self.healthy_reward)
        reward = forward + healthy - ctrl_cost
        metrics = dict(reward_forward=forward, reward_ctrl=-ctrl_cost, reward_healthy=healthy,
                       x_position=data.qpos[0], x_velocity=x_velocity)
        return reward, 1.0 - self._is_healthy(data), metrics


class Hopper(_PlanarRunner):
    """Hopper-v4: hopper.xml, frame skip 4 x 0.002 s, obs 11, act 3."""

    env_name = "hopper"
    xml_file = "hopper.xml"
    frame_skip = 4
    obs_size = 11
    healthy_state_range = (-100.0, 100.0)
    healthy_z_range = (0.7, float("inf"))
    healthy_angle_range = (-0.2, 0.2)

    def _is_healthy(self, data):
        z, angle = data.qpos[1], data.qpos[2]
        state = jnp.concatenate([data.qpos, data.qvel])[2:]
        lo, hi = self.healthy_state_range
        ok_state = jnp.all((lo < state) & (state < hi))
        ok_z = (self.healthy_z_range[0] < z) & (z < self.healthy_z_range[1])
        ok_angle = (self.healthy_angle_range[0] < angle) & (angle < self.healthy_angle_range[1])
        return (ok_state & ok_z & ok_angle).astype(jnp.float32)


class Walker2d(_PlanarRunner):
    """Walker2d-v4: walker2d.xml (not walker2d_v5.xml), frame skip 4 x 0.002 s, obs 17."""

    env_name = "walker2d"
    xml_file = "walker2d.xml"
    frame_skip = 4
    obs_size = 17
    healthy_z_range = (0.8, 2.0)
    healthy_angle_range = (-1.0, 1.0)

    def _is_healthy(self, data):
        z, angle = data.qpos[1], data.qpos[2]
        ok_z = (self.healthy_z_range[0] < z) & (z < self.healthy_z_range[1])
        ok_angle = (self.healthy_angle_range[0] < angle) & (angle < self.healthy_angle_range[1])
        return (ok_z & ok_angle).astype(jnp.float32)


class HalfCheetah(LocomotionEnv):
    """HalfCheetah-v4: half_cheetah.xml, frame skip 5 x 0.01 s, obs 17, never terminates."""

    env_name = "halfcheetah"
    xml_file = "half_cheetah.xml"
    frame_skip = 5
    obs_size = 17
    forward_reward_weight = 1.0
    ctrl_cost_weight = 0.1
    reset_noise_scale = 0.1
    metric_names = ("reward_run", "reward_ctrl", "x_position", "x_velocity")

    def _reset_qpos_qvel(self, rng_q, rng_v):
        return self._uniform_normal_noise(rng_q, rng_v, self.reset_noise_scale)

    def _get_obs(self, sys, data):
        return jnp.concatenate([data.qpos[1:], data.qvel])

    def _reward(self, sys, data0, data, action):
        x_velocity = (data.qpos[0] - data0.qpos[0]) / self.env_dt
        forward = self.forward_reward_weight * x_velocity
        ctrl_cost = self.ctrl_cost_weight * jnp.sum(jnp.square(action))
        metrics = dict(reward_run=forward, reward_ctrl=-ctrl_cost, x_position=data.qpos[0],
                       x_velocity=x_velocity)
        return forward - ctrl_cost, jnp.zeros((), jnp.float32), metrics


class Ant(LocomotionEnv):
    """Ant-v4: ant.xml, frame skip 5 x 0.01 s; obs 27, or 111 with ``use_contact_forces``.

    The forward reward is the x-velocity of the torso body frame (``xpos[1]``, Gymnasium's
    ``get_body_com("torso")``) as left by the last physics evaluation of the step.

    ``use_contact_forces=True`` is Gymnasium's ``Ant-v4(use_contact_forces=True)`` (the
    definition of gym's Ant-v2 that M2TD3 trained on): the observation appends the external
    contact forces ``cfrc_ext`` of all 14 bodies clipped to [-1, 1] (84 numbers) and the reward
    subtracts ``5e-4 * sum(clipped**2)``. As Gymnasium (``mj_rnePostConstraint`` after
    ``mj_step``), ``cfrc_ext`` comes from ``mjx.rne_postconstraint`` once after the physics
    steps, so it is zero in the reset observation, and it is expressed about MuJoCo C's
    subtree centre of mass (:class:`CComFrame`), which after a mass change is not MJX's.
    The contact cost is reported as ``reward_contact``; Gymnasium v4 writes it over
    ``info["reward_ctrl"]`` instead (a v4 quirk not copied: the reward itself is the same).
    """

    env_name = "ant"
    xml_file = "ant.xml"
    frame_skip = 5
    obs_size = 27
    ctrl_cost_weight = 0.5
    contact_cost_weight = 5e-4
    contact_force_range = (-1.0, 1.0)
    healthy_reward = 1.0
    healthy_z_range = (0.2, 1.0)
    reset_noise_scale = 0.1
    metric_names = ("reward_forward", "reward_ctrl", "reward_survive", "x_position",
                    "y_position", "distance_from_origin", "x_velocity", "y_velocity")

    def __init__(self, uset: UncertaintySet, *, use_contact_forces: bool = False, **kwargs):
        self.use_contact_forces = bool(use_contact_forces)
        super().__init__(uset, **kwargs)
        if self.use_contact_forces:
            self.obs_size = 27 + 6 * int(self.sys.nbody)  # 111
            self.metric_names = Ant.metric_names + ("reward_contact",)

    def _setup(self, mj_model):
        self._com_frame = CComFrame(mj_model)

    def _post_step(self, sys, data):
        return mjx.rne_postconstraint(sys, data) if self.use_contact_forces else data

    def _contact_forces(self, sys, data):
        _, _, cfrc_ext = self._com_frame.quantities(sys, data)
        return jnp.clip(cfrc_ext, *self.contact_force_range)

    def _reset_qpos_qvel(self, rng_q, rng_v):
        return self._uniform_normal_noise(rng_q, rng_v, self.reset_noise_scale)

    def _get_obs(self, sys, data):
        parts = [data.qpos[2:], data.qvel]
        if self.use_contact_forces:
            parts.append(self._contact_forces(sys, data).ravel())
        return jnp.concatenate(parts)

    def _reward(self, sys, data0, data, action):
        xy0, xy1 = data0.xpos[1, :2], data.xpos[1, :2]
        xy_velocity = (xy1 - xy0) / self.env_dt
        forward = xy_velocity[0]
        ctrl_cost = self.ctrl_cost_weight * jnp.sum(jnp.square(action))
        healthy = jnp.float32(self.healthy_reward)  # terminate_when_unhealthy=True
        state = jnp.concatenate([data.qpos, data.qvel])
        z = data.qpos[2]
        is_healthy = (jnp.all(jnp.isfinite(state)) & (self.healthy_z_range[0] <= z)
                      & (z <= self.healthy_z_range[1]))
        metrics = dict(reward_forward=forward, reward_ctrl=-ctrl_cost, reward_survive=healthy,
                       x_position=xy1[0], y_position=xy1[1],
                       distance_from_origin=jnp.linalg.norm(xy1), x_velocity=xy_velocity[0],
                       y_velocity=xy_velocity[1])
        reward = forward + healthy - ctrl_cost
        if self.use_contact_forces:
            contact_cost = self.contact_cost_weight * jnp.sum(jnp.square(self._contact_forces(sys, data)))
            metrics["reward_contact"] = -contact_cost
            reward = reward - contact_cost
        return reward, 1.0 - is_healthy.astype(jnp.float32), metrics


class HumanoidStandup(LocomotionEnv):
    """HumanoidStandup-v4: humanoidstandup.xml, frame skip 5 x 0.003 s, obs 376, act 17.

    The XML's PGS solver is replaced (MJX has none); see ``SOLVER_DEFAULTS``. The
    observation holds ``cinert``, ``cvel``, ``qfrc_actuator`` and ``cfrc_ext``; like
    Gymnasium (which calls ``mj_rnePostConstraint`` after ``mj_step``), ``cfrc_ext`` is
    computed by ``mjx.rne_postconstraint`` once after the physics steps, so it is zero in
    the reset observation, as in Gymnasium. ``uph_cost`` divides by the physics timestep
    (not by the env dt), as v4 does. Never terminates.
    """

    env_name = "humanoidstandup"
    xml_file = "humanoidstandup.xml"
    frame_skip = 5
    obs_size = 376
    reset_noise_scale = 1e-2
    metric_names = ("reward_linup", "reward_quadctrl", "reward_impact")

    def _reset_qpos_qvel(self, rng_q, rng_v):
        return self._uniform_noise(rng_q, rng_v, self.reset_noise_scale)

    def _setup(self, mj_model):
        self._com_frame = CComFrame(mj_model)

    def _post_step(self, sys, data):
        return mjx.rne_postconstraint(sys, data)

    def _get_obs(self, sys, data):
        cinert, cvel, cfrc_ext = self._com_frame.quantities(sys, data)
        return jnp.concatenate([data.qpos[2:], data.qvel, cinert.ravel(), cvel.ravel(),
                                data.qfrc_actuator, cfrc_ext.ravel()])

    def _reward(self, sys, data0, data, action):
        _, _, cfrc_ext = self._com_frame.quantities(sys, data)
        uph_cost = data.qpos[2] / self.timestep
        quad_ctrl_cost = 0.1 * jnp.sum(jnp.square(data.ctrl))
        quad_impact_cost = jnp.minimum(0.5e-6 * jnp.sum(jnp.square(cfrc_ext)), 10.0)
        reward = uph_cost - quad_ctrl_cost - quad_impact_cost + 1.0
        metrics = dict(reward_linup=uph_cost, reward_quadctrl=-quad_ctrl_cost,
                       reward_impact=-quad_impact_cost)
        return reward, jnp.zeros((), jnp.float32), metrics


def _env_classes() -> dict[str, type[LocomotionEnv]]:
    """Base env name -> class, one per env record; raises if a record's class is missing here or
    names another env."""
    out = {}
    for r in RECORDS:
        cls = globals().get(r.cls)
        if not (isinstance(cls, type) and issubclass(cls, LocomotionEnv)):
            raise ImportError(f"env record {r.name!r} names class {r.cls!r}, which is no LocomotionEnv "
                              f"of {__name__}")
        if cls.env_name != r.name:
            raise ImportError(f"env record {r.name!r}: class {r.cls} has env_name {cls.env_name!r}")
        out[r.name] = cls
    return out


ENV_CLASSES: dict[str, type[LocomotionEnv]] = _env_classes()
