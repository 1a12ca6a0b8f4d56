"""The plain, corrected and loss figures of one scored archive.

See docs/methodology.md: Metrics (QD-Score, coverage and max fitness; Corrected archive;
QD-Score loss). :func:`corrected_scores` is the one place that turns an archive's stored fitness
and its re-evaluation (:func:`~uqd_envs.metrics.reevaluate`) into the seven figures the run log
and :func:`uqd_envs.adapters.score_archive` report, under the same names.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax

from uqd_envs.metrics.qd import QDMetrics, qd_metrics, qd_score_loss

__all__ = ["CorrectedScores", "corrected_scores"]


class CorrectedScores(NamedTuple):
    """The plain and corrected QD metrics of an archive and its QD-Score loss.

    The fields are scalar JAX arrays (as :func:`~uqd_envs.metrics.qd_metrics` returns them);
    :meth:`as_floats` gives the same record of Python floats. The field names are the run log's
    (``uqd_algos.runner.LogRow``) and :class:`uqd_envs.adapters.ArchiveScores`'s.

    Attributes:
        qd_score: QD-Score of the stored (uncorrected) fitness, with the task's offset.
        coverage: Fraction of filled cells of the stored archive.
        max_fitness: Best stored fitness (``-inf`` for an empty archive).
        corrected_qd_score: QD-Score of the corrected archive.
        corrected_coverage: Its coverage.
        corrected_max_fitness: Its max fitness.
        qd_score_loss: ``(QD - corrected QD) / QD`` (see :func:`~uqd_envs.metrics.qd_score_loss`).
    """

    qd_score: jax.Array
    coverage: jax.Array
    max_fitness: jax.Array
    corrected_qd_score: jax.Array
    corrected_coverage: jax.Array
    corrected_max_fitness: jax.Array
    qd_score_loss: jax.Array

    @property
    def plain(self) -> QDMetrics:
        """The uncorrected side as :class:`~uqd_envs.metrics.QDMetrics`."""
        return QDMetrics(self.qd_score, self.coverage, self.max_fitness)

    @property
    def corrected(self) -> QDMetrics:
        """The corrected side as :class:`~uqd_envs.metrics.QDMetrics`."""
        return QDMetrics(
            self.corrected_qd_score, self.corrected_coverage, self.corrected_max_fitness
        )

    def as_floats(self) -> CorrectedScores:
        """The same figures as Python floats (``float`` of each field)."""
        return CorrectedScores(*(float(value) for value in self))


def corrected_scores(
    uncorrected_fitness: Any,
    result: Any,
    *,
    qd_offset: float,
    occupancy: Any | None = None,
) -> CorrectedScores:
    """The plain, corrected and loss figures of an archive and its re-evaluation.

    Args:
        uncorrected_fitness: float ``(C,)`` the archive's stored per-cell fitness (``-inf`` where
            empty), or the uncorrected archive's of an in-cell re-evaluation
            (``result.uncorrected.fitness``).
        result: The archive's :class:`~uqd_envs.metrics.ReevaluationResult`; its corrected
            archive gives the corrected side.
        qd_offset: The task's offset (``TaskSpec.qd_offset``), on both sides.
        occupancy: Optional bool ``(C,)`` of the uncorrected side; by default
            ``uncorrected_fitness > -inf``. The corrected side's is always its fitness above
            ``-inf``.

    Returns:
        A :class:`CorrectedScores` of scalar arrays.

    Raises:
        TypeError, ValueError: As :func:`~uqd_envs.metrics.qd_metrics` for bad fitness,
            occupancy or offset.
    """
    plain = qd_metrics(uncorrected_fitness, qd_offset=qd_offset, occupancy=occupancy)
    corrected = qd_metrics(result.corrected.fitness, qd_offset=qd_offset)
    return CorrectedScores(
        qd_score=plain.qd_score,
        coverage=plain.coverage,
        max_fitness=plain.max_fitness,
        corrected_qd_score=corrected.qd_score,
        corrected_coverage=corrected.coverage,
        corrected_max_fitness=corrected.max_fitness,
        qd_score_loss=qd_score_loss(plain.qd_score, corrected.qd_score),
    )
