"""Metrics that score any QD archive given as plain arrays (docs/methodology.md: Metrics).

* :mod:`~uqd_envs.metrics.qd`: :func:`qd_score` (with offset), :func:`coverage`,
  :func:`max_fitness`, :func:`qd_metrics`, :func:`qd_score_loss`.
* :mod:`~uqd_envs.metrics.scores`: :func:`corrected_scores`, the plain, corrected and loss
  figures of an archive and its re-evaluation (the run log's names).
* :mod:`~uqd_envs.metrics.reevaluation`: :func:`reevaluate`, the corrected archive from ``M``
  re-evaluations, with :func:`roulette_selector` for deep archives.
* :mod:`~uqd_envs.metrics.reproducibility`: :func:`dispersion_archives` (stds by default),
  :func:`reproducibility_score`, :func:`fitness_reproducibility_score`, their per-cell terms
  :func:`reproducibility_per_cell` and :func:`max_dispersion_per_cell` (``V_max``).
* :mod:`~uqd_envs.metrics.convergence`: :func:`time_to_convergence`.
* :mod:`~uqd_envs.metrics.tradeoff`: :func:`mean_true_spread`, :func:`low_noise_share` (from a
  task's ground truth).
"""

from uqd_envs.metrics.convergence import time_to_convergence
from uqd_envs.metrics.qd import (
    QDMetrics,
    coverage,
    max_fitness,
    qd_metrics,
    qd_score,
    qd_score_loss,
)
from uqd_envs.metrics.reevaluation import (
    ReevaluationResult,
    Selector,
    best_selector,
    reevaluate,
    roulette_selector,
)
from uqd_envs.metrics.reproducibility import (
    DISPERSIONS,
    DispersionArchives,
    dispersion_archives,
    fitness_reproducibility_score,
    max_dispersion_per_cell,
    reproducibility_per_cell,
    reproducibility_score,
)
from uqd_envs.metrics.scores import CorrectedScores, corrected_scores
from uqd_envs.metrics.tradeoff import low_noise_share, mean_true_spread

__all__ = [
    "CorrectedScores",
    "DISPERSIONS",
    "DispersionArchives",
    "QDMetrics",
    "ReevaluationResult",
    "Selector",
    "best_selector",
    "corrected_scores",
    "coverage",
    "dispersion_archives",
    "fitness_reproducibility_score",
    "low_noise_share",
    "max_dispersion_per_cell",
    "max_fitness",
    "mean_true_spread",
    "qd_metrics",
    "qd_score",
    "qd_score_loss",
    "reevaluate",
    "reproducibility_per_cell",
    "reproducibility_score",
    "roulette_selector",
    "time_to_convergence",
]
