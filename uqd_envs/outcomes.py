"""What an evaluation returns: the simulator's outcomes checked, and the ground-truth record.

:func:`checked_outcome` is the shape check of every simulator's outcomes (a ``(B, 1)``
descriptor, which would broadcast, is refused); :class:`GroundTruth` is what
:meth:`uqd_envs.Task.ground_truth` returns.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from uqd_envs.spec import TaskSpec

__all__ = ["GroundTruth", "checked_outcome"]


class GroundTruth(NamedTuple):
    """A batch's expected outcomes and spreads (:meth:`Task.ground_truth`).

    Attributes:
        fitness: ``(B,)`` expected fitness.
        descriptor: ``(B, d)`` expected descriptor.
        fitness_std: ``(B,)`` standard deviation of the fitness.
        descriptor_std: ``(B, d)`` standard deviation of each descriptor dimension.
    """

    fitness: jax.Array
    descriptor: jax.Array
    fitness_std: jax.Array
    descriptor_std: jax.Array

    @property
    def spread(self) -> jax.Array:
        """``(B,)`` mean descriptor std over the dimensions: minus the reproducibility."""
        return jnp.mean(self.descriptor_std, axis=-1)


def checked_outcome(
    spec: TaskSpec, batch: int, fitness: Any, descriptor: Any
) -> tuple[jax.Array, jax.Array]:
    """The simulator's ``fitness (B,)`` and ``descriptor (B, d)`` as float32, shapes checked.

    Raises:
        ValueError: If a shape is not exactly the declared one (``(B, 1)`` broadcast into a
            2-D descriptor would duplicate its column).
    """
    fitness = jnp.asarray(fitness, jnp.float32)
    descriptor = jnp.asarray(descriptor, jnp.float32)
    expected = ((batch,), (batch, spec.descriptor_size))
    if (fitness.shape, descriptor.shape) != expected:
        raise ValueError(
            f"the simulator of task {spec.id!r} returned fitness of shape "
            f"{fitness.shape} and descriptor of shape {descriptor.shape} for {batch} "
            f"genotypes; the spec declares fitness {expected[0]} and descriptor "
            f"{expected[1]} (descriptor_size={spec.descriptor_size})"
        )
    return fitness, descriptor
