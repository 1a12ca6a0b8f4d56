"""What the physics tasks share: their definition record and its one constructor.

A physics task (the Hexapods, the Walker, the Ant) is declared by a :class:`PhysicsTask`: its
episode-length bounds, its Brax simulation, its MuJoCo model, its policy and its reset noise.
The record is the task's factory (``PhysicsTask.__call__``): it checks the options, applies
them to the spec and builds the :class:`~uqd_envs.task.Task` on the Brax or the MuJoCo backend.
The Gymnasium layer (:mod:`uqd_envs.gymnasium`) reads the same record for its environments.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any

import numpy as np

from uqd_envs import validation
from uqd_envs.backends import brax as brax_backend
from uqd_envs.policies import MLPPolicy
from uqd_envs.spec import TaskSpec
from uqd_envs.task import Task

__all__ = [
    "MAX_EPISODE_LENGTH",
    "PhysicsTask",
    "mujoco_mlp_simulation",
    "mujoco_policy_simulate",
    "resolve_options",
]

MAX_EPISODE_LENGTH = 100_000
"""The longest episode a physics task is made with: 100 times the Walker's 1000 steps.

Past it the episode's buffers stop fitting in memory: the Brax rollout of the Walker and the Ant
keeps one float32 per step and individual (256 MB for a batch of 64 at 10^6 steps, 4 GB per
individual at 10^9), the Hexapod's one int32 step index per step, and XLA indexes the steps in
int32 (2^31 - 1 at most); and a float32 return summed over more steps loses its last digits.
"""


def resolve_options(
    spec: TaskSpec,
    *,
    episode_length: int | None,
    pipeline: str,
    backend: str,
    threads: int | None,
    bounds: Callable[[int], dict],
) -> tuple[TaskSpec, dict[str, object], bool]:
    """Checks a physics task's options and applies them to its spec.

    Args:
        spec: The registered spec.
        episode_length: Control steps, or ``None`` for the spec's.
        pipeline: The Brax pipeline (``"spring"`` is the default).
        backend: ``"brax"`` or ``"mujoco"``.
        threads: MuJoCo threads, or ``None``.
        bounds: ``episode_length -> spec fields`` that follow the episode length.

    Returns:
        The task's spec, its options (for provenance) and whether it runs on MuJoCo.

    Raises:
        ValueError: For a bad episode length (not a positive int, or more than
            :data:`MAX_EPISODE_LENGTH`), backend, pipeline or thread count.
    """
    options: dict[str, object] = {}
    changes: dict[str, object] = {}
    if episode_length is not None:
        episode_length = validation.check_int("episode_length", episode_length)
        if episode_length > MAX_EPISODE_LENGTH:
            raise ValueError(
                f"episode_length must be at most {MAX_EPISODE_LENGTH:_} control steps, got "
                f"{episode_length:_}: the episode buffers grow with it (the Brax rollout keeps "
                "a float32 per step and individual: 4 GB per individual at 10^9 steps)"
            )
        options["episode_length"] = episode_length
        changes.update(bounds(episode_length))
    on_mujoco = validation.as_backend(backend, pipeline, threads) == "mujoco"
    if on_mujoco:
        options.update(backend="mujoco", threads=threads)
        # MuJoCo C steps each simulation alone, whatever the batch: bit for bit
        changes.update(
            backends=("mujoco",),
            jittable=False,
            batch_invariance_rtol=0.0,
            batch_invariance_atol=0.0,
        )
    elif pipeline != "spring":
        options["pipeline"] = pipeline
        changes["backends"] = (f"brax-{pipeline}",)
    return dataclasses.replace(spec, **changes), options, on_mujoco


def mujoco_policy_simulate(
    physics,
    policy: MLPPolicy,
    *,
    spec: TaskSpec,
    noise_scale: float,
    threads: int | None,
    descriptor_fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
    average_descriptor: bool = False,
    action_scale: np.ndarray | None = None,
):
    """The MuJoCo-backend ``simulate(params, keys)`` of a closed-loop MLP task.

    Args:
        physics: The task's MuJoCo model object (``AntModel``, ``WalkerModel``): ``model``,
            ``substeps``, ``reset_qpos_qvel``, ``observe``, ``reward`` and ``done``.
        policy: The genotype layout.
        spec: The task's spec (episode length).
        noise_scale: The reset-noise scale (0 for the deterministic variant).
        threads: Simulation threads.
        descriptor_fn: The per-step state descriptor (see ``run_episodes``).
        average_descriptor: Average it over the unmasked steps.
        action_scale: ``(nu,)`` float32 factors of the policy's outputs (the controls are
            ``action_scale * tanh(...)``); ``None`` sends the outputs as they are.
    """
    from uqd_envs.backends import mujoco as mujoco_backend

    simulator = mujoco_backend.BatchSimulator(physics.model, threads)

    def simulate(params, keys):
        seeds = mujoco_backend.seeds_from_keys(keys) if keys is not None else [0] * len(params)
        starts = [physics.reset_qpos_qvel(np.random.default_rng(s), noise_scale) for s in seeds]
        states = simulator.initial_states(*(np.stack(part) for part in zip(*starts, strict=True)))
        act = policy.batch_on_host(np.asarray(params), action_scale)
        result = mujoco_backend.run_episodes(
            simulator,
            states,
            episode_length=spec.episode_length,
            substeps=physics.substeps,
            controller=lambda step, s, rows: act(physics.observe(s), rows),
            reward_fn=physics.reward,
            done_fn=physics.done,
            descriptor_fn=descriptor_fn,
            average_descriptor=average_descriptor,
        )
        return result.fitness.astype(np.float32), result.descriptor.astype(np.float32)

    return simulate


def mujoco_mlp_simulation(task: PhysicsTask, spec: TaskSpec, noise_scale: float, threads):
    """The MuJoCo-backend ``simulate`` of a closed-loop MLP task (:func:`mujoco_policy_simulate`).

    The task's model (``task.mujoco_model()``), policy, action scale and state descriptor.
    """
    physics = task.mujoco_model()
    return mujoco_policy_simulate(
        physics,
        task.policy,
        spec=spec,
        noise_scale=noise_scale,
        threads=threads,
        descriptor_fn=physics.state_descriptor,
        average_descriptor=task.average_descriptor,
        action_scale=task.action_scale,
    )


@dataclasses.dataclass(frozen=True, kw_only=True, eq=False)
class PhysicsTask:
    """The definition of a physics task, and its factory ``task(spec, **options) -> Task``.

    Attributes:
        name: The task's name: its ids are ``{name}-v0`` and ``{name}-deterministic-v0``.
        title: What the messages call it (``"Hexapod"``).
        bounds: ``episode_length -> spec fields`` that follow the episode length.
        brax_simulation: ``(spec, pipeline, noise_scale) -> simulate`` on the Brax backend.
        mujoco_model: Builds the task's MuJoCo model object (``AntModel``...): ``model``,
            ``substeps``, ``dt``, ``reset_qpos_qvel``, ``observe``, ``reward``, ``done`` and
            ``state_descriptor``.
        mujoco_simulation: ``(task, spec, noise_scale, threads) -> simulate`` on the MuJoCo
            backend (default :func:`mujoco_mlp_simulation`).
        policy: The closed-loop policy's genotype layout (``None``: an open-loop controller).
        action_scale: ``(nu,)`` float32 factors of the policy's outputs, or ``None``.
        reset_noise: The reset-noise scale of the noisy variant (0: no reset noise).
        average_descriptor: The descriptor is the state descriptor's mean over the unmasked
            steps (else its value at the last one).
        descriptor_reads_sensors: The state descriptor reads the MuJoCo sensors.
        pipelines: The Brax pipelines the task supports (``None``: every one).
        pipelines_note: Why the other pipelines are refused (for the error).
    """

    name: str
    title: str
    bounds: Callable[[int], dict]
    brax_simulation: Callable[[TaskSpec, str, float], Callable]
    mujoco_model: Callable[[], Any]
    mujoco_simulation: Callable[..., Callable] = mujoco_mlp_simulation
    policy: MLPPolicy | None = None
    action_scale: np.ndarray | None = None
    reset_noise: float = 0.0
    average_descriptor: bool = False
    descriptor_reads_sensors: bool = False
    pipelines: tuple[str, ...] | None = None
    pipelines_note: str = ""

    @property
    def __name__(self) -> str:
        """The factory's name, ``make_{name}`` (``make_walker``...)."""
        return "make_" + self.name.replace("-", "_")

    @property
    def task_ids(self) -> tuple[str, str]:
        """The noisy and the deterministic task."""
        return f"{self.name}-v0", f"{self.name}-deterministic-v0"

    def __call__(
        self,
        spec: TaskSpec,
        *,
        episode_length: int | None = None,
        pipeline: str = "spring",
        backend: str = "brax",
        threads: int | None = None,
    ) -> Task:
        """Builds the task.

        Args:
            spec: The registered spec.
            episode_length: Control steps, at most 100_000 (default ``spec.episode_length``);
                the fitness bounds and the QD offset follow it.
            pipeline: Brax pipeline: ``"spring"`` (default), ``"mjx"``, ``"positional"`` or
                ``"generalized"`` (those of :attr:`pipelines`).
            backend: ``"brax"`` (default) or ``"mujoco"`` (MuJoCo C on the host; the reset
                noise is drawn by ``numpy.random.default_rng(seed)`` from the individual's
                key, as the Gymnasium environment draws it).
            threads: MuJoCo backend only: simulation threads (default: every CPU).

        Raises:
            ValueError: For a bad episode length, pipeline, backend or thread count.
        """
        if self.pipelines is not None and pipeline not in self.pipelines:
            raise ValueError(
                f"pipeline: the {self.title} supports the pipelines {self.pipelines}, got "
                f"{pipeline!r}{self.pipelines_note}"
            )
        spec, options, on_mujoco = resolve_options(
            spec,
            episode_length=episode_length,
            pipeline=pipeline,
            backend=backend,
            threads=threads,
            bounds=self.bounds,
        )
        noise_scale = 0.0 if spec.deterministic_simulation else self.reset_noise
        init_fn = None if self.policy is None else self.policy.init
        if on_mujoco:
            simulate = self.mujoco_simulation(self, spec, noise_scale, threads)
            return Task(spec, simulate, init_fn=init_fn, options=options)
        return Task(
            spec,
            self.brax_simulation(spec, pipeline, noise_scale),
            init_fn=init_fn,
            options=options,
            shards_on_cpu=brax_backend.shards_on_cpu(pipeline),
        )
