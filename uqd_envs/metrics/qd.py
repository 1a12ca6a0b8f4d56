"""QD-Score (with offset), coverage, max fitness and QD-Score loss.

See docs/methodology.md: QD-Score, coverage and max fitness; QD-Score loss.

All functions take plain arrays: the per-cell ``fitness (C,)`` of an archive and, optionally, its
``occupancy (C,)``. When ``occupancy`` is omitted, a cell is filled when its fitness is above
``-inf`` (the convention of :class:`uqd_envs.archive.Archive`). They are jittable.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from uqd_envs import _validation

__all__ = ["QDMetrics", "qd_metrics", "qd_score", "coverage", "max_fitness", "qd_score_loss"]


class QDMetrics(NamedTuple):
    """The three archive metrics (scalar arrays).

    Attributes:
        qd_score: ``sum of the filled cells' fitness + qd_offset * filled cells``.
        coverage: Fraction of filled cells, in ``[0, 1]``.
        max_fitness: Best fitness of a filled cell (``-inf`` for an empty archive).
    """

    qd_score: jax.Array
    coverage: jax.Array
    max_fitness: jax.Array


def _fitness_and_occupancy(fitness: Any, occupancy: Any | None) -> tuple[jax.Array, jax.Array]:
    fitness = _validation.as_float_array("fitness", fitness, ndim=1)
    inferred = occupancy is None
    if inferred:
        occupancy = fitness > -jnp.inf
    else:
        occupancy = _validation.as_bool_mask("occupancy", occupancy, fitness.shape)
    if not _validation.is_traced(fitness) and not _validation.is_traced(occupancy):
        # NaN is never "empty" (only -inf is), so with the occupancy inferred it is refused too
        filled = (occupancy | jnp.isnan(fitness)) if inferred else occupancy
        bad = jnp.flatnonzero(filled & ~jnp.isfinite(fitness))
        if bad.size:
            raise ValueError(
                f"fitness must be finite in every filled cell (occupancy); cells "
                f"{bad[:10].tolist()} are not"
            )
    return fitness, occupancy


def _check_offset(qd_offset: Any) -> float | jax.Array:
    numbers = int | float | np.integer | np.floating
    if isinstance(qd_offset, bool | np.bool_) or not isinstance(qd_offset, numbers | jax.Array):
        raise TypeError(f"qd_offset must be a number, got {type(qd_offset).__name__}")
    if isinstance(qd_offset, numbers):
        qd_offset = float(qd_offset)
        if not math.isfinite(qd_offset):
            raise ValueError(f"qd_offset must be finite, got {qd_offset!r}")
    return qd_offset


def qd_score(fitness: Any, *, qd_offset: float, occupancy: Any | None = None) -> jax.Array:
    """QD-Score ``= sum_{filled} f_c + qd_offset * #filled``.

    Args:
        fitness: float ``(C,)`` per-cell fitness.
        qd_offset: The task's offset (``TaskSpec.qd_offset``).
        occupancy: Optional bool ``(C,)``; by default ``fitness > -inf``.

    Raises:
        TypeError: If ``fitness`` is not floating-point or ``occupancy`` not boolean.
        ValueError: If a shape is wrong or a filled cell has a non-finite fitness.
    """
    fitness, occupancy = _fitness_and_occupancy(fitness, occupancy)
    qd_offset = _check_offset(qd_offset)
    return jnp.sum(jnp.where(occupancy, fitness + qd_offset, 0.0))


def coverage(fitness: Any, *, occupancy: Any | None = None) -> jax.Array:
    """Fraction of filled cells, in ``[0, 1]``."""
    fitness, occupancy = _fitness_and_occupancy(fitness, occupancy)
    return jnp.mean(occupancy.astype(jnp.float32))


def max_fitness(fitness: Any, *, occupancy: Any | None = None) -> jax.Array:
    """Best fitness among the filled cells (``-inf`` when none is filled)."""
    fitness, occupancy = _fitness_and_occupancy(fitness, occupancy)
    return jnp.max(jnp.where(occupancy, fitness, -jnp.inf))


def qd_metrics(fitness: Any, *, qd_offset: float, occupancy: Any | None = None) -> QDMetrics:
    """QD-Score, coverage and max fitness of one archive (see :func:`qd_score`)."""
    fitness, occupancy = _fitness_and_occupancy(fitness, occupancy)  # checked once
    qd_offset = _check_offset(qd_offset)
    return QDMetrics(
        qd_score=jnp.sum(jnp.where(occupancy, fitness + qd_offset, 0.0)),
        coverage=jnp.mean(occupancy.astype(jnp.float32)),
        max_fitness=jnp.max(jnp.where(occupancy, fitness, -jnp.inf)),
    )


def qd_score_loss(qd: Any, corrected_qd: Any) -> jax.Array:
    """QD-Score loss ``(QD - QD_corrected) / QD``, a fraction (the authors report percent).

    When ``QD == 0`` the loss is 0 if the corrected QD-Score is also 0 and 1 otherwise
    (the authors' convention). Both values include the task's offset.

    Args:
        qd: QD-Score of the archive (scalar or array).
        corrected_qd: Corrected QD-Score, same shape.
    """
    qd = jnp.asarray(qd, jnp.float32)
    corrected_qd = jnp.asarray(corrected_qd, jnp.float32)
    if qd.shape != corrected_qd.shape:
        raise ValueError(
            f"qd and corrected_qd must have the same shape, got {qd.shape} and {corrected_qd.shape}"
        )
    safe = jnp.where(qd == 0, 1.0, qd)
    return jnp.where(qd == 0, jnp.where(corrected_qd == 0, 0.0, 1.0), (qd - corrected_qd) / safe)
