"""Batches of episodes: the state and the steps behind the Gymnasium environments.

A single environment (:mod:`uqd_envs.gymnasium.envs`) is a batch of one episode and a vector
environment (:mod:`uqd_envs.gymnasium.vector`) a batch of ``num_envs``, so that environment
``i`` of a vector environment runs exactly the code of a single one. A batch steps any subset
of its episodes (``rows``); each episode draws everything random (reset noise, outcome noise)
from its own numpy generator, which the caller passes with the rows (the single environment's
``np_random``, or the vector environment's generator for that environment).

The physics batches (:mod:`uqd_envs.gymnasium.physics_batches`) step their simulations with one
:class:`~uqd_envs.backends.mujoco.BatchSimulator` (MuJoCo's threaded batch, bit-identical to one
``mj_step`` loop per simulation at any thread count), compute the per-step quantities of the
rows with the task's row-wise numpy functions, and keep each episode's fitness and descriptor
as the task defines them (see :mod:`uqd_envs.gymnasium.envs`: QD-info convention). The one-step
batches here (the Arm, the synthetic tasks) evaluate their rows at once.

Every batch reads its task's declared spec (:func:`declared_spec`): task ids, genes, episode
length and outcome noise are the task definitions', never typed again here.
"""

from __future__ import annotations

import dataclasses
import functools
import inspect
from collections.abc import Sequence
from typing import ClassVar

import numpy as np
from gymnasium import spaces

from uqd_envs import catalog, validation
from uqd_envs.noise import AdditiveGaussian, NoiseModel, NoNoise
from uqd_envs.spec import TaskSpec

__all__ = [
    "ArmEpisodes",
    "EpisodeBatch",
    "StepResult",
    "TaskEpisodes",
    "add_outcome_noise",
    "declared_spec",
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


def rows_index(rows: np.ndarray | None, num: int) -> np.ndarray:
    """The batch's rows ``rows``, or all ``num`` of them for ``None``."""
    return np.arange(num) if rows is None else rows


def declared_spec(task_id: str) -> TaskSpec:
    """The declared spec of a built-in task (:mod:`uqd_envs.catalog`; no plugin is loaded)."""
    return catalog.BUILTIN_SPECS[task_id]


def add_outcome_noise(
    noise_model: NoiseModel,
    positions,
    rngs: Sequence[np.random.Generator],
    fitness: np.ndarray,
    descriptor: np.ndarray,
) -> None:
    """Adds a task's outcome noise to the episodes at ``positions`` (in place).

    Each episode's draws come from its generator ``rngs[j]``: the fitness first, then the
    descriptor (``fitness_std * N(0, 1)`` and ``descriptor_std * N(0, I)``).

    Args:
        noise_model: The task's declared noise: :class:`~uqd_envs.noise.NoNoise` (nothing is
            drawn) or :class:`~uqd_envs.noise.AdditiveGaussian`.
        positions: The positions ``j`` of the episodes in ``fitness (k,)`` and
            ``descriptor (k, d)``.
        rngs: The ``k`` episodes' generators.
        fitness: float64 ``(k,)``.
        descriptor: float64 ``(k, d)``.
    """
    if isinstance(noise_model, NoNoise):
        return
    if not isinstance(noise_model, AdditiveGaussian):
        raise NotImplementedError(f"outcome noise {noise_model!r} in a Gymnasium environment")
    for j in positions:
        rng = rngs[j]
        fitness[j] += noise_model.fitness_std * rng.standard_normal()
        descriptor[j] += noise_model.descriptor_std * rng.standard_normal(descriptor.shape[1])


class _OneStepEpisodes(EpisodeBatch):
    """One-step episodes of a declared task: each terminates at its first step.

    The action is a genotype in the task's genotype bounds, the observation a constant zero and
    the reward the fitness. Subclasses set ``_reset_shown`` (``(...)``: what :meth:`render`
    draws of a new episode) and ``_reset_descriptor`` (``(d,)``: its state descriptor).
    """

    render_fps = 1
    _reset_shown: np.ndarray
    _reset_descriptor: np.ndarray
    _partial_reset_shows: ClassVar[bool] = True
    """A reset of some rows draws them as new episodes (else as they were)."""

    def __init__(self, num: int, *, task_id: str, episode_length: int | None = None) -> None:
        self.num = validation.check_int("num_envs", num)
        self.task_id = task_id
        if episode_length not in (None, 1):
            raise ValueError(
                f"episode_length: {self.task_id}'s episodes are one step, got {episode_length}"
            )
        self.observation_space = spaces.Box(0.0, 0.0, (1,), np.float32)
        self._shown: np.ndarray | None = None  # (num, ...) what render draws

    def _set_action_space(self, spec: TaskSpec) -> None:
        low, high = spec.genotype_bounds
        self.action_space = spaces.Box(low, high, (spec.genotype_size,), np.float32)

    def _evaluate(self, genotypes, rngs) -> tuple[np.ndarray, np.ndarray]:
        """float64 fitness ``(k,)`` and descriptors ``(k, d)`` of the genotypes ``(k, G)``."""
        raise NotImplementedError

    def reset(self, rows, rngs):
        """See :class:`EpisodeBatch`."""
        k = len(rngs)
        if rows is None:
            self._shown = np.tile(self._reset_shown, (self.num, 1))
        elif self._shown is None:
            raise RuntimeError("reset() every environment before resetting some of them")
        elif self._partial_reset_shows:
            self._shown[rows] = self._reset_shown
        return np.zeros((k, 1), np.float32), np.tile(self._reset_descriptor, (k, 1))

    def step(self, rows, actions, rngs):
        """See :class:`EpisodeBatch`."""
        if self._shown is None:
            raise RuntimeError("call reset() before step()")
        fitness, descriptor = self._evaluate(actions, rngs)
        self._show(rows_index(rows, self.num), actions, descriptor)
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

    def render(self, row):
        """See :class:`EpisodeBatch`: the episode drawn on a white 64 x 64 canvas."""
        if self._shown is None:
            return None
        image = np.full((64, 64, 3), 255, np.uint8)
        self._draw(image, self._shown[row])
        return image

    def _draw(self, image: np.ndarray, shown: np.ndarray) -> None:
        """Draws what a row shows (``_shown[row]``) on ``image`` (in place)."""
        raise NotImplementedError

    def close(self):
        """See :class:`EpisodeBatch`."""
        self._shown = None


class ArmEpisodes(_OneStepEpisodes):
    """The Arm (``arm-v0``): the action is the joint values in ``[0, 1]``.

    The noisy variant adds the declared ``0.01 N(0, 1)`` to the fitness and to each descriptor
    dimension.
    """

    task_ids = ("arm-v0", "arm-deterministic-v0")
    """The noisy and the deterministic task."""

    def __init__(self, num, *, deterministic=False, episode_length=None) -> None:
        self.deterministic = bool(deterministic)
        task_id = self.task_ids[1 if self.deterministic else 0]
        super().__init__(num, task_id=task_id, episode_length=episode_length)
        spec = declared_spec(task_id)
        self._noise = spec.noise
        self._set_action_space(spec)
        # a new episode shows the rest pose (every joint 0.5), and its end effector as the
        # state descriptor
        self._reset_shown = np.full(spec.genotype_size, 0.5)
        self._reset_descriptor = self._kinematics(self._reset_shown[None])[1][0]

    @staticmethod
    def _kinematics(angles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        fitness, descriptor = _compiled_arm_kinematics()(np.asarray(angles, np.float32))
        return np.asarray(fitness, np.float64), np.asarray(descriptor, np.float64)

    def _evaluate(self, genotypes, rngs):
        fitness, descriptor = self._kinematics(genotypes)
        add_outcome_noise(self._noise, range(len(rngs)), rngs, fitness, descriptor)
        return fitness, descriptor

    def _show(self, index, actions, descriptor):
        self._shown[index] = actions

    def _draw(self, image, shown):
        # a top view of the arm: the joints as dots (links of 1 / (2 n))
        theta = 2 * np.pi * np.clip(shown, 0.0, 1.0) - np.pi
        phi = np.cumsum(theta)
        links = 2 * len(theta)
        joints = 0.5 + np.cumsum(np.stack([np.cos(phi), np.sin(phi)], 1), 0) / links
        for x, y in np.vstack([[0.5, 0.5], joints]):
            image[min(int(63 * (1 - y)), 63), min(int(63 * x), 63)] = (200, 30, 30)


class TaskEpisodes(_OneStepEpisodes):
    """A registered one-shot task (no episode), evaluated by :meth:`uqd_envs.Task.evaluate`.

    Each episode's key is drawn from the episode's generator.

    Args:
        num: Episodes.
        task_id: A one-shot task (``episode_length`` ``None``).
        deterministic: Evaluate without the declared noise.
        episode_length: ``None`` or 1.
    """

    _partial_reset_shows = False  # (a reset row is drawn with its last descriptor)

    def __init__(self, num, *, task_id: str, deterministic=False, episode_length=None) -> None:
        from uqd_envs import default_registry

        spec = default_registry.get_spec(task_id)
        if spec.episode_length is not None:
            raise ValueError(
                f"task_id: {task_id!r} has episodes of {spec.episode_length} steps; this "
                "environment takes one-shot tasks"
            )
        super().__init__(num, task_id=task_id, episode_length=episode_length)
        self.deterministic = bool(deterministic)
        self.task = default_registry.make(
            task_id, **({"noise": NoNoise()} if deterministic else {})
        )
        self._set_action_space(spec)
        low, high = (np.asarray(side, np.float64) for side in spec.descriptor_bounds)
        # the state descriptor before a step, and what a new episode shows: the box centre
        self._reset_shown = self._reset_descriptor = (low + high) / 2

    def _evaluate(self, genotypes, rngs):
        import jax

        seeds = np.array([rng.integers(2**32, dtype=np.uint64) for rng in rngs], np.uint32)
        keys = jax.vmap(lambda seed: jax.random.split(jax.random.key(seed), 1)[0])(seeds)
        fitness, descriptor = self.task.evaluate(np.asarray(genotypes, np.float32), keys)
        return np.asarray(fitness, np.float64), np.asarray(descriptor, np.float64)

    def _show(self, index, actions, descriptor):
        self._shown[index] = descriptor

    def _draw(self, image, shown):
        # the descriptor as a dot in its box
        low, high = (np.asarray(side) for side in self.task.spec.descriptor_bounds)
        x, y = np.clip((shown[:2] - low[:2]) / (high[:2] - low[:2]), 0.0, 1.0)
        image[min(int(63 * (1 - y)), 63), min(int(63 * x), 63)] = (30, 30, 200)
