"""Hexapod omni-directional: our own MJCF model, an open-loop controller.

See docs/methodology.md: Hexapod.

The model (``uqd_envs/assets/hexapod.xml``) is a 5 kg box base with six three-link legs, 18 hinge
joints held by position actuators, and contacts between the floor and the feet or the base only.

**Controller** (Cully et al. 2015): 36 genes in ``[0, 1]``, 6 per leg: ``(a, phi, tau)`` of the
hip, then ``(a, phi, tau)`` of the second joint. One joint's signal over a period of 1 s is 100
samples: ``+a`` for the first ``floor(100 tau)`` samples and ``-a`` for the others, smoothed by a
circular convolution with a normalised Gaussian kernel (half-width 10 samples, sigma 10/3) and
rotated left by ``floor(100 phi)`` samples. The hip target is ``0.5 * signal * pi / 4`` (within the
+-22.5 degree hip range), the second joint's ``signal * pi / 4`` (+-45 degrees) and the third
joint's minus the second's, which keeps the tibia vertical for our joint axes. At time ``t`` the
targets are sample ``floor(100 t) mod 100``; a control step of 0.02 s advances two samples. Genes
outside ``[0, 1]`` are clipped. A zero-amplitude genome stands still.

**Fitness**: the accumulated orientation error ``-sum_t |wrap(psi_t - beta_t)|`` over the 250
control steps (5 s), where ``psi_t`` is the base yaw (the z angle of the x-y'-z'' Euler
decomposition) and ``beta_t = wrap(2 atan2(y_t, x_t))`` the heading, at the base position, of the
circular arc from the origin tangent to the x axis. Each step costs at most ``pi``, so the fitness
lies in ``[-pi L, 0]`` and the QD offset is ``3.6 L`` (900 for 250 steps, as the paper).

**Descriptor**: the final base ``xy``, clipped to ``[-2, 2]^2``.

**Noise**: the simulation is deterministic; fitness and each descriptor dimension get additive
``0.05 N(0, 1)`` noise (the paper's setting), drawn from the individual's key by the task.

Unlike the authors' code, the episode never terminates early: with a negative per-step reward,
masking the steps after a fall would reward falling.

**Closed loop** (``hexapod-closed-loop-v0``, the Extract-QD and trade-off papers' Hexapod): the
same model, reward, descriptor and episode, driven by an MLP 48 -> 8 (ReLU) -> 18 (tanh) of 554
genes (:data:`CLOSED_LOOP_POLICY`) whose outputs are scaled to the joint ranges (hip +-22.5
degrees, the others +-45 degrees; the authors' Brax-v1 actuators read them as degrees, so their
targets stayed within +-1 degree). The observation (:func:`closed_loop_observation`, 48 values)
is the base position, its x-y'-z'' Euler angles, the 18 joint angles, the base linear and
angular velocities and the 18 joint velocities. Its actuators are limited to +-50 N m
(:func:`limit_actuator_forces`). The uncertainty is the reset noise: each joint
angle starts at ``U(+-0.05)`` rad (velocities zero); the deterministic variant starts at rest.
There is no outcome noise.
"""

from __future__ import annotations

import importlib.resources
import math

import jax
import jax.numpy as jnp
import numpy as np

from uqd_envs.backends import brax as brax_backend
from uqd_envs.policies import MLPPolicy
from uqd_envs.spec import TaskSpec
from uqd_envs.tasks._physics import PhysicsTask

__all__ = [
    "CLOSED_LOOP_POLICY",
    "HEXAPOD",
    "HEXAPOD_CLOSED_LOOP",
    "HEXAPOD_XML",
    "HexapodClosedLoopModel",
    "HexapodModel",
    "JOINT_HALF_RANGES",
    "NUM_GENES",
    "PERIOD_SAMPLES",
    "closed_loop_observation",
    "closed_loop_reset",
    "euler_angles",
    "hexapod_bounds",
    "hexapod_targets",
    "limit_actuator_forces",
    "make_hexapod",
    "make_hexapod_closed_loop",
    "orientation_error",
    "yaw",
]

HEXAPOD_XML = importlib.resources.files("uqd_envs") / "assets" / "hexapod.xml"
NUM_LEGS = 6
NUM_GENES = 36
PERIOD_SAMPLES = 100  # samples of the controller's 1 s period
KERNEL_HALF_WIDTH = 10
KERNEL_SIGMA = 10.0 / 3.0
CONTROL_DT = 0.02
SUBSTEPS = 5  # physics steps of 0.004 s per control step
BOX = 2.0
ERROR_OFFSET_PER_STEP = 3.6  # > pi, so every filled cell adds a positive amount
# Brax's positional pipeline blows up on this model (NaN within 5 s, even at 1 ms steps) and the
# generalized pipeline's contacts let it slide tens of metres in 5 s: both are refused.
HEXAPOD_PIPELINES = ("spring", "mjx")
CLOSED_LOOP_POLICY = MLPPolicy((48, 8, 18))
JOINT_HALF_RANGES = np.tile(np.array([math.pi / 8, math.pi / 4, math.pi / 4], np.float32), NUM_LEGS)
"""``(18,)`` float32: the half ranges of the joints in actuator order (per leg: hip, second,
third), by which the closed-loop policy's tanh outputs are scaled."""
CLOSED_LOOP_RESET_NOISE = 0.05  # rad, U(+-0.05) on each joint angle
CLOSED_LOOP_FORCE_LIMIT = 50.0
"""N m: the closed-loop Hexapod's actuator force limit (see :func:`limit_actuator_forces`)."""


def limit_actuator_forces(model) -> None:
    """Limits every actuator of a compiled Hexapod ``MjModel`` to ``+-50`` N m (in place).

    The closed-loop policies' targets may jump across a joint's whole range from one 20 ms
    control step to the next, which drives the position servos (kp 200 N m / rad) at up to 314
    N m: MuJoCo's and MJX's Euler integration then blow up on every random policy (64 of 64
    measured on each, NaN within 5 s). With the limit none does, and a leg still holds several
    times the robot's weight. The open-loop task keeps the unlimited model it was calibrated on.
    """
    model.actuator_forcelimited[:] = 1
    model.actuator_forcerange[:] = (-CLOSED_LOOP_FORCE_LIMIT, CLOSED_LOOP_FORCE_LIMIT)


def hexapod_bounds(episode_length: int) -> dict:
    """Spec fields that depend on the episode length."""
    return {
        "episode_length": episode_length,
        "fitness_bounds": (-math.pi * episode_length, 0.0),
        "qd_offset": ERROR_OFFSET_PER_STEP * episode_length,
    }


def _xp(x):
    """The array namespace: ``numpy`` for numpy arrays (MuJoCo backend), else ``jax.numpy``."""
    return np if isinstance(x, np.ndarray) else jnp


def _wrap(angle):
    xp = _xp(angle)
    return xp.arctan2(xp.sin(angle), xp.cos(angle))


def yaw(quaternion: jax.Array) -> jax.Array:
    """The z angle of the x-y'-z'' Euler decomposition of quaternions ``(..., 4)`` (w, x, y, z).

    Works on numpy arrays too.
    """
    w, x, y, z = (quaternion[..., i] for i in range(4))
    return _xp(quaternion).arctan2(2.0 * (w * z - x * y), w * w + x * x - y * y - z * z)


def orientation_error(position: jax.Array, quaternion: jax.Array) -> jax.Array:
    """``|wrap(psi - beta)|`` for base positions ``(..., 2+)`` and orientations ``(..., 4)``.

    ``beta = wrap(2 atan2(y, x))`` is the heading, at ``(x, y)``, of the circular arc that starts at
    the origin tangent to the x axis. Works on numpy arrays too.
    """
    xp = _xp(position)
    heading = _wrap(2.0 * xp.arctan2(position[..., 1], position[..., 0]))
    return xp.abs(_wrap(yaw(quaternion) - heading))


def euler_angles(quaternion):
    """The x-y'-z'' Euler angles ``(..., 3)`` of quaternions ``(..., 4)`` (w, x, y, z).

    The rotation is ``R_x(a) R_y(b) R_z(c)``; ``c`` is :func:`yaw`. Works on numpy arrays too.
    """
    xp = _xp(quaternion)
    w, x, y, z = (quaternion[..., i] for i in range(4))
    roll = xp.arctan2(2.0 * (w * x - y * z), w * w - x * x - y * y + z * z)
    pitch = xp.arcsin(xp.clip(2.0 * (x * z + w * y), -1.0, 1.0))
    return xp.stack([roll, pitch, yaw(quaternion)], axis=-1)


def closed_loop_observation(q, qd):
    """The closed-loop policy's 48 inputs from ``q (..., 25)`` and ``qd (..., 24)``.

    The base position, its Euler angles, the joint angles, then ``qd`` (base linear and angular
    velocities, joint velocities). Works on numpy arrays too.
    """
    xp = _xp(q)
    return xp.concatenate([q[..., :3], euler_angles(q[..., 3:7]), q[..., 7:], qd], axis=-1)


def _smoothing_kernel() -> jax.Array:
    offsets = jnp.arange(-KERNEL_HALF_WIDTH, KERNEL_HALF_WIDTH + 1, dtype=jnp.float32)
    kernel = jnp.exp(-0.5 * (offsets / KERNEL_SIGMA) ** 2)
    return kernel / kernel.sum()


def hexapod_targets(params: jax.Array) -> jax.Array:
    """One period of the 18 joint targets (radians) of each genome.

    Args:
        params: float32 ``(B, 36)``, 6 genes per leg: ``(a, phi, tau)`` of the hip, then of the
            second joint.

    Returns:
        float32 ``(B, 100, 18)``: sample ``s`` of the period for the joints in actuator order
        (per leg: hip, second, third).
    """
    genes = jnp.clip(params, 0.0, 1.0).reshape(params.shape[0], NUM_LEGS, 2, 3)
    amplitude, phase, duty = genes[..., 0], genes[..., 1], genes[..., 2]
    samples = jnp.arange(PERIOD_SAMPLES)
    high = samples < jnp.floor(duty[..., None] * PERIOD_SAMPLES)
    top_hat = jnp.where(high, amplitude[..., None], -amplitude[..., None])  # (B, 6, 2, P)
    offsets = jnp.arange(-KERNEL_HALF_WIDTH, KERNEL_HALF_WIDTH + 1)
    window = (samples[:, None] + offsets[None, :]) % PERIOD_SAMPLES  # (P, 21)
    smooth = jnp.einsum("...pk,k->...p", top_hat[..., window], _smoothing_kernel())
    shift = jnp.floor(phase * PERIOD_SAMPLES).astype(jnp.int32)
    rotated = jnp.take_along_axis(smooth, (samples + shift[..., None]) % PERIOD_SAMPLES, axis=-1)
    hip = 0.5 * rotated[:, :, 0] * (jnp.pi / 4)
    lift = rotated[:, :, 1] * (jnp.pi / 4)
    joints = jnp.stack([hip, lift, -lift], axis=2)  # (B, 6, 3, P)
    return joints.reshape(params.shape[0], 3 * NUM_LEGS, PERIOD_SAMPLES).transpose(0, 2, 1)


def _brax_simulation(spec: TaskSpec, pipeline: str, noise_scale: float):
    """The open-loop Hexapod's ``simulate(params, keys)`` on the Brax ``pipeline``."""
    del noise_scale  # the open-loop Hexapod has no reset noise
    system = brax_backend.load_system(HEXAPOD_XML, pipeline)
    samples_per_step = round(CONTROL_DT * PERIOD_SAMPLES)

    def simulate(params, keys):
        del keys  # the simulation is deterministic; the task adds the declared noise
        fitness, position = brax_backend.rollout_open_loop(
            system,
            pipeline,
            hexapod_targets(params),
            episode_length=spec.episode_length,
            substeps=SUBSTEPS,
            samples_per_step=samples_per_step,
            # the free joint's coordinates: base position q[0:3] and orientation q[3:7]
            reward_fn=lambda s: -orientation_error(s.q[:2], s.q[3:7]),
            descriptor_fn=lambda s: s.q[:2],
        )
        return fitness, jnp.clip(position, -BOX, BOX)

    return simulate


class HexapodModel:
    """The Hexapod on MuJoCo C and the task's per-step quantities (numpy).

    Shared by the MuJoCo backend and the Gymnasium environment. Row-wise functions take
    full-physics states ``(B, S)``; the base pose is the free joint's ``q[0:7]``.
    """

    substeps = SUBSTEPS

    def __init__(self) -> None:
        import mujoco

        from uqd_envs.backends import mujoco as mujoco_backend

        model = mujoco.MjModel.from_xml_path(str(HEXAPOD_XML))
        self.model = mujoco_backend.configure_model(model)
        self.dt = self.model.opt.timestep * SUBSTEPS
        self.init_q = np.asarray(self.model.qpos0, np.float64)
        self._q, self._v = mujoco_backend.state_slices(self.model)

    def reset_qpos_qvel(self, rng: np.random.Generator, noise_scale: float):
        """The rest pose; the Hexapod has no reset noise (``noise_scale`` must be 0)."""
        del rng
        if noise_scale:
            raise ValueError(f"the Hexapod has no reset noise, got noise_scale={noise_scale}")
        return self.init_q.copy(), np.zeros(self.model.nv)

    def observe(self, states: np.ndarray) -> np.ndarray:
        """``(B, 47)``: base height, orientation, joint angles, then velocities (a view)."""
        return states[:, self._q.start + 2 : self._v.stop]  # q[2:] then qd, side by side

    def reward(self, before, after, actions) -> np.ndarray:
        """Minus the orientation error of the base after the step."""
        del before, actions
        q = after[:, self._q]
        return -orientation_error(q[:, :2], q[:, 3:7])

    def done(self, states: np.ndarray) -> np.ndarray:
        """Never: the Hexapod's episodes run their full length."""
        return np.zeros(len(states), dtype=bool)

    def position(self, states: np.ndarray, sensors=None) -> np.ndarray:
        """The base ``xy``, clipped to the box."""
        del sensors
        return np.clip(states[:, self._q][:, :2], -BOX, BOX)

    state_descriptor = position


_host_targets = jax.jit(hexapod_targets)
""":func:`hexapod_targets` compiled for the MuJoCo backend's host loop: one program per batch
size, shared by every Hexapod task of the process (op by op, each of its ~20 operations would be
compiled for every new batch size and dispatched on every call)."""


def _mujoco_simulation(task, spec: TaskSpec, noise_scale: float, threads):
    """The open-loop Hexapod's ``simulate(params, keys)`` on the MuJoCo backend."""
    from uqd_envs.backends import mujoco as mujoco_backend

    del noise_scale  # the open-loop Hexapod has no reset noise
    hexapod = task.mujoco_model()
    simulator = mujoco_backend.BatchSimulator(hexapod.model, threads)
    samples_per_step = round(CONTROL_DT * PERIOD_SAMPLES)

    def simulate(params, keys):
        del keys  # deterministic simulation
        # (B, P, 18)
        table = np.asarray(_host_targets(jnp.asarray(params, jnp.float32)), np.float64)
        start = hexapod.reset_qpos_qvel(None, 0.0)
        states = simulator.initial_states(*(np.tile(x, (len(table), 1)) for x in start))
        result = mujoco_backend.run_episodes(
            simulator,
            states,
            episode_length=spec.episode_length,
            substeps=SUBSTEPS,
            controller=lambda step, _, rows: table[
                rows, (step * samples_per_step) % PERIOD_SAMPLES
            ],
            reward_fn=hexapod.reward,
            done_fn=hexapod.done,
            descriptor_fn=hexapod.position,
        )
        return result.fitness.astype(np.float32), result.descriptor.astype(np.float32)

    return simulate


def closed_loop_reset(init_q: jax.Array, key: jax.Array | None, noise_scale: float):
    """The closed-loop Hexapod's initial ``(q, qd)`` on Brax: ``U(+-noise_scale)`` on the joints.

    Args:
        init_q: ``(25,)`` the rest pose (base position and orientation, then 18 joint angles).
        key: The individual's reset key; ``None`` (the deterministic variant) starts at rest.
        noise_scale: Half-width of the uniform noise on each joint angle (rad).
    """
    if key is None:
        return init_q, jnp.zeros(init_q.shape[0] - 1)
    joints = jax.random.uniform(key, (init_q.shape[0] - 7,), minval=-1.0, maxval=1.0)
    return init_q.at[7:].add(noise_scale * joints), jnp.zeros(init_q.shape[0] - 1)


class HexapodClosedLoopModel(HexapodModel):
    """The closed-loop Hexapod on MuJoCo C: joint reset noise and the policy's 48 observations.

    Shared by the MuJoCo backend and the Gymnasium environment.
    """

    action_scale = JOINT_HALF_RANGES

    def __init__(self) -> None:
        super().__init__()
        limit_actuator_forces(self.model)

    def reset_qpos_qvel(self, rng: np.random.Generator, noise_scale: float):
        """The rest pose with ``U(+-noise_scale)`` added to the 18 joint angles; zero velocity."""
        qpos = self.init_q.copy()
        qpos[7:] += rng.uniform(-noise_scale, noise_scale, self.model.nq - 7)
        return qpos, np.zeros(self.model.nv)

    def observe(self, states: np.ndarray) -> np.ndarray:
        """``(B, 48)``: see :func:`closed_loop_observation`."""
        return closed_loop_observation(states[:, self._q], states[:, self._v])


def _closed_loop_brax_simulation(spec: TaskSpec, pipeline: str, noise_scale: float):
    """The closed-loop Hexapod's ``simulate(params, keys)`` on the Brax ``pipeline``."""
    system = brax_backend.load_system(HEXAPOD_XML, pipeline, edit_model=limit_actuator_forces)
    scale = jnp.asarray(JOINT_HALF_RANGES)
    policy = CLOSED_LOOP_POLICY

    def reset(key):
        return closed_loop_reset(system.init_q, key, noise_scale)

    def simulate(params, keys):
        fitness, position = brax_backend.rollout_system(
            system,
            pipeline,
            jax.vmap(policy.unflatten)(params),
            keys,
            episode_length=spec.episode_length,
            substeps=SUBSTEPS,
            reset_fn=reset,
            controller=lambda layers, s, _: (
                scale * policy.apply_layers(layers, closed_loop_observation(s.q, s.qd))
            ),
            reward_fn=lambda s: -orientation_error(s.q[:2], s.q[3:7]),
            descriptor_fn=lambda s: s.q[:2],
        )
        return fitness, jnp.clip(position, -BOX, BOX)

    return simulate


_HEXAPOD_OPTIONS = {
    "title": "Hexapod",
    "bounds": hexapod_bounds,
    "pipelines": HEXAPOD_PIPELINES,
    "pipelines_note": " (Brax's positional pipeline blows up on this model and the generalized "
    "pipeline lets it slide tens of metres in 5 s)",
}

HEXAPOD = PhysicsTask(
    name="hexapod",
    brax_simulation=_brax_simulation,
    mujoco_model=HexapodModel,
    mujoco_simulation=_mujoco_simulation,
    **_HEXAPOD_OPTIONS,
)
"""The open-loop Hexapod's definition, and its factory (control steps of 0.02 s, default 250;
the pipelines ``"spring"`` and ``"mjx"``; on MuJoCo with the model's own solver settings and
MuJoCo's default iteration limits)."""

HEXAPOD_CLOSED_LOOP = PhysicsTask(
    name="hexapod-closed-loop",
    brax_simulation=_closed_loop_brax_simulation,
    mujoco_model=HexapodClosedLoopModel,
    policy=CLOSED_LOOP_POLICY,
    action_scale=JOINT_HALF_RANGES,
    reset_noise=CLOSED_LOOP_RESET_NOISE,
    **_HEXAPOD_OPTIONS,
)
"""The closed-loop Hexapod's definition (an MLP policy, reset noise on the joints), and its
factory."""

make_hexapod = HEXAPOD
"""Builds a Hexapod task: ``make_hexapod(spec, *, episode_length, pipeline, backend, threads)``
(see :meth:`~uqd_envs.tasks._physics.PhysicsTask.__call__`)."""

make_hexapod_closed_loop = HEXAPOD_CLOSED_LOOP
"""Builds a closed-loop Hexapod task (see :meth:`~uqd_envs.tasks._physics.PhysicsTask.__call__`)."""
