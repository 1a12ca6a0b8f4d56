"""The result store: one directory per run, atomic writes, resumable checkpoints, an index.

Layout of a store rooted at ``ROOT``::

    ROOT/.lock                       host and PID of the sweep writing the store (see StoreLock)
    ROOT/sweep.json                  the config, its run ids and skipped combinations
    ROOT/index.parquet, index.csv    one row per run: spec fields, status, final metrics
    ROOT/runs/<run_id>/spec.json     the RunSpec
    ROOT/runs/<run_id>/rows.parquet  the log rows so far (one per log point)
    ROOT/runs/<run_id>/checkpoint.npz  the state at the last log point, with its rows
    ROOT/runs/<run_id>/result.npz    the final archives (written when the run finishes)
    ROOT/runs/<run_id>/result.json   the final row, the backend, the devices and the niceness
                                     the run ran at; its presence marks the run finished
    ROOT/runs/<run_id>/error.txt     the traceback of a failed attempt
    ROOT/compilation-cache/          JAX's persistent compilation cache of a sweep (see
                                     :mod:`uqd_algos.experiments.sweep`); safe to delete

Every file is written to a temporary name in the same directory and moved into place with
``os.replace``, so a killed process leaves either the old or the new file, never half of one.
The checkpoint carries its own rows: a run resumed from it rewrites ``rows.parquet`` from them,
so rows logged after the checkpoint by the killed process are dropped, never duplicated.
Arrays are stored as ``.npz`` without pickles (typed PRNG keys as their key data). Files get
the usual permissions (``0666`` less the umask), not the ``0600`` of a temporary file.

**Damage.** One unreadable file (truncated, overwritten, not UTF-8, deleted) never blocks a
sweep, and is never passed over in silence: each is named in a :class:`DamagedFileWarning`.
A damaged checkpoint restarts its run from generation 0; a finished run whose ``result.json``,
``result.npz`` (every array a report reads is read, so a truncated or bit-flipped one is found;
the cell store's slots are checked to be whole) or ``rows.parquet`` cannot be read runs again
(runs are deterministic: it gives the same results); a damaged ``rows.parquet`` of an
unfinished run is rewritten from its checkpoint; a damaged or missing ``spec.json`` is
rewritten by the next sweep, which knows the run's spec. The index and the report leave out
what they cannot read, and say so.
A store belongs to one sweep config: :meth:`ResultStore.write_sweep` refuses another, so that
runs of different configs are never pooled as replications.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import json
import os
import tempfile
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from uqd_algos.experiments.spec import RunSpec
from uqd_algos.records import INTEGER_FIELDS, ROW_FIELDS, Checkpoint, LogRow
from uqd_envs import sharding

__all__ = [
    "DamagedFileWarning",
    "ResultStore",
    "RunStore",
    "StoreInUseError",
    "atomic_write",
    "remove_temporaries",
    "result_arrays",
    "write_csv",
    "write_text",
]


RESULT_ARRAYS = frozenset({"centroids", "corrected_fitness", "fitness_std", "descriptor_std"})
"""The arrays a finished run's ``result.npz`` must hold to count as finished."""

TEMPORARY = ".tmp"  # the suffix of atomic_write's temporary files


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def remove_temporaries(directory: Path) -> list[Path]:
    """Removes the temporary files a killed :func:`atomic_write` left in ``directory``.

    Only call it where no other process is writing (a run's directory before the run starts,
    the store's root under its lock).
    """
    removed = []
    for path in Path(directory).glob(f".*{TEMPORARY}"):
        if path.is_file():
            path.unlink(missing_ok=True)
            removed.append(path)
    return removed


def _warn_damaged(path: Path, error: BaseException, action: str) -> None:
    import warnings

    warnings.warn(
        f"{path} is unreadable ({type(error).__name__}: {error}); {action}",
        DamagedFileWarning,
        stacklevel=3,
    )


class DamagedFileWarning(UserWarning):
    """A store file could not be read (a disk error, a file damaged by hand); it is redone."""


class StoreInUseError(RuntimeError):
    """Another live process holds the store's lock."""


def _damage_errors() -> tuple[type[BaseException], ...]:
    """What reading a damaged ``.npz``, ``.json`` or ``.parquet`` file raises.

    ``OSError`` (a missing or unreadable file, a corrupt compressed page), ``ValueError`` (bad
    JSON, text that is not UTF-8, a parquet file without its footer, an array of the wrong
    size), ``KeyError`` (a missing array or field), ``EOFError``, ``zipfile.BadZipFile`` (a
    truncated ``.npz``, or one whose CRC fails) and pyarrow's own errors.
    """
    import pyarrow as pa

    return (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, pa.ArrowException)


_DAMAGE = _damage_errors()
_MISREAD = (*_DAMAGE, TypeError, AttributeError)
"""What reading a file of the wrong content raises too: JSON that parses but holds no spec or row
(``{}``, ``null``, a list)."""


def atomic_write(path: Path, write: Any) -> Path:
    """Writes a file through ``write(handle)`` on a temporary name, then moves it into place."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    handle, temporary = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=TEMPORARY)
    try:
        os.fchmod(handle, 0o666 & ~_umask())  # mkstemp makes 0600; a store is for sharing
        with os.fdopen(handle, "wb") as stream:
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, path)
    except BaseException:
        Path(temporary).unlink(missing_ok=True)
        raise
    return path


def write_text(path: Path, text: str) -> Path:
    """Writes ``text`` (UTF-8) to ``path`` atomically."""
    return atomic_write(path, lambda stream: stream.write(text.encode()))


def write_csv(path: Path, fields: Sequence[str], records: Sequence[Mapping[str, Any]]) -> Path:
    """Writes ``records`` as CSV with the columns ``fields`` (others ignored), atomically."""
    import csv
    import io

    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(fields), extrasaction="ignore")
    writer.writeheader()
    writer.writerows(records)
    return write_text(path, text.getvalue())


def _write_json(path: Path, record: Any) -> Path:
    return write_text(path, json.dumps(record, indent=2, sort_keys=True, allow_nan=True) + "\n")


def _write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> Path:
    return atomic_write(path, lambda stream: np.savez(stream, **arrays))


def _read_npz(path: Path, *, skip_prefix: str | None = None) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file (each read checks its CRC).

    Args:
        path: The file.
        skip_prefix: Arrays whose names start with it are not read, only checked to be whole:
            their bytes lie inside the file (a truncated file has no directory, and fails to
            open at all).

    Raises:
        OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile: If it is damaged.
    """
    with np.load(path, allow_pickle=False) as data:
        if skip_prefix is not None:
            size = os.path.getsize(path)
            for info in data.zip.infolist():
                if info.header_offset + info.compress_size > size:
                    raise zipfile.BadZipFile(f"{info.filename} runs past the end of the file")
        return {
            name: data[name]
            for name in data.files
            if skip_prefix is None or not name.startswith(skip_prefix)
        }


def _write_parquet(path: Path, columns: Mapping[str, Any]) -> Path:
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({name: pa.array(np.asarray(values)) for name, values in columns.items()})
    return atomic_write(path, lambda stream: pq.write_table(table, stream))


def _rows_to_columns(rows) -> dict[str, np.ndarray]:
    return {
        name: np.asarray(
            [getattr(row, name) for row in rows],
            np.int64 if name in INTEGER_FIELDS else np.float64,
        )
        for name in ROW_FIELDS
    }


def _with_later_columns(columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The columns of rows stored before some were logged.

    Before ``wall_s``: its ``time_s`` (no compilation known). Before the best-solution series:
    NaN (unknown for Deep-Grid).
    """
    if "wall_s" not in columns and "time_s" in columns:
        columns = {**columns, "wall_s": columns["time_s"]}
    if "generation" in columns:
        missing = np.full(len(columns["generation"]), np.nan)
        for name in ("best_qd_score", "best_corrected_qd_score", "best_qd_score_loss"):
            if name not in columns:
                columns = {**columns, name: missing}
    return columns


def _columns_to_rows(columns: Mapping[str, np.ndarray]):
    count = len(columns["generation"])
    return tuple(
        LogRow(
            **{
                name: (int if name in INTEGER_FIELDS else float)(columns[name][i])
                for name in ROW_FIELDS
            }
        )
        for i in range(count)
    )


def result_arrays(result) -> dict[str, np.ndarray]:
    """The final archives of a :class:`~uqd_algos.RunResult` as named arrays.

    ``centroids``, the archive's best solution per cell (``genotypes``, ``fitness``,
    ``descriptors``), the corrected archive (``corrected_*``), the per-cell re-evaluation
    standard deviations (``fitness_std``, ``descriptor_std``, on the archive's own cells) and
    every slot of the cell store (``store_*``).
    """
    return {
        "centroids": np.asarray(result.centroids),
        "genotypes": np.asarray(result.archive.genotypes),
        "fitness": np.asarray(result.archive.fitness),
        "descriptors": np.asarray(result.archive.descriptors),
        "corrected_genotypes": np.asarray(result.corrected.genotypes),
        "corrected_fitness": np.asarray(result.corrected.fitness),
        "corrected_descriptors": np.asarray(result.corrected.descriptors),
        "fitness_std": np.asarray(result.dispersion.fitness),
        "descriptor_std": np.asarray(result.dispersion.descriptor),
        "store_genotypes": np.asarray(result.store.genotypes),
        "store_fitness": np.asarray(result.store.fitness),
        "store_descriptors": np.asarray(result.store.descriptors),
        "store_counts": np.asarray(result.store.counts),
    }


def _tree_arrays(state: Any) -> dict[str, np.ndarray]:
    import jax

    leaves = jax.tree_util.tree_leaves(state)
    arrays, keys = {}, []
    for i, leaf in enumerate(leaves):
        if jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            keys.append(i)
            leaf = jax.random.key_data(leaf)
        arrays[f"state/{i}"] = np.asarray(leaf)
    arrays["state_leaves"] = np.asarray(len(leaves))
    arrays["state_key_leaves"] = np.asarray(keys, np.int64)
    return arrays


def _tree_from_arrays(arrays: Mapping[str, np.ndarray], template: Any) -> Any:
    import jax
    import jax.numpy as jnp

    leaves, treedef = jax.tree_util.tree_flatten(template)
    if int(arrays["state_leaves"]) != len(leaves):
        raise ValueError(
            f"checkpoint has {int(arrays['state_leaves'])} state arrays, this run's state "
            f"{len(leaves)}: it belongs to another algorithm or version"
        )
    keys = set(arrays["state_key_leaves"].tolist())
    restored = []
    for i, like in enumerate(leaves):
        value = arrays[f"state/{i}"]
        if i in keys:
            restored.append(jax.random.wrap_key_data(jnp.asarray(value)))
            continue
        if value.shape != like.shape or value.dtype != like.dtype:
            raise ValueError(
                f"checkpoint state array {i} is {value.dtype}{list(value.shape)}, this run "
                f"expects {like.dtype}{list(like.shape)}"
            )
        restored.append(jnp.asarray(value))
    return jax.tree_util.tree_unflatten(treedef, restored)


class RunStore:
    """The directory of one run (see the module docstring)."""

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
            _warn_damaged(path, error, f"run {self.run_id} runs again")
            (self.path / "result.json").unlink(missing_ok=True)
            (self.path / "rows.parquet").unlink(missing_ok=True)
        else:
            _warn_damaged(path, error, f"run {self.run_id} is left out")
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
        except _MISREAD as error:
            return path, error
        path = self.path / "result.npz"
        try:
            arrays = _read_npz(path, skip_prefix="store_")
        except _DAMAGE as error:
            return path, error
        # a result stored before runs kept standard deviations lacks them: rerun
        missing = RESULT_ARRAYS - set(arrays)
        if missing:
            return path, KeyError(f"no {sorted(missing)}")
        path = self.path / "rows.parquet"
        try:
            generations = self.read_rows()["generation"]
        except _DAMAGE as error:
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
            except _MISREAD as error:  # the run's id says which spec it is: write it again
                _warn_damaged(path, error, f"it is rewritten from run {self.run_id}'s spec")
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
        _write_json(path, spec.to_dict())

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
        except _MISREAD as error:
            _warn_damaged(
                self.path / "spec.json", error, "the run is left out (uqd sweep rewrites it)"
            )
            return None

    def read_backend(self) -> str:
        """The backend a finished run's task ran on, ``""`` if its ``result.json`` has none."""
        return json.loads((self.path / "result.json").read_text()).get("backend", "")

    def save_checkpoint(self, checkpoint) -> None:
        """Writes the checkpoint (state and rows), then the rows, each atomically."""
        columns = _rows_to_columns(checkpoint.rows)
        arrays = _tree_arrays(checkpoint.state)
        arrays.update({f"rows/{name}": values for name, values in columns.items()})
        arrays["generation"] = np.asarray(checkpoint.generation, np.int64)
        arrays["time_s"] = np.asarray(checkpoint.time_s, np.float64)
        wall_s = checkpoint.time_s if checkpoint.wall_s is None else checkpoint.wall_s
        arrays["wall_s"] = np.asarray(wall_s, np.float64)
        _write_npz(self.path / "checkpoint.npz", arrays)
        _write_parquet(self.path / "rows.parquet", columns)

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
            arrays = _read_npz(path)
            stored = {name[5:]: a for name, a in arrays.items() if name.startswith("rows/")}
            columns = _with_later_columns(stored)
            columns = {name: columns[name] for name in ROW_FIELDS}
            generation, time_s = int(arrays["generation"]), float(arrays["time_s"])
            wall_s = float(arrays["wall_s"]) if "wall_s" in arrays else time_s
            if any(f"state/{i}" not in arrays for i in range(int(arrays["state_leaves"]))):
                raise KeyError("state arrays are missing")
        except _MISREAD as error:  # a damaged checkpoint: the run starts again
            _warn_damaged(path, error, f"run {self.run_id} starts again from generation 0")
            self.discard_checkpoint()
            return None
        _write_parquet(self.path / "rows.parquet", columns)
        return Checkpoint(
            generation=generation,
            time_s=time_s,
            state=_tree_from_arrays(arrays, template),
            rows=_columns_to_rows(columns),
            wall_s=wall_s,
        )

    def write_result(self, result) -> None:
        """Writes the final rows and archives, then ``result.json``; removes the checkpoint."""
        _write_parquet(self.path / "rows.parquet", _rows_to_columns(result.rows))
        _write_npz(self.path / "result.npz", result_arrays(result))
        _write_json(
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
        return _with_later_columns(columns)

    def read_rows_or_none(self) -> dict[str, np.ndarray] | None:
        """:meth:`read_rows`, or ``None`` (with a :class:`DamagedFileWarning`) if unreadable.

        An unfinished run's rows are rewritten from its checkpoint when it resumes.
        """
        try:
            return self.read_rows()
        except _DAMAGE as error:
            _warn_damaged(self.path / "rows.parquet", error, "its rows are left out")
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
            return _read_npz(path)
        except _DAMAGE as error:  # found only now: a flipped bit in the cell store's slots
            raise ValueError(
                f"{path} is unreadable ({type(error).__name__}: {error}); delete its "
                "result.json and run the sweep again to redo the run"
            ) from error


class ResultStore:
    """A directory of runs and their index."""

    def __init__(self, root: str | os.PathLike) -> None:
        self.root = Path(root)

    def run(self, run_id: str) -> RunStore:
        """The store of one run."""
        return RunStore(self.root, run_id)

    def run_ids(self) -> list[str]:
        """The ids of every run with a spec, sorted."""
        runs = self.root / "runs"
        if not runs.is_dir():
            return []
        return sorted(p.name for p in runs.iterdir() if (p / "spec.json").exists())

    def __iter__(self) -> Iterator[RunStore]:
        return (self.run(run_id) for run_id in self.run_ids())

    def runs_without_spec(self) -> list[Path]:
        """The run directories that hold files but no ``spec.json`` (deleted or never written).

        A sweep rewrites the spec of each of its runs; until then a report cannot say which run
        the directory holds.
        """
        runs = self.root / "runs"
        if not runs.is_dir():
            return []
        return sorted(path for path in runs.iterdir() if self.run(path.name).lost_spec)

    def write_sweep(self, sweep) -> None:
        """Writes ``sweep.json``: the config, its run ids and the skipped combinations.

        Raises:
            ValueError: If the store was made by a sweep of another name or config: its runs
                would be pooled with this one's as replications of one experiment.
        """
        path = self.root / "sweep.json"
        if path.exists():
            try:
                previous = dict(json.loads(path.read_text()))
            except _MISREAD as error:
                _warn_damaged(path, error, "it is rewritten from this sweep's config")
            else:
                theirs = {"name": previous.get("name"), **(previous.get("config") or {})}
                ours = {"name": sweep.name, **json.loads(json.dumps(sweep.config))}
                differing = sorted(
                    k for k in set(theirs) | set(ours) if theirs.get(k) != ours.get(k)
                )
                if differing:
                    raise ValueError(
                        f"{self.root} holds the results of another sweep config (it differs in "
                        f"{differing}); give this sweep its own --out directory"
                    )
        _write_json(
            self.root / "sweep.json",
            {
                "name": sweep.name,
                "config": sweep.config,
                "runs": [run.run_id for run in sweep.runs],
                "skipped": [list(item) for item in sweep.skipped],
            },
        )

    def lock(self) -> StoreLock:
        """The store's lock (``ROOT/.lock``), a context manager; see :class:`StoreLock`."""
        return StoreLock(self.root / ".lock")

    def index_record(self, run_id: str) -> dict[str, Any] | None:
        """The index record of one run: spec fields, status, last generation, final metrics.

        ``None`` (with a :class:`DamagedFileWarning`) if its ``spec.json`` cannot be read.
        """
        store = self.run(run_id)
        spec = store.read_spec_or_none()
        if spec is None:
            return None
        record = {
            "run_id": run_id,
            **{k: v for k, v in spec.to_dict().items() if k not in ("task_options", "params")},
            "task_options": json.dumps(dict(spec.task_options), sort_keys=True),
            "params": json.dumps(dict(spec.params), sort_keys=True),
            "status": store.status,
        }
        rows = store.read_rows_or_none()
        has_rows = rows is not None and len(rows["generation"])
        record["last_generation"] = int(rows["generation"][-1]) if has_rows else -1
        final, backend = {}, ""  # the backend the task ran on is known once it has finished
        if store.finished:
            try:
                outcome = json.loads((store.path / "result.json").read_text())
                final, backend = dict(outcome["final"]), outcome.get("backend", "")
            except _MISREAD as error:
                _warn_damaged(store.path / "result.json", error, "its final row is left out")
        record["backend"] = backend
        for name in ROW_FIELDS[1:]:
            record[f"final_{name}"] = float(final.get(name, np.nan))
        return record

    def index(self) -> list[dict[str, Any]]:
        """One :meth:`index_record` per run with a readable spec, sorted by run id."""
        records = (self.index_record(run_id) for run_id in self.run_ids())
        return [record for record in records if record is not None]

    def write_index(self, records: list[dict[str, Any]] | None = None) -> list[dict[str, Any]]:
        """Writes ``index.parquet`` and ``index.csv``.

        Args:
            records: The records to write; by default :meth:`index`, rebuilt from the run
                directories.
        """
        records = self.index() if records is None else records
        if not records:
            return records
        columns = {name: [r[name] for r in records] for name in records[0]}
        _write_parquet(self.root / "index.parquet", columns)
        write_csv(self.root / "index.csv", list(records[0]), records)
        return records


class StoreLock:
    """One sweep at a time on a store: an advisory ``flock`` on a lock file naming its holder.

    Entering opens (or creates) ``path`` and takes an exclusive, non-blocking ``fcntl.flock`` on
    it: the kernel gives it to one process only, however many start at the same instant (a job
    array of sweeps on one store), and releases it when its holder exits, however it exits, so a
    killed sweep's lock is simply taken over. The holder then writes its host and PID into the
    file, which :class:`StoreInUseError` quotes to the others. Leaving removes the file and
    releases the lock; a process that locked the file just as it was removed sees that the path
    now names another file (or none) and tries again, so two processes never hold locks on
    two files of one path. The file gets the store's permissions (``0666`` less the umask), and
    a user who may not write it (another user's sweep on a shared store) locks it read-only.

    Across the nodes of a cluster the lock holds where the shared file system makes ``flock``
    global: Linux's NFS client does (with the server's byte-range locks) unless mounted
    ``nolock`` or ``local_lock=flock``; Lustre only with ``flock`` (``localflock`` keeps it per
    node); BeeGFS only with global locks on. Elsewhere, start the sweeps of one store from one
    node. A file system without ``flock`` at all is refused with a one-line error.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._handle: int | None = None

    def _holder(self) -> str:
        try:
            host, pid = self.path.read_text().split()
            return f"process {int(pid)} on {host}"
        except (OSError, ValueError):  # it has not written its name yet
            return "another process"

    def __enter__(self) -> StoreLock:
        import fcntl
        import socket

        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(100):
            try:
                handle = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o666)
            except PermissionError:  # another user's lock file: flock needs no write access
                handle = os.open(self.path, os.O_RDONLY)
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(handle)
                raise StoreInUseError(
                    f"{self.path.parent} is in use by {self._holder()} (its lock {self.path}); "
                    "wait for that sweep to end"
                ) from None
            except OSError as error:
                os.close(handle)
                if error.errno in (errno.ENOLCK, errno.ENOSYS, errno.EOPNOTSUPP, errno.EINVAL):
                    raise StoreInUseError(
                        f"cannot lock {self.path}: its file system does not support flock "
                        f"({error.strerror}); put the store on a file system that does (see "
                        "StoreLock), so that two sweeps never write it at once"
                    ) from None
                raise
            except BaseException:
                os.close(handle)
                raise
            try:
                same = os.stat(self.path).st_ino == os.fstat(handle).st_ino
            except FileNotFoundError:  # its holder removed it as we locked it
                same = False
            if not same:
                os.close(handle)
                continue
            with contextlib.suppress(OSError):  # read-only: the name stays the last holder's
                os.ftruncate(handle, 0)
                os.write(handle, f"{socket.gethostname()} {os.getpid()}\n".encode())
            self._handle = handle
            return self
        raise StoreInUseError(f"could not take the lock {self.path}: other processes race for it")

    def __exit__(self, *exc) -> None:
        if self._handle is None:
            return
        try:  # still locked: no one else holds this file
            with contextlib.suppress(PermissionError):  # another user's, in a sticky directory
                self.path.unlink(missing_ok=True)
        finally:
            os.close(self._handle)  # releases the lock
            self._handle = None
