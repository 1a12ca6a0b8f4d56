"""The planar redundant Arm (docs/methodology.md: Arm), pure JAX.

A chain of ``n`` links of length ``1 / (2n)`` anchored at ``(0.5, 0.5)``. Gene ``x_k`` in
``[0, 1]`` (clipped) sets joint angle ``theta_k = 2 pi x_k - pi``; the absolute angle of link ``j``
is ``phi_j = sum_{k <= j} theta_k``.

* Fitness: ``-std(x)``, the population standard deviation of the clipped genes (the authors'
  code and QDax; the paper says "negative variance"). In ``[-0.5, 0]``.
* Descriptor: the end-effector position ``(0.5 + sum_j cos(phi_j) / (2n),
  0.5 + sum_j sin(phi_j) / (2n))``, in ``[0, 1]^2``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from uqd_envs import validation
from uqd_envs.noise import NoiseModel
from uqd_envs.spec import TaskSpec
from uqd_envs.task import Task

__all__ = ["arm_kinematics", "make_arm"]


def arm_kinematics(params: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The noiseless Arm: fitness and end-effector position.

    Args:
        params: ``(..., n)`` genes (clipped to ``[0, 1]``).

    Returns:
        ``fitness (...,)`` and ``descriptor (..., 2)``, float32.
    """
    # joints on the leading axis: XLA's CPU reductions over a long minor axis vectorise better
    x = jnp.moveaxis(jnp.clip(jnp.asarray(params, jnp.float32), 0.0, 1.0), -1, 0)
    n = x.shape[0]
    fitness = -jnp.std(x, axis=0)
    phi = jnp.cumsum(2.0 * jnp.pi * x - jnp.pi, axis=0)
    link = 1.0 / (2.0 * n)
    descriptor = 0.5 + link * jnp.stack([jnp.cos(phi).sum(0), jnp.sin(phi).sum(0)], axis=-1)
    return fitness, descriptor


def _simulate(params: jax.Array, keys: jax.Array | None) -> tuple[jax.Array, jax.Array]:
    del keys  # the Arm itself is deterministic; all uncertainty is declared noise
    return arm_kinematics(params)


def make_arm(
    spec: TaskSpec, *, num_joints: int | None = None, noise: NoiseModel | None = None
) -> Task:
    """Builds an Arm task from its declared spec.

    Args:
        spec: The registered spec (its ``genotype_size`` is the default number of joints).
        num_joints: Number of joints, the genotype size (at least 2); defaults to
            ``spec.genotype_size``.
        noise: Replaces the declared noise model.

    Returns:
        The task; its spec is ``spec`` with ``genotype_size`` and ``noise`` replaced.

    Raises:
        TypeError: If ``num_joints`` is not an int or ``noise`` is not a NoiseModel.
        ValueError: If ``num_joints < 2``.
    """
    options: dict[str, object] = {}
    changes: dict[str, object] = {}
    if num_joints is not None:
        num_joints = validation.check_int("num_joints", num_joints)
        if num_joints < 2:
            raise ValueError(f"num_joints must be at least 2, got {num_joints}")
        options["num_joints"] = changes["genotype_size"] = num_joints
    if noise is not None and not isinstance(noise, NoiseModel):
        raise TypeError(f"noise must be a uqd_envs.noise.NoiseModel, got {type(noise).__name__}")
    if noise is not None:
        options["noise"] = noise
        changes["noise"] = noise
    return Task(dataclasses.replace(spec, **changes), _simulate, options=options)
