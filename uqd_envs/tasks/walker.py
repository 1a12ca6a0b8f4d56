"""Walker uni-directional (spec 0.2 and 4.3) on the Brax backend.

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
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from uqd_envs import _validation
from uqd_envs.backends import brax as brax_backend
from uqd_envs.policies import MLPPolicy
from uqd_envs.spec import TaskSpec
from uqd_envs.task import Task

__all__ = ["FEET", "WALKER_POLICY", "foot_floor_distance", "make_walker", "walker_bounds"]

WALKER_POLICY = MLPPolicy((17, 8, 6))
FEET = ("foot_geom", "foot_left_geom")
RESET_NOISE_SCALE = 0.005
OFFSET_PER_STEP = 1.413  # QDax's reward offset for walker2d_uni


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


def _quat_mul(a: jax.Array, b: jax.Array) -> jax.Array:
    aw, ax, ay, az = (a[..., i] for i in range(4))
    bw, bx, by, bz = (b[..., i] for i in range(4))
    return jnp.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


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
    centre = link_pos + _rotate(geom_pos, link_rot)
    axis = _rotate(
        jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), geom_pos.shape), _quat_mul(link_rot, geom_quat)
    )
    lowest = centre[..., 2] - half_length * jnp.abs(axis[..., 2])
    return lowest - radius


def make_walker(
    spec: TaskSpec, *, episode_length: int | None = None, pipeline: str = "spring"
) -> Task:
    """Builds a Walker task.

    Args:
        spec: The registered spec.
        episode_length: Control steps (default ``spec.episode_length``, 1000); the QD offset
            follows it.
        pipeline: Brax pipeline: ``"spring"`` (default), ``"mjx"``, ``"positional"`` or
            ``"generalized"``.
    """
    options: dict[str, object] = {}
    changes: dict[str, object] = {}
    if episode_length is not None:
        episode_length = _validation.as_positive_int("episode_length", episode_length)
        options["episode_length"] = episode_length
        changes.update(walker_bounds(episode_length))
    if pipeline != "spring":
        options["pipeline"] = pipeline
        changes["backends"] = (f"brax-{pipeline}",)
    spec = dataclasses.replace(spec, **changes)
    noise_scale = 0.0 if spec.deterministic_simulation else RESET_NOISE_SCALE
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

    def simulate(params, keys):
        if keys is None:  # deterministic variant: the reset draws nothing that matters
            keys = jax.random.split(jax.random.key(0), params.shape[0])
        return brax_backend.rollout(
            env,
            WALKER_POLICY,
            params,
            keys,
            episode_length=spec.episode_length,
            reward_fn=lambda s: s.reward,
            descriptor_fn=feet_contact,
            average_descriptor=True,
        )

    return Task(spec, simulate, init_fn=WALKER_POLICY.init, options=options)
