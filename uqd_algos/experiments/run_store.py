"""One run's directory: its spec, checkpoint, rows and final results.

A run of a sweep lives in ``ROOT/runs/<run_id>`` (see :mod:`uqd_algos.experiments.store`);
``uqd run`` writes one into its ``--out`` directory itself (:meth:`RunStore.at`), with the same
spec, checkpoint and rows files, and its final results in :data:`RUN_FILES`::

    spec.json        the RunSpec
    rows.parquet     the log rows so far (one per log point)
    checkpoint.npz   the state at the last log point, with its rows (removed when it finishes)
    result.npz       a sweep's run: the final archives
    result.json      a sweep's run: the final row, the backend, the devices and the niceness;
                     its presence marks the run finished
    error.txt        a sweep's run: the traceback of a failed attempt
    rows.csv, archives.npz, run.json    ``uqd run``: the rows, the final archives, and the
                     algorithm, its config, the task and options, the backend, the final row
                     and the devices; ``run.json``'s presence marks the run finished

Every file is written atomically (see :mod:`uqd_algos.experiments.files`); a damaged one is
named in a :class:`~uqd_algos.experiments.files.DamagedFileWarning` and redone.
"""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from uqd_algos.experiments.arrays import (
    columns_to_rows,
    result_arrays,
    rows_to_columns,
    state_arrays,
    state_from_arrays,
    with_later_columns,
)
from uqd_algos.experiments.files import (
    DAMAGE_ERRORS,
    MISREAD_ERRORS,
    DamagedFileWarning,
    read_npz,
    warn_damaged,
    write_csv,
    write_json,
    write_npz,
    write_parquet,
    write_text,
)
from uqd_algos.experiments.spec import RunSpec
from uqd_algos.records import ROW_FIELDS, Checkpoint
from uqd_envs import sharding

__all__ = ["RESULT_ARRAYS", "RUN_FILES", "RunStore"]


RESULT_ARRAYS = frozenset({"centroids", "corrected_fitness", "fitness_std", "descriptor_std"})
"""The arrays a finished run's ``result.npz`` must hold to count as finished."""

RUN_FILES = ("rows.csv", "rows.parquet", "archives.npz", "run.json")
"""The files :meth:`RunStore.write_run` writes into a ``uqd run``'s directory."""


class RunStore:
    """The directory of one run: a sweep's, or ``uqd run``'s (see the module docstring)."""

    def __init__(self, root: str | os.PathLike, run_id: str) -> None:
        self.path = Path(root) / "runs" / run_id
        self.run_id = run_id

    @classmethod
    def at(cls, directory: str | os.PathLike) -> RunStore:
        """The run held in ``directory`` itself (``uqd run``'s ``--out``), named by its path."""
        store = cls.__new__(cls)
        store.path, store.run_id = Path(directory), os.fspath(directory)
        return store

    @property
    def lost_spec(self) -> bool:
        """Whether the directory holds files but no ``spec.json`` (deleted, or never written)."""
        return (
            self.path.is_dir()
            and not (self.path / "spec.json").exists()
            and any(self.path.iterdir())
        )

    @property
    def finished(self) -> bool:
        """Whether the run has finished (its ``result.json`` exists)."""
        return (self.path / "result.json").exists()

    def check_finished(self, *, repair: bool = True) -> bool:
        """Whether the run has finished with readable results.

        A finished run whose ``result.json`` or ``result.npz`` cannot be read gives ``False``
        with a :class:`DamagedFileWarning` naming the file; with ``repair`` it is also unmarked
        (its ``result.json`` removed), so that a sweep runs it again.
        """
        if not self.finished:
            return False
        damage = self._unreadable_result()
        if damage is None:
            return True
        path, error = damage
        if repair:  # unmarked, and its rows dropped: it runs again from generation 0
            warn_damaged(path, error, f"run {self.run_id} runs again")
            (self.path / "result.json").unlink(missing_ok=True)
            (self.path / "rows.parquet").unlink(missing_ok=True)
        else:
            warn_damaged(path, error, f"run {self.run_id} is left out")
        return False

    def _unreadable_result(self) -> tuple[Path, BaseException] | None:
        """The first file of a finished run that cannot be read, and why; ``None`` if all can.

        Its ``result.json`` (with the final row), its ``result.npz`` (every array but the cell
        store's slots, ``store_*``, is read, which checks its CRC: the archives a report reads;
        the slots, the largest arrays, are checked to lie inside the file) and its
        ``rows.parquet`` (ending at the final row's generation).
        """
        path = self.path / "result.json"
        try:
            final = json.loads(path.read_text())["final"]  # a missing final row is damage too
            last_generation = int(final["generation"])
        except MISREAD_ERRORS as error:
            return path, error
        path = self.path / "result.npz"
        try:
            arrays = read_npz(path, skip_prefix="store_")
        except DAMAGE_ERRORS as error:
            return path, error
        # a result stored before runs kept standard deviations lacks them: rerun
        missing = RESULT_ARRAYS - set(arrays)
        if missing:
            return path, KeyError(f"no {sorted(missing)}")
        path = self.path / "rows.parquet"
        try:
            generations = self.read_rows()["generation"]
        except DAMAGE_ERRORS as error:
            return path, error
        if not len(generations) or int(generations[-1]) != last_generation:
            return path, ValueError(
                f"its rows end at generation {generations[-1] if len(generations) else None}, "
                f"the final row is at {last_generation}"
            )
        return None

    @property
    def status(self) -> str:
        """``"finished"``, ``"partial"`` (a checkpoint exists), ``"failed"`` or ``"pending"``."""
        if self.finished:
            return "finished"
        if (self.path / "checkpoint.npz").exists():
            return "partial"
        if (self.path / "error.txt").exists():
            return "failed"
        return "pending"

    def write_spec(self, spec: RunSpec) -> None:
        """Writes ``spec.json``; an existing one must hold the same spec.

        Raises:
            ValueError: If the directory holds another run's spec.
        """
        path = self.path / "spec.json"
        if path.exists():
            try:
                stored = self.read_spec()
            except MISREAD_ERRORS as error:  # the run's id says which spec it is: write it again
                warn_damaged(path, error, f"it is rewritten from run {self.run_id}'s spec")
            else:
                if stored != spec:
                    raise ValueError(f"{path} holds another run's spec")
                return
        elif self.lost_spec:
            import warnings

            warnings.warn(
                f"{path} was missing beside the run's other files; it is rewritten from run "
                f"{self.run_id}'s spec",
                DamagedFileWarning,
                stacklevel=2,
            )
        write_json(path, spec.to_dict())

    def read_spec(self) -> RunSpec:
        """The run's spec.

        Raises:
            OSError, ValueError, KeyError: If ``spec.json`` is missing or damaged.
        """
        return RunSpec.from_dict(json.loads((self.path / "spec.json").read_text()))

    def read_spec_or_none(self) -> RunSpec | None:
        """:meth:`read_spec`, or ``None`` (with a :class:`DamagedFileWarning`) if unreadable."""
        try:
            return self.read_spec()
        except MISREAD_ERRORS as error:
            warn_damaged(
                self.path / "spec.json", error, "the run is left out (uqd sweep rewrites it)"
            )
            return None

    def read_backend(self) -> str:
        """The backend a finished run's task ran on, ``""`` if its ``result.json`` has none."""
        return json.loads((self.path / "result.json").read_text()).get("backend", "")

    def save_checkpoint(self, checkpoint) -> None:
        """Writes the checkpoint (state and rows), then the rows, each atomically."""
        columns = rows_to_columns(checkpoint.rows)
        arrays = state_arrays(checkpoint.state)
        arrays.update({f"rows/{name}": values for name, values in columns.items()})
        arrays["generation"] = np.asarray(checkpoint.generation, np.int64)
        arrays["time_s"] = np.asarray(checkpoint.time_s, np.float64)
        wall_s = checkpoint.time_s if checkpoint.wall_s is None else checkpoint.wall_s
        arrays["wall_s"] = np.asarray(wall_s, np.float64)
        write_npz(self.path / "checkpoint.npz", arrays)
        write_parquet(self.path / "rows.parquet", columns)

    def discard_checkpoint(self) -> bool:
        """Removes the checkpoint and the rows of an unfinished run; whether there was one."""
        path = self.path / "checkpoint.npz"
        existed = path.exists()
        path.unlink(missing_ok=True)
        (self.path / "rows.parquet").unlink(missing_ok=True)
        return existed

    def load_checkpoint(self, template: Any):
        """The last checkpoint, restored into the structure of ``template``, or ``None``.

        The rows file is rewritten from the checkpoint's own rows, so rows written after it
        by an interrupted process are dropped.
        """
        path = self.path / "checkpoint.npz"
        if not path.exists():
            return None
        try:  # every array is read, so a truncated or bit-flipped file is found here
            arrays = read_npz(path)
            stored = {name[5:]: a for name, a in arrays.items() if name.startswith("rows/")}
            columns = with_later_columns(stored)
            columns = {name: columns[name] for name in ROW_FIELDS}
            generation, time_s = int(arrays["generation"]), float(arrays["time_s"])
            wall_s = float(arrays["wall_s"]) if "wall_s" in arrays else time_s
            if any(f"state/{i}" not in arrays for i in range(int(arrays["state_leaves"]))):
                raise KeyError("state arrays are missing")
        except MISREAD_ERRORS as error:  # a damaged checkpoint: the run starts again
            warn_damaged(path, error, f"run {self.run_id} starts again from generation 0")
            self.discard_checkpoint()
            return None
        write_parquet(self.path / "rows.parquet", columns)
        return Checkpoint(
            generation=generation,
            time_s=time_s,
            state=state_from_arrays(arrays, template),
            rows=columns_to_rows(columns),
            wall_s=wall_s,
        )

    def write_result(self, result) -> None:
        """Writes a sweep's finished run: its rows, ``result.npz``, then ``result.json``.

        The checkpoint and the error of an earlier attempt are removed.
        """
        self._write_rows_and_archives(rows_to_columns(result.rows), result, "result.npz")
        write_json(
            self.path / "result.json",
            {
                "backend": result.backend,
                "final": dataclasses.asdict(result.final),
                "compile_s": result.compile_s,
                "devices": sharding.device_names(),  # see uqd_envs.sharding
                # a Ray worker runs at niceness 15 unless told otherwise (see sweep.LOCAL_RAY)
                "niceness": os.nice(0) if hasattr(os, "nice") else None,
            },
        )
        (self.path / "checkpoint.npz").unlink(missing_ok=True)
        (self.path / "error.txt").unlink(missing_ok=True)

    def write_run(self, result) -> list[Path]:
        """Writes a finished ``uqd run`` into the directory; returns its :data:`RUN_FILES`.

        ``rows.csv`` and ``rows.parquet`` (the rows), ``archives.npz`` (see
        :func:`~uqd_algos.experiments.arrays.result_arrays`), then ``run.json``: the algorithm
        and its config, the task's id and the options it was made with, the backend, the final
        row and the devices. Files of those names from an earlier run are replaced.
        """
        columns = result.columns()
        rows = zip(*columns.values(), strict=True)
        records = [dict(zip(columns, row, strict=True)) for row in rows]
        rows_csv = write_csv(self.path / "rows.csv", list(columns), records)
        written = self._write_rows_and_archives(columns, result, "archives.npz")
        text = json.dumps(_run_record(result), indent=2, default=repr) + "\n"
        return [rows_csv, *written, write_text(self.path / "run.json", text)]

    def _write_rows_and_archives(self, columns, result, archives: str) -> list[Path]:
        """``rows.parquet`` of ``columns``, then the final archives into ``archives``."""
        return [
            write_parquet(self.path / "rows.parquet", columns),
            write_npz(self.path / archives, result_arrays(result)),
        ]

    def write_error(self, text: str) -> None:
        """Records a failed attempt (the checkpoint, if any, is kept for the next one)."""
        write_text(self.path / "error.txt", text)

    def read_rows(self) -> dict[str, np.ndarray]:
        """The log rows as columns (empty columns before the first log point)."""
        import pyarrow.parquet as pq

        path = self.path / "rows.parquet"
        if not path.exists():
            return {name: np.zeros(0) for name in ROW_FIELDS}
        table = pq.read_table(path)
        columns = {name: table.column(name).to_numpy() for name in table.column_names}
        return with_later_columns(columns)

    def read_rows_or_none(self) -> dict[str, np.ndarray] | None:
        """:meth:`read_rows`, or ``None`` (with a :class:`DamagedFileWarning`) if unreadable.

        An unfinished run's rows are rewritten from its checkpoint when it resumes.
        """
        try:
            return self.read_rows()
        except DAMAGE_ERRORS as error:
            warn_damaged(self.path / "rows.parquet", error, "its rows are left out")
            return None

    def read_result(self) -> dict[str, np.ndarray]:
        """The final archives (see :func:`result_arrays`).

        Raises:
            FileNotFoundError: If the run has not finished.
            ValueError: If ``result.npz`` is damaged.
        """
        if not self.finished:
            raise FileNotFoundError(
                f"run {self.run_id} has not finished (no {self.path}/result.json)"
            )
        path = self.path / "result.npz"
        try:
            return read_npz(path)
        except DAMAGE_ERRORS as error:  # found only now: a flipped bit in the cell store's slots
            raise ValueError(
                f"{path} is unreadable ({type(error).__name__}: {error}); delete its "
                "result.json and run the sweep again to redo the run"
            ) from error


def _run_record(result) -> dict[str, Any]:
    """``run.json`` of a finished ``uqd run``: what it ran, on which task and devices, its end."""
    from uqd_algos.external import config_record

    return {
        "algorithm": result.algorithm,
        "config": config_record(result.config),
        "task": result.task_id,
        "backend": result.backend,
        "task_options": dict(result.task_options),
        "sampling_size": result.sampling_size,
        "generations": result.generations,
        "final": dataclasses.asdict(result.final),
        # evaluations are sharded over these; re-evaluation statistics can differ in
        # the last float32 bit between device counts
        "devices": sharding.device_names(),
    }
