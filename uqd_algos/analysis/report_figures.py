"""The figures of one task in a report (see :mod:`uqd_algos.analysis.report`).

:func:`task_figures` writes, for one task on one backend, the Pareto plots, the trade-off plot,
the metrics against the sampling size and, for 2-D descriptors, the archive heatmaps.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from uqd_algos.analysis import plots
from uqd_algos.analysis.results import PoolArchives, RunRecord

__all__ = ["Figures", "task_figures"]


def task_figures(
    figures: Figures,
    records: Sequence[dict],
    runs: Sequence[RunRecord],
    pools: Sequence[PoolArchives],
) -> list[Path]:
    """Writes the figures of one task on one backend; returns their files.

    Args:
        figures: Where they go and what they call the task.
        records: The :func:`~uqd_algos.analysis.summarise` records of its runs.
        runs: Every finished run of the report (the heatmaps pick theirs).
        pools: :func:`~uqd_algos.analysis.pool_archives` of ``runs``.
    """
    return _summary_figures(figures, records) + _archive_figures(figures, runs, pools)


@dataclasses.dataclass(frozen=True, kw_only=True)
class Figures:
    """Where the figures of one task on one backend go, and what they call it.

    Attributes:
        out: The report's directory.
        task: The task id.
        backend: The backend its runs used.
        name: The files' suffix (``arm-v0``; ``ant-v0_mujoco`` for a task on several backends).
        title: What the figures' titles call it (``ant-v0 (mujoco)`` likewise).
    """

    out: Path
    task: str
    backend: str
    name: str
    title: str

    @classmethod
    def of(cls, out: Path, task: str, backend: str, *, several: bool) -> Figures:
        """The figures of ``task`` on ``backend``, one of ``several`` backends or its only one."""
        name = (f"{task}_{backend}" if several else task).replace("/", "_")
        title = f"{task} ({backend})" if several else task
        return cls(out=out, task=task, backend=backend, name=name, title=title)

    def path(self, stem: str) -> Path:
        """The file of the figure ``stem`` (``pareto``, ``archives``...)."""
        return self.out / f"{stem}_{self.name}.png"


_VS_SAMPLING_SIZE = (
    ("qd_score_loss", "QD-Score loss (%)", 100.0),
    ("reproducibility_score", "Reproducibility-Score", 1.0),
    ("fitness_reproducibility_score", "Fitness-Reproducibility-Score", 1.0),
)
"""The panels of ``vs_sampling_size_<task>.png``: ``(field, axis label, scale)``."""


def _summary_figures(figures: Figures, records: Sequence[dict]) -> list[Path]:
    """The Pareto plots, the trade-off plot and the metrics against ``S`` of one task."""
    task, title = figures.task, figures.title
    written = [plots.pareto_plot(records, task, figures.path("pareto"), title=title)]
    # the best-solution series exists for runs stored since it was logged
    best = [r for r in records if np.isfinite(r["best_time_to_convergence_s"])]
    if best:
        written.append(
            plots.pareto_plot(
                best,
                task,
                figures.path("pareto_best"),
                title=f"{title}, best solution of each cell",
                quality="best_corrected_qd_score",
                time_field="best_time_to_convergence_s",
                quality_label="corrected QD-Score of the best solutions",
            )
        )
    written.append(plots.tradeoff_plot(records, task, figures.path("tradeoff"), title=title))
    written.append(
        plots.metric_vs_sampling_size(
            records,
            task,
            list(_VS_SAMPLING_SIZE),
            figures.path("vs_sampling_size"),
            title=title,
        )
    )
    return written


def _archive_figures(
    figures: Figures, runs: Sequence[RunRecord], pools: Sequence[PoolArchives]
) -> list[Path]:
    """The archive heatmaps of one task (none unless its descriptors are 2-D)."""
    import uqd_envs

    bounds = uqd_envs.get_spec(figures.task).descriptor_bounds
    if np.asarray(bounds[0]).size != 2:
        return []  # the heatmaps are for 2-D descriptors
    task, backend = figures.task, figures.backend
    heatmaps = []
    for field, stem, colour in (
        ("corrected_fitness", "archives", "corrected fitness"),
        ("descriptor_std", "descriptor_std", "descriptor std"),
    ):
        size, panels = _archive_panels(runs, task, backend, field)
        heatmaps.append((panels, stem, f"S = {size}: {colour}", colour))
    for field, stem, colour in (
        ("reproducibility", "reproducibility", "per-cell RS, 1 - v / V_max"),
        ("fitness_reproducibility", "fitness_reproducibility", "per-cell FRS"),
    ):
        size, panels = _reproducibility_panels(runs, pools, task, backend, field)
        heatmaps.append((panels, stem, f"S = {size}: {colour}", colour))
    for field, colour in (
        ("descriptor_std", "largest descriptor std"),
        ("fitness_std", "largest fitness std"),
    ):
        panels = _max_std_panels(runs, pools, task, backend, field)
        heatmaps.append((panels, f"max_{field}", f"every run: {colour}", colour))
    return [
        plots.archive_heatmaps(
            panels,
            bounds,
            figures.path(stem),
            title=f"{figures.title}, {subtitle}",
            colour_label=colour,
        )
        for panels, stem, subtitle, colour in heatmaps
    ]


def _chosen_runs(runs: Sequence[RunRecord], task: str, backend: str):
    """Per algorithm label, its run at the largest sampling size with the lowest seed."""
    mine = [r for r in runs if (r.spec.task, r.backend) == (task, backend)]
    largest = max(r.spec.sampling_size for r in mine)
    chosen: dict[str, RunRecord] = {}
    for run in sorted(mine, key=lambda r: r.spec.seed):
        if run.spec.sampling_size == largest:
            chosen.setdefault(run.spec.label, run)
    return largest, dict(sorted(chosen.items()))


def _archive_panels(runs: Sequence[RunRecord], task: str, backend: str, field: str):
    largest, chosen = _chosen_runs(runs, task, backend)
    panels = []
    for label, run in chosen.items():
        arrays = run.arrays("centroids", field)
        panels.append((label, arrays["centroids"], arrays[field]))
    return largest, panels


def _reproducibility_panels(runs, pools, task: str, backend: str, field: str):
    """The per-cell RS (or FRS) archive of each chosen run, from its pool."""
    largest, chosen = _chosen_runs(runs, task, backend)
    panels = []
    for label, run in chosen.items():
        pool = next(p for p in pools if run.store.run_id in p.run_ids)
        row = pool.run_ids.index(run.store.run_id)
        panels.append((label, pool.centroids, getattr(pool, field)[row]))
    return largest, panels


def _max_std_panels(runs, pools, task: str, backend: str, field: str):
    """Per algorithm, each cell's largest std over all its runs; then ``V_max`` per pool."""
    labels = {r.store.run_id: r.spec.label for r in runs}
    panels = []
    mine = [p for p in pools if p.pool[:2] == (task, backend)]
    for pool in mine:
        values = getattr(pool, field)
        for label in sorted({labels[i] for i in pool.run_ids}):
            rows = [k for k, i in enumerate(pool.run_ids) if labels[i] == label]
            filled = ~np.isnan(values[rows])
            top = np.max(np.where(filled, values[rows], -np.inf), axis=0)
            panels.append((label, pool.centroids, np.where(np.any(filled, 0), top, np.nan)))
        suffix = f" ({pool.pool[2]} cells)" if len(mine) > 1 else ""
        pooled = getattr(pool, "max_" + field)
        filled = np.any(~np.isnan(values), axis=0)
        panels.append(
            (f"all runs: V_max{suffix}", pool.centroids, np.where(filled, pooled, np.nan))
        )
    return panels
