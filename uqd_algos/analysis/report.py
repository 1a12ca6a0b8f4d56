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
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from uqd_algos.analysis.report_figures import Figures, task_figures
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
    columns = ("a", "b", "sampling sizes", "p")
    tables = _family_tables(rows, _GENERAL_FAMILY, _general_heading, columns, _general_cells)
    return "\n".join([*_GENERAL_INTRO, *tables]) + "\n"


_GENERAL_FAMILY = ("task", "backend", "metric")
_GENERAL_INTRO = (
    "# General p-values: the largest corrected p over the sampling sizes",
    "",
    "For each task, metric and pair of algorithms, the largest Bonferroni-corrected p of the "
    'sampling sizes both ran at (the paper\'s "general" p-value): below 0.05, the difference '
    "is significant at every one of them. Pairs with `p < 0.05` are in bold.",
)


def _general_heading(family: tuple, members: Sequence[dict]) -> str:
    task, backend, metric = family
    return f"## {task} ({backend}), {metric}"


def _general_cells(row: dict) -> list[str]:
    return [row["a"], row["b"], row["sampling_sizes"], _bold_if_significant(row["p_general"])]


def _family_tables(
    rows: Sequence[dict],
    fields: Sequence[str],
    heading: Callable[[tuple, Sequence[dict]], str],
    columns: Sequence[str],
    cells: Callable[[dict], Sequence[Any]],
) -> list[str]:
    """Markdown lines: per family (the rows that share ``fields``, sorted), a table.

    Args:
        rows: The table rows.
        fields: The fields that name a family.
        heading: ``(family, its rows) -> its section's heading``.
        columns: The tables' column names.
        cells: ``row -> its cells``.
    """
    lines = []
    families = sorted({tuple(r[f] for f in fields) for r in rows})
    for family in families:
        members = [r for r in rows if tuple(r[f] for f in fields) == family]
        lines += [
            "",
            heading(family, members),
            "",
            _table_line(columns),
            "|" + "---|" * len(columns),
        ]
        lines += [_table_line(cells(r)) for r in members]
    if not families:
        lines += ["", "No family has two algorithms with at least two replications each."]
    return lines


def _table_line(cells: Sequence[Any]) -> str:
    """One row of a markdown table."""
    return "| " + " | ".join(str(cell) for cell in cells) + " |"


def _bold_if_significant(p: float) -> str:
    mark = "**" if p < 0.05 else ""
    return f"{mark}{_format(p)}{mark}"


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
    lines += [_table_line(header), "|" + "---|" * len(header)]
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
        lines.append(_table_line(cells))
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
    columns = ("a", "b", "median a", "median b", "p", "p_adj")
    tables = _family_tables(tests, _WILCOXON_FAMILY, _wilcoxon_heading, columns, _wilcoxon_cells)
    return "\n".join([*_WILCOXON_INTRO, *tables]) + "\n"


_WILCOXON_FAMILY = ("task", "backend", "sampling_size", "metric")
_WILCOXON_INTRO = (
    "# Wilcoxon rank-sum tests (two-sided), Bonferroni-corrected within each family",
    "",
    "A family is one task, backend, sampling size and metric; `p_adj = min(1, m p)` with `m` its "
    "number of pairs. Pairs with `p_adj < 0.05` are in bold.",
)


def _wilcoxon_heading(family: tuple, members: Sequence[dict]) -> str:
    task, backend, size, metric = family
    return f"## {task} ({backend}), S = {size}, {metric} (m = {members[0]['family_size']})"


def _wilcoxon_cells(test: dict) -> list[str]:
    return [
        test["a"],
        test["b"],
        _format(test["median_a"]),
        _format(test["median_b"]),
        _format(test["p"]),
        _bold_if_significant(test["p_bonferroni"]),
    ]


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
    written = _write_tables(out, records, left_out_runs(root, runs), _task_options(runs))
    for task, backends in _backends(records).items():
        for backend in backends:
            # a task on several backends: one set of figures per backend, never pooled
            figures = Figures.of(out, task, backend, several=len(backends) > 1)
            mine = [r for r in records if (r["task"], r["backend"]) == (task, backend)]
            written += task_figures(figures, mine, runs, pools)
    return written


def _write_tables(out: Path, records: Sequence[dict], left_out: str, options: str) -> list[Path]:
    """Writes ``summary``, ``wilcoxon`` and ``wilcoxon_general``, each as ``.csv`` and ``.md``."""
    tests = _wilcoxon(records)
    general = _general(tests)
    return [
        write_csv(out / "summary.csv", SUMMARY_FIELDS, records),
        write_text(out / "summary.md", _summary_markdown(records, left_out, options)),
        write_csv(out / "wilcoxon.csv", _WILCOXON_FIELDS, tests),
        write_text(out / "wilcoxon.md", _wilcoxon_markdown(tests)),
        write_csv(out / "wilcoxon_general.csv", _GENERAL_FIELDS, general),
        write_text(out / "wilcoxon_general.md", _general_markdown(general)),
    ]
