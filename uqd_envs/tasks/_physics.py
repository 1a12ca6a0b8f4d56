"""What the physics tasks share: their options, and the MuJoCo-backend closed-loop simulator."""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import numpy as np

from uqd_envs import _validation
from uqd_envs.policies import MLPPolicy
from uqd_envs.spec import TaskSpec

__all__ = ["MAX_EPISODE_LENGTH", "mujoco_policy_simulate", "resolve_options"]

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
        episode_length = _validation.as_positive_int("episode_length", episode_length)
        if episode_length > MAX_EPISODE_LENGTH:
            raise ValueError(
                f"episode_length must be at most {MAX_EPISODE_LENGTH:_} control steps, got "
                f"{episode_length:_}: the episode buffers grow with it (the Brax rollout keeps "
                "a float32 per step and individual: 4 GB per individual at 10^9 steps)"
            )
        options["episode_length"] = episode_length
        changes.update(bounds(episode_length))
    on_mujoco = _validation.as_backend(backend, pipeline, threads) == "mujoco"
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
