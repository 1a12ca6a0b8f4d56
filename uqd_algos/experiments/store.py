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

The pieces: :class:`ResultStore` here (the runs and their index);
:class:`~uqd_algos.experiments.run_store.RunStore`, one run's directory (a sweep's, or that of
``uqd run``); :mod:`uqd_algos.experiments.files`, the atomic writes and the damage-aware reads;
:mod:`uqd_algos.experiments.arrays`, the arrays of the files; :class:`StoreLock`
(:mod:`uqd_algos.experiments.lock`). Their public names are importable from here too.
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np

from uqd_algos.experiments.arrays import result_arrays
from uqd_algos.experiments.files import (
    MISREAD_ERRORS,
    DamagedFileWarning,
    atomic_write,
    remove_temporaries,
    warn_damaged,
    write_csv,
    write_json,
    write_parquet,
    write_text,
)
from uqd_algos.experiments.lock import StoreInUseError, StoreLock
from uqd_algos.experiments.run_store import RUN_FILES, RunStore
from uqd_algos.records import ROW_FIELDS

__all__ = [
    "RUN_FILES",
    "DamagedFileWarning",
    "ResultStore",
    "RunStore",
    "StoreInUseError",
    "StoreLock",
    "atomic_write",
    "remove_temporaries",
    "result_arrays",
    "write_csv",
    "write_text",
]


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
            except MISREAD_ERRORS as error:
                warn_damaged(path, error, "it is rewritten from this sweep's config")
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
        write_json(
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
            except MISREAD_ERRORS as error:
                warn_damaged(store.path / "result.json", error, "its final row is left out")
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
        write_parquet(self.root / "index.parquet", columns)
        write_csv(self.root / "index.csv", list(records[0]), records)
        return records
