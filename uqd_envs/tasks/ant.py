"""Ant omni-directional (docs/methodology.md: Ant) on the Brax backend.

Brax's ``ant`` model (``brax/envs/assets/ant.xml``, loaded by ``brax.envs``), 0.05 s control steps,
an MLP policy 27 -> 8 (ReLU) -> 8 (tanh) of 296 genes. Per step, the reward is the survival bonus
1 minus ``0.5 * sum(a^2)``, with no forward term, summed until the torso height leaves
``(0.2, 1.0)``. The descriptor is the final torso ``xy``, clipped to ``[-30, 30]^2``. The
uncertainty is Brax's reset noise, drawn from the individual's key: ``q += U(+-0.1)`` on all 15
position coordinates and ``qd = 0.1 N(0, 1)`` on all 14 velocities. The deterministic variant
resets without noise.

With ``backend="mujoco"`` the same model (Brax's compiled ``ant.xml``, with the integration
settings of Brax's MJX pipeline: 0.01 s steps, 5 per control step) runs on MuJoCo C
(:mod:`uqd_envs.backends.mujoco`); the reset noise is then drawn on the host by
``numpy.random.default_rng(seed)``, the seed being the individual's key
(:func:`~uqd_envs.backends.mujoco.seeds_from_keys`), exactly as the Gymnasium environment
``UncertainAnt-v0`` draws it after ``reset(seed=seed)``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from uqd_envs.backends import brax as brax_backend
from uqd_envs.policies import MLPPolicy
from uqd_envs.spec import TaskSpec
from uqd_envs.tasks._physics import PhysicsTask

__all__ = ["ANT", "ANT_POLICY", "AntModel", "ant_bounds", "make_ant"]

ANT_POLICY = MLPPolicy((27, 8, 8))
BOX = 30.0
RESET_NOISE_SCALE = 0.1
HEALTHY_Z = (0.2, 1.0)
CTRL_COST = 0.5


def _unhealthy(z):
    """The torso height ``z`` (its free-joint coordinate) leaves ``(0.2, 1.0)``."""
    return (z < HEALTHY_Z[0]) | (z > HEALTHY_Z[1])


class AntModel:
    """The Ant on MuJoCo C: Brax's compiled model and the task's per-step quantities (numpy).

    Shared by the MuJoCo backend and the Gymnasium environment, so that both simulate, observe
    and score the Ant the same way. Row-wise functions take full-physics states ``(B, S)``.
    """

    def __init__(self) -> None:
        from uqd_envs.backends import mujoco as mujoco_backend

        env = brax_backend.make_env("ant", "mjx")
        self.model = mujoco_backend.configure_model(env.sys.mj_model, env.sys.opt)
        self.substeps = int(env._n_frames)
        self.dt = self.model.opt.timestep * self.substeps
        self.init_q = np.asarray(env.sys.init_q, np.float64)
        self.nq, self.nv = self.model.nq, self.model.nv
        self._q, self._v = mujoco_backend.state_slices(self.model)

    def reset_qpos_qvel(self, rng: np.random.Generator, noise_scale: float):
        """Brax's reset: ``q = init_q + U(+-s)``, ``qd = s N(0, 1)`` (q drawn first)."""
        low, high = -noise_scale, noise_scale
        qpos = self.init_q + rng.uniform(low, high, self.nq)
        qvel = noise_scale * rng.standard_normal(self.nv)
        return qpos, qvel

    def observe(self, states: np.ndarray) -> np.ndarray:
        """``(B, 27)``: ``q[2:]`` then ``qd`` (a view into ``states``)."""
        return states[:, self._q.start + 2 : self._v.stop]  # q[2:] then qd, side by side

    def reward(self, before, after, actions) -> np.ndarray:
        """Survival 1 minus ``0.5 * sum(a^2)``."""
        del before, after
        return 1.0 - CTRL_COST * np.sum(np.square(actions), axis=1)

    def done(self, states: np.ndarray) -> np.ndarray:
        """The torso height leaves ``(0.2, 1.0)``."""
        return _unhealthy(states[:, self._q.start + 2])

    def position(self, states: np.ndarray, sensors=None) -> np.ndarray:
        """The torso ``xy``, clipped to the box."""
        del sensors
        return np.clip(states[:, self._q][:, :2], -BOX, BOX)

    state_descriptor = position


def ant_bounds(episode_length: int) -> dict:
    """Spec fields that depend on the episode length: reward per step in ``[-3, 1]``."""
    return {
        "episode_length": episode_length,
        "fitness_bounds": (-3.0 * episode_length, 1.0 * episode_length),
        "qd_offset": 3.0 * episode_length,
    }


def _brax_simulation(spec: TaskSpec, pipeline: str, noise_scale: float):
    """The Ant's ``simulate(params, keys)`` on the Brax ``pipeline``."""
    env = brax_backend.make_env("ant", pipeline, reset_noise_scale=noise_scale)

    def simulate(params, keys):
        if keys is None:  # deterministic variant: the reset draws nothing that matters
            keys = jax.random.split(jax.random.key(0), params.shape[0])
        fitness, position = brax_backend.rollout(
            env,
            ANT_POLICY,
            params,
            keys,
            episode_length=spec.episode_length,
            reward_fn=lambda _, s: s.metrics["reward_survive"] + s.metrics["reward_ctrl"],
            descriptor_fn=lambda s: s.pipeline_state.q[:2],  # the free joint: torso xy
            done_fn=lambda s: _unhealthy(s.pipeline_state.q[2]).astype(jnp.float32),
        )
        return fitness, jnp.clip(position, -BOX, BOX)

    return simulate


ANT = PhysicsTask(
    name="ant",
    title="Ant",
    bounds=ant_bounds,
    brax_simulation=_brax_simulation,
    mujoco_model=AntModel,
    policy=ANT_POLICY,
    reset_noise=RESET_NOISE_SCALE,
)
"""The Ant's definition, and its factory (default episode length 250; every pipeline)."""

make_ant = ANT
"""Builds an Ant task: ``make_ant(spec, *, episode_length, pipeline, backend, threads)`` (see
:meth:`~uqd_envs.tasks._physics.PhysicsTask.__call__`)."""
