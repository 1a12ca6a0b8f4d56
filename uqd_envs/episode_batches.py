"""Batches of episodes: the state and the steps behind the Gymnasium environments.

A single environment (:mod:`uqd_envs.gymnasium_envs`) is a batch of one episode and a vector
environment (:mod:`uqd_envs.gymnasium_vector`) a batch of ``num_envs``, so that environment
``i`` of a vector environment runs exactly the code of a single one. A batch steps any subset
of its episodes (``rows``); each episode draws everything random (reset noise, outcome noise)
from its own numpy generator, which the caller passes with the rows (the single environment's
``np_random``, or the vector environment's generator for that environment).

The physics batches step their simulations with one :class:`~uqd_envs.backends.mujoco.
BatchSimulator` (MuJoCo's threaded batch, bit-identical to one ``mj_step`` loop per simulation
at any thread count), compute the per-step quantities of the rows with the task's row-wise
numpy functions, and keep each episode's fitness and descriptor as the task defines them (see
:mod:`uqd_envs.gymnasium_envs`: QD-info convention). The one-step batches (the Arm, the
synthetic tasks) evaluate their rows at once.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
from collections.abc import Sequence
from typing import ClassVar

import numpy as np
from gymnasium import spaces

from uqd_envs import _validation

__all__ = [
    "ArmEpisodes",
    "EpisodeBatch",
    "PhysicsEpisodes",
    "StepResult",
    "TaskEpisodes",
    "make_batch",
]


@dataclasses.dataclass(frozen=True)
class StepResult:
    """One step of ``k`` rows of a batch.

    Attributes:
        observation: float32 ``(k, *observation_shape)``.
        reward: float64 ``(k,)``.
        terminated: bool ``(k,)``.
        truncated: bool ``(k,)``.
        state_descriptor: float64 ``(k, d)``: the per-step descriptor quantity.
        fitness: float64 ``(k,)``: each ended episode's fitness (zero for the others).
        descriptor: float64 ``(k, d)``: each ended episode's descriptor (zero for the others).
    """

    observation: np.ndarray
    reward: np.ndarray
    terminated: np.ndarray
    truncated: np.ndarray
    state_descriptor: np.ndarray
    fitness: np.ndarray
    descriptor: np.ndarray

    @property
    def ended(self) -> np.ndarray:
        """The rows whose episode ended at this step: bool ``(k,)``."""
        return self.terminated | self.truncated


class EpisodeBatch:
    """``num`` episodes of a task (the interface of the concrete batches).

    Attributes:
        num: Episodes in the batch.
        observation_space: One episode's observation space.
        action_space: One episode's action space.
        task_id: The task the episodes run (its deterministic variant where they have no noise).
        render_fps: Frames per second of a rendered episode.
    """

    num: int
    observation_space: spaces.Box
    action_space: spaces.Box
    task_id: str
    render_fps: int

    def reset(
        self, rows: np.ndarray | None, rngs: Sequence[np.random.Generator]
    ) -> tuple[np.ndarray, np.ndarray]:
        """Starts new episodes in the rows ``rows`` (all for ``None``).

        Args:
            rows: ``(k,)`` sorted, distinct int32 rows, or ``None``.
            rngs: The ``k`` rows' generators, in the order of ``rows`` (a sequence: a vector
                environment makes each on first use).

        Returns:
            The observations ``(k, ...)`` and state descriptors ``(k, d)`` of the new episodes.
        """
        raise NotImplementedError

    def step(
        self, rows: np.ndarray | None, actions: np.ndarray, rngs: Sequence[np.random.Generator]
    ) -> StepResult:
        """Steps the episodes of the rows ``rows`` (all for ``None``) with ``actions (k, A)``.

        The actions must be finite and of the action space's size (the environments check).
        ``rngs`` are the rows' generators, as for :meth:`reset`; a physics batch reads only
        those of the episodes that end (their outcome noise).
        """
        raise NotImplementedError

    def render(self, row: int) -> np.ndarray | None:
        """An RGB frame ``(H, W, 3)`` of the episode in row ``row``, or ``None`` before reset."""
        raise NotImplementedError

    def close(self) -> None:
        """Frees the simulations and the renderer and ends the episodes.

        The next :meth:`step` then raises ``RuntimeError`` until a :meth:`reset` of every row
        starts new episodes, as for a new batch.
        """


_FLOAT32_MAX = float(np.finfo(np.float32).max)


def make_batch(
    batch_class: type[EpisodeBatch],
    num: int,
    options: dict,
    *,
    owner: str,
    owner_options: Sequence[str] = ("render_mode",),
) -> EpisodeBatch:
    """``batch_class(num, **options)``, refusing by name an option that it does not take.

    Args:
        batch_class: The batch.
        num: Its episodes.
        options: The environment's options for the batch.
        owner: What the error calls the environment (its class).
        owner_options: The environment's own options, which the error lists beside the batch's.

    Raises:
        TypeError: For an unknown option, naming it and every option the environment takes.
    """
    parameters = inspect.signature(batch_class.__init__).parameters.values()
    accepted = [p.name for p in parameters if p.kind is p.KEYWORD_ONLY]
    unknown = sorted(set(options) - set(accepted))
    if unknown:
        takes = ", ".join(sorted({*accepted, *owner_options}))
        raise TypeError(f"{owner} takes the options {takes}; got unknown {unknown}")
    return batch_class(num, **options)


@functools.cache
def _compiled_arm_kinematics():
    """The Arm task's own kinematics as one compiled program (one per batch size).

    Run op by op on numpy input, its dozen ``jnp`` operations took about 1.3 ms a call, most
    of a one-step episode's time; compiled, a call is one dispatch.
    """
    import jax

    from uqd_envs.tasks.arm import arm_kinematics

    return jax.jit(arm_kinematics)


def _rows_index(rows: np.ndarray | None, num: int) -> np.ndarray:
    return np.arange(num) if rows is None else rows


class PhysicsEpisodes(EpisodeBatch):
    """Episodes of a physics task on MuJoCo C (the hooks are the task model's, see subclasses).

    Args:
        num: Episodes.
        deterministic: Reset without noise and add no outcome noise.
        episode_length: Control steps before truncation (default the task's).
        threads: Simulation threads, the calling one included (``None``: every CPU).
    """

    episode_length: ClassVar[int]
    reset_noise: ClassVar[float] = 0.0
    outcome_noise: ClassVar[float] = 0.0
    average_descriptor: ClassVar[bool] = False
    descriptor_reads_sensors: ClassVar[bool] = False
    task_ids: ClassVar[tuple[str, str]]
    """The noisy and the deterministic task."""

    def __init__(
        self,
        num: int,
        *,
        deterministic: bool = False,
        episode_length: int | None = None,
        threads: int | None = 1,
    ) -> None:
        from uqd_envs.backends import mujoco as mujoco_backend

        self.num = _validation.as_positive_int("num_envs", num)
        if episode_length is not None:
            self.episode_length = _validation.as_positive_int("episode_length", episode_length)
        self.deterministic = bool(deterministic)
        self.task_id = self.task_ids[1 if self.deterministic else 0]
        self.task_model = self._build_model()
        model = self.task_model.model
        self.simulator = mujoco_backend.BatchSimulator(model, threads=threads)
        self.render_fps = round(1.0 / self.task_model.dt)
        self.action_space = self._action_space(model)
        size = self.task_model.observe(np.zeros((1, self.simulator.state_size))).shape[1]
        self.observation_space = spaces.Box(-np.inf, np.inf, (size,), np.float32)
        self.states: np.ndarray | None = None  # (num, S) the current states
        self._renderer = None

    def _build_model(self):
        raise NotImplementedError

    def _action_space(self, model) -> spaces.Box:
        return spaces.Box(-1.0, 1.0, (model.nu,), np.float32)

    def _state_descriptor(self, states: np.ndarray, sensors: np.ndarray) -> np.ndarray:
        return self.task_model.position(states, sensors)

    def reset(self, rows, rngs):
        """See :class:`EpisodeBatch`."""
        scale = 0.0 if self.deterministic else self.reset_noise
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
        sensors = self.simulator.sensors(rows) if self.descriptor_reads_sensors else None
        value = self._state_descriptor(states, sensors)
        # an averaged descriptor keeps its running sum and count, the other its last value
        if rows is None:
            if self.average_descriptor:
                self.summed, self.counted = np.zeros_like(value), np.zeros(self.num, np.int64)
            else:
                self.last = value.copy()
        elif self.average_descriptor:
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
        if not usual:  # a blow-up ends the episode, invalid (uqd_envs.gymnasium_envs)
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
            index = _rows_index(rows, self.num)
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
        if self.average_descriptor:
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
        if self.average_descriptor:
            counted = np.maximum(self.counted[ended_rows], 1)
            descriptor[ended] = self.summed[ended_rows] / counted[:, None]
        else:
            descriptor[ended] = self.last[ended_rows]
        if self.outcome_noise and not self.deterministic:
            for j in ended:
                rng = rngs[j]
                fitness[j] += self.outcome_noise * rng.standard_normal()
                descriptor[j] += self.outcome_noise * rng.standard_normal(descriptor.shape[1])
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

    episode_length = 250
    reset_noise = 0.1
    task_ids = ("ant-v0", "ant-deterministic-v0")

    def _build_model(self):
        from uqd_envs.tasks.ant import AntModel

        return AntModel()


class WalkerEpisodes(PhysicsEpisodes):
    """The Walker (``walker-v0``): reset noise ``U(+-0.005)``, foot-contact fractions."""

    episode_length = 1000
    reset_noise = 0.005
    average_descriptor = True
    descriptor_reads_sensors = True
    task_ids = ("walker-v0", "walker-deterministic-v0")

    def _build_model(self):
        from uqd_envs.tasks.walker import WalkerModel

        return WalkerModel()

    def _state_descriptor(self, states, sensors):
        return self.task_model.feet_contact(states, sensors)


class HexapodEpisodes(PhysicsEpisodes):
    """The open-loop Hexapod (``hexapod-v0``): the action is the 18 joint targets (radians).

    The noisy variant adds ``0.05 N(0, 1)`` to the final fitness and descriptor.
    """

    episode_length = 250
    outcome_noise = 0.05
    task_ids = ("hexapod-v0", "hexapod-deterministic-v0")

    def _build_model(self):
        from uqd_envs.tasks.hexapod import HexapodModel

        return HexapodModel()

    def _action_space(self, model):
        low, high = model.actuator_ctrlrange.T.astype(np.float32)
        return spaces.Box(low, high, dtype=np.float32)


class HexapodClosedLoopEpisodes(HexapodEpisodes):
    """The closed-loop Hexapod (``hexapod-closed-loop-v0``): 48 observations.

    Reset noise ``U(+-0.05)`` rad on the joint angles, no outcome noise.
    """

    outcome_noise = 0.0
    task_ids = ("hexapod-closed-loop-v0", "hexapod-closed-loop-deterministic-v0")

    @property
    def reset_noise(self) -> float:
        from uqd_envs.tasks.hexapod import CLOSED_LOOP_RESET_NOISE

        return CLOSED_LOOP_RESET_NOISE

    def _build_model(self):
        from uqd_envs.tasks.hexapod import HexapodClosedLoopModel

        return HexapodClosedLoopModel()


class _OneStepEpisodes(EpisodeBatch):
    """One-step episodes: each terminates at its first step.

    The action is a genotype, the observation a constant zero and the reward the fitness.
    """

    render_fps = 1

    def __init__(self, num: int, *, episode_length: int | None = None) -> None:
        self.num = _validation.as_positive_int("num_envs", num)
        if episode_length not in (None, 1):
            raise ValueError(
                f"episode_length: {self.task_id}'s episodes are one step, got {episode_length}"
            )
        self.observation_space = spaces.Box(0.0, 0.0, (1,), np.float32)
        self._shown: np.ndarray | None = None  # (num, ...) what render draws

    def _evaluate(self, genotypes, rngs) -> tuple[np.ndarray, np.ndarray]:
        """float64 fitness ``(k,)`` and descriptors ``(k, d)`` of the genotypes ``(k, G)``."""
        raise NotImplementedError

    def step(self, rows, actions, rngs):
        """See :class:`EpisodeBatch`."""
        if self._shown is None:
            raise RuntimeError("call reset() before step()")
        fitness, descriptor = self._evaluate(actions, rngs)
        self._show(_rows_index(rows, self.num), actions, descriptor)
        k = len(fitness)
        return StepResult(
            np.zeros((k, 1), np.float32),
            fitness.copy(),
            np.ones(k, bool),
            np.zeros(k, bool),
            descriptor.copy(),
            fitness.copy(),
            descriptor.copy(),
        )

    def _show(self, index, actions, descriptor) -> None:
        raise NotImplementedError

    def close(self):
        """See :class:`EpisodeBatch`."""
        self._shown = None


class ArmEpisodes(_OneStepEpisodes):
    """The Arm (``arm-v0``): the action is the 8 joint values in ``[0, 1]``.

    The noisy variant adds ``0.01 N(0, 1)`` to the fitness and to each descriptor dimension.
    """

    def __init__(self, num, *, deterministic=False, episode_length=None) -> None:
        self.deterministic = bool(deterministic)
        self.task_id = "arm-deterministic-v0" if self.deterministic else "arm-v0"
        super().__init__(num, episode_length=episode_length)
        self.action_space = spaces.Box(0.0, 1.0, (8,), np.float32)
        # the state descriptor before a step: the end effector of the rest pose (every joint 0.5)
        self._rest = self._kinematics(np.full((1, 8), 0.5))[1][0]

    @staticmethod
    def _kinematics(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        fitness, descriptor = _compiled_arm_kinematics()(np.asarray(angles, np.float32))
        return np.asarray(fitness, np.float64), np.asarray(descriptor, np.float64)

    def reset(self, rows, rngs):
        """See :class:`EpisodeBatch`."""
        k = len(rngs)
        if rows is None:
            self._shown = np.full((self.num, 8), 0.5)
        elif self._shown is None:
            raise RuntimeError("reset() every environment before resetting some of them")
        else:
            self._shown[rows] = 0.5
        return np.zeros((k, 1), np.float32), np.tile(self._rest, (k, 1))

    def _evaluate(self, genotypes, rngs):
        fitness, descriptor = self._kinematics(genotypes)
        if not self.deterministic:
            for j, rng in enumerate(rngs):  # fitness first, then descriptor, per episode
                fitness[j] += 0.01 * rng.standard_normal()
                descriptor[j] += 0.01 * rng.standard_normal(2)
        return fitness, descriptor

    def _show(self, index, actions, descriptor):
        self._shown[index] = actions

    def render(self, row):
        """See :class:`EpisodeBatch`."""
        if self._shown is None:
            return None
        # a top view of the arm: the joints as dots on a 64 x 64 canvas
        image = np.full((64, 64, 3), 255, np.uint8)
        theta = 2 * np.pi * np.clip(self._shown[row], 0.0, 1.0) - np.pi
        phi = np.cumsum(theta)
        joints = 0.5 + np.cumsum(np.stack([np.cos(phi), np.sin(phi)], 1), 0) / 16
        for x, y in np.vstack([[0.5, 0.5], joints]):
            image[min(int(63 * (1 - y)), 63), min(int(63 * x), 63)] = (200, 30, 30)
        return image


class TaskEpisodes(_OneStepEpisodes):
    """A registered one-shot task (no episode), evaluated by :meth:`uqd_envs.Task.evaluate`.

    Each episode's key is drawn from the episode's generator.

    Args:
        num: Episodes.
        task_id: A one-shot task (``episode_length`` ``None``).
        deterministic: Evaluate without the declared noise.
        episode_length: ``None`` or 1.
    """

    def __init__(self, num, *, task_id: str, deterministic=False, episode_length=None) -> None:
        import uqd_envs
        from uqd_envs.noise import NoNoise

        spec = uqd_envs.get_spec(task_id)
        if spec.episode_length is not None:
            raise ValueError(
                f"task_id: {task_id!r} has episodes of {spec.episode_length} steps; this "
                "environment takes one-shot tasks"
            )
        self.task_id = task_id
        super().__init__(num, episode_length=episode_length)
        self.deterministic = bool(deterministic)
        self.task = uqd_envs.make(task_id, **({"noise": NoNoise()} if deterministic else {}))
        low, high = spec.genotype_bounds
        self.action_space = spaces.Box(low, high, (spec.genotype_size,), np.float32)
        low, high = (np.asarray(side, np.float64) for side in spec.descriptor_bounds)
        self._centre = (low + high) / 2  # the state descriptor before a step: the box centre

    def reset(self, rows, rngs):
        """See :class:`EpisodeBatch`."""
        k = len(rngs)
        if rows is None:
            self._shown = np.tile(self._centre, (self.num, 1))
        elif self._shown is None:
            raise RuntimeError("reset() every environment before resetting some of them")
        return np.zeros((k, 1), np.float32), np.tile(self._centre, (k, 1))

    def _evaluate(self, genotypes, rngs):
        import jax

        seeds = np.array([rng.integers(2**32, dtype=np.uint64) for rng in rngs], np.uint32)
        keys = jax.vmap(lambda seed: jax.random.split(jax.random.key(seed), 1)[0])(seeds)
        fitness, descriptor = self.task.evaluate(np.asarray(genotypes, np.float32), keys)
        return np.asarray(fitness, np.float64), np.asarray(descriptor, np.float64)

    def _show(self, index, actions, descriptor):
        self._shown[index] = descriptor

    def render(self, row):
        """See :class:`EpisodeBatch`."""
        if self._shown is None:
            return None
        image = np.full((64, 64, 3), 255, np.uint8)
        low, high = (np.asarray(side) for side in self.task.spec.descriptor_bounds)
        x, y = np.clip((self._shown[row][:2] - low[:2]) / (high[:2] - low[:2]), 0.0, 1.0)
        image[min(int(63 * (1 - y)), 63), min(int(63 * x), 63)] = (30, 30, 200)
        return image
