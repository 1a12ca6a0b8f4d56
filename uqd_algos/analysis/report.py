"""``uqd report``: the paper's analysis of a result store, as files.

:func:`write_report` writes into ``out``:

* ``summary.csv``: one row per finished run (:data:`~uqd_algos.analysis.SUMMARY_FIELDS`);
* ``summary.md``: per task, backend, algorithm and sampling size, the median and quartiles
  over replications of the corrected QD-Score, QD-Score loss, time to convergence, RS and FRS,
  and the algorithms' rank by median corrected QD-Score; its first line names the runs left
  out, those that failed or have yet to resume (:func:`left_out_runs`), and the next the
  options the runs gave their tasks (``episode_length=5`` at smoke scale);
* ``wilcoxon.csv`` and ``wilcoxon.md``: the pairwise rank-sum tests of every (task, backend,
  sampling size, metric) family, with Bonferroni-corrected p-values;
* ``wilcoxon_general.csv`` and ``wilcoxon_general.md``: the "general" p-value of each pair
  of algorithms on a task and metric, the largest corrected p over the task's sampling sizes
  (the value the paper quotes when it calls a difference significant at every sampling size);
* per task: ``pareto_<task>.png``, ``pareto_best_<task>.png`` (the paper's appendix
  best-solution Pareto plot: every algorithm scored on each cell's best solution),
  ``tradeoff_<task>.png`` (mean corrected fitness against reproducibility of the final
  archives: the performance-reproducibility papers' main figure),
  ``vs_sampling_size_<task>.png`` (QD-Score loss, RS and FRS against S, log axis) and, for 2-D
  descriptors, archives of each algorithm at the largest sampling size, lowest seed:
  ``archives_<task>.png`` (corrected fitness), ``descriptor_std_<task>.png``,
  ``reproducibility_<task>.png`` and ``fitness_reproducibility_<task>.png`` (the per-cell
  terms ``1 - v / V_max`` of the RS and FRS), and ``max_descriptor_std_<task>.png`` /
  ``max_fitness_std_<task>.png`` (per algorithm, the largest std each cell showed over all its
  runs, and ``V_max`` over the whole pool).

A task run on two backends (Brax and MuJoCo, say) follows different dynamics on each: its runs
are never pooled or compared across backends. Each backend then has its own rows, tests and
figures (``pareto_<task>_<backend>.png``...), and ``summary.md`` says so.

Time to convergence is only comparable between runs on the same hardware.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uqd_algos.analysis import plots
from uqd_algos.analysis.results import (
    SUMMARY_FIELDS,
    RunRecord,
    finished_record,
    load_runs,
    pool_archives,
    summarise,
)
from uqd_algos.analysis.statistics import (
    COMPARED_METRICS,
    group_values,
    pairwise_ranksums,
    quartiles,
)
from uqd_algos.experiments.store import write_csv, write_text

__all__ = ["write_report"]

_WILCOXON_FIELDS = (
    "task",
    "backend",
    "sampling_size",
    "metric",
    "a",
    "b",
    "n_a",
    "n_b",
    "median_a",
    "median_b",
    "statistic",
    "p",
    "p_bonferroni",
    "family_size",
)


_GENERAL_FIELDS = ("task", "backend", "metric", "a", "b", "sampling_sizes", "p_general")


def _general(tests: Sequence[dict]) -> list[dict[str, Any]]:
    """Per (task, backend, metric, pair): the largest Bonferroni-corrected p over the sizes."""
    groups: dict[tuple, list[dict]] = {}
    for test in tests:
        key = (test["task"], test["backend"], test["metric"], test["a"], test["b"])
        groups.setdefault(key, []).append(test)
    rows = []
    for (task, backend, metric, a, b), members in sorted(groups.items()):
        rows.append(
            {
                "task": task,
                "backend": backend,
                "metric": metric,
                "a": a,
                "b": b,
                "sampling_sizes": " ".join(str(t["sampling_size"]) for t in members),
                "p_general": max(t["p_bonferroni"] for t in members),
            }
        )
    return rows


def _general_markdown(rows: Sequence[dict]) -> str:
    lines = [
        "# General p-values: the largest corrected p over the sampling sizes",
        "",
        "For each task, metric and pair of algorithms, the largest Bonferroni-corrected p of the "
        'sampling sizes both ran at (the paper\'s "general" p-value): below 0.05, the '
        "difference is significant at every one of them. Pairs with `p < 0.05` are in bold.",
    ]
    fields = ("task", "backend", "metric")
    for family in sorted({tuple(r[f] for f in fields) for r in rows}):
        task, backend, metric = family
        lines += [
            "",
            f"## {task} ({backend}), {metric}",
            "",
            "| a | b | sampling sizes | p |",
            "|---|---|---|---|",
        ]
        for r in (r for r in rows if tuple(r[f] for f in fields) == family):
            mark = "**" if r["p_general"] < 0.05 else ""
            lines.append(
                f"| {r['a']} | {r['b']} | {r['sampling_sizes']} | "
                f"{mark}{_format(r['p_general'])}{mark} |"
            )
    if not rows:
        lines += ["", "No family has two algorithms with at least two replications each."]
    return "\n".join(lines) + "\n"


def _format(value: float) -> str:
    return f"{value:.4g}"


def _backends(records: Sequence[dict]) -> dict[str, list[str]]:
    """``task -> the backends its runs used``, sorted."""
    backends: dict[str, set[str]] = {}
    for record in records:
        backends.setdefault(record["task"], set()).add(record["backend"])
    return {task: sorted(names) for task, names in sorted(backends.items())}


def _task_options(runs: Sequence[RunRecord]) -> str:
    """The options the runs gave their tasks, as one sentence (``""`` where none gave any)."""
    by_task: dict[str, set[str]] = {}
    for run in runs:
        if run.spec.task_options:
            text = ", ".join(f"{k}={v}" for k, v in run.spec.task_options)
            by_task.setdefault(run.spec.task, set()).add(text)
    if not by_task:
        return ""
    said = "; ".join(f"`{t}` with {' or '.join(sorted(o))}" for t, o in sorted(by_task.items()))
    return f"Task options (each task as declared otherwise): {said}."


def _summary_markdown(records: Sequence[dict], left_out: str = "", options: str = "") -> str:
    lines = [
        "# Summary: median [quartiles] over replications",
        "",
        *([f"Left out: {left_out}.", ""] if left_out else []),
        *([options, ""] if options else []),
        "Times are on the algorithm's clock, compilation and metrics excluded "
        "(`time_to_convergence_s`, also the Pareto plots' axis); `summary.csv` gives them on "
        "the paper's clock too, compilation included (`wall_s`, `time_to_convergence_wall_s`).",
        "",
    ]
    for task, names in _backends(records).items():
        if len(names) > 1:
            lines += [
                f"{task} ran on {len(names)} backends ({', '.join(names)}), whose dynamics "
                "differ: its runs are compared within each backend, never pooled across them.",
                "",
            ]
    lines += [
        "`rank`: the algorithm's place by median corrected QD-Score among those run on the same "
        "task, backend and sampling size (1: the highest; `wilcoxon.md` says which differences "
        "are significant).",
        "",
    ]
    header = ["task", "backend", "algorithm", "S", "runs", *COMPARED_METRICS, "rank"]
    lines += ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    fields = ("task", "backend", "label", "sampling_size")
    groups: dict[tuple, list[dict]] = {}
    for record in records:
        groups.setdefault(tuple(record[f] for f in fields), []).append(record)
    medians = {
        k: quartiles([r["corrected_qd_score"] for r in rows])[1] for k, rows in groups.items()
    }
    for key in sorted(groups):
        rows = groups[key]
        task, backend, label, size = key
        cells = [task, backend, label, str(size), str(len(rows))]
        for metric in COMPARED_METRICS:
            q1, median, q3 = quartiles([r[metric] for r in rows])
            cells.append(f"{_format(median)} [{_format(q1)}, {_format(q3)}]")
        rivals = [m for k, m in medians.items() if (k[0], k[1], k[3]) == (task, backend, size)]
        cells.append(str(1 + sum(m > medians[key] for m in rivals)))  # ties share a place
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def _wilcoxon(records: Sequence[dict]) -> list[dict[str, Any]]:
    tests = []
    fields = ("task", "backend", "sampling_size")
    for key in sorted({tuple(r[f] for f in fields) for r in records}):
        family = [r for r in records if tuple(r[f] for f in fields) == key]
        task, backend, size = key
        for metric in COMPARED_METRICS:
            values = {k[0]: v for k, v in group_values(family, ("label",), metric).items()}
            for test in pairwise_ranksums(dict(sorted(values.items()))):
                tests.append(
                    {
                        "task": task,
                        "backend": backend,
                        "sampling_size": size,
                        "metric": metric,
                        **test,
                    }
                )
    return tests


def _wilcoxon_markdown(tests: Sequence[dict]) -> str:
    lines = [
        "# Wilcoxon rank-sum tests (two-sided), Bonferroni-corrected within each family",
        "",
        "A family is one task, backend, sampling size and metric; `p_adj = min(1, m p)` with "
        "`m` its number of pairs. Pairs with `p_adj < 0.05` are in bold.",
    ]
    fields = ("task", "backend", "sampling_size", "metric")
    families = sorted({tuple(t[f] for f in fields) for t in tests})
    for family in families:
        rows = [t for t in tests if tuple(t[f] for f in fields) == family]
        task, backend, size, metric = family
        lines += [
            "",
            f"## {task} ({backend}), S = {size}, {metric} (m = {rows[0]['family_size']})",
            "",
            "| a | b | median a | median b | p | p_adj |",
            "|---|---|---|---|---|---|",
        ]
        for t in rows:
            mark = "**" if t["p_bonferroni"] < 0.05 else ""
            lines.append(
                f"| {t['a']} | {t['b']} | {_format(t['median_a'])} | {_format(t['median_b'])} "
                f"| {_format(t['p'])} | {mark}{_format(t['p_bonferroni'])}{mark} |"
            )
    if not families:
        lines += ["", "No family has two algorithms with at least two replications each."]
    return "\n".join(lines) + "\n"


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


def left_out_runs(root: str | os.PathLike, runs: Sequence[RunRecord] | None = None) -> str:
    """What a report of the store at ``root`` leaves out: its runs that it cannot read as finished.

    Args:
        root: The store.
        runs: The finished runs :func:`load_runs` read from it; read again if not given (a
            report passes its own, so that no run's files are read twice).

    Returns:
        ``""`` when every run has finished with readable files; else one sentence, for example
        ``"3 of its 10 runs: 1 failed (a traceback: .../error.txt), 1 to resume
        (run uqd sweep again), 1 damaged (.../result.npz is unreadable; uqd sweep redoes it)"``.
    """
    import warnings

    from uqd_algos.experiments.store import DamagedFileWarning, ResultStore

    store = ResultStore(root)
    stored = list(store)
    if runs is None:
        with warnings.catch_warnings():  # load_runs names each damaged file where it is used
            warnings.simplefilter("ignore", DamagedFileWarning)
            runs = load_runs(root) if stored else []
    loaded = {run.store.run_id for run in runs}
    pending = [run.path for run in stored if not run.finished]
    damaged = [run for run in stored if run.finished and run.run_id not in loaded]
    unnamed = store.runs_without_spec()
    total = len(stored) + len(unnamed)
    failed = [path / "error.txt" for path in pending if (path / "error.txt").is_file()]
    parts = []
    if failed:
        parts.append(f"{len(failed)} failed (a traceback: {failed[0]})")
    if len(pending) > len(failed):
        parts.append(f"{len(pending) - len(failed)} to resume (run uqd sweep again)")
    if damaged:
        with warnings.catch_warnings(record=True) as caught:  # the first one's file, read again
            warnings.simplefilter("always", DamagedFileWarning)
            finished_record(damaged[0])
        first = str(caught[0].message).split(" (", 1)[0] if caught else str(damaged[0].path)
        parts.append(f"{len(damaged)} damaged ({first}; uqd sweep redoes it)")
    if unnamed:
        parts.append(f"{len(unnamed)} without a spec.json ({unnamed[0]}; uqd sweep rewrites it)")
    count = len(pending) + len(damaged) + len(unnamed)
    if not count:
        return ""
    return f"{count} of its {total} runs: " + ", ".join(parts)


def write_report(
    root: str | os.PathLike, out: str | os.PathLike, runs: Sequence[RunRecord] | None = None
) -> list[Path]:
    """Writes the report of the store at ``root`` into ``out`` (see the module docstring).

    Args:
        root: The store.
        out: The report's directory.
        runs: The finished runs :func:`load_runs` read from ``root``; read if not given.

    Returns:
        The files written.

    Raises:
        FileNotFoundError: If ``root`` holds no finished run.
    """
    import uqd_envs

    runs = load_runs(root) if runs is None else runs
    if not runs:
        why = left_out_runs(root, runs)
        raise FileNotFoundError(
            f"no finished run in {os.fspath(root)!r}" + (f" ({why})" if why else "")
        )
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    pools = pool_archives(runs)
    records = summarise(runs, pools=pools)
    tests = _wilcoxon(records)
    general = _general(tests)
    written = [
        write_csv(out / "summary.csv", SUMMARY_FIELDS, records),
        write_text(
            out / "summary.md",
            _summary_markdown(records, left_out_runs(root, runs), _task_options(runs)),
        ),
        write_csv(out / "wilcoxon.csv", _WILCOXON_FIELDS, tests),
        write_text(out / "wilcoxon.md", _wilcoxon_markdown(tests)),
        write_csv(out / "wilcoxon_general.csv", _GENERAL_FIELDS, general),
        write_text(out / "wilcoxon_general.md", _general_markdown(general)),
    ]
    for task, backends in _backends(records).items():
        for backend in backends:
            # a task on several backends: one set of figures per backend, never pooled
            several = len(backends) > 1
            name = (f"{task}_{backend}" if several else task).replace("/", "_")
            title = f"{task} ({backend})" if several else task
            mine = [r for r in records if (r["task"], r["backend"]) == (task, backend)]
            written.append(plots.pareto_plot(mine, task, out / f"pareto_{name}.png", title=title))
            # the best-solution series exists for runs stored since it was logged
            best = [r for r in mine if np.isfinite(r["best_time_to_convergence_s"])]
            if best:
                written.append(
                    plots.pareto_plot(
                        best,
                        task,
                        out / f"pareto_best_{name}.png",
                        title=f"{title}, best solution of each cell",
                        quality="best_corrected_qd_score",
                        time_field="best_time_to_convergence_s",
                        quality_label="corrected QD-Score of the best solutions",
                    )
                )
            written.append(
                plots.tradeoff_plot(mine, task, out / f"tradeoff_{name}.png", title=title)
            )
            written.append(
                plots.metric_vs_sampling_size(
                    mine,
                    task,
                    [
                        ("qd_score_loss", "QD-Score loss (%)", 100.0),
                        ("reproducibility_score", "Reproducibility-Score", 1.0),
                        ("fitness_reproducibility_score", "Fitness-Reproducibility-Score", 1.0),
                    ],
                    out / f"vs_sampling_size_{name}.png",
                    title=title,
                )
            )
            bounds = uqd_envs.get_spec(task).descriptor_bounds
            if np.asarray(bounds[0]).size != 2:
                continue  # the heatmaps are for 2-D descriptors
            figures = []
            for field, stem, colour in (
                ("corrected_fitness", "archives", "corrected fitness"),
                ("descriptor_std", "descriptor_std", "descriptor std"),
            ):
                size, panels = _archive_panels(runs, task, backend, field)
                figures.append((panels, stem, f"S = {size}: {colour}", colour))
            for field, stem, colour in (
                ("reproducibility", "reproducibility", "per-cell RS, 1 - v / V_max"),
                ("fitness_reproducibility", "fitness_reproducibility", "per-cell FRS"),
            ):
                size, panels = _reproducibility_panels(runs, pools, task, backend, field)
                figures.append((panels, stem, f"S = {size}: {colour}", colour))
            for field, colour in (
                ("descriptor_std", "largest descriptor std"),
                ("fitness_std", "largest fitness std"),
            ):
                panels = _max_std_panels(runs, pools, task, backend, field)
                figures.append((panels, f"max_{field}", f"every run: {colour}", colour))
            for panels, stem, subtitle, colour in figures:
                written.append(
                    plots.archive_heatmaps(
                        panels,
                        bounds,
                        out / f"{stem}_{name}.png",
                        title=f"{title}, {subtitle}",
                        colour_label=colour,
                    )
                )
    return written
