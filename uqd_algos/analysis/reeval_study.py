"""The re-evaluation-count study of the paper's Appendix B): how large must M be?

See docs/methodology.md: Re-evaluation study (Appendix B.

For each of ``replications`` MAP-Elites runs of a task, every solution of the final archive is
re-evaluated ``M_max`` times for a ground truth (the mean and the median of its fitness, and of
each descriptor dimension). Then, for each ``M``, a fresh set of ``M`` re-evaluations gives the
mean and the median estimates (the same samples for both, so the two are compared on equal
terms), and their errors against the ground truth of the same statistic: ``|f_est - f_gt|`` for
the fitness and the Euclidean distance for the descriptor. The study reports, per statistic and
``M``, the median and quartiles of the errors over all solutions of all replications. The paper
found a plateau from ``M = 512`` on and no real difference between mean and median.
"""

from __future__ import annotations

import dataclasses
import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import jax
import numpy as np

from uqd_algos.core import check_int
from uqd_algos.experiments.store import write_csv, write_text

__all__ = ["PAPER_M_VALUES", "STUDY_FILES", "ReevalStudy", "reeval_study", "write_reeval_study"]

PAPER_M_VALUES = (16, 32, 64, 128, 256, 512, 1024, 2048, 4096, 8192, 16384)
STATISTICS = ("mean", "median")


@dataclasses.dataclass(frozen=True, kw_only=True)
class ReevalStudy:
    """The errors of the study.

    Attributes:
        task: The task id.
        m_values: The ``M`` values.
        m_max: Re-evaluations of the ground truth.
        solutions: Solutions over all replications.
        fitness_errors: ``statistic -> (len(m_values), solutions)`` absolute fitness errors.
        descriptor_errors: ``statistic -> (len(m_values), solutions)`` Euclidean errors.
    """

    task: str
    m_values: tuple[int, ...]
    m_max: int
    solutions: int
    fitness_errors: dict[str, np.ndarray]
    descriptor_errors: dict[str, np.ndarray]

    def rows(self) -> list[dict[str, Any]]:
        """Per statistic, quantity and ``M``: the median, quartiles and count of the errors."""
        rows = []
        for statistic in STATISTICS:
            for quantity, errors in (
                ("fitness", self.fitness_errors[statistic]),
                ("descriptor", self.descriptor_errors[statistic]),
            ):
                for m, values in zip(self.m_values, errors, strict=True):
                    q1, median, q3 = np.percentile(values, [25, 50, 75])
                    rows.append(
                        {
                            "task": self.task,
                            "statistic": statistic,
                            "quantity": quantity,
                            "M": m,
                            "median_error": float(median),
                            "q1_error": float(q1),
                            "q3_error": float(q3),
                            "solutions": int(values.size),
                        }
                    )
        return rows


def _estimates(task, genotypes, occupancy, centroids, key, num_reevals):
    """``statistic -> (fitness (N,), descriptors (N, d))`` from one set of samples."""
    from uqd_envs import metrics

    estimates = {}
    for statistic in STATISTICS:
        result = metrics.reevaluate(
            task,
            genotypes,
            key=jax.random.clone(key),  # the same samples for the mean and the median
            centroids=centroids,
            occupancy=occupancy,
            num_reevals=num_reevals,
            statistic=statistic,
        )
        filled = np.asarray(occupancy)
        estimates[statistic] = (
            np.asarray(result.fitness, np.float64)[filled],
            np.asarray(result.descriptors, np.float64)[filled],
        )
    return estimates


def reeval_study(
    task: str,
    *,
    replications: int = 3,
    sampling_size: int = 1024,
    generations: int = 100,
    num_cells: int = 1024,
    m_values: Sequence[int] = PAPER_M_VALUES,
    m_max: int = 16384,
    seed: int = 0,
    task_options: dict[str, Any] | None = None,
) -> ReevalStudy:
    """Runs the study (see the module docstring).

    Args:
        task: A registered task id.
        replications: MAP-Elites runs whose final archives are studied.
        sampling_size: ``S`` of those runs.
        generations: Their generations.
        num_cells: Their CVT cells.
        m_values: The ``M`` values to compare.
        m_max: Re-evaluations of the ground truth (the paper: 16384).
        seed: Everything is derived from ``jax.random.key(seed)``.
        task_options: Task option overrides (for example a short ``episode_length``).

    Raises:
        ValueError: For a non-positive count or an ``M`` above ``m_max``.
    """
    import uqd_envs

    m_values = _checked_m_values(replications, m_values, m_max)
    built = uqd_envs.make(task, **(task_options or {}))
    keys = jax.random.split(jax.random.key(seed), replications)
    run = {"sampling_size": sampling_size, "generations": generations, "num_cells": num_cells}
    studied = [_replication_errors(built, key, m_values, m_max, **run) for key in keys]
    return ReevalStudy(
        task=built.spec.id,
        m_values=m_values,
        m_max=m_max,
        solutions=sum(count for count, _, _ in studied),
        fitness_errors=_stacked([fitness for _, fitness, _ in studied]),
        descriptor_errors=_stacked([descriptor for _, _, descriptor in studied]),
    )


def _replication_errors(
    task,
    key,
    m_values: tuple[int, ...],
    m_max: int,
    *,
    sampling_size: int,
    generations: int,
    num_cells: int,
) -> tuple[int, dict[str, list[np.ndarray]], dict[str, list[np.ndarray]]]:
    """One replication: a MAP-Elites run, the ground truth of its archive, the errors per ``M``.

    Returns:
        The archive's solutions ``n``, and per statistic, for each ``M``, the fitness errors
        ``(n,)`` and the descriptor errors ``(n,)``.
    """
    run_key, truth_key, estimate_key = jax.random.split(key, 3)
    genotypes, occupancy, centroids = _final_archive(
        task, run_key, sampling_size, generations, num_cells
    )
    archive = (task, genotypes, occupancy, centroids)
    truth = _estimates(*archive, truth_key, m_max)
    fitness_errors = {s: [] for s in STATISTICS}
    descriptor_errors = {s: [] for s in STATISTICS}
    m_keys = jax.random.split(estimate_key, len(m_values))
    for m, m_key in zip(m_values, m_keys, strict=True):
        estimate = _estimates(*archive, m_key, m)
        for statistic in STATISTICS:
            (f_est, d_est), (f_gt, d_gt) = estimate[statistic], truth[statistic]
            fitness_errors[statistic].append(np.abs(f_est - f_gt))
            descriptor_errors[statistic].append(np.linalg.norm(d_est - d_gt, axis=1))
    return int(occupancy.sum()), fitness_errors, descriptor_errors


def _checked_m_values(replications: int, m_values: Sequence[int], m_max: int) -> tuple[int, ...]:
    """``m_values`` as a tuple of ints, once the counts are checked.

    Raises:
        ValueError: For a non-positive count or an ``M`` above ``m_max``.
    """
    for name, value in (("replications", replications), ("m_max", m_max)):
        check_int(name, value, type_error=ValueError)
    m_values = tuple(int(m) for m in m_values)
    if not m_values or min(m_values) < 1 or max(m_values) > m_max:
        raise ValueError(f"m_values must be positive and at most m_max={m_max}, got {m_values}")
    return m_values


def _final_archive(task, key, sampling_size: int, generations: int, num_cells: int):
    """One MAP-Elites run's final archive: ``(genotypes, occupancy (C,) bool, centroids)``."""
    import uqd_algos

    result = uqd_algos.run(
        "map-elites",
        task,
        sampling_size,
        generations,
        key,
        log_every=max(generations, 1),
        num_reevals=2,
        num_cells=num_cells,
        progress=False,
    )
    occupancy = np.asarray(result.archive.fitness) > -np.inf
    return result.archive.genotypes, occupancy, result.centroids


def _stacked(replications: list[dict[str, list[np.ndarray]]]) -> dict[str, np.ndarray]:
    """``statistic -> (len(m_values), solutions)``: per ``M``, every replication's errors."""
    return {
        s: np.stack([np.concatenate(e) for e in zip(*(r[s] for r in replications), strict=True)])
        for s in STATISTICS
    }


STUDY_FILES = ("reeval_study.csv", "reeval_study.json", "reeval_study.png")
"""The files :func:`write_reeval_study` writes."""


def write_reeval_study(study: ReevalStudy, out: str | os.PathLike) -> list[Path]:
    """Writes ``reeval_study.csv``, ``reeval_study.json`` and ``reeval_study.png`` into ``out``."""
    from uqd_algos.analysis.plots import _pyplot, _sizes_axis

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    csv_name, json_name, png_name = STUDY_FILES
    rows = study.rows()
    summary = {"task": study.task, "m_max": study.m_max, "solutions": study.solutions, "rows": rows}
    written = [
        write_csv(out / csv_name, list(rows[0]), rows),
        write_text(out / json_name, json.dumps(summary, indent=2)),
    ]
    plt = _pyplot()
    figure, axes = plt.subplots(1, 2, figsize=(10, 4))
    for axis, quantity in zip(axes, ("descriptor", "fitness"), strict=True):
        for statistic, colour in zip(STATISTICS, ("tab:blue", "tab:orange"), strict=True):
            mine = [r for r in rows if r["quantity"] == quantity and r["statistic"] == statistic]
            x = [r["M"] for r in mine]
            axis.plot(
                x, [r["median_error"] for r in mine], marker="o", color=colour, label=statistic
            )
            axis.fill_between(
                x,
                [r["q1_error"] for r in mine],
                [r["q3_error"] for r in mine],
                color=colour,
                alpha=0.2,
            )
        _sizes_axis(axis, sorted({r["M"] for r in rows}))
        axis.set_xlabel("re-evaluations M (log scale)")
        axis.set_ylabel(f"{quantity} error (median, quartiles)")
        axis.legend()
    figure.suptitle(
        f"{study.task}: estimation error against {study.m_max} re-evaluations "
        f"({study.solutions} solutions)"
    )
    figure.tight_layout()
    path = out / png_name
    try:
        figure.savefig(path, dpi=110)
    finally:
        plt.close(figure)
    written.append(path)
    return written
