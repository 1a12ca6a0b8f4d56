"""Ant omni-directional (spec 0.2 and 4.4) on the Brax backend.

Brax's ``ant`` model (``brax/envs/assets/ant.xml``, loaded by ``brax.envs``), 0.05 s control steps,
an MLP policy 27 -> 8 (ReLU) -> 8 (tanh) of 296 genes. Per step, the reward is the survival bonus
1 minus ``0.5 * sum(a^2)``, with no forward term, summed until the torso height leaves
``(0.2, 1.0)``. The descriptor is the final torso ``xy``, clipped to ``[-30, 30]^2``. The
uncertainty is Brax's reset noise, drawn from the individual's key: ``q += U(+-0.1)`` on all 15
position coordinates and ``qd = 0.1 N(0, 1)`` on all 14 velocities. The deterministic variant
resets without noise.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from uqd_envs import _validation
from uqd_envs.backends import brax as brax_backend
from uqd_envs.policies import MLPPolicy
from uqd_envs.spec import TaskSpec
from uqd_envs.task import Task

__all__ = ["ANT_POLICY", "make_ant", "ant_bounds"]

ANT_POLICY = MLPPolicy((27, 8, 8))
BOX = 30.0


def ant_bounds(episode_length: int) -> dict:
    """Spec fields that depend on the episode length: reward per step in ``[-3, 1]``."""
    return {
        "episode_length": episode_length,
        "fitness_bounds": (-3.0 * episode_length, 1.0 * episode_length),
        "qd_offset": 3.0 * episode_length,
    }


def make_ant(
    spec: TaskSpec, *, episode_length: int | None = None, pipeline: str = "spring"
) -> Task:
    """Builds an Ant task.

    Args:
        spec: The registered spec.
        episode_length: Control steps (default ``spec.episode_length``, 250); the fitness
            bounds and the QD offset follow it.
        pipeline: Brax pipeline: ``"spring"`` (default), ``"mjx"``, ``"positional"`` or
            ``"generalized"``.
    """
    options: dict[str, object] = {}
    changes: dict[str, object] = {}
    if episode_length is not None:
        episode_length = _validation.as_positive_int("episode_length", episode_length)
        options["episode_length"] = episode_length
        changes.update(ant_bounds(episode_length))
    if pipeline != "spring":
        options["pipeline"] = pipeline
        changes["backends"] = (f"brax-{pipeline}",)
    spec = dataclasses.replace(spec, **changes)
    noise_scale = 0.0 if spec.deterministic_simulation else 0.1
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
            reward_fn=lambda s: s.metrics["reward_survive"] + s.metrics["reward_ctrl"],
            descriptor_fn=lambda s: s.pipeline_state.x.pos[0, :2],
        )
        return fitness, jnp.clip(position, -BOX, BOX)

    return Task(spec, simulate, init_fn=ANT_POLICY.init, options=options)
