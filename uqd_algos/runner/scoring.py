"""The scores of a log point, its log row, and the run's result.

At generation 0, every ``log_every`` generations and at the end, the archive is scored: QD-Score,
coverage and max fitness of its best solutions, the same three on the corrected archive (M
re-evaluations, median), and the QD-Score loss (:func:`uqd_envs.metrics.corrected_scores`). For
Deep-Grid(-sampling) both sides are in-cell (docs/methodology.md: In-cell corrected archive
(Deep-Grid)): each cell's M samples come from slots drawn by the in-cell selector, and the
uncorrected side takes the same statistic of the *stored* values of the same draws, so that the
loss compares like with like (and is exactly zero on a deterministic task). Deep-Grid's rows
also hold the best-solution series of the paper's appendix (each cell's best solution
re-evaluated, ``best_*``); for the other algorithms it is the main one.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import numpy as np

from uqd_algos.containers import CellStore, top_layer
from uqd_algos.core import Algorithm
from uqd_algos.records import LogRow, RunResult
from uqd_envs import metrics
from uqd_envs.archive import Archive
from uqd_envs.task import Task

if TYPE_CHECKING:
    from uqd_algos.runner.clock import Clock
    from uqd_algos.runner.setup import RunPlan

__all__ = ["Scores", "log_row", "run_result", "score_elites", "score_store"]


class Scores(NamedTuple):
    """The metrics of one log point (see :class:`~uqd_algos.records.LogRow`).

    Attributes:
        store: The scored cell store (every slot).
        elites: Its archive of one solution per cell.
        result: The re-evaluation of the main metrics
            (:class:`~uqd_envs.metrics.ReevaluationResult`).
        main: The main figures (in-cell for Deep-Grid).
        best: The best-solution figures (the main ones but for Deep-Grid).
    """

    store: CellStore
    elites: Archive
    result: Any
    main: metrics.CorrectedScores
    best: metrics.CorrectedScores


def score_store(algorithm: Algorithm, task: Task, store: CellStore, centroids, key, num_reevals):
    """The :class:`Scores` of an algorithm's cell store: in-cell for a deep in-cell algorithm."""
    elites = (algorithm.final_archive or top_layer)(store)
    if algorithm.metric_selector is None or store.depth <= 1:
        # one solution per cell: the best-solution metrics are the metrics
        return score_elites(task, store, elites, centroids, key, num_reevals)
    # in-cell metrics (docs/methodology.md: In-cell corrected archive (Deep-Grid)): M slots per
    # cell drawn by the selector; the uncorrected side is the same statistic of the stored
    # values of the same draws. The best-solution series is logged beside them.
    best_key = jax.random.fold_in(key, 1)
    selector = algorithm.metric_selector
    in_cell = dict(fitness=store.fitness, descriptors=store.descriptors, selector=selector)
    result = _reevaluation(task, store.genotypes, key, centroids, num_reevals, **in_cell)
    main = metrics.corrected_scores(
        result.uncorrected.fitness, result, qd_offset=task.spec.qd_offset
    )
    best = score_elites(task, store, elites, centroids, best_key, num_reevals).best
    return Scores(store, elites, result, main, best)


def score_elites(task: Task, store: CellStore, elites: Archive, centroids, key, num_reevals):
    """The :class:`Scores` of a single-depth archive: one solution per cell, each re-evaluated."""
    result = _reevaluation(
        task, elites.genotypes, key, centroids, num_reevals, occupancy=elites.occupancy
    )
    scores = metrics.corrected_scores(elites.fitness, result, qd_offset=task.spec.qd_offset)
    return Scores(store, elites, result, scores, scores)


def _reevaluation(task: Task, genotypes, key, centroids, num_reevals, **cells):
    """:func:`uqd_envs.metrics.reevaluate` over the run's cells, ``M`` samples per solution."""
    return metrics.reevaluate(
        task, genotypes, key=key, centroids=centroids, num_reevals=num_reevals, **cells
    )


def log_row(generation: int, evaluations: int, clock: Clock, scores: Scores) -> LogRow:
    """The log row of a scored archive (see :class:`~uqd_algos.records.LogRow`)."""
    return LogRow(
        generation=generation,
        evaluations=evaluations,
        time_s=clock.algorithm_s,
        wall_s=clock.wall_s,
        **scores.main.as_floats()._asdict(),
        best_qd_score=float(scores.best.qd_score),
        best_corrected_qd_score=float(scores.best.corrected_qd_score),
        best_qd_score_loss=float(scores.best.qd_score_loss),
    )


def run_result(name: str, config, plan: RunPlan, rows, scores: Scores, compile_s: float):
    """The :class:`~uqd_algos.records.RunResult` of a run, from its plan, rows and last scores."""
    task = plan.task
    spec = task.spec
    return RunResult(
        algorithm=name,
        config=config,
        task_id=spec.id,
        task_options=dict(task.options),
        backend=spec.backends[0],
        sampling_size=plan.sampling_size,
        generations=plan.generations,
        rows=tuple(rows),
        centroids=np.asarray(plan.centroids),
        store=scores.store,
        archive=scores.elites,
        corrected=scores.result.corrected,
        dispersion=metrics.dispersion_archives(scores.result),
        compile_s=compile_s,
    )
