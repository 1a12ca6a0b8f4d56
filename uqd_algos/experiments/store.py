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

**Damage.** One unreadable file never blocks a sweep: a damaged checkpoint restarts its run from
generation 0, a damaged ``result.json`` or ``result.npz`` runs it again, a damaged
``rows.parquet`` of an unfinished run is rewritten from its checkpoint, and the index and the
report leave out what they cannot read; each with a :class:`DamagedFileWarning` naming the file.
A store belongs to one sweep config: :meth:`ResultStore.write_sweep` refuses another, so that
runs of different configs are never pooled as replications.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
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


# what reading a damaged .npz, .json or .parquet file raises
_DAMAGE = (OSError, ValueError, KeyError, EOFError)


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


def _read_npz(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {name: data[name] for name in data.files}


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
        if repair:
            _warn_damaged(path, error, f"run {self.run_id} runs again")
            (self.path / "result.json").unlink(missing_ok=True)
        else:
            _warn_damaged(path, error, f"run {self.run_id} is left out")
        return False

    def _unreadable_result(self) -> tuple[Path, BaseException] | None:
        """The first result file that cannot be read, and why; ``None`` if both can."""
        path = self.path / "result.json"
        try:
            json.loads(path.read_text())["final"]  # a missing final row is damage too
        except _DAMAGE as error:
            return path, error
        path = self.path / "result.npz"
        try:
            with np.load(path, allow_pickle=False) as data:
                # a result stored before runs kept standard deviations lacks them: rerun
                missing = RESULT_ARRAYS - set(data.files)
        except _DAMAGE as error:
            return path, error
        return (path, KeyError(f"no {sorted(missing)}")) if missing else None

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
            if self.read_spec() != spec:
                raise ValueError(f"{path} holds another run's spec")
            return
        _write_json(path, spec.to_dict())

    def read_spec(self) -> RunSpec:
        """The run's spec."""
        return RunSpec.from_dict(json.loads((self.path / "spec.json").read_text()))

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
        try:
            arrays = _read_npz(path)
            stored = {name[5:]: a for name, a in arrays.items() if name.startswith("rows/")}
            columns = _with_later_columns(stored)
            columns = {name: columns[name] for name in ROW_FIELDS}
            generation, time_s = int(arrays["generation"]), float(arrays["time_s"])
            wall_s = float(arrays["wall_s"]) if "wall_s" in arrays else time_s
        except _DAMAGE as error:  # a damaged checkpoint: the run starts again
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
        """
        if not self.finished:
            raise FileNotFoundError(
                f"run {self.run_id} has not finished (no {self.path}/result.json)"
            )
        return _read_npz(self.path / "result.npz")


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

    def write_sweep(self, sweep) -> None:
        """Writes ``sweep.json``: the config, its run ids and the skipped combinations.

        Raises:
            ValueError: If the store was made by a sweep of another name or config: its runs
                would be pooled with this one's as replications of one experiment.
        """
        path = self.root / "sweep.json"
        if path.exists():
            try:
                previous = json.loads(path.read_text())
            except _DAMAGE as error:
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

    def index_record(self, run_id: str) -> dict[str, Any]:
        """The index record of one run: spec fields, status, last generation, final metrics."""
        store = self.run(run_id)
        spec = store.read_spec()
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
                final, backend = outcome["final"], outcome.get("backend", "")
            except _DAMAGE as error:
                _warn_damaged(store.path / "result.json", error, "its final row is left out")
        record["backend"] = backend
        for name in ROW_FIELDS[1:]:
            record[f"final_{name}"] = float(final.get(name, np.nan))
        return record

    def index(self) -> list[dict[str, Any]]:
        """One :meth:`index_record` per run, sorted by run id."""
        return [self.index_record(run_id) for run_id in self.run_ids()]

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
    """One sweep at a time on a store: a lock file holding the holder's host and PID.

    Entering creates ``path`` exclusively. If it exists and names a live process of this host,
    :class:`StoreInUseError` says which; a lock of a dead process (a killed sweep) is taken over.
    A lock of another host cannot be checked from here and is refused too (delete the file once
    that sweep is known to be gone). Leaving removes the lock if it is still this process's.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)

    def _holder(self) -> tuple[str, int] | None:
        try:
            host, pid = self.path.read_text().split()
            return host, int(pid)
        except (OSError, ValueError):
            return None

    @staticmethod
    def _alive(pid: int) -> bool:
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        except PermissionError:  # someone else's live process
            return True
        return True

    def __enter__(self) -> StoreLock:
        import socket

        self.path.parent.mkdir(parents=True, exist_ok=True)
        me = f"{socket.gethostname()} {os.getpid()}\n"
        for _ in range(3):
            try:
                handle = os.open(self.path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                holder = self._holder()
                if holder is not None:
                    host, pid = holder
                    if host != socket.gethostname() or self._alive(pid):
                        raise StoreInUseError(
                            f"{self.path.parent} is in use by process {pid} on {host} (its lock "
                            f"{self.path}); wait for that sweep, or delete the lock if it is "
                            "gone"
                        ) from None
                self.path.unlink(missing_ok=True)  # a dead holder's (or unreadable) lock
                continue
            with os.fdopen(handle, "w") as stream:
                stream.write(me)
            self._mine = me
            return self
        raise StoreInUseError(f"could not take the lock {self.path}: other processes race for it")

    def __exit__(self, *exc) -> None:
        try:
            if self.path.read_text() == self._mine:
                self.path.unlink()
        except OSError:
            pass
