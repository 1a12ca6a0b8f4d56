"""``uqd demo``: every algorithm on one task at one sampling size, its scores and archives.

Each algorithm's run is the one a sweep makes of it (:func:`uqd_algos.cli.run.run_spec`);
one that cannot run on the task at this sampling size is named with the reason
(:func:`uqd_algos.core.runnable`). The figure is :func:`uqd_algos.analysis.plots.archive_heatmaps`
of the corrected archives, as a report draws them.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from uqd_algos.cli.outputs import writable_directory
from uqd_algos.cli.run import run, run_spec, write_run

__all__ = ["FIGURE", "command"]

FIGURE = "corrected_archives.png"
"""The demo's figure in its ``--out``: the corrected archives, one panel per algorithm."""


def _skip_reason(name: str, reason: str) -> str:
    """:func:`~uqd_algos.core.runnable`'s reason as the demo says it after ``skipped NAME:``.

    A missing preference is said of "it" (``it needs a preference, which arm-v0 does not
    declare``); a budget's reason names the algorithm, as it is.
    """
    subject = f"{name} needs "
    return "it needs " + reason[len(subject) :] if reason.startswith(subject) else reason


def _runnable_specs(args: argparse.Namespace) -> list:
    """The run of every registered algorithm that can run here; the others are printed."""
    import uqd_algos
    from uqd_algos.core import runnable

    specs = [run_spec(args, name) for name in uqd_algos.list_algorithms()]
    task = specs[0].make_task()  # one task for every run (see RunSpec.make_task)
    kept = []
    for spec in specs:  # MAP-Elites runs at every S >= 1, which --sampling-size ensures
        try:
            config = spec.make_config()
        except ValueError as error:
            reason = str(error)
        else:
            reason = runnable(config, task.spec, args.sampling_size, args.num_cells)
            if reason is not None:
                reason = _skip_reason(config.name, reason)
        if reason is None:
            kept.append(spec)
        else:
            print(f"skipped {spec.algorithm}: {reason}")
    return kept


def _table(results, args: argparse.Namespace) -> None:
    """The scores of every run, the best corrected QD-Score first."""
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"{args.task}, S = {args.sampling_size}, {args.generations} generations")
    for column in ("algorithm", "QD-Score", "corrected QD", "QD loss", "coverage", "time"):
        table.add_column(column, justify="right" if column != "algorithm" else "left")
    for result in sorted(results, key=lambda r: -r.final.corrected_qd_score):
        final = result.final
        table.add_row(
            result.algorithm,
            f"{final.qd_score:.1f}",
            f"{final.corrected_qd_score:.1f}",
            f"{100 * final.qd_score_loss:.1f}%",
            f"{100 * final.corrected_coverage:.1f}%",
            f"{final.time_s:.1f} s",
        )
    Console(width=max(Console().width, 100)).print(table)


def _figure(results, spec, out: Path, title: str) -> Path | None:
    """The corrected archives over their cells, one panel per run (``None`` unless 2-D)."""
    from uqd_algos.analysis import plots

    bounds = spec.descriptor_bounds
    if np.asarray(bounds[0]).size != 2:
        return None  # the heatmaps are for 2-D descriptors
    panels = [
        (
            f"{result.algorithm}\ncorrected QD {result.final.corrected_qd_score:.0f}",
            np.asarray(result.centroids),
            np.asarray(result.corrected.fitness),
        )
        for result in results
    ]
    return plots.archive_heatmaps(
        panels, bounds, out / FIGURE, title=title, colour_label="corrected fitness"
    )


def command(args: argparse.Namespace) -> int:
    """``uqd demo``: see :mod:`uqd_algos.cli`."""
    specs = _runnable_specs(args)
    out = writable_directory("--out", Path(args.out))
    results, seconds = [], []
    print(
        f"uqd demo: {len(specs)} algorithms on {args.task}, sampling size {args.sampling_size}, "
        f"{args.generations} generations, corrected metrics from M = {args.num_reevals}"
    )
    for spec in specs:
        start = time.perf_counter()
        result = run(spec, args)
        seconds.append(time.perf_counter() - start)
        results.append(result)
        write_run(result, out / spec.algorithm)
    _table(results, args)
    title = f"{args.task}, S = {args.sampling_size}: corrected archives"
    plot = _figure(results, specs[0].make_task().spec, out, title)
    print(f"time: algorithm wall clock, metrics excluded; total {sum(seconds):.0f} s")
    if plot is None:
        print(f"written: one folder per algorithm in {out} (no figure: descriptors not 2-D)")
    else:
        print(f"written: {plot} and one folder per algorithm in {out}")
    return 0
