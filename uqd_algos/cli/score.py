"""``uqd score``: the corrected metrics of an archive saved by pyribs, QDax or us."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from uqd_algos.cli.arguments import DEFAULT_TASK, task_options

__all__ = ["RUN_RECORDS", "command"]

RUN_RECORDS = ("run.json", "spec.json")
"""The records of the task beside a run's archive: ``uqd run``'s, a store run's."""


def _load_centroids(path: str) -> np.ndarray:
    """Centroids saved with ``np.save`` (``.npy``) or as a headerless ``.csv``, ``(C, d)``."""
    return np.load(path) if path.endswith(".npy") else np.loadtxt(path, delimiter=",", ndmin=2)


def _recorded_task(path: Path) -> tuple[str, dict, Path] | None:
    """The task id and options recorded beside one of our archives, and the record's path.

    ``path`` is the archive file or its run directory. ``None`` for another library's archive,
    or where no record tells.
    """
    folder = path if path.is_dir() else path.parent if path.suffix.lower() == ".npz" else None
    for name in RUN_RECORDS if folder is not None else ():
        record_path = folder / name
        try:
            record = json.loads(record_path.read_text())
        except (OSError, ValueError):  # none, or one that cannot tell: the default task
            continue
        task, options = record.get("task"), record.get("task_options") or {}
        if isinstance(task, str) and isinstance(options, dict):
            return task, options, record_path
    return None


def _warning(message: str) -> None:
    """One line on stderr: ``uqd score: warning: message``."""
    print(f"uqd score: warning: {message}", file=sys.stderr)


def _check_archive_path(path: Path, args: argparse.Namespace) -> bool:
    """Whether ``path`` is pyribs' data (its cells not in it); refuses a store, misplaced flags.

    Raises:
        ValueError: For a sweep's result store, or ``--centroids`` with an archive that holds
            its own.
    """
    if (path / "sweep.json").is_file():
        runs = sorted(p.name for p in (path / "runs").glob("*") if p.is_dir())
        raise ValueError(
            f"{path} is a sweep's result store: score one of its {len(runs)} runs "
            f"({path / 'runs' / (runs[0] if runs else '<run id>')}, ...), or report them all "
            f"with uqd report {path}"
        )
    pyribs = path.suffix.lower() in (".csv", ".parquet")  # pyribs' data: the cells are not in it
    if args.centroids is not None and not pyribs:
        raise ValueError(
            f"--centroids is for pyribs files (.csv, .parquet), which hold no centroids; {path} "
            "holds its own cells' centroids, which it is scored on"
        )
    return pyribs


def _task(path: Path, args: argparse.Namespace):
    """The task to score on, and where it came from (``""``, or the record that named it)."""
    import uqd_envs

    recorded = _recorded_task(path)
    if recorded is not None and args.task is None:  # the run's task, the options given on top
        task_id, options, record_path = recorded
        task = uqd_envs.make(task_id, **{**options, **task_options(args)})
        return task, f" (the task of {record_path})"
    task = uqd_envs.make(args.task or DEFAULT_TASK, **task_options(args))
    if recorded is not None and recorded[0] != task.spec.id:
        _warning(
            f"--task {task.spec.id} scores {path} on another task than {recorded[0]}, the "
            f"task its {recorded[2].name} records"
        )
    return task, ""


def _pyribs_centroids(path: Path, args: argparse.Namespace, spec) -> np.ndarray:
    """The cells of a pyribs archive: ``--centroids``, else a sweep's CVT (with a warning)."""
    import jax

    from uqd_envs import archive

    if args.centroids is not None:
        return _load_centroids(args.centroids)
    _warning(
        f"{path} holds no centroids: it is scored on the CVT of --num-cells "
        f"{args.num_cells} and --centroid-seed {args.centroid_seed} (a sweep's cells), "
        "not the cells it was built on unless they are these; pass --centroids "
        "(np.save of the pyribs archive's centroids)"
    )
    return archive.cvt_centroids(
        jax.random.key(args.centroid_seed),
        args.num_cells,
        descriptor_bounds=spec.descriptor_bounds,
    )


def _check_fits(path: Path, arrays, spec) -> None:
    """Refuses an archive of another task: other sizes, or genes far beyond the bounds.

    Raises:
        ValueError: Naming the sizes (or the range of the genes) and the task's.
    """
    genes, size = arrays.genotypes.shape[1], arrays.descriptors.shape[1]
    if genes != spec.genotype_size or size != spec.descriptor_size:
        raise ValueError(
            f"{path} holds genotypes of {genes} genes and {size}-D descriptors; {spec.id} "
            f"takes {spec.genotype_size} genes and {spec.descriptor_size}-D descriptors"
        )
    # variation does not clip (ours, pyribs' without bounds), so genes a little beyond the
    # bounds are an archive of the task; beyond them by more than their width, another task's
    low, high = spec.genotype_bounds
    margin = high - low
    filled = arrays.genotypes[arrays.occupancy]
    if filled.size and (filled.min() < low - margin or filled.max() > high + margin):
        raise ValueError(
            f"{path}: genotypes range over [{filled.min():g}, {filled.max():g}], beyond "
            f"{spec.id}'s genotype bounds [{low:g}, {high:g}] by more than their width: was it "
            "built on this task?"
        )


def _print(record: dict, heading: str, as_json: bool) -> None:
    """The scores as JSON, or under ``heading`` as a table of stored against corrected ones."""
    if as_json:  # (an empty archive's max fitness, -inf, is null)
        finite = {
            k: None if isinstance(v, float) and not np.isfinite(v) else v for k, v in record.items()
        }
        print(json.dumps(finite, indent=2))
        return
    print(heading)
    print("| metric | as stored | corrected |")
    print("|---|---|---|")
    for name in ("qd_score", "coverage", "max_fitness"):
        print(f"| {name} | {record[name]:.6g} | {record['corrected_' + name]:.6g} |")
    print(f"QD-Score loss: {100 * record['qd_score_loss']:.2f}%")


def command(args: argparse.Namespace) -> int:
    """``uqd score``: see :mod:`uqd_algos.cli`."""
    import jax

    from uqd_envs import adapters

    path = Path(args.archive)
    pyribs = _check_archive_path(path, args)
    task, origin = _task(path, args)
    spec = task.spec
    centroids = _pyribs_centroids(path, args, spec) if pyribs else None
    arrays = adapters.load_archive(path, centroids=centroids)
    _check_fits(path, arrays, spec)
    scores = adapters.score_archive(
        task, arrays, key=jax.random.key(args.seed), num_reevals=args.num_reevals
    )
    record = {
        "archive": str(path),
        "task": spec.id,
        "cells": int(arrays.fitness.shape[0]),
        "num_reevals": args.num_reevals,
        "seed": args.seed,
        **{k: v for k, v in scores._asdict().items() if k != "reevaluation"},
    }
    heading = (
        f"uqd score {path} on {spec.id}{origin}: {record['cells']} cells, M = {args.num_reevals}"
    )
    _print(record, heading, args.json)
    return 0
