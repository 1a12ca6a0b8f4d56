"""Gymnasium environments of the uqdbench tasks, registered when :mod:`uqd_envs` is imported.

``gymnasium.make("uqd_envs:UncertainAnt-v0")`` works without a prior import (Gymnasium imports
``uqd_envs`` first). Every task has a noisy and a ``Deterministic`` variant:

| id | action | episode |
|---|---|---|
| ``UncertainArm-v0`` | the 8 joint values in ``[0, 1]`` | one step |
| ``UncertainHexapod-v0`` | the 18 target joint angles (rad) | 250 steps of 0.02 s |
| ``UncertainHexapodClosedLoop-v0`` | the 18 target joint angles (rad) | 250 steps of 0.02 s |
| ``UncertainWalker-v0`` | 6 motor commands in ``[-1, 1]`` | 1000 steps of 0.008 s |
| ``UncertainAnt-v0`` | 8 motor commands in ``[-1, 1]`` | 250 steps of 0.05 s |
| ``UncertainSphere-v0``, ``UncertainRastrigin-v0`` | the 8 genes in ``[0, 1]`` | one step |
| ``UncertainDirect*-v0`` (the five direct-mapping tasks) | the 3 genes in ``[0, 1]`` | one step |

The synthetic ones (:class:`UncertainTaskEnv`) evaluate their registered task with a key drawn
from ``self.np_random``. :func:`uqd_envs.genotype_policy` turns a task's genotype into the
policy that drives its environment, and :func:`uqd_envs.rollout` runs one episode of it.

The physics environments simulate the MuJoCo backend's models with its step function, so that
they are the same simulation. All randomness comes from ``self.np_random`` after
``reset(seed=...)``: the reset noise of the Walker, the Ant and the closed-loop Hexapod, the
outcome noise of the Arm and the open-loop Hexapod.

**QD-info convention.** Every step's ``info`` holds ``"state_descriptor"``, the task's
per-step descriptor quantity (torso or base xy, foot contacts). At the end of an episode
(``terminated`` or ``truncated``) it also holds ``"descriptor"`` and ``"fitness"``: the
episode's descriptor and fitness as the task defines them. The fitness is the sum of the rewards
of the steps before termination (the reward of the terminating step is returned but, as in the
task, not counted); the noisy Arm and Hexapod add their outcome noise to the fitness and the
descriptor in ``info`` only, never to the per-step rewards.

A NaN or infinite action raises ``ValueError`` and leaves the episode as it was (MuJoCo would
otherwise zero the controls of that step and carry on). A finite action outside the action space
is clipped to it (:func:`clip_actions`) before the step, rewards included: MuJoCo clamps the
controls to their ``ctrlrange`` anyway, but the control cost of the reward was computed on the
raw action (an action of ``1e30`` gave a reward of ``-4e60``); the tasks clip a genotype to its
bounds in the same way (:mod:`uqd_envs.task`). An action inside the space is unchanged. A
simulation that blows up (a state turns NaN or infinite; MuJoCo's automatic reset is off, as on
the MuJoCo backend) terminates its episode at that step with reward 0 and an observation of
zeros and float32's extremes (``numpy.nan_to_num``); the episode's ``fitness`` and
``descriptor`` are NaN, the backends' outcome of such an invalid individual
(:meth:`uqd_envs.Task.evaluate` then gives it fitness ``-inf`` and the centre of the descriptor
box). A finite state beyond float32's range (a
runaway simulation that has not blown up) goes on, as the task scores it, and its observation
shows those values as float32's extremes.

The seed of the Gymnasium episode that matches individual ``i`` of a MuJoCo-backend evaluation
with keys ``keys`` is ``episode_seeds(keys)[i]``.

Every environment has a native vector version (``gymnasium.make_vec(id, num_envs,
vectorization_mode="vector_entry_point")``, :mod:`uqd_envs.gymnasium.vector`), whose
environment ``i`` is exactly this environment reset with the ``i``-th seed.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any, ClassVar

import gymnasium
import numpy as np

from uqd_envs.gymnasium import episode_batches, physics_batches

__all__ = [
    "ENV_IDS",
    "UncertainAntEnv",
    "UncertainArmEnv",
    "UncertainHexapodClosedLoopEnv",
    "UncertainHexapodEnv",
    "UncertainTaskEnv",
    "UncertainWalkerEnv",
    "check_finite_actions",
    "check_reset_options",
    "clip_actions",
    "episode_seeds",
    "register_gymnasium_envs",
]

ENV_IDS = tuple(
    f"Uncertain{name}{variant}-v0"
    for name in (
        "Arm",
        "Hexapod",
        "HexapodClosedLoop",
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


class _BatchOfOneEnv(gymnasium.Env):
    """A task as a Gymnasium environment: a batch of one episode (see ``episode_batches``).

    The vector environments (:mod:`uqd_envs.gymnasium.vector`) run the same batches with
    ``num_envs`` rows, so that their environment ``i`` is exactly this environment.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"]}
    _batch_class: ClassVar[type[episode_batches.EpisodeBatch]]

    def __init__(self, *, render_mode: str | None = None, **options: Any) -> None:
        _check_render_mode(render_mode)
        self.render_mode = render_mode
        self._batch = episode_batches.make_batch(
            self._batch_class, 1, options, owner=type(self).__name__
        )
        self.deterministic = self._batch.deterministic
        self.metadata = {**self.metadata, "render_fps": self._batch.render_fps}
        self.action_space = self._batch.action_space
        self.observation_space = self._batch.observation_space
        self._closed = False  # by close(), until the next reset

    @property
    def task_id(self) -> str:
        """The task this environment runs (``genotype_policy`` reads it)."""
        return self._batch.task_id

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        check_reset_options(type(self).__name__, options)
        super().reset(seed=seed)
        observation, state_descriptor = self._batch.reset(None, [self.np_random])
        self._closed = False
        return observation[0], {"state_descriptor": state_descriptor[0]}

    def step(self, action):
        if self._closed:
            raise RuntimeError(
                f"this {type(self).__name__} is closed (close() was called): reset() it to run "
                "it again as a new one"
            )
        action = np.asarray(action, np.float64)
        shape = self.action_space.shape
        if action.shape != shape:  # (a (1, A) batch is not reshaped: that is a vector env's)
            raise ValueError(f"action must have shape {shape}, got {action.shape}")
        action = action[None]
        check_finite_actions(action)
        result = self._batch.step(None, clip_actions(action, self.action_space), [self.np_random])
        info: dict[str, Any] = {"state_descriptor": result.state_descriptor[0]}
        if result.ended[0]:
            info.update(fitness=float(result.fitness[0]), descriptor=result.descriptor[0])
        return (
            result.observation[0],
            float(result.reward[0]),
            bool(result.terminated[0]),
            bool(result.truncated[0]),
            info,
        )

    def render(self):
        if self.render_mode == "rgb_array":
            return self._batch.render(0)
        return None

    def close(self) -> None:
        self._batch.close()
        self._closed = True


def _check_render_mode(render_mode: str | None) -> None:
    if render_mode is not None and render_mode != "rgb_array":
        raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")


def check_reset_options(owner: str, options: Mapping | None, accepted: Sequence[str] = ()) -> None:
    """Refuses a ``reset`` option that the environment ``owner`` does not take, naming it.

    An ignored option (a misspelt ``reset_mask``) would reset something other than what the
    caller asked for; an empty dict, which Gymnasium's own vector envs pass, is no option.
    """
    if options is None:
        return
    if not isinstance(options, Mapping):
        raise TypeError(f"options must be a dict or None, got {type(options).__name__}")
    unknown = sorted(map(str, set(options) - set(accepted)))
    if unknown:
        takes = f"the options {list(accepted)}" if accepted else "no options"
        raise ValueError(f"{owner}.reset takes {takes}; got unknown {unknown}")


def clip_actions(actions: np.ndarray, space: gymnasium.spaces.Box) -> np.ndarray:
    """Finite actions ``(k, A)`` clipped to one environment's action space ``space``.

    An action inside the space comes back unchanged, bit for bit (see the module docstring).
    """
    return np.clip(actions, space.low, space.high)


def check_finite_actions(actions: np.ndarray) -> None:
    """Refuses NaN or infinite actions ``(k, A)``, naming the entries (of the flat array).

    MuJoCo would replace the controls of such a step by zeros (with a warning) and the episode
    would carry on from a state no controller chose, so the step is refused instead; the
    environment's state is unchanged and the episode can go on with a valid action.
    """
    if math.isfinite(actions.sum()):  # the usual case, in one reduction (NaN and inf propagate)
        return
    flat = actions.reshape(-1)
    bad = np.flatnonzero(~np.isfinite(flat))
    if bad.size:
        raise ValueError(
            f"action must be finite, but entries {bad.tolist()} are {flat[bad].tolist()}"
        )


class UncertainAntEnv(_BatchOfOneEnv):
    """The Ant task (``ant-v0``); reset noise ``q += U(+-0.1)``, ``qd = 0.1 N(0, 1)``.

    Args:
        deterministic: Reset without noise (``ant-deterministic-v0``).
        episode_length: Control steps before truncation (default 250).
        render_mode: ``None`` or ``"rgb_array"``.
    """

    _batch_class = physics_batches.AntEpisodes


class UncertainWalkerEnv(_BatchOfOneEnv):
    """The Walker task (``walker-v0``); reset noise ``U(+-0.005)``; foot-contact descriptor.

    Args: as :class:`UncertainAntEnv` (default episode length 1000).
    """

    _batch_class = physics_batches.WalkerEpisodes


class UncertainHexapodEnv(_BatchOfOneEnv):
    """The Hexapod task (``hexapod-v0``): the action is the 18 joint targets (radians).

    The periodic controller of the task lives outside: :func:`uqd_envs.genotype_policy` (or
    :func:`uqd_envs.tasks.hexapod.hexapod_targets`, one period of targets per genome, sample
    ``(2 t) mod 100`` at step ``t``). The noisy variant adds ``0.05 N(0, 1)`` to the final
    fitness and descriptor.
    """

    _batch_class = physics_batches.HexapodEpisodes


class UncertainHexapodClosedLoopEnv(_BatchOfOneEnv):
    """The closed-loop Hexapod (``hexapod-closed-loop-v0``): 48 observations.

    The action is the 18 joint targets (radians); reset noise ``U(+-0.05)`` rad on the joints.

    :func:`uqd_envs.genotype_policy` gives the task's MLP policy of a genotype.
    """

    _batch_class = physics_batches.HexapodClosedLoopEpisodes


class UncertainArmEnv(_BatchOfOneEnv):
    """The Arm task (``arm-v0``) as a one-step episode.

    The action is the 8 joint values in ``[0, 1]``; the observation is a constant zero; the
    reward is the fitness. The noisy variant adds ``0.01 N(0, 1)`` to the fitness and to each
    descriptor dimension, drawn from ``self.np_random``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 1}
    _batch_class = episode_batches.ArmEpisodes


class UncertainTaskEnv(_BatchOfOneEnv):
    """A one-shot task (no episode) as a one-step environment: the synthetic tasks.

    The action is a genotype in the task's genotype bounds; the observation is a constant zero;
    the reward is the fitness. The step evaluates the task itself (:meth:`uqd_envs.Task.evaluate`)
    with a key drawn from ``self.np_random``, so a seeded episode is reproducible and its outcome
    is a sample of the task's declared noise; the ``Deterministic`` variants evaluate the
    noiseless task. The state descriptor at reset is the centre of the descriptor box; rendering
    draws the last descriptor as a dot in its box.

    Args:
        task_id: A registered one-shot task (``episode_length`` ``None``).
        deterministic: Evaluate without the declared noise.
        episode_length: ``None`` or 1 (the episode is one step).
        render_mode: ``None`` or ``"rgb_array"``.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array"], "render_fps": 1}
    _batch_class = episode_batches.TaskEpisodes

    def __init__(self, task_id: str, **options: Any) -> None:
        super().__init__(task_id=task_id, **options)

    @property
    def task(self):
        """The evaluated :class:`uqd_envs.Task`."""
        return self._batch.task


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
    "HexapodClosedLoop": "UncertainHexapodClosedLoopEnv",
    "Walker": "UncertainWalkerEnv",
    "Ant": "UncertainAntEnv",
}


def register_gymnasium_envs() -> None:
    """Registers the environments of :data:`ENV_IDS` with Gymnasium (idempotent).

    Each has a ``vector_entry_point``: ``gymnasium.make_vec(id, num_envs,
    vectorization_mode="vector_entry_point")`` builds its native vector environment
    (:mod:`uqd_envs.gymnasium.vector`).
    """
    families = [
        (name, "UncertainTaskEnv", {"task_id": task}) for name, task in _ONE_STEP_TASKS.items()
    ]
    families += [(name, cls, {}) for name, cls in _ENTRY_POINTS.items()]
    for name, cls, kwargs in families:
        for variant, deterministic in (("", False), ("Deterministic", True)):
            env_id = f"Uncertain{name}{variant}-v0"
            if env_id in gymnasium.registry:
                continue
            # the environments truncate their own episodes (episode_length=...), so that the
            # final info always carries the episode's fitness and descriptor
            gymnasium.register(
                id=env_id,
                entry_point=f"uqd_envs.gymnasium.envs:{cls}",
                vector_entry_point=f"uqd_envs.gymnasium.vector:{cls.replace('Env', 'VectorEnv')}",
                kwargs={**kwargs, "deterministic": deterministic},
            )
