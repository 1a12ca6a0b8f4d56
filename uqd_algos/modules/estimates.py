"""Per-slot estimates: the cumulative mean of the 2023 paper, or a sliding window of samples.

See docs/methodology.md: Composing an algorithm; Extract-MAP-Elites.

* ``"mean"``: a slot's fitness and descriptor are the exact running means over every evaluation
  it received since it entered the container, with its count (:func:`running_mean`).
* ``"buffer"``: a slot's estimates are the means of its last ``E`` samples (the authors' newer
  code, ``E = 500``), its count the number of samples held (at most ``E``).

The samples of the windows live in a :class:`SamplePool` beside the container, one row per
solution, and each slot holds the index of its row (the store's ``extra["sample_row"]``): the
insertion rules then move one integer per slot, and a generation touches only the rows of the
solutions it evaluated, not the ``C D E`` samples of the whole container. A row is a ring: a
new sample overwrites the oldest once ``E`` are held.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

__all__ = [
    "ESTIMATES",
    "SamplePool",
    "append",
    "empty_pool",
    "fill",
    "means",
    "reproducibility",
    "running_mean",
]

ESTIMATES = ("mean", "buffer")


class SamplePool(NamedTuple):
    """Rows of up to ``E`` samples (a pytree), each a ring.

    Attributes:
        fitness: float32 ``(P, E)``.
        descriptors: float32 ``(P, E, d)``.
        count: int32 ``(P,)`` samples held (at most ``E``); positions ``< count`` are valid
            until the ring is full, then all are.
        head: int32 ``(P,)`` the position the next sample is written to.
    """

    fitness: jax.Array
    descriptors: jax.Array
    count: jax.Array
    head: jax.Array

    @property
    def window(self) -> int:
        """``E``, samples a row holds."""
        return self.fitness.shape[1]


def empty_pool(rows: int, window: int, descriptor_size: int) -> SamplePool:
    """A pool of ``rows`` empty rows of ``window`` samples."""
    return SamplePool(
        jnp.zeros((rows, window), jnp.float32),
        jnp.zeros((rows, window, descriptor_size), jnp.float32),
        jnp.zeros(rows, jnp.int32),
        jnp.zeros(rows, jnp.int32),
    )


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


def append(pool: SamplePool, rows: jax.Array, fitness: jax.Array, descriptors: jax.Array):
    """``pool`` with ``r`` more samples in each of ``rows``, in the order they were drawn.

    Args:
        pool: The pool.
        rows: int32 ``(X,)`` the rows (out of range: nothing is written).
        fitness: float32 ``(X, r)``.
        descriptors: float32 ``(X, r, d)``.
    """
    window = pool.window
    inside = jnp.clip(rows, 0, pool.count.shape[0] - 1)
    more = fitness.shape[1]
    positions = (pool.head[inside][:, None] + jnp.arange(more)) % window  # (X, r)
    target = jnp.broadcast_to(rows[:, None], positions.shape)
    return SamplePool(
        pool.fitness.at[target, positions].set(fitness, mode="drop"),
        pool.descriptors.at[target, positions].set(descriptors, mode="drop"),
        pool.count.at[rows].set(jnp.minimum(pool.count[inside] + more, window), mode="drop"),
        pool.head.at[rows].set((pool.head[inside] + more) % window, mode="drop"),
    )


def fill(pool: SamplePool, rows: jax.Array, fitness: jax.Array, descriptors: jax.Array):
    """``pool`` with ``rows`` holding exactly these ``k`` samples each (new solutions).

    Args:
        pool: The pool.
        rows: int32 ``(B,)`` the rows (out of range: nothing is written).
        fitness: float32 ``(B, k)``, ``k <= E``.
        descriptors: float32 ``(B, k, d)``.
    """
    k = fitness.shape[1]
    return SamplePool(
        pool.fitness.at[rows, :k].set(fitness, mode="drop"),
        pool.descriptors.at[rows, :k].set(descriptors, mode="drop"),
        pool.count.at[rows].set(k, mode="drop"),
        pool.head.at[rows].set(k % pool.window, mode="drop"),
    )


def means(pool: SamplePool, rows: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The window estimates of ``rows``: ``(fitness (X,), descriptors (X, d), counts (X,))``.

    The means of the samples held; an empty row has fitness ``-inf``, and a failed sample
    (fitness ``-inf``) makes the fitness ``-inf`` until it falls out of the window.
    """
    counts, held, divisor = _held(pool, rows)
    fitness = jnp.sum(jnp.where(held, pool.fitness[rows], 0.0), axis=1) / divisor
    descriptors = _window_mean(pool.descriptors[rows], held, divisor)
    return jnp.where(counts > 0, fitness, -jnp.inf), descriptors, counts


def _held(pool: SamplePool, rows: jax.Array):
    """``(counts (X,), held (X, E), divisor (X,))`` of the rows' samples.

    ``held``: the positions holding samples (a full ring holds them all); ``divisor``: the count
    to divide by, at least 1.
    """
    counts = pool.count[rows]
    held = jnp.arange(pool.window) < counts[:, None]
    return counts, held, jnp.maximum(counts, 1).astype(jnp.float32)


def _window_mean(values: jax.Array, held: jax.Array, divisor: jax.Array) -> jax.Array:
    """``(X, E, d) -> (X, d)``: the mean over the held positions."""
    return jnp.sum(jnp.where(held[..., None], values, 0.0), axis=1) / divisor[:, None]


def reproducibility(pool: SamplePool, rows: jax.Array) -> jax.Array:
    """The window reproducibility of ``rows``, float32 ``(X,)``.

    ``r = -`` the mean over the descriptor dimensions of the (population) std of the samples
    held (docs/methodology.md: Performance and reproducibility). A row with one sample has
    ``r = 0``; an empty row ``-inf``.
    """
    counts, held, divisor = _held(pool, rows)
    samples = pool.descriptors[rows]
    mean = _window_mean(samples, held, divisor)
    variance = _window_mean((samples - mean[:, None]) ** 2, held, divisor)
    spread = jnp.mean(jnp.sqrt(variance), axis=-1)
    return jnp.where(counts > 0, -spread, -jnp.inf)
