"""Gymnasium environments of the uqdbench tasks, registered when :mod:`uqd_envs` is imported.

``gymnasium.make("uqd_envs:UncertainAnt-v0")`` works without a prior import (Gymnasium imports
``uqd_envs`` first). Every task has a noisy and a ``Deterministic`` variant:

| id | action | episode |
|---|---|---|
| ``UncertainArm-v0`` | the 8 joint values in ``[0, 1]`` | one step |
| ``UncertainHexapod-v0`` | the 18 target joint angles (rad) | 250 steps of 0.02 s |
| ``UncertainWalker-v0`` | 6 motor commands in ``[-1, 1]`` | 1000 steps of 0.008 s |
| ``UncertainAnt-v0`` | 8 motor commands in ``[-1, 1]`` | 250 steps of 0.05 s |
| ``UncertainSphere-v0``, ``UncertainRastrigin-v0`` | the 8 genes in ``[0, 1]`` | one step |
| ``UncertainDirect*-v0`` (the five direct-mapping tasks) | the 3 genes in ``[0, 1]`` | one step |

The synthetic ones (:class:`UncertainTaskEnv`) evaluate their registered task with a key drawn
from ``self.np_random``.

The physics environments simulate the MuJoCo backend's models with its step function, so that
they are the same simulation. All randomness comes from ``self.np_random`` after
``reset(seed=...)``: the reset noise of the Walker and the Ant, the outcome noise of the Arm and
the Hexapod.

**QD-info convention.** Every step's ``info`` holds ``"state_descriptor"``, the task's
per-step descriptor quantity (torso or base xy, foot contacts). At the end of an episode
(``terminated`` or ``truncated``) it also holds ``"descriptor"`` and ``"fitness"``: the
episode's descriptor and fitness as the task defines them. The fitness is the sum of the rewards
of the steps before termination (the reward of the terminating step is returned but, as in the
task, not counted); the noisy Arm and Hexapod add their outcome noise to the fitness and the
descriptor in ``info`` only, never to the per-step rewards.

A NaN or infinite action raises ``ValueError`` and leaves the episode as it was (MuJoCo would
otherwise zero the controls of that step and carry on).

The seed of the Gymnasium episode that matches individual ``i`` of a MuJoCo-backend evaluation
with keys ``keys`` is ``episode_seeds(keys)[i]``.
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import mujoco
import numpy as np
from gymnasium import spaces

__all__ = ["ENV_IDS", "UncertainTaskEnv", "episode_seeds", "register_gymnasium_envs"]

ENV_IDS = tuple(
    f"Uncertain{name}{variant}-v0"
    for name in (
        "Arm",
        "Hexapod",
        "Walker",
        "Ant",
        "Sphere",
        "Rastrigin",
        "DirectNoTradeOff",
        "DirectLinearTradeOff",
        "DirectAvoidablePeak",
        "DirectUnavoidablePeak",
        "DirectDeceptive",
    )
    for variant in ("", "Deterministic")
)


def episode_seeds(keys) -> list[int]:
    """The ``reset`` seeds that reproduce a MuJoCo-backend evaluation with these keys.

    Args:
        keys: ``(B,)`` the keys passed to ``task.evaluate``.

    Returns:
        ``B`` ints for ``env.reset(seed=...)``.
    """
    from uqd_envs.backends import mujoco as mujoco_backend
    from uqd_envs.task import SIMULATION_STREAM, subkeys

    return [int(s) for s in mujoco_backend.seeds_from_keys(subkeys(keys, SIMULATION_STREAM))]


class _RenderMixin:
    _renderer: mujoco.Renderer | None = None

    def _render_frame(self, model, state) -> np.ndarray:
        if self._renderer is None:
            self._renderer = mujoco.Renderer(model, height=240, width=320)
            self._render_data = mujoco.MjData(model)
        mujoco.mj_setState(model, self._render_data, state, mujoco.mjtState.mjSTATE_FULLPHYSICS)
        mujoco.mj_forward(model, self._render_data)
        camera = (
            "track" if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "track") >= 0 else -1
        )
        self._renderer.update_scene(self._render_data, camera=camera)
        return self._renderer.render()

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


class _PhysicsEnv(_RenderMixin, gymnasium.Env):
    """A physics task as a Gymnasium environment, on the MuJoCo backend's simulation."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"]}

    def __init__(
        self,
        *,
        deterministic: bool = False,
        episode_length: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        from uqd_envs import _validation
        from uqd_envs.backends import mujoco as mujoco_backend

        if episode_length is not None:
            self.spec_episode_length = _validation.as_positive_int("episode_length", episode_length)
        self.render_mode = render_mode
        self.deterministic = bool(deterministic)
        self._task_model = self._build_model()
        self._simulator = mujoco_backend.BatchSimulator(self._task_model.model, threads=1)
        self.metadata = {**self.metadata, "render_fps": round(1.0 / self._task_model.dt)}
        model = self._task_model.model
        self.action_space = self._action_space(model)
        size = len(self._observe(np.zeros((1, self._simulator.state_size)))[0])
        self.observation_space = spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self._state = None

    # hooks of the concrete environments
    def _build_model(self):
        raise NotImplementedError

    def _action_space(self, model) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (model.nu,), np.float32)

    def _observe(self, states: np.ndarray) -> np.ndarray:
        return self._task_model.observe(states)

    def _initial_state(self) -> np.ndarray:
        scale = 0.0 if self.deterministic else self._noise_scale
        qpos, qvel = self._task_model.reset_qpos_qvel(self.np_random, scale)
        return self._simulator.initial_states(qpos[None], qvel[None])

    def _state_descriptor(self, after: np.ndarray, sensors: np.ndarray) -> np.ndarray:
        return self._task_model.position(after, sensors)

    def _episode_descriptor(self) -> np.ndarray:
        return self._last

    def _final_outcome(self, fitness: float, descriptor: np.ndarray):
        return fitness, descriptor

    # the Gymnasium API
    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._state = self._initial_state()
        self._simulator.load(self._state)
        self._alive, self._fitness, self._steps = True, 0.0, 0
        self._last = self._state_descriptor(self._state, self._simulator.sensors())[0]
        self._summed, self._counted = np.zeros_like(self._last), 0
        obs = self._observe(self._state)[0].astype(np.float32)
        return obs, {"state_descriptor": self._last.copy()}

    def step(self, action):
        if self._state is None:
            raise RuntimeError("call reset() before step()")
        action = np.asarray(action, np.float64).reshape(1, -1)
        if action.shape[1] != self.action_space.shape[0]:
            raise ValueError(
                f"action must have {self.action_space.shape[0]} values, got {action.shape[1]}"
            )
        _check_finite_action(action)
        model = self._task_model
        after, sensors = self._simulator.step(action, model.substeps)
        reward = float(self._reward(self._state, after, action)[0])
        terminated = bool(self._done(after)[0]) or not np.isfinite(after).all()
        value = self._state_descriptor(after, sensors)[0]
        self._steps += 1
        if not terminated:
            self._fitness += reward
            self._last = value
            self._summed, self._counted = self._summed + value, self._counted + 1
        self._state = after
        truncated = self._steps >= self.spec_episode_length and not terminated
        info: dict[str, Any] = {"state_descriptor": value.copy()}
        if terminated or truncated:
            fitness, descriptor = self._final_outcome(self._fitness, self._episode_descriptor())
            info.update(fitness=fitness, descriptor=descriptor)
        obs = np.nan_to_num(self._observe(after)[0]).astype(np.float32)
        return obs, reward, terminated, truncated, info

    def _reward(self, before, after, action):
        return self._task_model.reward(before, after, action)

    def _done(self, after):
        return self._task_model.done(after)

    def render(self):
        if self.render_mode == "rgb_array" and self._state is not None:
            return self._render_frame(self._task_model.model, self._state[0])
        return None


def _check_finite_action(action: np.ndarray) -> None:
    """Refuses a NaN or infinite action.

    MuJoCo would replace the controls of such a step by zeros (with a warning) and the episode
    would carry on from a state no controller chose, so the step is refused instead; the
    environment's state is unchanged and the episode can go on with a valid action.
    """
    bad = np.flatnonzero(~np.isfinite(action.reshape(-1)))
    if bad.size:
        raise ValueError(
            f"action must be finite, but entries {bad.tolist()} are "
            f"{action.reshape(-1)[bad].tolist()}"
        )


class UncertainAntEnv(_PhysicsEnv):
    """The Ant task (``ant-v0``); reset noise ``q += U(+-0.1)``, ``qd = 0.1 N(0, 1)``."""

    spec_episode_length = 250
    _noise_scale = 0.1

    def _build_model(self):
        from uqd_envs.tasks.ant import AntModel

        return AntModel()


class UncertainWalkerEnv(_PhysicsEnv):
    """The Walker task (``walker-v0``); reset noise ``U(+-0.005)``; foot-contact descriptor."""

    spec_episode_length = 1000
    _noise_scale = 0.005

    def _build_model(self):
        from uqd_envs.tasks.walker import WalkerModel

        return WalkerModel()

    def _state_descriptor(self, after, sensors):
        return self._task_model.feet_contact(after, sensors)

    def _episode_descriptor(self):
        return self._summed / max(self._counted, 1)


class UncertainHexapodEnv(_PhysicsEnv):
    """The Hexapod task (``hexapod-v0``): the action is the 18 joint targets (radians).

    The periodic controller of the task lives outside: :func:`uqd_envs.tasks.hexapod.
    hexapod_targets` gives one period of targets per genome, sample ``(2 t) mod 100`` at step
    ``t``. The noisy variant adds ``0.05 N(0, 1)`` to the final fitness and descriptor.
    """

    spec_episode_length = 250
    _noise_scale = 0.0

    def _build_model(self):
        from uqd_envs.tasks.hexapod import HexapodModel

        return HexapodModel()

    def _action_space(self, model):
        low, high = model.actuator_ctrlrange.T.astype(np.float32)
        return spaces.Box(low, high, dtype=np.float32)

    def _final_outcome(self, fitness, descriptor):
        if self.deterministic:
            return fitness, descriptor
        fitness = fitness + 0.05 * self.np_random.standard_normal()
        return fitness, descriptor + 0.05 * self.np_random.standard_normal(descriptor.shape)


class UncertainArmEnv(gymnasium.Env):
    """The Arm task (``arm-v0``) as a one-step episode.

    The action is the 8 joint values in ``[0, 1]``; the observation is a constant zero; the
    reward is the fitness. The noisy variant adds ``0.01 N(0, 1)`` to the fitness and to each
    descriptor dimension, drawn from ``self.np_random``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(
        self,
        *,
        deterministic: bool = False,
        episode_length: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        if episode_length not in (None, 1):
            raise ValueError(
                f"episode_length: the Arm's episodes are one step, got {episode_length}"
            )
        if render_mode is not None and render_mode != "rgb_array":
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        self.deterministic = bool(deterministic)
        self.action_space = spaces.Box(0.0, 1.0, (8,), np.float32)
        self.observation_space = spaces.Box(0.0, 0.0, (1,), np.float32)
        self._angles = np.full(8, 0.5)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        self._angles = np.full(8, 0.5)
        return np.zeros(1, np.float32), {"state_descriptor": self._outcome(self._angles)[1]}

    @staticmethod
    def _outcome(angles: np.ndarray) -> tuple[float, np.ndarray]:
        from uqd_envs.tasks.arm import arm_kinematics

        fitness, descriptor = arm_kinematics(np.asarray(angles, np.float32)[None])
        return float(fitness[0]), np.asarray(descriptor[0], np.float64)

    def step(self, action):
        angles = np.asarray(action, np.float64).reshape(-1)
        if angles.shape != (8,):
            raise ValueError(f"action must have 8 values, got shape {angles.shape}")
        _check_finite_action(angles)
        self._angles = angles
        fitness, descriptor = self._outcome(angles)
        if not self.deterministic:
            fitness += 0.01 * self.np_random.standard_normal()
            descriptor = descriptor + 0.01 * self.np_random.standard_normal(2)
        info = {"state_descriptor": descriptor, "fitness": fitness, "descriptor": descriptor}
        return np.zeros(1, np.float32), fitness, True, False, info

    def render(self):
        if self.render_mode != "rgb_array":
            return None
        # a top view of the arm: the links as dots on a 64 x 64 canvas
        image = np.full((64, 64, 3), 255, np.uint8)
        theta = 2 * np.pi * np.clip(self._angles, 0.0, 1.0) - np.pi
        phi = np.cumsum(theta)
        joints = 0.5 + np.cumsum(np.stack([np.cos(phi), np.sin(phi)], 1), 0) / 16
        for x, y in np.vstack([[0.5, 0.5], joints]):
            image[min(int(63 * (1 - y)), 63), min(int(63 * x), 63)] = (200, 30, 30)
        return image


class UncertainTaskEnv(gymnasium.Env):
    """A one-shot task (no episode) as a one-step environment: the synthetic tasks.

    The action is a genotype in the task's genotype bounds; the observation is a constant zero;
    the reward is the fitness. The step evaluates the task itself (:meth:`uqd_envs.Task.evaluate`)
    with a key drawn from ``self.np_random``, so a seeded episode is reproducible and its outcome
    is a sample of the task's declared noise; the ``Deterministic`` variants evaluate the
    noiseless task.

    Args:
        task_id: A registered one-shot task (``episode_length`` ``None``).
        deterministic: Evaluate without the declared noise.
        episode_length: ``None`` or 1 (the episode is one step).
        render_mode: ``None`` or ``"rgb_array"`` (the descriptor as a dot in its box).
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 1}

    def __init__(
        self,
        task_id: str,
        *,
        deterministic: bool = False,
        episode_length: int | None = None,
        render_mode: str | None = None,
    ) -> None:
        import uqd_envs
        from uqd_envs.noise import NoNoise

        spec = uqd_envs.get_spec(task_id)
        if spec.episode_length is not None:
            raise ValueError(
                f"task_id: {task_id!r} has episodes of {spec.episode_length} steps; this "
                "environment takes one-shot tasks"
            )
        if episode_length not in (None, 1):
            raise ValueError(
                f"episode_length: {task_id}'s episodes are one step, got {episode_length}"
            )
        if render_mode is not None and render_mode != "rgb_array":
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.deterministic = bool(deterministic)
        self.task = uqd_envs.make(task_id, **({"noise": NoNoise()} if deterministic else {}))
        self.render_mode = render_mode
        low, high = spec.genotype_bounds
        self.action_space = spaces.Box(low, high, (spec.genotype_size,), np.float32)
        self.observation_space = spaces.Box(0.0, 0.0, (1,), np.float32)
        low, high = (np.asarray(side, np.float64) for side in spec.descriptor_bounds)
        self._descriptor = (low + high) / 2  # before the first step: the box centre

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        """Starts the one-step episode (``seed`` seeds the outcome noise)."""
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {"state_descriptor": self._descriptor.copy()}

    def step(self, action):
        """Evaluates the genotype ``action``; the episode ends at once."""
        import jax

        genotype = np.asarray(action, np.float64).reshape(-1)
        if genotype.shape != self.action_space.shape:
            raise ValueError(
                f"action must have {self.action_space.shape[0]} values, got shape {genotype.shape}"
            )
        _check_finite_action(genotype)
        seed = int(self.np_random.integers(2**32, dtype=np.uint64))
        keys = jax.random.split(jax.random.key(seed), 1)
        fitness, descriptor = self.task.evaluate(genotype[None].astype(np.float32), keys)
        fitness = float(fitness[0])
        self._descriptor = np.asarray(descriptor[0], np.float64)
        info = {
            "state_descriptor": self._descriptor.copy(),
            "fitness": fitness,
            "descriptor": self._descriptor.copy(),
        }
        return np.zeros(1, np.float32), fitness, True, False, info

    def render(self):
        """The descriptor as a dot in its box, 64 x 64 RGB."""
        if self.render_mode != "rgb_array":
            return None
        image = np.full((64, 64, 3), 255, np.uint8)
        low, high = (np.asarray(side) for side in self.task.spec.descriptor_bounds)
        x, y = np.clip((self._descriptor[:2] - low[:2]) / (high[:2] - low[:2]), 0.0, 1.0)
        image[min(int(63 * (1 - y)), 63), min(int(63 * x), 63)] = (30, 30, 200)
        return image


_ONE_STEP_TASKS = {
    "Sphere": "sphere-v0",
    "Rastrigin": "rastrigin-v0",
    "DirectNoTradeOff": "direct-no-trade-off-v0",
    "DirectLinearTradeOff": "direct-linear-trade-off-v0",
    "DirectAvoidablePeak": "direct-avoidable-peak-v0",
    "DirectUnavoidablePeak": "direct-unavoidable-peak-v0",
    "DirectDeceptive": "direct-deceptive-v0",
}
"""The one-shot tasks served by :class:`UncertainTaskEnv`, by environment name."""

_ENTRY_POINTS = {
    "Arm": "UncertainArmEnv",
    "Hexapod": "UncertainHexapodEnv",
    "Walker": "UncertainWalkerEnv",
    "Ant": "UncertainAntEnv",
}


def register_gymnasium_envs() -> None:
    """Registers the environments of :data:`ENV_IDS` with Gymnasium (idempotent)."""
    for name, task_id in _ONE_STEP_TASKS.items():
        for variant, deterministic in (("", False), ("Deterministic", True)):
            env_id = f"Uncertain{name}{variant}-v0"
            if env_id not in gymnasium.registry:
                gymnasium.register(
                    id=env_id,
                    entry_point="uqd_envs.gymnasium_envs:UncertainTaskEnv",
                    kwargs={"task_id": task_id, "deterministic": deterministic},
                )
    for name, cls in _ENTRY_POINTS.items():
        for variant, deterministic in (("", False), ("Deterministic", True)):
            env_id = f"Uncertain{name}{variant}-v0"
            if env_id in gymnasium.registry:
                continue
            # the environments truncate their own episodes (episode_length=...), so that the
            # final info always carries the episode's fitness and descriptor
            gymnasium.register(
                id=env_id,
                entry_point=f"uqd_envs.gymnasium_envs:{cls}",
                kwargs={"deterministic": deterministic},
            )
