"""Statistics of the comparison: Wilcoxon rank-sum tables, Bonferroni, medians, Pareto fronts.

The test is ``scipy.stats.ranksums`` (two-sided Wilcoxon rank-sum, normal approximation), as in
the authors' analysis, on the per-replication values of two algorithms. Within one family (a
task, a sampling size and a metric) the ``m = k (k - 1) / 2`` pairwise p-values of ``k``
algorithms are Bonferroni-corrected: ``p_adj = min(1, m p)`` (docs/methodology.md: Metrics; the
authors' code applies no correction).
"""

from __future__ import annotations

import itertools
from collections import defaultdict
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

__all__ = [
    "COMPARED_METRICS",
    "bonferroni",
    "group_values",
    "pairwise_ranksums",
    "pareto_front",
    "quartiles",
]

COMPARED_METRICS = (
    "corrected_qd_score",
    "qd_score_loss",
    "time_to_convergence_s",
    "reproducibility_score",
    "fitness_reproducibility_score",
)


def bonferroni(p_values: Any, family_size: int | None = None) -> np.ndarray:
    """``min(1, m p)`` with ``m`` the family size (default: the number of p-values).

    Raises:
        ValueError: If a p-value is outside ``[0, 1]`` or ``m`` is smaller than their number.
    """
    p = np.asarray(p_values, np.float64)
    m = p.size if family_size is None else family_size
    if p.size and (np.any(p < 0) or np.any(p > 1)):
        raise ValueError("p-values must lie in [0, 1]")
    if m < p.size:
        raise ValueError(f"family_size {m} is smaller than the {p.size} p-values")
    return np.minimum(1.0, p * m)


def pairwise_ranksums(values: Mapping[str, Sequence[float]]) -> list[dict[str, Any]]:
    """Two-sided Wilcoxon rank-sum tests of every pair of groups, Bonferroni-corrected.

    Args:
        values: ``label -> per-replication values``; groups with fewer than 2 values are left
            out of the family (no test is meaningful for them).

    Returns:
        One record per unordered pair (in label order): ``a``, ``b``, ``n_a``, ``n_b``,
        ``median_a``, ``median_b``, ``statistic``, ``p``, ``p_bonferroni`` and
        ``family_size``.
    """
    from scipy import stats

    groups = {k: np.asarray(v, np.float64) for k, v in values.items() if len(v) >= 2}
    pairs = list(itertools.combinations(groups, 2))
    records = []
    for a, b in pairs:
        x, y = groups[a], groups[b]
        statistic, p = stats.ranksums(x, y)
        records.append(
            {
                "a": a,
                "b": b,
                "n_a": x.size,
                "n_b": y.size,
                "median_a": float(np.median(x)),
                "median_b": float(np.median(y)),
                "statistic": float(statistic),
                "p": float(p),
            }
        )
    corrected = bonferroni([r["p"] for r in records], len(pairs))
    for record, value in zip(records, corrected, strict=True):
        record["p_bonferroni"] = float(value)
        record["family_size"] = len(pairs)
    return records


def group_values(
    records: Sequence[Mapping[str, Any]], keys: Sequence[str], metric: str
) -> dict[tuple, list[float]]:
    """``tuple of the key fields -> the metric's values`` over ``records``, in record order."""
    groups: dict[tuple, list[float]] = defaultdict(list)
    for record in records:
        groups[tuple(record[k] for k in keys)].append(float(record[metric]))
    return dict(groups)


def quartiles(values: Sequence[float]) -> tuple[float, float, float]:
    """``(25th percentile, median, 75th percentile)``."""
    q1, median, q3 = np.percentile(np.asarray(values, np.float64), [25, 50, 75])
    return float(q1), float(median), float(q3)


def pareto_front(quality: Sequence[float], time: Sequence[float]) -> np.ndarray:
    """Which points are on the front of high quality and low time.

    See docs/methodology.md: Pareto plot.

    A point is dominated when another has ``(quality >=, time <)`` or ``(quality >, time <=)``.

    Returns:
        bool ``(n,)``.
    """
    q = np.asarray(quality, np.float64)
    t = np.asarray(time, np.float64)
    if q.shape != t.shape or q.ndim != 1:
        raise ValueError(f"quality and time must be 1-D of one length, got {q.shape}, {t.shape}")
    better_or_equal_q = q[None, :] >= q[:, None]
    strictly_faster = t[None, :] < t[:, None]
    strictly_better_q = q[None, :] > q[:, None]
    faster_or_equal = t[None, :] <= t[:, None]
    dominated = (better_or_equal_q & strictly_faster) | (strictly_better_q & faster_or_equal)
    return ~dominated.any(axis=1)
