"""The paper's analysis of a result store: per-run figures, statistics, plots, the report.

* :mod:`~uqd_algos.analysis.results`: :func:`load_runs`, :func:`summarise` (corrected
  QD-Score, QD-Score loss, time to convergence, RS and FRS with pooled per-cell ``V_max``;
  the best-solution variant), :func:`pool_archives` (per-cell RS and FRS terms, ``V_max``).
* :mod:`~uqd_algos.analysis.statistics`: Wilcoxon rank-sum tables with Bonferroni correction,
  quartiles, Pareto fronts.
* :mod:`~uqd_algos.analysis.plots`: the Pareto plot, metrics against the sampling size and
  archive heatmaps.
* :mod:`~uqd_algos.analysis.report`: :func:`write_report`, behind ``uqd report``.
"""

from uqd_algos.analysis.report import write_report
from uqd_algos.analysis.results import (
    SUMMARY_FIELDS,
    PoolArchives,
    RunRecord,
    load_runs,
    pool_archives,
    summarise,
)
from uqd_algos.analysis.statistics import bonferroni, pairwise_ranksums, pareto_front

__all__ = [
    "SUMMARY_FIELDS",
    "PoolArchives",
    "RunRecord",
    "bonferroni",
    "load_runs",
    "pairwise_ranksums",
    "pareto_front",
    "pool_archives",
    "summarise",
    "write_report",
]
