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

from uqd_envs import validation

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
    fitness = validation.as_float_array("fitness", fitness, ndim=1)
    inferred = occupancy is None
    if inferred:
        occupancy = fitness > -jnp.inf
    else:
        occupancy = validation.as_bool_mask("occupancy", occupancy, fitness.shape)
    if not validation.is_traced(fitness) and not validation.is_traced(occupancy):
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
    if qd_offset.ndim != 0:
        raise ValueError(f"qd_offset must be one number, got an array of shape {qd_offset.shape}")
    if not jnp.issubdtype(qd_offset.dtype, jnp.floating) and not jnp.issubdtype(
        qd_offset.dtype, jnp.integer
    ):
        raise TypeError(f"qd_offset must be a real number, got dtype {qd_offset.dtype}")
    if not validation.is_traced(qd_offset) and not bool(jnp.isfinite(qd_offset)):
        # a JAX scalar is checked as a Python number is (a traced one cannot be)
        raise ValueError(f"qd_offset must be finite, got {qd_offset!r}")
    return qd_offset


def _as_real(name: str, value: Any) -> jax.Array:
    """A real number or array (float or int, not bool) as float32; ``TypeError`` naming ``name``."""
    if isinstance(value, np.generic):
        value = np.asarray(value)
    if not isinstance(value, jax.Array | np.ndarray | list | tuple | int | float):
        raise TypeError(
            f"{name} must be a real number or an array of them, got {type(value).__name__}"
        )
    dtype = value.dtype if isinstance(value, jax.Array | np.ndarray) else np.asarray(value).dtype
    if not (jnp.issubdtype(dtype, jnp.floating) or jnp.issubdtype(dtype, jnp.integer)) or (
        dtype == np.bool_
    ):
        raise TypeError(f"{name} must be a real number or an array of them, got dtype {dtype}")
    return jnp.asarray(value, jnp.float32)


def qd_score(fitness: Any, *, qd_offset: float, occupancy: Any | None = None) -> jax.Array:
    """QD-Score ``= sum_{filled} f_c + qd_offset * #filled``.

    Args:
        fitness: float ``(C,)`` per-cell fitness.
        qd_offset: The task's offset (``TaskSpec.qd_offset``).
        occupancy: Optional bool ``(C,)``; by default ``fitness > -inf``.

    Raises:
        TypeError: If ``fitness`` is not floating-point, ``occupancy`` not boolean or
            ``qd_offset`` not a real number.
        ValueError: If a shape is wrong, a filled cell has a non-finite fitness, or
            ``qd_offset`` is not finite (a Python, NumPy or concrete JAX number alike; an offset
            traced inside ``jit`` cannot be checked).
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

    Raises:
        TypeError: If a value is not a real number or array (a string, a bool).
        ValueError: If the shapes differ.
    """
    qd = _as_real("qd", qd)
    corrected_qd = _as_real("corrected_qd", corrected_qd)
    if qd.shape != corrected_qd.shape:
        raise ValueError(
            f"qd and corrected_qd must have the same shape, got {qd.shape} and {corrected_qd.shape}"
        )
    safe = jnp.where(qd == 0, 1.0, qd)
    return jnp.where(qd == 0, jnp.where(corrected_qd == 0, 0.0, 1.0), (qd - corrected_qd) / safe)
