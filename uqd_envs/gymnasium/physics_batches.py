"""Batches of physics episodes on MuJoCo C: the Hexapods, the Walker and the Ant.

Each batch is its task's definition (:class:`~uqd_envs.tasks._physics.PhysicsTask`: the MuJoCo
model, the reset noise, the state descriptor, the task ids) and its declared spec (the episode
length, the outcome noise), stepped by one :class:`~uqd_envs.backends.mujoco.BatchSimulator`
(see :mod:`uqd_envs.gymnasium.episode_batches`).
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from gymnasium import spaces

from uqd_envs import validation
from uqd_envs.gymnasium.episode_batches import (
    EpisodeBatch,
    StepResult,
    add_outcome_noise,
    declared_spec,
    rows_index,
)
from uqd_envs.tasks._physics import PhysicsTask
from uqd_envs.tasks.ant import ANT
from uqd_envs.tasks.hexapod import HEXAPOD, HEXAPOD_CLOSED_LOOP
from uqd_envs.tasks.walker import WALKER

__all__ = [
    "AntEpisodes",
    "HexapodClosedLoopEpisodes",
    "HexapodEpisodes",
    "PhysicsEpisodes",
    "WalkerEpisodes",
]

_FLOAT32_MAX = float(np.finfo(np.float32).max)


class PhysicsEpisodes(EpisodeBatch):
    """Episodes of a physics task on MuJoCo C (the hooks are the task model's, see subclasses).

    Args:
        num: Episodes.
        deterministic: Reset without noise and add no outcome noise.
        episode_length: Control steps before truncation (default the task's).
        threads: Simulation threads, the calling one included (``None``: every CPU).
    """

    physics: ClassVar[PhysicsTask]
    """The task's definition: its model, reset noise, state descriptor and task ids."""

    def __init__(
        self,
        num: int,
        *,
        deterministic: bool = False,
        episode_length: int | None = None,
        threads: int | None = 1,
    ) -> None:
        from uqd_envs.backends import mujoco as mujoco_backend

        self.num = validation.check_int("num_envs", num)
        if episode_length is not None:
            episode_length = validation.check_int("episode_length", episode_length)
        self.deterministic = bool(deterministic)
        self.task_id = self.physics.task_ids[1 if self.deterministic else 0]
        spec = declared_spec(self.task_id)
        self.episode_length = spec.episode_length if episode_length is None else episode_length
        self._noise = spec.noise  # the outcome noise
        self.task_model = self.physics.mujoco_model()
        model = self.task_model.model
        self.simulator = mujoco_backend.BatchSimulator(model, threads=threads)
        self.render_fps = round(1.0 / self.task_model.dt)
        self.action_space = self._action_space(model)
        size = self.task_model.observe(np.zeros((1, self.simulator.state_size))).shape[1]
        self.observation_space = spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self.states: np.ndarray | None = None  # (num, S) the current states
        self._renderer = None

    def _action_space(self, model) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (model.nu,), np.float32)

    def _state_descriptor(self, states: np.ndarray, sensors: np.ndarray | None) -> np.ndarray:
        return self.task_model.state_descriptor(states, sensors)

    def reset(self, rows, rngs):
        """See :class:`EpisodeBatch`."""
        scale = 0.0 if self.deterministic else self.physics.reset_noise
        model = self.task_model.model
        qpos, qvel = np.empty((len(rngs), model.nq)), np.empty((len(rngs), model.nv))
        for j, rng in enumerate(rngs):  # each episode's draws, from its own generator
            qpos[j], qvel[j] = self.task_model.reset_qpos_qvel(rng, scale)
        states = self.simulator.initial_states(qpos, qvel)
        if rows is None:
            self.simulator.load(states)
            self.states = states.copy()
            self.fitness = np.zeros(self.num)
            self.steps = np.zeros(self.num, np.int64)
        else:
            if self.states is None:
                raise RuntimeError("reset() every environment before resetting some of them")
            self.simulator.load(states, rows)
            self.states[rows] = states
            self.fitness[rows] = 0.0
            self.steps[rows] = 0
        # (MuJoCo's forward pass computes the sensors, for the descriptors that read them)
        sensors = self.simulator.sensors(rows) if self.physics.descriptor_reads_sensors else None
        value = self._state_descriptor(states, sensors)
        # an averaged descriptor keeps its running sum and count, the other its last value
        if rows is None:
            if self.physics.average_descriptor:
                self.summed, self.counted = np.zeros_like(value), np.zeros(self.num, np.int64)
            else:
                self.last = value.copy()
        elif self.physics.average_descriptor:
            self.summed[rows], self.counted[rows] = 0.0, 0
        else:
            self.last[rows] = value
        return self.task_model.observe(states).astype(np.float32), value

    def step(self, rows, actions, rngs):
        """See :class:`EpisodeBatch`."""
        if self.states is None:
            raise RuntimeError("call reset() before step()")
        every = rows is None  # the usual step: whole arrays, no gathering or scattering
        before = self.states if every else self.states[rows]
        after, sensors = self.simulator.step(actions, self.task_model.substeps, rows)
        reward = np.asarray(self.task_model.reward(before, after, actions), np.float64)
        terminated = np.asarray(self.task_model.done(after), bool)
        # one sum of magnitudes tells that every state is finite and within float32's range,
        # the observation's (NaN and inf propagate through it); else the row-wise test
        usual = float(np.abs(after).sum()) < _FLOAT32_MAX
        if not usual:  # a blow-up ends the episode, invalid (uqd_envs.gymnasium.envs)
            finite = np.isfinite(after).all(axis=1)
            terminated = terminated | ~finite
            reward = np.where(finite, reward, 0.0)
        value = self._state_descriptor(after, sensors)
        if every and not terminated.any():
            self.steps += 1
            self.fitness += reward
            self._accumulate(slice(None), value)
            self.states = after
            steps = self.steps
        else:
            index = rows_index(rows, self.num)
            running = ~terminated
            self.steps[index] += 1
            kept = index[running]  # the terminating step is not counted, as in the task
            self.fitness[kept] += reward[running]
            self._accumulate(kept, value[running])
            self.states[index] = after
            steps = self.steps[index]
        truncated = steps >= self.episode_length
        truncated &= ~terminated
        ended = np.flatnonzero(terminated | truncated)
        fitness, descriptor = self._outcomes(ended, ended if every else rows[ended], rngs, value)
        if usual:
            observation = self.task_model.observe(after).astype(np.float32)
        else:  # NaN shows as 0, and what lies beyond float32's range as its extremes
            with np.errstate(over="ignore", invalid="ignore"):
                observation = np.nan_to_num(self.task_model.observe(after).astype(np.float32))
            blown = np.flatnonzero(~finite)  # the task scores these episodes invalid
            fitness[blown], descriptor[blown] = np.nan, np.nan
        return StepResult(observation, reward, terminated, truncated, value, fitness, descriptor)

    def _accumulate(self, rows, value: np.ndarray) -> None:
        """Counts a step's state descriptors ``value`` in the episodes of ``rows``."""
        if self.physics.average_descriptor:
            self.summed[rows] += value
            self.counted[rows] += 1
        else:
            self.last[rows] = value

    def _outcomes(self, ended, ended_rows, rngs, value) -> tuple[np.ndarray, np.ndarray]:
        """The fitness ``(k,)`` and descriptors ``(k, d)`` of a step's ``k`` stepped rows.

        Those of the episodes that just ended (positions ``ended`` among the stepped rows,
        rows ``ended_rows`` of the batch); zero for the others. The outcome noise is drawn from
        each ended episode's generator, fitness first, then descriptor.
        """
        fitness, descriptor = np.zeros(len(value)), np.zeros_like(value)
        if not len(ended):
            return fitness, descriptor
        fitness[ended] = self.fitness[ended_rows]
        if self.physics.average_descriptor:
            counted = np.maximum(self.counted[ended_rows], 1)
            descriptor[ended] = self.summed[ended_rows] / counted[:, None]
        else:
            descriptor[ended] = self.last[ended_rows]
        add_outcome_noise(self._noise, ended, rngs, fitness, descriptor)
        return fitness, descriptor

    def render(self, row):
        """See :class:`EpisodeBatch`."""
        import mujoco

        if self.states is None:
            return None
        model = self.task_model.model
        if self._renderer is None:
            self._renderer = mujoco.Renderer(model, height=240, width=320)
            self._render_data = mujoco.MjData(model)
        full = mujoco.mjtState.mjSTATE_FULLPHYSICS
        mujoco.mj_setState(model, self._render_data, self.states[row], full)
        mujoco.mj_forward(model, self._render_data)
        camera = (
            "track" if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "track") >= 0 else -1
        )
        self._renderer.update_scene(self._render_data, camera=camera)
        return self._renderer.render()

    def close(self):
        """See :class:`EpisodeBatch`."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None
        self.simulator.close()
        self.states = None


class AntEpisodes(PhysicsEpisodes):
    """The Ant (``ant-v0``): reset noise ``q += U(+-0.1)``, ``qd = 0.1 N(0, 1)``."""

    physics = ANT


class WalkerEpisodes(PhysicsEpisodes):
    """The Walker (``walker-v0``): reset noise ``U(+-0.005)``, foot-contact fractions."""

    physics = WALKER


class HexapodEpisodes(PhysicsEpisodes):
    """The open-loop Hexapod (``hexapod-v0``): the action is the 18 joint targets (radians).

    The noisy variant adds its declared ``0.05 N(0, 1)`` to the final fitness and descriptor.
    """

    physics = HEXAPOD

    def _action_space(self, model):
        low, high = model.actuator_ctrlrange.T.astype(np.float32)
        return spaces.Box(low, high, dtype=np.float32)


class HexapodClosedLoopEpisodes(HexapodEpisodes):
    """The closed-loop Hexapod (``hexapod-closed-loop-v0``): 48 observations.

    Reset noise ``U(+-0.05)`` rad on the joint angles, no outcome noise.
    """

    physics = HEXAPOD_CLOSED_LOOP
