"""Dispersion archives, Reproducibility-Score and Fitness-Reproducibility-Score.

For a run ``r`` and a cell ``c``, ``v_r(c)`` is the dispersion of ``r``'s solution in ``c`` over
its ``M`` re-evaluations: the per-dimension descriptor standard deviation averaged over
dimensions (the *descriptor dispersion archive*) or the fitness standard deviation (the
*fitness dispersion archive*), kept in the solution's own cell. Over a pool ``P`` of runs of one
task (all the runs being compared):

    V_max(c) = max_{r in P, c filled in r} v_r(c)
    RS(r)    = sum_{c filled in r} (1 - v_r(c) / V_max(c)),   with 0 / 0 := 0

so RS is the number of filled cells when every dispersion is 0, and a run is not penalised for
filling more cells. The FRS is the same on the fitness dispersion.

**Standard deviations, not variances.** The paper's reproducibility figures were computed on
per-solution standard deviations (its Walker descriptor value of 0.31 in Table IV cannot be the
variance of a quantity in ``[0, 1]``, and its authors' re-evaluation code stores stds), so the
std is the default. The normalisation ``1 - v / V_max`` ranks runs differently on ``sigma`` and
``sigma^2``: against a reference at ``V_max = 1``, 1000 cells at ``sigma = 0.5`` score 500 and 600
cells at ``sigma = 0.1`` score 540, but 750 and 594 on the variance. ``dispersion="variance"``
of :func:`dispersion_archives` gives the variance form (see ``docs/methodology.md``).
"""

from __future__ import annotations

from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp

from uqd_envs import validation
from uqd_envs.metrics.reevaluation import ReevaluationResult

__all__ = [
    "DISPERSIONS",
    "DispersionArchives",
    "dispersion_archives",
    "reproducibility_score",
    "fitness_reproducibility_score",
    "max_dispersion_per_cell",
    "reproducibility_per_cell",
]

DISPERSIONS = ("std", "variance")
"""The dispersions :func:`dispersion_archives` offers; ``"std"`` is the paper's (and default)."""

Dispersion = Literal["std", "variance"]


class DispersionArchives(NamedTuple):
    """Per-cell dispersions of one archive's solutions, NaN in empty cells.

    Attributes:
        fitness: float32 ``(C,)``, the fitness std (or variance).
        descriptor: float32 ``(C,)``, the per-dimension descriptor std (or variance) averaged
            over the dimensions.
        occupancy: bool ``(C,)``.
        dispersion: ``"std"`` or ``"variance"``: what the two archives hold.
    """

    fitness: jax.Array
    descriptor: jax.Array
    occupancy: jax.Array
    dispersion: str = "std"


def dispersion_archives(
    result: ReevaluationResult, dispersion: Dispersion = "std"
) -> DispersionArchives:
    """The dispersion archives of a re-evaluated archive (rows are the archive's cells).

    Args:
        result: :func:`~uqd_envs.metrics.reevaluate` of an archive whose row ``c`` is cell ``c``.
        dispersion: ``"std"`` (the paper's, the default) or ``"variance"`` (the square of each
            per-dimension std, then averaged): the one switch between the two forms of the
            Reproducibility-Scores (see the module docstring).

    Raises:
        TypeError: If ``result`` is not a ``ReevaluationResult``.
        ValueError: For another ``dispersion``.
    """
    if not isinstance(result, ReevaluationResult):
        raise TypeError(f"result must be a ReevaluationResult, got {type(result).__name__}")
    if dispersion not in DISPERSIONS:
        raise ValueError(f"dispersion must be one of {DISPERSIONS}, got {dispersion!r}")
    power = 1 if dispersion == "std" else 2
    occupancy = result.occupancy
    return DispersionArchives(
        fitness=jnp.where(occupancy, result.fitness_std**power, jnp.nan),
        descriptor=jnp.where(occupancy, jnp.mean(result.descriptor_std**power, axis=-1), jnp.nan),
        occupancy=occupancy,
        dispersion=dispersion,
    )


def _pool(dispersions: Any, occupancy: Any | None) -> tuple[jax.Array, jax.Array]:
    dispersions = validation.as_float_array("dispersions", dispersions, ndim=2)
    if dispersions.shape[0] == 0:
        raise ValueError(
            "dispersions must hold at least one run (shape (R, C) with R >= 1), got shape "
            f"{dispersions.shape}: a pool of no runs has no V_max"
        )
    if occupancy is None:
        occupancy = ~jnp.isnan(dispersions)
    else:
        occupancy = validation.as_bool_mask("occupancy", occupancy, dispersions.shape)
    if not validation.is_traced(dispersions):
        filled = jnp.where(occupancy, dispersions, 0.0)
        if bool(jnp.any(~jnp.isfinite(filled))) or bool(jnp.any(filled < 0)):
            raise ValueError("dispersions must be finite and >= 0 in every filled cell (occupancy)")
    return jnp.where(occupancy, dispersions, 0.0), occupancy


def max_dispersion_per_cell(dispersions: Any, occupancy: Any | None = None) -> jax.Array:
    """``V_max(c)`` over a pool of runs.

    Args:
        dispersions: float ``(R, C)`` per-run, per-cell dispersions (NaN where empty).
        occupancy: Optional bool ``(R, C)``; by default the non-NaN entries.

    Returns:
        float32 ``(C,)``; 0 for cells that no run filled.
    """
    dispersions, occupancy = _pool(dispersions, occupancy)
    return jnp.max(jnp.where(occupancy, dispersions, 0.0), axis=0)


def reproducibility_score(dispersions: Any, occupancy: Any | None = None) -> jax.Array:
    """Reproducibility-Score of each run of a pool, from its descriptor dispersion archive.

    Args:
        dispersions: float ``(R, C)`` descriptor dispersion per run and cell (the
            ``descriptor`` field of :func:`dispersion_archives`, stacked over the ``R`` runs of
            the pool: stds by default), NaN where empty.
        occupancy: Optional bool ``(R, C)``; by default the non-NaN entries.

    Returns:
        float32 ``(R,)`` scores, each in ``[0, filled cells of that run]``.

    Raises:
        ValueError: For an empty pool (``R = 0``), or a negative or non-finite dispersion in a
            filled cell.
    """
    dispersions, occupancy = _pool(dispersions, occupancy)
    return jnp.sum(jnp.where(occupancy, _per_cell(dispersions, occupancy), 0.0), axis=1)


def _per_cell(dispersions: jax.Array, occupancy: jax.Array) -> jax.Array:
    v_max = jnp.max(jnp.where(occupancy, dispersions, 0.0), axis=0)
    ratio = jnp.where(v_max > 0, dispersions / jnp.where(v_max > 0, v_max, 1.0), 0.0)
    return jnp.where(occupancy, 1.0 - ratio, jnp.nan)


def reproducibility_per_cell(dispersions: Any, occupancy: Any | None = None) -> jax.Array:
    """Each run's per-cell terms ``1 - v_r(c) / V_max(c)`` of its (Fitness-)Reproducibility-Score.

    The per-cell RS (or FRS, on fitness dispersions) archive of each run of a pool: its sum
    over a run's filled cells is :func:`reproducibility_score`.

    Args:
        dispersions: float ``(R, C)`` per-run, per-cell dispersions (NaN where empty).
        occupancy: Optional bool ``(R, C)``; by default the non-NaN entries.

    Returns:
        float32 ``(R, C)`` in ``[0, 1]``, NaN in the cells a run left empty.

    Raises:
        ValueError: As :func:`reproducibility_score`.
    """
    dispersions, occupancy = _pool(dispersions, occupancy)
    return _per_cell(dispersions, occupancy)


def fitness_reproducibility_score(dispersions: Any, occupancy: Any | None = None) -> jax.Array:
    """Fitness-Reproducibility-Score: :func:`reproducibility_score` on fitness dispersions."""
    return reproducibility_score(dispersions, occupancy)
