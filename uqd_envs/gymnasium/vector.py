"""Native Gymnasium vector environments of the uqdbench tasks.

``gymnasium.make_vec("UncertainAnt-v0", num_envs=256, vectorization_mode="vector_entry_point")``
(or ``vectorization_mode=None``, the default where a vector entry point exists) returns a
:class:`gymnasium.vector.VectorEnv` whose environments run in one batch of episodes
(:mod:`uqd_envs.gymnasium.episode_batches`): the physics tasks step all their simulations in
one call of MuJoCo's threaded batch simulator per control step, on ``threads`` threads (default
every CPU), and the one-step tasks evaluate all their genotypes at once.

Environment ``i`` is exactly the single environment ``gymnasium.make(id)`` reset with seed
``i``'s seed: bit-identical observations, rewards, terminations, truncations and QD-info, across
autoresets, as Gymnasium's ``SyncVectorEnv`` of single environments gives them (the tests
compare the two in every autoreset mode).

Gymnasium 1.x conventions:

- ``observation_space`` and ``action_space`` are batched (``batch_space``) from
  ``single_observation_space`` and ``single_action_space``.
- ``reset(seed=None | int | list)``: an int seeds environment ``i`` with ``seed + i``; a list
  gives each its seed; ``None`` keeps each environment's generator (random on first use).
  ``reset(options={"reset_mask": mask})`` resets the environments of a boolean mask only; any
  other option raises ``ValueError``, and a bad seed leaves every generator as it was.
- ``metadata["autoreset_mode"]`` is the ``autoreset_mode=`` argument: ``NEXT_STEP``
  (Gymnasium's default: the step after an episode's end resets that environment, ignoring its
  action, with reward 0), ``SAME_STEP`` (the ending step resets at once and returns the new
  episode's first observation; the last observation and info are in ``info["final_obs"]`` and
  ``info["final_info"]``) or ``DISABLED`` (the caller resets ended environments with a
  ``reset_mask``; stepping one before raises ``RuntimeError``).
- ``info`` holds each key of the single environments' info with a boolean mask ``_key``:
  ``state_descriptor`` at every step and reset, ``fitness`` and ``descriptor`` for the
  environments whose episode ended at this step.
- ``render()`` returns the frames of the first ``render_envs`` environments (default 1) as a
  tuple, with ``render_mode="rgb_array"``.
- ``close()`` frees the simulations and the renderer and ends the episodes: a ``step()`` then
  raises ``RuntimeError`` saying the env is closed, until a ``reset()`` of every environment,
  after which the env runs as a new one (so does a closed single environment).

Unlike ``SyncVectorEnv``, a step with a NaN or infinite action for an environment that it steps
raises ``ValueError`` before any environment moves; finite actions outside the action space are
clipped to it, as in the single environments (:mod:`uqd_envs.gymnasium.envs`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any, ClassVar

import numpy as np
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from uqd_envs import validation
from uqd_envs.gymnasium import episode_batches, physics_batches
from uqd_envs.gymnasium.envs import check_finite_actions, check_reset_options, clip_actions

__all__ = [
    "UncertainAntVectorEnv",
    "UncertainArmVectorEnv",
    "UncertainHexapodClosedLoopVectorEnv",
    "UncertainHexapodVectorEnv",
    "UncertainTaskVectorEnv",
    "UncertainVectorEnv",
    "UncertainWalkerVectorEnv",
]


def _autoreset_mode(mode: AutoresetMode | str) -> AutoresetMode:
    if isinstance(mode, AutoresetMode):
        return mode
    try:
        return AutoresetMode(mode)
    except ValueError:
        choices = ", ".join(f"{m.name} ({m.value!r})" for m in AutoresetMode)
        raise ValueError(f"autoreset_mode must be one of {choices}, got {mode!r}") from None


def _put(infos: dict, key: str, rows: np.ndarray | None, values: np.ndarray, num: int) -> None:
    """``infos[key][rows] = values`` and ``infos["_" + key][rows] = True`` (zeros elsewhere).

    ``rows`` ``None`` is every environment (``values`` is then stored as it is).
    """
    if rows is None and key not in infos:
        infos[key], infos[f"_{key}"] = values, np.ones(num, np.bool_)
        return
    if key not in infos:
        infos[key] = np.zeros((num, *values.shape[1:]), values.dtype)
        infos[f"_{key}"] = np.zeros(num, np.bool_)
    rows = slice(None) if rows is None else rows
    infos[key][rows] = values
    infos[f"_{key}"][rows] = True


class _Generators(Sequence):
    """The generators of some environments of a vector env, each made on first use."""

    def __init__(self, env: UncertainVectorEnv, rows: np.ndarray | None) -> None:
        self._env, self._rows = env, rows

    def __len__(self) -> int:
        return self._env.num_envs if self._rows is None else len(self._rows)

    def __getitem__(self, j):
        return self._env._generator(j if self._rows is None else int(self._rows[j]))

    def __iter__(self):
        rows = range(self._env.num_envs) if self._rows is None else self._rows.tolist()
        return map(self._env._generator, rows)


class UncertainVectorEnv(VectorEnv):
    """``num_envs`` environments of one task in one batch of episodes (see the module).

    Args:
        num_envs: Environments.
        autoreset_mode: ``AutoresetMode.NEXT_STEP`` (default), ``SAME_STEP`` or ``DISABLED``
            (or their values, ``"NextStep"``...).
        render_mode: ``None`` or ``"rgb_array"``.
        render_envs: How many environments, from the first, :meth:`render` draws.
        **options: The single environment's options (``deterministic``, ``episode_length``;
            ``threads`` for the physics tasks, default every CPU).
    """

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["rgb_array"],
        "autoreset_mode": AutoresetMode.NEXT_STEP,
    }
    _batch_class: ClassVar[type[episode_batches.EpisodeBatch]]

    def __init__(
        self,
        num_envs: int = 1,
        *,
        autoreset_mode: AutoresetMode | str = AutoresetMode.NEXT_STEP,
        render_mode: str | None = None,
        render_envs: int = 1,
        **options: Any,
    ) -> None:
        self.num_envs = validation.check_int("num_envs", num_envs)
        mode = _autoreset_mode(autoreset_mode)
        if render_mode is not None and render_mode != "rgb_array":
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        render_envs = validation.check_int("render_envs", render_envs)
        if render_envs > self.num_envs:
            raise ValueError(
                f"render_envs must be at most num_envs={self.num_envs}, got {render_envs}"
            )
        self.render_mode, self.render_envs = render_mode, render_envs
        self._batch = self._make_batch(self.num_envs, options)
        self.single_observation_space = self._batch.observation_space
        self.single_action_space = self._batch.action_space
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.metadata = {
            **self.metadata,
            "autoreset_mode": mode,
            "render_fps": self._batch.render_fps,
        }
        self._rngs: list[np.random.Generator | None] = [None] * self.num_envs
        self._observations: np.ndarray | None = None
        self._autoreset = np.zeros(self.num_envs, np.bool_)
        self._closed = False  # by close(), until the next full reset

    def _make_batch(self, num_envs: int, options: dict) -> episode_batches.EpisodeBatch:
        return episode_batches.make_batch(
            self._batch_class,
            num_envs,
            options,
            owner=type(self).__name__,
            owner_options=("autoreset_mode", "render_envs", "render_mode"),
        )

    @property
    def autoreset_mode(self) -> AutoresetMode:
        """``metadata["autoreset_mode"]``."""
        return self.metadata["autoreset_mode"]

    @property
    def task_id(self) -> str:
        """The task the environments run."""
        return self._batch.task_id

    def _generator(self, env: int) -> np.random.Generator:
        """Environment ``env``'s generator, drawn at random on first use (as ``Env.np_random``)."""
        rng = self._rngs[env]
        if rng is None:
            rng = self._rngs[env] = seeding.np_random()[0]
        return rng

    def reset(
        self,
        *,
        seed: int | list[int | None] | None = None,
        options: dict[str, Any] | None = None,
    ) -> tuple[np.ndarray, dict[str, Any]]:
        """Resets every environment, or those of ``options["reset_mask"]``.

        Args:
            seed: ``None``, an int (environment ``i`` gets ``seed + i``) or one seed (or
                ``None``) per environment.
            options: ``{"reset_mask": bool array (num_envs,)}`` or ``None``.

        Returns:
            The observations ``(num_envs, ...)`` (the others' last ones where a mask resets
            some) and the info of the reset environments.
        """
        seeds = self._seeds(seed)
        mask = self._reset_mask(options)
        rows = np.flatnonzero(mask).astype(np.int32)
        if not mask.all() and self._observations is None:
            raise RuntimeError("reset() every environment before resetting some of them")
        # every generator is made before any is replaced: a bad seed leaves the env as it was
        seeded = [(i, seeding.np_random(seeds[i])[0]) for i in rows if seeds[i] is not None]
        for i, rng in seeded:
            self._rngs[i] = rng
        infos: dict[str, Any] = {}
        self._start_episodes(rows, infos)
        self._autoreset[rows] = False
        self._closed = False
        return self._observations.copy(), infos

    def _start_episodes(self, rows: np.ndarray, infos: dict[str, Any]) -> None:
        """Starts new episodes in the environments ``rows`` (sorted int32).

        Their first observations go into the vector's, their state descriptors into ``infos``.
        """
        every = len(rows) == self.num_envs
        observation, state_descriptor = self._batch.reset(
            None if every else rows, _Generators(self, rows)
        )
        if every:
            self._observations = observation.copy()
        else:
            self._observations[rows] = observation
        _put(infos, "state_descriptor", None if every else rows, state_descriptor, self.num_envs)

    def _seeds(self, seed) -> list[int | None]:
        if seed is None:
            return [None] * self.num_envs
        if isinstance(seed, (int, np.integer)) and not isinstance(seed, bool):
            return [int(seed) + i for i in range(self.num_envs)]
        if isinstance(seed, (list, tuple)) and len(seed) == self.num_envs:
            return list(seed)
        raise ValueError(
            f"seed must be None, an int or a list of num_envs={self.num_envs} seeds, got {seed!r}"
        )

    def _reset_mask(self, options: dict[str, Any] | None) -> np.ndarray:
        check_reset_options(type(self).__name__, options, ("reset_mask",))
        if not options or "reset_mask" not in options:
            return np.ones(self.num_envs, np.bool_)
        mask = options["reset_mask"]
        if not isinstance(mask, np.ndarray) or mask.dtype != np.bool_:
            raise TypeError(
                "options['reset_mask'] must be a numpy bool array, got "
                f"{type(mask).__name__} of dtype {getattr(mask, 'dtype', None)}"
            )
        if mask.shape != (self.num_envs,):
            raise ValueError(
                f"options['reset_mask'] must have shape ({self.num_envs},), got {mask.shape}"
            )
        if not mask.any():
            raise ValueError("options['reset_mask'] must reset at least one environment")
        return mask

    def step(
        self, actions: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, dict[str, Any]]:
        """Steps every environment (or resets those whose episode ended, see the module).

        Args:
            actions: ``(num_envs, *single_action_space.shape)``.

        Returns:
            Observations, rewards (float64), terminations, truncations and the vector info.
        """
        actions = self._checked_actions(actions)
        resetting, stepping = self._resetting_and_stepping(actions)
        n = self.num_envs
        rewards = np.zeros(n)
        terminations, truncations = np.zeros(n, np.bool_), np.zeros(n, np.bool_)
        infos: dict[str, Any] = {}
        if stepping is None or len(stepping):
            result = self._batch.step(
                stepping,
                clip_actions(
                    actions if stepping is None else actions[stepping], self.single_action_space
                ),
                _Generators(self, stepping),
            )
            where = slice(None) if stepping is None else stepping
            self._observations[where] = result.observation
            rewards[where] = result.reward
            terminations[where], truncations[where] = result.terminated, result.truncated
            self._put_step_infos(infos, result, stepping, resetting)
        reset_rows = np.flatnonzero(resetting).astype(np.int32)
        if len(reset_rows):
            self._start_episodes(reset_rows, infos)
        if self.autoreset_mode != AutoresetMode.SAME_STEP:
            self._autoreset = terminations | truncations
        return self._observations.copy(), rewards, terminations, truncations, infos

    def _checked_actions(self, actions) -> np.ndarray:
        """``actions`` as float64, refused where the env cannot step (closed, not reset)."""
        if self._closed:
            raise RuntimeError(
                f"this {type(self).__name__} is closed (close() was called): reset() every "
                "environment to run it again as a new one"
            )
        if self._observations is None:
            raise RuntimeError("call reset() before step()")
        actions = np.asarray(actions, np.float64)
        shape = (self.num_envs, *self.single_action_space.shape)
        if actions.shape != shape:
            raise ValueError(f"actions must have shape {shape}, got {actions.shape}")
        return actions

    def _resetting_and_stepping(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray | None]:
        """The environments a step resets (bool ``(num_envs,)``) and those it steps.

        The stepped ones are sorted int32 rows, or ``None`` for every environment; their
        actions are checked to be finite before any environment moves.
        """
        mode = self.autoreset_mode
        if mode == AutoresetMode.DISABLED and self._autoreset.any():
            raise RuntimeError(
                f"environments {np.flatnonzero(self._autoreset).tolist()} ended: with "
                "autoreset_mode DISABLED, reset them with options={'reset_mask': ...} first"
            )
        if mode == AutoresetMode.NEXT_STEP and self._autoreset.any():
            resetting = self._autoreset.copy()  # these reset; the others step
            stepping = np.flatnonzero(~resetting).astype(np.int32)
            if not math.isfinite(actions.sum()):  # (the resetting ones' actions are ignored)
                check_finite_actions(actions[stepping])
            return resetting, stepping
        check_finite_actions(actions)
        return np.zeros(self.num_envs, np.bool_), None  # every environment steps

    def _put_step_infos(
        self,
        infos: dict[str, Any],
        result: episode_batches.StepResult,
        stepping: np.ndarray | None,
        resetting: np.ndarray,
    ) -> None:
        """The vector info of the stepped environments ``stepping`` (see the module).

        With ``SAME_STEP`` the environments whose episode ended are marked in ``resetting``.
        """
        n = self.num_envs
        ended = result.ended
        every = np.arange(n, dtype=np.int32) if stepping is None else stepping
        if not ended.any():
            _put(infos, "state_descriptor", stepping, result.state_descriptor, n)
        elif self.autoreset_mode == AutoresetMode.SAME_STEP:
            rows = every[ended]
            final_obs = np.full(n, None, dtype=object)
            for i, observation in zip(rows, result.observation[ended], strict=True):
                final_obs[i] = observation.copy()
            infos["final_obs"], infos["_final_obs"] = final_obs, np.zeros(n, np.bool_)
            infos["_final_obs"][rows] = True
            final_info: dict[str, Any] = {}
            _put(final_info, "state_descriptor", rows, result.state_descriptor[ended], n)
            _put(final_info, "fitness", rows, result.fitness[ended], n)
            _put(final_info, "descriptor", rows, result.descriptor[ended], n)
            infos["final_info"], infos["_final_info"] = final_info, infos["_final_obs"].copy()
            resetting[rows] = True  # at once, by step()
            if not ended.all():
                kept = ~ended
                _put(infos, "state_descriptor", every[kept], result.state_descriptor[kept], n)
        else:
            _put(infos, "state_descriptor", stepping, result.state_descriptor, n)
            _put(infos, "fitness", every[ended], result.fitness[ended], n)
            _put(infos, "descriptor", every[ended], result.descriptor[ended], n)

    def render(self) -> tuple[np.ndarray, ...] | None:
        """The frames of the first ``render_envs`` environments (``rgb_array`` mode)."""
        if self.render_mode != "rgb_array":
            return None
        return tuple(self._batch.render(i) for i in range(self.render_envs))

    def close_extras(self, **kwargs: Any) -> None:
        """Frees the simulations and the renderer; a closed env steps again after a reset()."""
        self._batch.close()
        self._observations = None  # (the full reset that must follow clears the autoresets)
        self._closed = True


class _PhysicsVectorEnv(UncertainVectorEnv):
    def _make_batch(self, num_envs, options):
        return super()._make_batch(num_envs, {"threads": None, **options})


class UncertainAntVectorEnv(_PhysicsVectorEnv):
    """``UncertainAnt-v0`` environments in one batch (``threads=``, default every CPU)."""

    _batch_class = physics_batches.AntEpisodes


class UncertainWalkerVectorEnv(_PhysicsVectorEnv):
    """``UncertainWalker-v0`` environments in one batch (``threads=``, default every CPU)."""

    _batch_class = physics_batches.WalkerEpisodes


class UncertainHexapodVectorEnv(_PhysicsVectorEnv):
    """``UncertainHexapod-v0`` environments in one batch (``threads=``, default every CPU)."""

    _batch_class = physics_batches.HexapodEpisodes


class UncertainHexapodClosedLoopVectorEnv(_PhysicsVectorEnv):
    """``UncertainHexapodClosedLoop-v0`` environments in one batch (``threads=``)."""

    _batch_class = physics_batches.HexapodClosedLoopEpisodes


class UncertainArmVectorEnv(UncertainVectorEnv):
    """``UncertainArm-v0`` environments, evaluated together (numpy batched)."""

    _batch_class = episode_batches.ArmEpisodes


class UncertainTaskVectorEnv(UncertainVectorEnv):
    """A one-shot task's environments (``task_id=``), evaluated together.

    One :meth:`uqd_envs.Task.evaluate` per step.
    """

    _batch_class = episode_batches.TaskEpisodes
