"""Walker uni-directional (docs/methodology.md: Walker) on the Brax backend.

Brax's ``walker2d`` model (``brax/envs/assets/walker2d.xml``, loaded by ``brax.envs``), 0.008 s
control steps, an MLP policy 17 -> 8 (ReLU) -> 6 (tanh) of 198 genes. Per step, the reward is
Brax's: the forward velocity plus the healthy reward 1 minus ``1e-3 * sum(a^2)``, summed until the
torso height leaves ``(0.8, 2.0)`` or its pitch leaves ``(-1, 1)``; every later step is masked.

The descriptor is, for each foot (``foot`` then ``foot_left``), the fraction of the unmasked
steps on which it touches the ground: its capsule's signed distance to the floor plane is at most
zero (the lower end of the capsule axis, minus the radius). That is the criterion of QDax's
feet-contact wrapper (a contact of the foot with distance <= 0), computed from the link poses so
that every pipeline and the MuJoCo backend give it without collision debug data.

The uncertainty is Brax's reset noise, drawn from the individual's key: ``q += U(+-0.005)`` on all
9 position coordinates and ``qd = U(+-0.005)`` on all 9 velocities. The deterministic variant
resets without noise.

With ``backend="mujoco"`` the same ``walker2d.xml`` runs on MuJoCo C with the integration
settings of Brax's MJX pipeline (0.002 s steps, 4 per control step), frame sensors on the two
foot capsules for the contact criterion, and the reset noise drawn on the host from the
individual's seed (see :mod:`uqd_envs.tasks.ant`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from uqd_envs.backends import brax as brax_backend
from uqd_envs.policies import MLPPolicy
from uqd_envs.spec import TaskSpec
from uqd_envs.tasks._physics import PhysicsTask

__all__ = [
    "FEET",
    "WALKER",
    "WALKER_POLICY",
    "WalkerModel",
    "foot_floor_distance",
    "make_walker",
    "walker_bounds",
]

WALKER_POLICY = MLPPolicy((17, 8, 6))
FEET = ("foot_geom", "foot_left_geom")
RESET_NOISE_SCALE = 0.005
OFFSET_PER_STEP = 1.413  # QDax's reward offset for walker2d_uni
HEALTHY_Z = (0.8, 2.0)
HEALTHY_ANGLE = (-1.0, 1.0)  # symmetric (see _unhealthy)
CTRL_COST = 1e-3


TORSO_HEIGHT = 1.25  # the torso's rest height in walker2d.xml; rootz moves it from there


def _height_pitch(q):
    """Torso height and pitch from the generalized coordinates ``q`` (first axis: coordinates)."""
    return TORSO_HEIGHT + q[1], q[2]


if HEALTHY_ANGLE[0] != -HEALTHY_ANGLE[1]:
    raise RuntimeError("_unhealthy assumes a symmetric HEALTHY_ANGLE")


def _unhealthy(height, pitch):
    """Whether the torso left its healthy range (jax or numpy arrays alike).

    The pitch range is symmetric, so one ``abs`` tests both of its ends.
    """
    healthy = (height > HEALTHY_Z[0]) & (height < HEALTHY_Z[1])
    return ~(healthy & (abs(pitch) < HEALTHY_ANGLE[1]))


class WalkerModel:
    """The Walker on MuJoCo C: Brax's model with foot sensors and the per-step quantities (numpy).

    Shared by the MuJoCo backend and the Gymnasium environment. Row-wise functions take
    full-physics states ``(B, S)``; the sensors are, per foot, the capsule centre and axis.
    """

    def __init__(self) -> None:
        import mujoco

        from uqd_envs.backends import mujoco as mujoco_backend

        env = brax_backend.make_env("walker2d", "mjx")
        spec = mujoco.MjSpec.from_file(_walker_xml())
        for name in FEET:
            for kind in ("framepos", "framezaxis"):
                spec.add_sensor(
                    name=f"{name}_{kind}",
                    type=getattr(mujoco.mjtSensor, f"mjSENS_{kind.upper()}"),
                    objtype=mujoco.mjtObj.mjOBJ_GEOM,
                    objname=name,
                )
        self.model = mujoco_backend.configure_model(spec.compile(), env.sys.opt)
        self.substeps = int(env._n_frames)
        self.dt = self.model.opt.timestep * self.substeps
        self.init_q = np.asarray(env.sys.init_q, np.float64)
        self.nq, self.nv = self.model.nq, self.model.nv
        self._q, self._v = mujoco_backend.state_slices(self.model)
        # the observation's bounds: q[1:] unbounded, qd within +-10
        bound = np.concatenate([np.full(self.nq - 1, np.inf), np.full(self.nv, 10.0)])
        self._clip = (-bound, bound)
        if float(self.model.body("torso").pos[2]) != TORSO_HEIGHT:
            raise RuntimeError("brax's walker2d.xml moved the torso; update TORSO_HEIGHT")
        geoms = [self.model.geom(name).id for name in FEET]
        self._radius = self.model.geom_size[geoms, 0]
        self._half_length = self.model.geom_size[geoms, 1]

    def reset_qpos_qvel(self, rng: np.random.Generator, noise_scale: float):
        """Brax's reset: ``q = init_q + U(+-s)``, ``qd = U(+-s)`` (q drawn first)."""
        qpos = self.init_q + rng.uniform(-noise_scale, noise_scale, self.nq)
        qvel = rng.uniform(-noise_scale, noise_scale, self.nv)
        return qpos, qvel

    def observe(self, states: np.ndarray) -> np.ndarray:
        """``(B, 17)``: torso height, pitch and joint angles, then ``clip(qd, -10, 10)``."""
        # q[1:] then qd lie side by side in the state: one clip (unbounded on q) copies them
        observation = np.clip(states[:, self._q.start + 1 : self._v.stop], *self._clip)
        observation[:, 0] += TORSO_HEIGHT
        return observation

    def reward(self, before, after, actions) -> np.ndarray:
        """Forward velocity plus 1 minus ``1e-3 * sum(a^2)``."""
        x = self._q.start  # the root's x coordinate
        velocity = (after[:, x] - before[:, x]) / self.dt
        return velocity + 1.0 - CTRL_COST * np.square(actions).sum(axis=1)

    def done(self, states: np.ndarray) -> np.ndarray:
        """The torso height leaves ``(0.8, 2.0)`` or its pitch ``(-1, 1)``."""
        return _unhealthy(*_height_pitch(states[:, self._q].T))

    def feet_contact(self, states, sensors: np.ndarray) -> np.ndarray:
        """``(B, 2)`` 1.0 where a foot capsule's signed distance to the floor is at most 0."""
        del states
        per_foot = sensors.reshape(len(sensors), len(FEET), 2, 3)
        centre_z, axis_z = per_foot[:, :, 0, 2], per_foot[:, :, 1, 2]
        distance = centre_z - self._half_length * np.abs(axis_z) - self._radius
        return (distance <= 0.0).astype(np.float64)

    state_descriptor = feet_contact


def _walker_xml() -> str:
    import importlib.util
    import os

    origin = importlib.util.find_spec("brax").submodule_search_locations[0]
    return os.path.join(origin, "envs", "assets", "walker2d.xml")


def walker_bounds(episode_length: int) -> dict:
    """Spec fields that depend on the episode length.

    The forward velocity is unbounded, so the fitness is too; the QD offset is QDax's 1.413 per
    step.
    """
    return {
        "episode_length": episode_length,
        "fitness_bounds": (-np.inf, np.inf),
        "qd_offset": OFFSET_PER_STEP * episode_length,
    }


def _rotate(vector: jax.Array, quaternion: jax.Array) -> jax.Array:
    """Rotates ``(..., 3)`` vectors by ``(w, x, y, z)`` unit quaternions ``(..., 4)``."""
    w, axis = quaternion[..., :1], quaternion[..., 1:]
    twice_cross = 2.0 * jnp.cross(axis, vector)
    return vector + w * twice_cross + jnp.cross(axis, twice_cross)


def foot_floor_distance(
    link_pos: jax.Array,
    link_rot: jax.Array,
    geom_pos: jax.Array,
    geom_quat: jax.Array,
    radius: jax.Array,
    half_length: jax.Array,
) -> jax.Array:
    """Signed distances between capsules and the floor plane ``z = 0``.

    Args:
        link_pos: ``(F, 3)`` world positions of the links that carry the capsules.
        link_rot: ``(F, 4)`` their world orientations (``w, x, y, z``).
        geom_pos: ``(F, 3)`` capsule centres in the link frames.
        geom_quat: ``(F, 4)`` capsule orientations in the link frames (axis along local z).
        radius: ``(F,)`` capsule radii.
        half_length: ``(F,)`` half-lengths of the capsule axes.

    Returns:
        ``(F,)``: the height of the lower end of each axis minus the radius.
    """
    # only heights are needed: the third row of each link's rotation matrix
    w, x, y, z = (link_rot[..., i] for i in range(4))
    third_row = jnp.stack(
        [2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y)]
    )
    third_row = jnp.moveaxis(third_row, 0, -1)
    local_axis = _rotate(jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), geom_pos.shape), geom_quat)
    centre_z = link_pos[..., 2] + jnp.sum(third_row * geom_pos, axis=-1)
    axis_z = jnp.sum(third_row * local_axis, axis=-1)
    lowest = centre_z - half_length * jnp.abs(axis_z)
    return lowest - radius


def _brax_simulation(spec: TaskSpec, pipeline: str, noise_scale: float):
    """The Walker's ``simulate(params, keys)`` on the Brax ``pipeline``."""
    env = brax_backend.make_env("walker2d", pipeline, reset_noise_scale=noise_scale)
    model = env.sys.mj_model
    geoms = np.array([model.geom(name).id for name in FEET])
    links = jnp.asarray(model.geom_bodyid[geoms] - 1)  # Brax links skip the world body
    geom_pos = jnp.asarray(model.geom_pos[geoms], jnp.float32)
    geom_quat = jnp.asarray(model.geom_quat[geoms], jnp.float32)
    radius = jnp.asarray(model.geom_size[geoms, 0], jnp.float32)
    half_length = jnp.asarray(model.geom_size[geoms, 1], jnp.float32)

    def feet_contact(state):
        x = state.pipeline_state.x
        distance = foot_floor_distance(
            x.pos[links], x.rot[links], geom_pos, geom_quat, radius, half_length
        )
        return (distance <= 0.0).astype(jnp.float32)

    def reward(previous, state):
        # the forward velocity from the rootx coordinate (see brax_backend.rollout)
        forward = (state.pipeline_state.q[0] - previous.pipeline_state.q[0]) / env.dt
        return forward + state.metrics["reward_healthy"] + state.metrics["reward_ctrl"]

    def simulate(params, keys):
        if keys is None:  # deterministic variant: the reset draws nothing that matters
            keys = jax.random.split(jax.random.key(0), params.shape[0])
        return brax_backend.rollout(
            env,
            WALKER_POLICY,
            params,
            keys,
            episode_length=spec.episode_length,
            reward_fn=reward,
            descriptor_fn=feet_contact,
            done_fn=lambda s: _unhealthy(*_height_pitch(s.pipeline_state.q)).astype(jnp.float32),
            average_descriptor=True,
        )

    return simulate


WALKER = PhysicsTask(
    name="walker",
    title="Walker",
    bounds=walker_bounds,
    brax_simulation=_brax_simulation,
    mujoco_model=WalkerModel,
    policy=WALKER_POLICY,
    reset_noise=RESET_NOISE_SCALE,
    average_descriptor=True,
    descriptor_reads_sensors=True,
)
"""The Walker's definition, and its factory (default episode length 1000; every pipeline)."""

make_walker = WALKER
"""Builds a Walker task: ``make_walker(spec, *, episode_length, pipeline, backend, threads)``
(see :meth:`~uqd_envs.tasks._physics.PhysicsTask.__call__`)."""
