"""The paper's figures from per-run summaries (matplotlib, written to files).

* :func:`pareto_plot`: corrected QD-Score (% of the best median) against the time to
  convergence (in seconds, minutes or hours, whichever keeps the largest below 120 of it:
  :func:`time_unit`), one point per (algorithm, sampling size) at the medians over
  replications, marker size growing with the sampling size, the Pareto front drawn
  (docs/methodology.md: Pareto plot).
* :func:`tradeoff_plot`: mean corrected fitness against reproducibility of the final archives,
  one point per (algorithm, sampling size) with quartile bars (the performance-reproducibility
  papers' main figure).
* :func:`metric_vs_sampling_size`: a metric against ``S`` on a log axis, the median over
  replications with the quartile band, one line per algorithm (QD-Score loss, RS, FRS...).
* :func:`archive_heatmaps`: archives over their CVT cells (each point of the descriptor box
  coloured by the value of its nearest centroid), one panel per algorithm, one colour scale.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uqd_algos.analysis.statistics import group_values, pareto_front, quartiles

__all__ = [
    "archive_heatmaps",
    "metric_vs_sampling_size",
    "pareto_plot",
    "time_unit",
    "tradeoff_plot",
]


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _colours(labels: Sequence[str]) -> dict[str, Any]:
    """One colour per label: tab10, or tab20 for more than 10 labels (repeating past 20)."""
    plt = _pyplot()
    size = 10 if len(labels) <= 10 else 20
    cycle = plt.get_cmap(f"tab{size}")
    return {label: cycle(i % size) for i, label in enumerate(labels)}


TIME_UNITS = (("seconds", 1.0), ("minutes", 60.0), ("hours", 3600.0))
"""The time axes' units, each used up to 120 of it (the hours beyond)."""


def time_unit(seconds: Sequence[float]) -> tuple[str, float]:
    """The unit, and its length in seconds, that shows the largest finite time below 120.

    Seconds below two minutes, minutes below two hours, hours beyond (and seconds where no
    time is finite), so that a laptop's short runs and the paper's long ones both read as
    plain numbers.
    """
    finite = [t for t in seconds if np.isfinite(t)]
    largest = max(finite, default=0.0)
    for name, length in TIME_UNITS[:-1]:
        if largest < 120.0 * length:
            return name, length
    return TIME_UNITS[-1]


def pareto_plot(
    records: Sequence[Mapping[str, Any]],
    task: str,
    path: Path,
    *,
    title: str | None = None,
    quality: str = "corrected_qd_score",
    time_field: str = "time_to_convergence_s",
    quality_label: str = "corrected QD-Score",
) -> Path:
    """The Pareto plot of one task (see the module docstring).

    Args:
        records: Per-run summaries.
        task: The task to plot.
        path: The figure's file.
        title: What the title calls the task (default: its id).
        quality: The summary field on the quality axis (``"best_corrected_qd_score"`` with
            ``time_field="best_time_to_convergence_s"`` gives the paper's best-solution plot).
        time_field: The summary field of the time to convergence, in seconds.
        quality_label: The quality axis's name.
    """
    plt = _pyplot()
    rows = [r for r in records if r["task"] == task]
    points, median_time, percent, unit = _pareto_points(rows, quality, time_field)
    front = pareto_front(percent, median_time)
    colours = _colours(sorted({p[0] for p in points}))
    sizes = sorted({p[1] for p in points})
    areas = {size: 30 + 40 * sizes.index(size) for size in sizes}
    figure, axis = plt.subplots(figsize=(7, 5))
    for (label, size), x, y, on_front in zip(points, median_time, percent, front, strict=True):
        axis.scatter(
            x,
            y,
            s=areas[size],
            color=colours[label],
            edgecolors="black" if on_front else "none",
            linewidths=1.5,
            zorder=3,
        )
    order = np.argsort(median_time[front])
    axis.step(median_time[front][order], percent[front][order], where="post", color="0.4")
    axis.set_xlabel(f"time to convergence ({unit}, median; algorithm clock, compilation excluded)")
    axis.set_ylabel(f"{quality_label} (% of the best median)")
    axis.set_title(f"{title or task}: Pareto front outlined")
    return _legend_and_save(figure, axis, path, colours, areas)


def _pareto_points(
    rows: Sequence[Mapping[str, Any]], quality: str, time_field: str
) -> tuple[list[tuple], np.ndarray, np.ndarray, str]:
    """The Pareto plot's points: per (label, sampling size), the medians over replications.

    Returns:
        The sorted ``(label, sampling size)`` points, their median times ``(P,)`` in ``unit``,
        their median qualities ``(P,)`` in % of the largest absolute median, and ``unit``.
    """
    qd = group_values(rows, ("label", "sampling_size"), quality)
    time = group_values(rows, ("label", "sampling_size"), time_field)
    points = sorted(qd)
    median_qd = np.array([np.median(qd[p]) for p in points])
    median_seconds = [np.median(time[p]) for p in points]
    unit, length = time_unit(median_seconds)
    median_time = np.array(median_seconds) / length
    best = np.max(np.abs(median_qd)) if len(points) else 1.0
    percent = 100.0 * median_qd / (best if best > 0 else 1.0)
    return points, median_time, percent, unit


def _legend_and_save(
    figure, axis, path: Path, colours: Mapping[str, Any], areas: Mapping[int, float]
) -> Path:
    """Gives a one-axis figure a legend of its colours and sizes, saves it and closes it.

    Args:
        figure: The figure.
        axis: Its axis, labelled.
        path: The figure's file.
        colours: ``label -> colour``, in the legend's order.
        areas: ``sampling size -> marker area`` (points squared), in the legend's order.
    """
    for label, colour in colours.items():
        axis.scatter([], [], color=colour, label=label)
    for size, area in areas.items():
        axis.scatter([], [], s=area, color="0.6", label=f"S = {size}")
    axis.legend(fontsize=7, loc="best")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    _pyplot().close(figure)
    return path


def tradeoff_plot(
    records: Sequence[Mapping[str, Any]], task: str, path: Path, *, title: str | None = None
) -> Path:
    """Performance against reproducibility of one task's final archives (methodology: Report).

    One point per (algorithm, sampling size): the medians over replications of the archive's
    reproducibility (minus its mean descriptor std over the ``M`` re-evaluations) on x and of
    its mean corrected fitness on y, with the quartiles as bars. Up and to the right is better.
    Runs with an empty archive (NaN) are left out.

    Args:
        records: Per-run summaries.
        task: The task to plot.
        path: The figure's file.
        title: What the title calls the task (default: its id).
    """
    plt = _pyplot()
    rows = [r for r in records if r["task"] == task]
    fitness = group_values(rows, ("label", "sampling_size"), "mean_corrected_fitness")
    reproducibility = group_values(rows, ("label", "sampling_size"), "archive_reproducibility")
    colours = _colours(sorted({key[0] for key in fitness}))
    sizes = sorted({key[1] for key in fitness})
    markers = {size: 4 + 2 * sizes.index(size) for size in sizes}
    figure, axis = plt.subplots(figsize=(7, 5))
    for key in sorted(fitness):
        kept = _quartile_bars(reproducibility[key], fitness[key])
        if kept is None:
            continue
        (x_low, x_mid, x_high), (y_low, y_mid, y_high) = kept
        axis.errorbar(
            x_mid,
            y_mid,
            xerr=[[x_mid - x_low], [x_high - x_mid]],
            yerr=[[y_mid - y_low], [y_high - y_mid]],
            fmt="o",
            markersize=markers[key[1]],
            color=colours[key[0]],
            elinewidth=0.8,
            zorder=3,
        )
    axis.set_xlabel("reproducibility: - mean descriptor std of the archive (median, quartiles)")
    axis.set_ylabel("mean corrected fitness of the archive (median, quartiles)")
    axis.set_title(f"{title or task}: performance against reproducibility")
    areas = {size: marker**2 for size, marker in markers.items()}
    return _legend_and_save(figure, axis, path, colours, areas)


def _quartile_bars(x: Sequence[float], y: Sequence[float]):
    """The quartiles ``(q1, median, q3)`` of ``x`` and of ``y``, or ``None``.

    Only the pairs where both are finite count; ``None`` where there is none.
    """
    x, y = np.asarray(x, float), np.asarray(y, float)
    kept = np.isfinite(x) & np.isfinite(y)
    if not kept.any():
        return None
    return tuple(np.percentile(v[kept], [25, 50, 75]) for v in (x, y))


def metric_vs_sampling_size(
    records: Sequence[Mapping[str, Any]],
    task: str,
    metrics: Sequence[tuple[str, str, float]],
    path: Path,
    *,
    title: str | None = None,
) -> Path:
    """Metrics against ``S`` (a base-2 log axis): median and quartile band per algorithm.

    Args:
        records: Per-run summaries.
        task: The task to plot.
        metrics: ``(field, axis label, scale)`` per panel (``scale`` multiplies the values,
            e.g. 100 for percentages).
        path: The figure's file.
        title: What the title calls the task (default: its id).
    """
    plt = _pyplot()
    rows = [r for r in records if r["task"] == task]
    labels = sorted({r["label"] for r in rows})
    colours = _colours(labels)
    figure, axes = plt.subplots(1, len(metrics), figsize=(5 * len(metrics), 4), squeeze=False)
    for axis, (field, name, scale) in zip(axes[0], metrics, strict=True):
        groups = group_values(rows, ("label", "sampling_size"), field)
        for label in labels:
            sizes = sorted(s for (lab, s) in groups if lab == label)
            if not sizes:
                continue
            stats = np.array([quartiles(groups[(label, s)]) for s in sizes]) * scale
            axis.plot(sizes, stats[:, 1], marker="o", color=colours[label], label=label)
            axis.fill_between(sizes, stats[:, 0], stats[:, 2], color=colours[label], alpha=0.2)
        _sizes_axis(axis, sorted({s for (_, s) in groups}))
        axis.set_xlabel("sampling size S (log scale)")
        axis.set_ylabel(name)
    axes[0][0].legend(fontsize=7)
    figure.suptitle(f"{title or task}: median and quartiles over replications")
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path


SPELLED_OUT_TICKS = 6
"""Up to this many sizes are labelled as integers (64, 128...); more, as powers of two."""


def _sizes_axis(axis, sizes: Sequence[int]) -> None:
    """A base-2 log x axis whose ticks are the ``sizes`` plotted.

    They are labelled as integers, or as ``2^k`` where there are more than
    :data:`SPELLED_OUT_TICKS` and every one is a power of two (16384 and its neighbours would
    run together); other sizes are slanted instead.
    """
    from matplotlib.ticker import NullLocator

    axis.set_xscale("log", base=2)
    sizes = [int(size) for size in sizes]
    labels, rotation = [str(size) for size in sizes], 0
    if len(sizes) > SPELLED_OUT_TICKS:
        if all(size > 0 and size & (size - 1) == 0 for size in sizes):
            labels = [f"$2^{{{size.bit_length() - 1}}}$" for size in sizes]
        else:
            rotation = 45
    axis.set_xticks(sizes, labels, rotation=rotation)
    axis.xaxis.set_minor_locator(NullLocator())


def archive_heatmaps(
    panels: Sequence[tuple[str, np.ndarray, np.ndarray]],
    bounds: tuple[Sequence[float], Sequence[float]],
    path: Path,
    *,
    title: str,
    colour_label: str,
    resolution: int = 300,
) -> Path:
    """Archives over their CVT cells, one panel each (2-D descriptors).

    Args:
        panels: ``(title, centroids (C, 2), values (C,))``; NaN or ``-inf`` marks an empty cell.
        bounds: The descriptor box ``(low, high)``.
        path: The figure's file.
        title: The figure's title.
        colour_label: The colour bar's label.
        resolution: Pixels per side of each panel.
    """
    from scipy.spatial import cKDTree

    plt = _pyplot()
    low, high = (np.asarray(b, np.float64) for b in bounds)
    xs = np.linspace(low[0], high[0], resolution)
    ys = np.linspace(low[1], high[1], resolution)
    grid = np.stack(np.meshgrid(xs, ys), axis=-1).reshape(-1, 2)
    finite = [v[np.isfinite(v)] for _, _, v in panels]
    pooled = np.concatenate(finite) if finite else np.zeros(0)
    vmin, vmax = (pooled.min(), pooled.max()) if pooled.size else (0.0, 1.0)
    columns = min(4, len(panels))
    rows = -(-len(panels) // columns)
    figure, axes = plt.subplots(rows, columns, figsize=(3.6 * columns, 3.4 * rows), squeeze=False)
    image = None
    for axis, (name, centroids, values) in zip(axes.flat, panels, strict=False):
        nearest = cKDTree(np.asarray(centroids, np.float64)).query(grid)[1]
        pixels = np.asarray(values, np.float64)[nearest].reshape(resolution, resolution)
        pixels = np.where(np.isfinite(pixels), pixels, np.nan)
        image = axis.imshow(
            pixels,
            origin="lower",
            extent=(low[0], high[0], low[1], high[1]),
            vmin=vmin,
            vmax=vmax,
            aspect="auto",
            interpolation="nearest",
        )
        axis.set_facecolor("0.9")
        axis.set_title(name, fontsize=8)
        axis.set_xticks([])
        axis.set_yticks([])
    for axis in list(axes.flat)[len(panels) :]:
        axis.axis("off")
    if image is not None:
        figure.colorbar(image, ax=axes.ravel().tolist(), shrink=0.7, label=colour_label)
    figure.suptitle(title)
    figure.savefig(path, dpi=110)
    plt.close(figure)
    return path
