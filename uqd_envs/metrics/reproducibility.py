"""Variance archives, Reproducibility-Score and Fitness-Reproducibility-Score (spec 0.4, 3.5).

For a run ``r`` and a cell ``c``, ``v_r(c)`` is the dispersion of ``r``'s solution in ``c`` over
its ``M`` re-evaluations: the per-dimension descriptor variance averaged over dimensions (the
*descriptor variance archive*) or the fitness variance (the *fitness variance archive*), kept in
the solution's own cell. Over a pool ``P`` of runs of one task (all the runs being compared):

    V_max(c) = max_{r in P, c filled in r} v_r(c)
    RS(r)    = sum_{c filled in r} (1 - v_r(c) / V_max(c)),   with 0 / 0 := 0

so RS is the number of filled cells when every variance is 0, and a run is not penalised for
filling more cells. The FRS is the same on the fitness variance. The paper defines these with
variances (spec 0.4); the authors' code reports a per-run mean std instead (spec 3.5), which this
module does not reproduce.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from uqd_envs import _validation
from uqd_envs.metrics.reevaluation import ReevaluationResult

__all__ = [
    "VarianceArchives",
    "variance_archives",
    "reproducibility_score",
    "fitness_reproducibility_score",
    "max_variance_per_cell",
]


class VarianceArchives(NamedTuple):
    """Per-cell variances of one archive's solutions, NaN in empty cells.

    Attributes:
        fitness_variance: float32 ``(C,)``.
        descriptor_variance: float32 ``(C,)``, the per-dimension variance averaged over dims.
        occupancy: bool ``(C,)``.
    """

    fitness_variance: jax.Array
    descriptor_variance: jax.Array
    occupancy: jax.Array


def variance_archives(result: ReevaluationResult) -> VarianceArchives:
    """The variance archives of a re-evaluated archive (rows are the archive's cells).

    Args:
        result: :func:`~uqd_envs.metrics.reevaluate` of an archive whose row ``c`` is cell ``c``.
    """
    if not isinstance(result, ReevaluationResult):
        raise TypeError(f"result must be a ReevaluationResult, got {type(result).__name__}")
    occupancy = result.occupancy
    return VarianceArchives(
        fitness_variance=jnp.where(occupancy, result.fitness_variance, jnp.nan),
        descriptor_variance=jnp.where(
            occupancy, jnp.mean(result.descriptor_variance, axis=-1), jnp.nan
        ),
        occupancy=occupancy,
    )


def _pool(variances: Any, occupancy: Any | None) -> tuple[jax.Array, jax.Array]:
    variances = _validation.as_float_array("variances", variances, ndim=2)
    if variances.shape[0] == 0:
        raise ValueError(
            "variances must hold at least one run (shape (R, C) with R >= 1), got shape "
            f"{variances.shape}: a pool of no runs has no V_max"
        )
    if occupancy is None:
        occupancy = ~jnp.isnan(variances)
    else:
        occupancy = _validation.as_bool_mask("occupancy", occupancy, variances.shape)
    if not _validation.is_traced(variances):
        filled = jnp.where(occupancy, variances, 0.0)
        if bool(jnp.any(~jnp.isfinite(filled))) or bool(jnp.any(filled < 0)):
            raise ValueError("variances must be finite and >= 0 in every filled cell (occupancy)")
    return jnp.where(occupancy, variances, 0.0), occupancy


def max_variance_per_cell(variances: Any, occupancy: Any | None = None) -> jax.Array:
    """``V_max(c)`` over a pool of runs.

    Args:
        variances: float ``(R, C)`` per-run, per-cell variances (NaN where empty).
        occupancy: Optional bool ``(R, C)``; by default the non-NaN entries.

    Returns:
        float32 ``(C,)``; 0 for cells that no run filled.
    """
    variances, occupancy = _pool(variances, occupancy)
    return jnp.max(jnp.where(occupancy, variances, 0.0), axis=0)


def reproducibility_score(variances: Any, occupancy: Any | None = None) -> jax.Array:
    """Reproducibility-Score of each run of a pool, from its descriptor variance archive.

    Args:
        variances: float ``(R, C)`` descriptor variance per run and cell (the
            ``descriptor_variance`` of :func:`variance_archives`, stacked over the ``R`` runs of
            the pool), NaN where empty.
        occupancy: Optional bool ``(R, C)``; by default the non-NaN entries.

    Returns:
        float32 ``(R,)`` scores, each in ``[0, filled cells of that run]``.

    Raises:
        ValueError: For an empty pool (``R = 0``), or a negative or non-finite variance in a
            filled cell.
    """
    variances, occupancy = _pool(variances, occupancy)
    v_max = jnp.max(jnp.where(occupancy, variances, 0.0), axis=0)
    ratio = jnp.where(v_max > 0, variances / jnp.where(v_max > 0, v_max, 1.0), 0.0)
    return jnp.sum(jnp.where(occupancy, 1.0 - ratio, 0.0), axis=1)


def fitness_reproducibility_score(variances: Any, occupancy: Any | None = None) -> jax.Array:
    """Fitness-Reproducibility-Score: :func:`reproducibility_score` on fitness variances."""
    return reproducibility_score(variances, occupancy)
