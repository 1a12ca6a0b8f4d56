"""``uqd run``: one run into ``--out``, resumable from the checkpoint of its last log point.

The run is the :class:`~uqd_algos.experiments.RunSpec` of the arguments, run as a sweep runs
its runs (:func:`~uqd_algos.experiments.run_spec`); its directory is written by
:class:`~uqd_algos.experiments.RunStore` (:meth:`~uqd_algos.experiments.RunStore.at` the
``--out`` itself).
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from uqd_algos.cli.arguments import task_options
from uqd_algos.cli.interrupts import INTERRUPTS
from uqd_algos.cli.outputs import refuse_to_replace, writable_directory, write_or_fall_back

__all__ = ["CHECKPOINT", "SPEC", "command", "run_spec", "write_run"]

CHECKPOINT = "checkpoint.npz"
"""An unfinished ``uqd run``'s checkpoint in its ``--out`` (removed when the run finishes)."""

SPEC = "spec.json"
"""The :class:`~uqd_algos.experiments.RunSpec` of a ``uqd run``, beside its results."""


def write_run(result, out: Path) -> list[Path]:
    """Writes a :class:`~uqd_algos.RunResult` into ``out`` (created); returns the files.

    The files are :data:`~uqd_algos.experiments.store.RUN_FILES`, each written atomically; those
    of an earlier run in ``out`` are replaced (see
    :meth:`~uqd_algos.experiments.RunStore.write_run`). ``run.json`` records the task's id and
    the options it was made with.
    """
    from uqd_algos.experiments.store import RunStore

    return RunStore.at(out).write_run(result)


def run_spec(args: argparse.Namespace, algorithm: str):
    """The :class:`~uqd_algos.experiments.RunSpec` of ``algorithm`` under the run arguments.

    It is the run a sweep makes of the same task, options, algorithm, sampling size and seed
    (its key is :func:`~uqd_algos.experiments.run_key`, its CVT geometry the sweep's shared
    one), so the algorithms of one ``uqd demo`` draw independent keys over one archive geometry.
    """
    from uqd_algos.experiments import RunSpec

    return RunSpec(
        task=args.task,
        algorithm=algorithm,
        sampling_size=args.sampling_size,
        generations=args.generations,
        seed=args.seed,
        task_options=task_options(args),
        log_every=args.log_every,
        num_reevals=args.num_reevals,
        num_cells=args.num_cells,
    )


def run(spec, args: argparse.Namespace, *, on_log=None, resume=None):
    """Runs ``spec`` as a sweep runs it, with a progress bar unless ``--quiet``."""
    from uqd_algos.experiments import sweep

    return sweep.run_spec(spec, progress=not args.quiet, on_log=on_log, resume=resume)


def _interrupted(out: Path) -> bool:
    """Whether ``out`` holds an interrupted ``uqd run``: a checkpoint, no ``run.json``."""
    try:
        return (out / CHECKPOINT).is_file() and not (out / "run.json").exists()
    except OSError:  # an unreadable directory: writable_directory says why
        return False


def _check_same_run(out: Path, spec) -> None:
    """Refuses to resume the interrupted run in ``out`` with other arguments.

    Raises:
        ValueError: Naming the arguments that differ (or the unreadable ``spec.json``).
    """
    from uqd_algos.experiments import RunStore

    again = "pass --overwrite to start a new run there"
    try:
        stored = RunStore.at(out).read_spec()
    except (OSError, ValueError, TypeError) as error:
        raise ValueError(
            f"--out {out} holds an interrupted run whose {SPEC} cannot be read ({error}): {again}"
        ) from None
    if stored != spec:
        mine, theirs = spec.to_dict(), stored.to_dict()
        differ = ", ".join(
            f"{name} {theirs[name]!r} (given {mine[name]!r})"
            for name in mine
            if mine[name] != theirs[name]
        )
        raise ValueError(
            f"--out {out} holds an interrupted run of other arguments ({differ}): give its "
            f"arguments to resume it, or {again}"
        )


def _resume_point(directory, spec):
    """The checkpoint the interrupted run in ``directory`` resumes from, or ``None``.

    A damaged checkpoint (a :class:`~uqd_algos.experiments.store.DamagedFileWarning`) and
    an external algorithm without checkpointable state restart the run from generation 0.
    """
    from uqd_algos.experiments.sweep import state_template

    template = state_template(spec)
    if template is None:
        directory.discard_checkpoint()
        config = spec.make_config()
        print(
            f"uqd run: warning: {config.library or 'external'} algorithm {config.name!r} keeps no "
            "checkpointable state; the run restarts from generation 0",
            file=sys.stderr,
        )
        return None
    return directory.load_checkpoint(template)


def _kept(out: Path) -> str:
    """What an interrupted ``uqd run`` keeps in ``out``: its checkpoint's rows, as on disk."""
    try:
        with np.load(out / CHECKPOINT, allow_pickle=False) as checkpoint:
            generation = int(checkpoint["generation"])
            rows = int(checkpoint["rows/generation"].shape[0])
    except (OSError, ValueError, KeyError):  # none yet (or the interrupt damaged nothing else)
        return "nothing was logged yet"
    return (
        f"the rows of {rows} log point(s), to generation {generation}, are in {out} "
        f"(rows.parquet, rows.csv); run the same command again to resume from generation "
        f"{generation}"
    )


def _log_point(directory, out: Path, generations: int):
    """``on_log`` of ``uqd run``: checkpoint, rows into ``out``, one progress line on stderr."""
    from uqd_algos.experiments import store
    from uqd_algos.records import ROW_FIELDS

    def on_log(checkpoint) -> None:
        records = [dataclasses.asdict(row) for row in checkpoint.rows]
        with INTERRUPTS.deferred():  # a log point's files are all written, or none is begun
            # the checkpoint first: a write that fails (a full disk) leaves no row beyond it
            directory.save_checkpoint(checkpoint)  # with rows.parquet
            store.write_csv(out / "rows.csv", ROW_FIELDS, records)
        row = checkpoint.rows[-1]
        print(
            f"uqd run: generation {row.generation}/{generations}: {row.evaluations} "
            f"evaluations, {row.time_s:.1f} s, QD-Score {row.qd_score:.2f}, corrected "
            f"{row.corrected_qd_score:.2f}, loss {100 * row.qd_score_loss:.1f}%",
            file=sys.stderr,
            flush=True,
        )

    return on_log


def _prepare(args: argparse.Namespace, out: Path, spec):
    """Checks ``--out`` and makes the task; returns the directory and the resume point."""
    from uqd_algos.experiments.files import write_json
    from uqd_algos.experiments.store import RUN_FILES, RunStore

    resuming = not args.overwrite and _interrupted(out)
    if resuming:
        _check_same_run(out, spec)
    elif not args.overwrite:
        refuse_to_replace("--out", out)
    out = writable_directory("--out", out)
    spec.make_task()  # a bad task option is refused before anything is written
    directory = RunStore.at(out)  # the store's checkpoint methods, in --out itself
    checkpoint = _resume_point(directory, spec) if resuming else None
    if not resuming:  # an earlier run's files, which --overwrite replaces, go now: no mixture
        for name in (*RUN_FILES, CHECKPOINT):
            (out / name).unlink(missing_ok=True)
    write_json(out / SPEC, spec.to_dict())
    return directory, checkpoint


def command(args: argparse.Namespace) -> int:
    """``uqd run``: see :mod:`uqd_algos.cli`."""
    out, spec = Path(args.out), run_spec(args, args.algorithm)
    directory, checkpoint = _prepare(args, out, spec)
    args.interrupted[:] = [lambda: _kept(out)]
    if checkpoint is not None:
        print(
            f"uqd run: resuming {out} from its checkpoint at generation {checkpoint.generation}"
            f"/{spec.generations}",
            file=sys.stderr,
        )
    on_log = _log_point(directory, out, spec.generations)
    result = run(spec, args, on_log=on_log, resume=checkpoint)
    with INTERRUPTS.deferred():  # a finished run's files are written whole
        files, status = write_or_fall_back(result, out, write_run)
        if status == 0:  # finished and written: nothing to resume
            (out / CHECKPOINT).unlink(missing_ok=True)
            args.interrupted[:] = [lambda: f"the run had finished; its results are in {out}"]
    final = result.final
    print(
        f"{result.algorithm} on {result.task_id}, S={result.sampling_size}, "
        f"{result.generations} generations, {final.evaluations} evaluations, "
        f"{final.time_s:.1f} s: QD-Score {final.qd_score:.2f}, corrected "
        f"{final.corrected_qd_score:.2f}, loss {100 * final.qd_score_loss:.1f}%"
    )
    print("written: " + ", ".join(str(f) for f in files))
    return status
