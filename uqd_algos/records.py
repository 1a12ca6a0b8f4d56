"""The records of a run: its log rows, its result and its checkpoints.

See docs/methodology.md: Run loop and log points.

:class:`LogRow` is one log point, :class:`RunResult` what :func:`uqd_algos.run` returns and
:class:`Checkpoint` a point a run resumes from. The result store
(:mod:`uqd_algos.experiments.store`) writes them; its column list is :data:`ROW_FIELDS`, read
off :class:`LogRow`. The three records are built keyword-only.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from uqd_algos.containers import CellStore
from uqd_algos.core import AlgorithmConfig
from uqd_envs import metrics
from uqd_envs.archive import Archive

__all__ = [
    "BudgetExceededError",
    "Checkpoint",
    "INTEGER_FIELDS",
    "LogRow",
    "ROW_FIELDS",
    "RunResult",
]


class BudgetExceededError(RuntimeError):
    """A generation used more evaluations than the sampling size (an algorithm bug)."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class LogRow:
    """One log point of a run.

    Attributes:
        generation: Generations done.
        evaluations: Evaluations used so far, the initial population included.
        time_s: Algorithm wall-clock seconds so far (metric computation and compilation
            excluded): the clock that compares algorithms fairly.
        wall_s: ``time_s`` plus the seconds this run spent compiling its programs: the
            paper's clock, which counted compilation (metric computation still excluded). A
            program the process had compiled before adds nothing.
        qd_score: QD-Score of the archive's best solutions (with the task's offset); in-cell
            for Deep-Grid (see the module docstring).
        coverage: Fraction of filled cells.
        max_fitness: Best stored fitness.
        corrected_qd_score: QD-Score of the corrected archive.
        corrected_coverage: Coverage of the corrected archive.
        corrected_max_fitness: Max fitness of the corrected archive.
        qd_score_loss: ``(QD - corrected QD) / QD``.
        best_qd_score: The paper's "best-solution" variant (its appendix "Notes on metric
            computation"): the QD-Score of each cell's best solution. The same as ``qd_score``
            except for Deep-Grid, whose main metrics are in-cell. NaN in rows stored before it
            was logged.
        best_corrected_qd_score: The corrected QD-Score of each cell's best solution
            re-evaluated (Deep-Grid: beside its in-cell one).
        best_qd_score_loss: ``(best QD - best corrected QD) / best QD``.
    """

    generation: int
    evaluations: int
    time_s: float
    wall_s: float
    qd_score: float
    coverage: float
    max_fitness: float
    corrected_qd_score: float
    corrected_coverage: float
    corrected_max_fitness: float
    qd_score_loss: float
    best_qd_score: float = math.nan
    best_corrected_qd_score: float = math.nan
    best_qd_score_loss: float = math.nan


@dataclasses.dataclass(frozen=True, kw_only=True)
class RunResult:
    """The outcome of :func:`run`.

    Attributes:
        algorithm: Registry name of the algorithm.
        config: Its config.
        task_id: The task id.
        task_options: The options the task was made with (``uqd_envs.make(task_id,
            **task_options)`` makes it again).
        backend: The backend the task ran on, the first of its spec's ``backends``
            (``"jax"``, ``"brax-spring"``, ``"brax-mjx"``, ``"mujoco"``...): runs of one task on
            two backends follow different dynamics.
        sampling_size: ``S``.
        generations: Generations run.
        rows: One :class:`LogRow` per log point.
        centroids: float32 ``(C, d)``.
        store: The final cell store (every slot).
        archive: The final archive's best solution per cell.
        corrected: The final corrected archive.
        dispersion: Per-cell fitness and descriptor standard deviations of the final archive
            (:func:`uqd_envs.metrics.dispersion_archives`).
        compile_s: Seconds spent compiling this run's stages outside the clock (0 for a stage
            this process had compiled already).
    """

    algorithm: str
    config: AlgorithmConfig
    task_id: str
    task_options: Mapping[str, Any]
    backend: str
    sampling_size: int
    generations: int
    rows: tuple[LogRow, ...]
    centroids: np.ndarray
    store: CellStore
    archive: Archive
    corrected: Archive
    dispersion: metrics.DispersionArchives
    compile_s: float = 0.0

    @property
    def final(self) -> LogRow:
        """The last log point."""
        return self.rows[-1]

    def columns(self) -> dict[str, np.ndarray]:
        """The rows as columns, one array per :class:`LogRow` field."""
        return {
            field.name: np.asarray([getattr(row, field.name) for row in self.rows])
            for field in dataclasses.fields(LogRow)
        }


@dataclasses.dataclass(frozen=True, kw_only=True)
class Checkpoint:
    """A point a run can resume from: its state after ``generation`` generations.

    :func:`run` hands one to ``on_log`` at every log point and resumes from one given as
    ``resume``; a resumed run gives the same archive and rows as an uninterrupted one (every key
    is derived from the run's key and the generation count), except for the time column, which
    carries on from ``time_s``.

    Attributes:
        generation: Generations done.
        time_s: Algorithm wall-clock seconds so far.
        state: The algorithm's state pytree (see :func:`state_template`).
        rows: The log rows so far, the last one at ``generation``.
        wall_s: ``time_s`` with the compilation seconds so far (see :class:`LogRow`).
    """

    generation: int
    time_s: float
    state: Any
    rows: tuple[LogRow, ...]
    wall_s: float | None = None


ROW_FIELDS: tuple[str, ...] = tuple(field.name for field in dataclasses.fields(LogRow))
"""The columns of a run's rows, in :class:`LogRow` order."""

INTEGER_FIELDS = frozenset(
    field.name for field in dataclasses.fields(LogRow) if field.type in ("int", int)
)
"""The integer columns (``generation``, ``evaluations``); the others are floats."""
