"""The ``uqd`` command line.

* ``uqd tasks``: the registered tasks and their declared specs.
* ``uqd algorithms``: the registered algorithms, their defaults and budgets.
* ``uqd run --task arm-v0 --algorithm archive-sampling --sampling-size 4096 --generations 500
  --seed 0 --out DIR``: one run; writes ``rows.csv``, ``rows.parquet``, ``archives.npz`` and
  ``run.json`` into ``DIR``. A ``DIR`` that already holds a run is refused before the run
  starts, unless ``--overwrite``. At every log point the rows so far, a checkpoint and a line
  on stderr: an interrupted run (Ctrl-C, SIGTERM) exits with one line and keeps its rows, and
  the same command run again resumes it from its last log point, as a sweep resumes its runs.
* ``uqd sweep CONFIG --out DIR [--workers N | --executor ray]``: every run of a YAML/TOML
  config into a result store; run it again to resume (see :mod:`uqd_algos.experiments`).
* ``uqd report RESULTS --out DIR``: the paper's plots and tables from a result store.
* ``uqd reeval-study --task arm-v0 --out DIR``: the re-evaluation-count study of the paper's
  Appendix B. A ``DIR`` that holds a study is refused, as for ``uqd run``.
* ``uqd score ARCHIVE``: the corrected metrics of an archive saved by pyribs, QDax or us (a
  run directory of ours scores on the task its ``run.json`` or ``spec.json`` records).
* ``uqd demo``: every algorithm on the noisy Arm at one sampling size, a table of corrected
  QD-Score, QD-Score loss and time, and a plot of the corrected archives.

The package parses and prints; the work is done where it belongs (a run by
:func:`uqd_algos.experiments.run_spec`, its files by :class:`uqd_algos.experiments.RunStore`,
the figures by :mod:`uqd_algos.analysis.plots`). One module per command group:
:mod:`~uqd_algos.cli.parser` (the arguments of every command, their types in
:mod:`~uqd_algos.cli.arguments`), :mod:`~uqd_algos.cli.run`, :mod:`~uqd_algos.cli.demo`,
:mod:`~uqd_algos.cli.sweep` (sweep, report, reeval-study), :mod:`~uqd_algos.cli.score`,
:mod:`~uqd_algos.cli.info` (tasks, algorithms); :mod:`~uqd_algos.cli.interrupts` (signals, what
a stopped command keeps, exit statuses), :mod:`~uqd_algos.cli.devices` (``--cpu-devices``),
:mod:`~uqd_algos.cli.outputs` (output directories) and :mod:`~uqd_algos.cli.entry`
(:func:`main`, :func:`console`).
"""

from uqd_algos.cli.entry import console, main
from uqd_algos.cli.run import write_run

__all__ = ["console", "main", "write_run"]

_MOVED = {
    "plot_corrected_archives": "uqd_algos.analysis.plots.archive_heatmaps",
    "RUN_FILES": "uqd_algos.experiments.store.RUN_FILES",
    "KEPT": "uqd_algos.cli.interrupts.KEPT",
    "INTERRUPTED": "uqd_algos.cli.interrupts.INTERRUPTED",
    "DEFAULT_TASK": "uqd_algos.cli.arguments.DEFAULT_TASK",
    "CHECKPOINT": "uqd_algos.cli.run.CHECKPOINT",
    "SPEC": "uqd_algos.cli.run.SPEC",
    "RUN_RECORDS": "uqd_algos.cli.score.RUN_RECORDS",
}


def __getattr__(name: str):
    """A name of the old ``cli.py`` module says where it went (the module became a package)."""
    if name in _MOVED:
        raise AttributeError(f"uqd_algos.cli.{name} moved: use {_MOVED[name]}")
    raise AttributeError(f"module 'uqd_algos.cli' has no attribute {name!r}")
