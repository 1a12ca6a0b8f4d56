"""Per-slot estimates: the cumulative mean of the 2023 paper, or a sliding sample buffer.

See docs/methodology.md: Composing an algorithm; Extract-MAP-Elites.

* ``"mean"``: a slot's fitness and descriptor are the exact running means over every evaluation
  it received since it entered the container, with its count (:func:`running_mean`).
* ``"buffer"``: a slot keeps its last ``E`` raw samples (:class:`SampleBuffer`, NaN-padded, the
  newest first) and its estimates are their means; the count is the number of samples held, at
  most ``E`` (the authors' newer code, ``E = 500``).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = ["ESTIMATES", "SampleBuffer", "running_mean", "prepend", "buffer_estimates"]

ESTIMATES = ("mean", "buffer")


class SampleBuffer(NamedTuple):
    """The last ``E`` samples of each slot (or candidate), newest first, NaN-padded.

    Attributes:
        fitness: float32 ``(..., E)``.
        descriptors: float32 ``(..., E, d)``.
    """

    fitness: jax.Array
    descriptors: jax.Array


def running_mean(fitness, descriptors, counts, occupied, new_fitness, new_descriptors):
    """The exact running means after ``r`` more samples of each slot.

    Args:
        fitness: float32 ``(X,)`` current estimates (``-inf`` where empty).
        descriptors: float32 ``(X, d)``.
        counts: int32 ``(X,)`` evaluations behind them.
        occupied: bool ``(X,)`` the slots that hold a solution.
        new_fitness: float32 ``(X, r)`` the new samples.
        new_descriptors: float32 ``(X, r, d)``.

    Returns:
        ``(fitness, descriptors, counts)``: empty slots stay empty (``-inf``, count 0).
    """
    old_n = counts.astype(jnp.float32)
    more = new_fitness.shape[1]
    total = old_n + more
    # r = 1: the new sample is added as it is, without a reduction
    sum_f = new_fitness[:, 0] if more == 1 else new_fitness.sum(1)
    sum_d = new_descriptors[:, 0] if more == 1 else new_descriptors.sum(1)
    mean_f = (old_n * jnp.where(occupied, fitness, 0.0) + sum_f) / total
    mean_d = (old_n[:, None] * descriptors + sum_d) / total[:, None]
    return (
        jnp.where(occupied, mean_f, -jnp.inf),
        mean_d,
        jnp.where(occupied, counts + more, 0),
    )


def prepend(buffer: SampleBuffer, fitness: jax.Array, descriptors: jax.Array) -> SampleBuffer:
    """``buffer`` with ``r`` new samples in front (the last drawn first); the oldest fall off.

    Args:
        buffer: ``(X, E)`` and ``(X, E, d)``.
        fitness: float32 ``(X, r)``, in the order they were drawn.
        descriptors: float32 ``(X, r, d)``.
    """
    size = buffer.fitness.shape[-1]
    return SampleBuffer(
        jnp.concatenate([fitness[..., ::-1], buffer.fitness], axis=-1)[..., :size],
        jnp.concatenate([descriptors[..., ::-1, :], buffer.descriptors], axis=-2)[..., :size, :],
    )


def buffer_estimates(buffer: SampleBuffer) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The estimates of a buffer: ``(fitness (X,), descriptors (X, d), counts (X,))``.

    The means of the samples held; an empty buffer has fitness ``-inf``, and a failed sample
    (fitness ``-inf``) makes the fitness ``-inf`` until it falls off.
    """
    held = ~jnp.isnan(buffer.fitness)
    counts = jnp.sum(held, axis=-1, dtype=jnp.int32)
    divisor = jnp.maximum(counts, 1).astype(jnp.float32)
    fitness = jnp.sum(jnp.where(held, buffer.fitness, 0.0), axis=-1) / divisor
    descriptors = (
        jnp.sum(jnp.where(held[..., None], buffer.descriptors, 0.0), axis=-2) / divisor[..., None]
    )
    return jnp.where(counts > 0, fitness, -jnp.inf), descriptors, counts
