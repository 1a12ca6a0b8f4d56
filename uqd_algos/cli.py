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
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import dataclasses
import json
import os
import signal
import sys
import tempfile
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

__all__ = ["console", "main", "write_run"]


def _int_type(what: str, low: int, high: int | None = None):
    """An argparse type: an int in ``[low, high)``, its error saying ``expected {what}``."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {what}, got {text!r}") from None
        if value < low or (high is not None and value >= high):
            raise argparse.ArgumentTypeError(f"expected {what}, got {value}")
        return value

    parse.__name__ = what  # argparse names the type by it in its own messages
    return parse


_positive_int = _int_type("a positive int", 1)
_non_negative_int = _int_type("an int >= 0", 0)
_seed = _int_type("an int in [0, 2**32)", 0, 2**32)


def _task_option(text: str) -> tuple[str, object]:
    """An argparse type: ``KEY=VALUE``, its value read as YAML (``100`` is an int)."""
    import yaml

    key, separator, value = text.partition("=")
    if not separator or not key.strip():
        raise argparse.ArgumentTypeError(f"expected KEY=VALUE, got {text!r}")
    try:
        parsed = yaml.safe_load(value) if value.strip() else None
    except yaml.YAMLError:
        parsed = value
    if not isinstance(parsed, bool | int | float | str) or parsed is None:
        parsed = value  # a YAML list or mapping is not an option value: keep the text
    return key.strip(), parsed


def _task_options(args) -> dict[str, object]:
    """The ``--task-option`` pairs as a dict (the last of a repeated key wins)."""
    return dict(getattr(args, "task_option", None) or [])


def _make_task(args):
    """The task of ``--task`` with its ``--task-option``s (validated by the task itself)."""
    import uqd_envs

    return uqd_envs.make(args.task, **_task_options(args))


DEFAULT_TASK = "arm-v0"
"""The task of a command run without ``--task``."""

RUN_FILES = ("rows.csv", "rows.parquet", "archives.npz", "run.json")
"""The files :func:`write_run` writes into a run's directory."""


def write_run(result, out: Path) -> list[Path]:
    """Writes a :class:`~uqd_algos.RunResult` into ``out`` (created); returns the files.

    The files are :data:`RUN_FILES`; those of an earlier run in ``out`` are replaced.

    ``run.json`` records the task's id and the options it was made with.
    """
    import pyarrow as pa
    import pyarrow.parquet as pq

    from uqd_algos.experiments.store import result_arrays
    from uqd_algos.external import config_record
    from uqd_envs import sharding

    out.mkdir(parents=True, exist_ok=True)
    columns = result.columns()
    rows_csv, rows_parquet, archives, meta = (out / name for name in RUN_FILES)
    with rows_csv.open("w", newline="") as handle:
        writer = csv.writer(handle)
        writer.writerow(columns)
        writer.writerows(zip(*columns.values(), strict=True))
    pq.write_table(pa.table({k: pa.array(v) for k, v in columns.items()}), rows_parquet)
    np.savez(archives, **result_arrays(result))
    meta.write_text(
        json.dumps(
            {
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
            },
            indent=2,
            default=repr,  # an option JSON cannot hold (a noise model object) as its repr
        )
        + "\n"
    )
    return [rows_csv, rows_parquet, archives, meta]


def _cmd_tasks(args) -> int:
    from rich.console import Console
    from rich.table import Table

    import uqd_envs

    if args.markdown:
        print(uqd_envs.registry.catalogue_markdown(), end="")
        return 0
    table = Table(
        title="uqd_envs tasks",
        caption="noise: the noise model on the outcome or the genotype; + random sim: the "
        "simulation draws from the key too (reset noise)",
    )
    for column in ("id", "genes", "descriptor box", "qd_offset", "noise", "backends"):
        table.add_column(column)
    for task_id in uqd_envs.list_tasks():
        spec = uqd_envs.get_spec(task_id)
        low, high = spec.descriptor_bounds
        table.add_row(
            spec.id,
            str(spec.genotype_size),
            " x ".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(low, high, strict=True)),
            f"{spec.qd_offset:g}",
            type(spec.noise).__name__ + ("" if spec.deterministic_simulation else " + random sim"),
            ", ".join(spec.backends),
        )
    Console(width=max(Console().width, 130)).print(table)  # wide enough for every id
    return 0


def _cmd_algorithms(args) -> int:
    from rich.console import Console
    from rich.table import Table

    import uqd_algos
    from uqd_algos.external import config_record

    table = Table(title=f"uqd_algos algorithms (batch size at S = {args.sampling_size})")
    for column in ("name", "defaults", "batch", "evals / generation"):
        table.add_column(column)
    for name in uqd_algos.list_algorithms():
        config = uqd_algos.make_config(name)
        defaults = ", ".join(f"{k}={v}" for k, v in config_record(config).items())
        try:
            budget = config.budget(args.sampling_size, args.num_cells)
            batch, evals = str(budget.batch_size), str(budget.evaluations_per_generation)
        except ValueError as error:
            batch, evals = "undefined", str(error).rsplit("; ", 1)[-1]
        table.add_row(name, defaults, batch, evals)
    Console(width=max(Console().width, 120)).print(table)
    return 0


def _run(args, algorithm: str, task, *, on_log=None, resume=None):
    """One run with the options shared by ``uqd run`` and ``uqd demo``.

    It is the run a sweep makes of the same task, options, algorithm, sampling size and seed
    (its key is :func:`~uqd_algos.experiments.run_key`, its CVT geometry the sweep's shared
    one), so the algorithms of one demo draw independent keys over one archive geometry.
    """
    import uqd_algos
    from uqd_algos.experiments import RunSpec, run_key

    return uqd_algos.run(
        algorithm,
        task,
        args.sampling_size,
        args.generations,
        run_key(args.seed, args.task, algorithm, args.sampling_size),
        log_every=args.log_every,
        num_reevals=args.num_reevals,
        num_cells=args.num_cells,
        centroid_seed=RunSpec.centroid_seed,  # the default of a sweep's runs
        progress=not args.quiet,
        on_log=on_log,
        resume=resume,
    )


def _run_spec(args):
    """The :class:`~uqd_algos.experiments.RunSpec` of ``uqd run``'s arguments (see :func:`_run`)."""
    from uqd_algos.experiments import RunSpec

    return RunSpec(
        task=args.task,
        algorithm=args.algorithm,
        sampling_size=args.sampling_size,
        generations=args.generations,
        seed=args.seed,
        task_options=_task_options(args),
        log_every=args.log_every,
        num_reevals=args.num_reevals,
        num_cells=args.num_cells,
    )


CHECKPOINT = "checkpoint.npz"
"""An unfinished ``uqd run``'s checkpoint in its ``--out`` (removed when the run finishes)."""

SPEC = "spec.json"
"""The :class:`~uqd_algos.experiments.RunSpec` of a ``uqd run``, beside its results."""


def _interrupted(out: Path) -> bool:
    """Whether ``out`` holds an interrupted ``uqd run``: a checkpoint, no ``run.json``."""
    try:
        return (out / CHECKPOINT).is_file() and not (out / "run.json").exists()
    except OSError:  # an unreadable directory: _writable_directory says why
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
    from uqd_algos.experiments.store import write_csv
    from uqd_algos.records import ROW_FIELDS

    def on_log(checkpoint) -> None:
        records = [dataclasses.asdict(row) for row in checkpoint.rows]
        with _INTERRUPTS.deferred():  # a log point's files are all written, or none is begun
            # the checkpoint first: a write that fails (a full disk) leaves no row beyond it
            directory.save_checkpoint(checkpoint)  # with rows.parquet
            write_csv(out / "rows.csv", ROW_FIELDS, records)
        row = checkpoint.rows[-1]
        print(
            f"uqd run: generation {row.generation}/{generations}: {row.evaluations} "
            f"evaluations, {row.time_s:.1f} s, QD-Score {row.qd_score:.2f}, corrected "
            f"{row.corrected_qd_score:.2f}, loss {100 * row.qd_score_loss:.1f}%",
            file=sys.stderr,
            flush=True,
        )

    return on_log


def _writable_directory(flag: str, path: Path) -> Path:
    """Makes ``path`` (a directory to write into) or says why it cannot be, before any work.

    Raises:
        ValueError: If ``path`` is an existing file, lies under one, or cannot be written.
    """
    if path.exists() and not path.is_dir():
        raise ValueError(f"{flag} {path} exists and is not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as error:
        raise ValueError(f"{flag} {path} is not a writable directory ({error.strerror})") from None
    return path


def _refuse_to_replace(
    flag: str, path: Path, files: Sequence[str] = RUN_FILES, what: str = "a run"
) -> None:
    """Refuses an output directory that already holds results (by default a run's).

    Args:
        flag: The option that named the directory.
        path: The directory.
        files: The files that the results are (:data:`RUN_FILES` for a run's).
        what: What the error calls those results.

    Raises:
        ValueError: Naming the directory and the files found in it.
    """
    found = []
    for name in files:
        try:
            if (path / name).exists():
                found.append(name)
        except OSError:  # an unreadable directory: _writable_directory says why
            break
    if found:
        raise ValueError(
            f"{flag} {path} already holds {what} ({', '.join(found)}): choose another "
            "directory, or pass --overwrite to replace it"
        )


def _write_or_fall_back(result, out: Path, write=None, prefix="uqd-run-"):
    """``write(result, out)``; if it fails, the results go to a fresh temporary directory.

    A finished run (or study) is never lost to a full disk or a directory removed under it.

    Args:
        result: What is written.
        out: The directory asked for.
        write: ``write(result, directory) -> files`` (default :func:`write_run`).
        prefix: The temporary directory's name prefix.

    Returns:
        The files and the exit status (1 when the fallback was used).
    """
    write = write_run if write is None else write
    try:
        return write(result, out), 0
    except OSError as error:
        fallback = Path(tempfile.mkdtemp(prefix=prefix))
        files = write(result, fallback)
        print(
            f"uqd: error: could not write the results to {out} ({error}); they are in {fallback}",
            file=sys.stderr,
        )
        return files, 1


def _cmd_run(args) -> int:
    from uqd_algos.experiments.store import RunStore, write_text

    out, spec = Path(args.out), _run_spec(args)
    resuming = not args.overwrite and _interrupted(out)
    if resuming:
        _check_same_run(out, spec)
    elif not args.overwrite:
        _refuse_to_replace("--out", out)
    out = _writable_directory("--out", out)
    task = _make_task(args)
    directory = RunStore.at(out)  # the store's checkpoint methods, in --out itself
    checkpoint = _resume_point(directory, spec) if resuming else None
    if not resuming:  # an earlier run's files, which --overwrite replaces, go now: no mixture
        for name in (*RUN_FILES, CHECKPOINT):
            (out / name).unlink(missing_ok=True)
    write_text(out / SPEC, json.dumps(spec.to_dict(), indent=2, sort_keys=True) + "\n")
    args.interrupted[:] = [lambda: _kept(out)]
    if checkpoint is not None:
        print(
            f"uqd run: resuming {out} from its checkpoint at generation {checkpoint.generation}"
            f"/{spec.generations}",
            file=sys.stderr,
        )
    on_log = _log_point(directory, out, spec.generations)
    result = _run(args, args.algorithm, task, on_log=on_log, resume=checkpoint)
    with _INTERRUPTS.deferred():  # a finished run's files are written whole
        files, status = _write_or_fall_back(result, out)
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


def plot_corrected_archives(results, path: Path) -> Path:
    """One panel per run: the corrected archive's cells coloured by corrected fitness."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    columns = 4
    rows = -(-len(results) // columns)
    figure, axes = plt.subplots(rows, columns, figsize=(4 * columns, 4 * rows), squeeze=False)
    values = np.concatenate([np.asarray(r.corrected.fitness) for r in results])
    finite = values[np.isfinite(values)]
    low, high = (finite.min(), finite.max()) if finite.size else (0.0, 1.0)
    for axis, result in zip(axes.flat, results, strict=False):
        centroids = result.centroids
        fitness = np.asarray(result.corrected.fitness)
        filled = np.isfinite(fitness)
        axis.scatter(*centroids[~filled].T, s=9, marker="s", color="0.9")
        points = axis.scatter(
            *centroids[filled].T, c=fitness[filled], s=9, marker="s", vmin=low, vmax=high
        )
        axis.set_title(
            f"{result.algorithm}\ncorrected QD {result.final.corrected_qd_score:.0f}", fontsize=9
        )
        axis.set_xticks([])
        axis.set_yticks([])
        axis.set_aspect("equal")
    for axis in list(axes.flat)[len(results) :]:
        axis.axis("off")
    figure.colorbar(points, ax=axes.ravel().tolist(), shrink=0.6, label="corrected fitness")
    figure.savefig(path, dpi=100)
    plt.close(figure)
    return path


def _cmd_demo(args) -> int:
    from rich.console import Console
    from rich.table import Table

    import uqd_algos

    task = _make_task(args)
    names = []  # MAP-Elites is defined at every S >= 1, which --sampling-size ensures
    for name in uqd_algos.list_algorithms():
        try:
            config = uqd_algos.make_config(name)
            config.budget(args.sampling_size, args.num_cells)
            if getattr(config, "needs_task_preference", False) and task.spec.preference is None:
                raise ValueError(f"it needs a preference, which {args.task} does not declare")
            names.append(name)
        except ValueError as error:
            print(f"skipped {name}: {error}")
    out = _writable_directory("--out", Path(args.out))
    results, seconds = [], []
    print(
        f"uqd demo: {len(names)} algorithms on {args.task}, sampling size {args.sampling_size}, "
        f"{args.generations} generations, corrected metrics from M = {args.num_reevals}"
    )
    for name in names:
        start = time.perf_counter()
        result = _run(args, name, task)
        seconds.append(time.perf_counter() - start)
        results.append(result)
        write_run(result, out / name)
    table = Table(title=f"{args.task}, S = {args.sampling_size}, {args.generations} generations")
    for column in ("algorithm", "QD-Score", "corrected QD", "QD loss", "coverage", "time"):
        table.add_column(column, justify="right" if column != "algorithm" else "left")
    for result in sorted(results, key=lambda r: -r.final.corrected_qd_score):
        final = result.final
        table.add_row(
            result.algorithm,
            f"{final.qd_score:.1f}",
            f"{final.corrected_qd_score:.1f}",
            f"{100 * final.qd_score_loss:.1f}%",
            f"{100 * final.corrected_coverage:.1f}%",
            f"{final.time_s:.1f} s",
        )
    Console(width=max(Console().width, 100)).print(table)
    plot = plot_corrected_archives(results, out / "corrected_archives.png")
    print(f"time: algorithm wall clock, metrics excluded; total {sum(seconds):.0f} s")
    print(f"written: {plot} and one folder per algorithm in {out}")
    return 0


def _cmd_sweep(args) -> int:
    from uqd_algos import experiments

    sweep = experiments.expand(experiments.load_config(args.config))
    _writable_directory("--out", Path(args.out))  # a file, or a path below one: before any run
    store = experiments.ResultStore(args.out)
    with warnings.catch_warnings():  # a damaged run is redone, and the sweep names it then
        warnings.simplefilter("ignore", experiments.DamagedFileWarning)
        finished = sum(store.run(spec.run_id).check_finished(repair=False) for spec in sweep.runs)
    print(
        f"uqd sweep {sweep.name}: {len(sweep.runs)} runs ({finished} already finished), "
        f"{len(sweep.skipped)} undefined combinations skipped, into {args.out}"
    )
    for task, label, size, reason in sweep.skipped:
        if not args.quiet:
            print(f"  skipped {label} on {task} at S={size}: {reason.split(':', 1)[-1].strip()}")
    count = [finished]

    def done(run_id: str, outcome: str) -> None:
        if outcome != "skipped":
            count[0] += outcome != "failed"
            print(f"[{count[0]}/{len(sweep.runs)}] {outcome}: {run_id}", flush=True)

    outcome = experiments.run_sweep(
        sweep,
        args.out,
        executor=args.executor,
        workers=args.workers,
        on_done=done,
        cache=False if args.no_compilation_cache else (args.compilation_cache or True),
    )
    for run_id, error in outcome.errors.items():
        last = error.strip().splitlines()[-1]
        print(f"failed: {run_id}: {last} (traceback in its error.txt)", file=sys.stderr)
    print(f"index: {Path(args.out) / 'index.csv'}")
    return 0 if outcome.ok else 1


def _cmd_report(args) -> int:
    from uqd_algos.analysis import load_runs, write_report
    from uqd_algos.analysis.report import left_out_runs

    out = Path(args.out)
    existed = out.is_dir()
    _writable_directory("--out", out)  # before the report's work, not after
    try:
        runs = load_runs(args.results)  # read once, for the report and its left-out line
        files = write_report(args.results, out, runs)
    except FileNotFoundError:  # no finished run: no report, and no empty directory for it
        if not existed and not any(out.iterdir()):
            out.rmdir()
        raise
    print(f"uqd report: {len(files)} files in {args.out}")
    if left_out := left_out_runs(args.results, runs):
        print(f"  left out: {left_out}", file=sys.stderr)
    for path in files:
        print(f"  {path}")
    return 0


def _cmd_reeval_study(args) -> int:
    from uqd_algos.analysis.reeval_study import STUDY_FILES, reeval_study, write_reeval_study

    if not args.overwrite:
        what = "a re-evaluation study"
        _refuse_to_replace("--out", Path(args.out), STUDY_FILES, what)
    out = _writable_directory("--out", Path(args.out))  # before the study, not after
    options = _task_options(args)
    if args.episode_length is not None:
        options["episode_length"] = args.episode_length
    study = reeval_study(
        args.task,
        replications=args.replications,
        sampling_size=args.sampling_size,
        generations=args.generations,
        num_cells=args.num_cells,
        m_values=args.m_values,
        m_max=args.m_max,
        seed=args.seed,
        task_options=options,
    )
    files, status = _write_or_fall_back(study, out, write_reeval_study, "uqd-reeval-study-")
    print(f"uqd reeval-study on {study.task}: {study.solutions} solutions, M_max = {study.m_max}")
    for row in study.rows():
        if row["statistic"] == "median":
            print(f"  {row['quantity']:>10} M={row['M']:<6} median error {row['median_error']:.3g}")
    print("written: " + ", ".join(str(f) for f in files))
    return status


def _load_centroids(path: str) -> np.ndarray:
    """Centroids saved with ``np.save`` (``.npy``) or as a headerless ``.csv``, ``(C, d)``."""
    return np.load(path) if path.endswith(".npy") else np.loadtxt(path, delimiter=",", ndmin=2)


RUN_RECORDS = ("run.json", "spec.json")
"""The records of the task beside a run's archive: ``uqd run``'s, a store run's."""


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


def _score_warning(message: str) -> None:
    """One line on stderr: ``uqd score: warning: message``."""
    print(f"uqd score: warning: {message}", file=sys.stderr)


def _cmd_score(args) -> int:
    import jax

    import uqd_envs
    from uqd_envs import adapters, archive

    path = Path(args.archive)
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
    recorded = _recorded_task(path)
    if recorded is not None and args.task is None:  # the run's task, the options given on top
        task_id, options, record_path = recorded
        task = uqd_envs.make(task_id, **{**options, **_task_options(args)})
        origin = f" (the task of {record_path})"
    else:
        task = uqd_envs.make(args.task or DEFAULT_TASK, **_task_options(args))
        origin = ""
        if recorded is not None and recorded[0] != task.spec.id:
            _score_warning(
                f"--task {task.spec.id} scores {path} on another task than {recorded[0]}, the "
                f"task its {recorded[2].name} records"
            )
    spec = task.spec
    centroids = None
    if pyribs:
        if args.centroids is not None:
            centroids = _load_centroids(args.centroids)
        else:
            _score_warning(
                f"{path} holds no centroids: it is scored on the CVT of --num-cells "
                f"{args.num_cells} and --centroid-seed {args.centroid_seed} (a sweep's cells), "
                "not the cells it was built on unless they are these; pass --centroids "
                "(np.save of the pyribs archive's centroids)"
            )
            centroids = archive.cvt_centroids(
                jax.random.key(args.centroid_seed),
                args.num_cells,
                descriptor_bounds=spec.descriptor_bounds,
            )
    arrays = adapters.load_archive(path, centroids=centroids)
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
    if args.json:  # (an empty archive's max fitness, -inf, is null)
        finite = {
            k: None if isinstance(v, float) and not np.isfinite(v) else v for k, v in record.items()
        }
        print(json.dumps(finite, indent=2))
        return 0
    print(f"uqd score {path} on {spec.id}{origin}: {record['cells']} cells, M = {args.num_reevals}")
    print("| metric | as stored | corrected |")
    print("|---|---|---|")
    for name in ("qd_score", "coverage", "max_fitness"):
        print(f"| {name} | {record[name]:.6g} | {record['corrected_' + name]:.6g} |")
    print(f"QD-Score loss: {100 * record['qd_score_loss']:.2f}%")
    return 0


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="uqd", description="Uncertain Quality-Diversity")
    commands = parser.add_subparsers(dest="command", required=True)

    def command(name: str, help: str) -> argparse.ArgumentParser:
        return commands.add_parser(
            name,
            help=help,
            description=help,
            formatter_class=argparse.ArgumentDefaultsHelpFormatter,
        )

    tasks = command("tasks", "list the registered tasks")
    tasks.add_argument("--markdown", action="store_true", help="print the docs/tasks.md catalogue")
    tasks.set_defaults(func=_cmd_tasks)

    algorithms = command("algorithms", "list the registered algorithms")
    algorithms.add_argument(
        "--sampling-size", type=_positive_int, default=4096, help="S, for the budget columns"
    )
    algorithms.add_argument(
        "--num-cells", type=_positive_int, default=1024, help="archive cells, for the budgets"
    )
    algorithms.set_defaults(func=_cmd_algorithms)

    def task_arguments(sub, *, task_help="a registered task id (uqd tasks)", default=DEFAULT_TASK):
        sub.add_argument("--task", default=default, help=task_help)
        sub.add_argument(
            "--task-option",
            type=_task_option,
            action="append",
            metavar="KEY=VALUE",
            help="a task option, repeatable: episode_length=100, backend=mujoco, threads=2, "
            "pipeline=mjx (the task checks them)",
        )

    def common(sub, *, sampling_size, generations, log_every, out, out_help, quiet_help):
        task_arguments(sub)
        sub.add_argument(
            "--sampling-size",
            type=_positive_int,
            default=sampling_size,
            help="S, evaluations per generation",
        )
        sub.add_argument(
            "--generations",
            type=_non_negative_int,
            default=generations,
            help="generations after the initial population",
        )
        sub.add_argument("--seed", type=_seed, default=0, help="the run's seed, in [0, 2**32)")
        sub.add_argument(
            "--log-every", type=_positive_int, default=log_every, help="generations between logs"
        )
        sub.add_argument(
            "--num-reevals",
            type=_positive_int,
            default=512,
            help="M, the corrected metrics' re-evaluations per cell",
        )
        sub.add_argument("--num-cells", type=_positive_int, default=1024, help="CVT cells")
        sub.add_argument("--out", default=out, help=out_help)
        sub.add_argument("--quiet", action="store_true", help=quiet_help)
        devices(sub)

    def devices(sub):
        sub.add_argument(
            "--cpu-devices",
            type=int,
            default=None,
            metavar="N",
            help="CPU devices to shard evaluations over, at most the usable cores (None: one "
            "per core; see uqd_envs.sharding)",
        )

    run = command("run", "run one algorithm on one task")
    common(
        run,
        sampling_size=4096,
        generations=500,
        log_every=50,
        out="uqd-run",
        out_help="the output directory: its rows and a checkpoint are written at every log "
        "point, so an interrupted run (Ctrl-C, SIGTERM, a crash) keeps its rows, and the same "
        "command run again resumes it (bit for bit, times aside); one that holds a finished "
        "run, or an interrupted run of other arguments, is refused: see --overwrite",
        quiet_help="no progress bar; the line per log point on stderr stays",
    )
    run.add_argument("--algorithm", required=True, help="a registered algorithm (uqd algorithms)")
    run.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the run already in --out, finished or interrupted: its files are "
        "removed as the new run starts (without it, a finished run's --out is refused before "
        "the run starts, and an interrupted one is resumed)",
    )
    run.set_defaults(func=_cmd_run)

    sweep = command("sweep", "run (or resume) every run of a config")
    sweep.add_argument("config", help="a .yaml or .toml sweep config, e.g. configs/smoke.yaml")
    sweep.add_argument("--out", required=True, help="the result store's directory")
    sweep.add_argument("--workers", type=_positive_int, default=1, help="local worker processes")
    sweep.add_argument(
        "--executor", choices=["local", "ray"], default="local", help="where the runs run"
    )
    sweep.add_argument("--quiet", action="store_true", help="do not list the skipped runs")
    cache = sweep.add_mutually_exclusive_group()
    cache.add_argument(
        "--compilation-cache",
        metavar="DIR",
        help="JAX's persistent compilation cache (default: JAX_COMPILATION_CACHE_DIR if set, "
        "else OUT/compilation-cache)",
    )
    cache.add_argument(
        "--no-compilation-cache", action="store_true", help="compile in every worker"
    )
    sweep.set_defaults(func=_cmd_sweep)

    report = command("report", "the paper's plots and tables of a result store")
    report.add_argument("results", help="a result store (the --out of uqd sweep)")
    report.add_argument("--out", required=True, help="the report's directory")
    report.set_defaults(func=_cmd_report)

    study = command("reeval-study", "the paper's Appendix-B study of the re-evaluation count M")
    task_arguments(study)
    study.add_argument(
        "--replications", type=_positive_int, default=3, help="archives (runs) studied"
    )
    study.add_argument(
        "--sampling-size", type=_positive_int, default=1024, help="S of the archives' runs"
    )
    study.add_argument(
        "--generations", type=_non_negative_int, default=100, help="generations of those runs"
    )
    study.add_argument("--num-cells", type=_positive_int, default=1024, help="CVT cells")
    study.add_argument(
        "--m-values",
        type=_positive_int,
        nargs="+",
        default=[16, 32, 64, 128, 256, 512, 1024, 2048, 4096, 8192, 16384],
        help="the re-evaluation counts M studied",
    )
    study.add_argument(
        "--m-max", type=_positive_int, default=16384, help="ground-truth re-evaluations"
    )
    study.add_argument(
        "--episode-length",
        type=_positive_int,
        default=None,
        help="physics tasks only (same as --task-option episode_length=N)",
    )
    study.add_argument("--seed", type=_seed, default=0, help="the study's seed, in [0, 2**32)")
    study.add_argument(
        "--out",
        default="uqd-reeval-study",
        help="the output directory (one that holds a study is refused: see --overwrite)",
    )
    study.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the study already in --out (without it, such an --out is refused "
        "before the study starts)",
    )
    devices(study)
    study.set_defaults(func=_cmd_reeval_study)

    score = command("score", "the corrected metrics of an archive saved by another library")
    score.add_argument(
        "archive",
        help="pyribs archive.data(return_type='pandas') as .csv/.parquet, a QDax repertoire's "
        "directory (genotypes.npy, fitnesses.npy, descriptors.npy, centroids.npy), or our "
        "archives.npz or result.npz (or the run directory that holds it)",
    )
    task_arguments(
        score,
        task_help=f"a registered task id (uqd tasks), warned about if it is not the task that "
        f"run.json or spec.json beside one of our archives records; None: that task (its options "
        f"under --task-option's), else {DEFAULT_TASK}",
        default=None,
    )
    score.add_argument(
        "--num-reevals", type=_positive_int, default=512, help="M, re-evaluations per solution"
    )
    score.add_argument(
        "--seed", type=_seed, default=0, help="seed of the re-evaluations, in [0, 2**32)"
    )
    score.add_argument("--json", action="store_true", help="print the scores as JSON")
    score.add_argument(
        "--centroids",
        default=None,
        help="pyribs files only (the other formats hold their own): the cells' centroids "
        "(.npy or .csv); None: the CVT of --num-cells and --centroid-seed, with a warning",
    )
    score.add_argument(
        "--num-cells", type=_positive_int, default=1024, help="pyribs files only: CVT cells"
    )
    score.add_argument(
        "--centroid-seed",
        type=_seed,
        default=0,
        help="pyribs files only: the CVT's seed (a sweep's centroid_seed)",
    )
    score.set_defaults(func=_cmd_score)

    demo = command("demo", "compare every algorithm on the noisy Arm")
    common(
        demo,
        sampling_size=4096,
        generations=100,
        log_every=50,
        out="uqd-demo",
        out_help="the output directory (an earlier demo's files in it are replaced)",
        quiet_help="no progress bar",
    )
    demo.set_defaults(func=_cmd_demo)
    return parser


def _usable_cpus() -> int:
    """The CPU cores this process may run on (its affinity mask, where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def _use_cpu_devices(args, default: bool) -> None:
    """One CPU device per core (or ``--cpu-devices``) for the single-process commands.

    ``default``: apply the one-per-core default (the ``uqd`` executable); otherwise only an
    explicit ``--cpu-devices``, so that :func:`main` called from Python leaves the process's JAX
    devices alone. ``uqd sweep`` keeps one device per run whatever its executor, so that a
    sweep's results do not depend on ``--workers`` (sharded re-evaluation statistics can differ
    in the last float32 bit from unsharded ones).
    """
    import warnings

    from uqd_envs import sharding

    count = getattr(args, "cpu_devices", None)
    if count is not None and count < 1:
        raise ValueError(f"--cpu-devices must be a positive int, got {count}")
    usable = _usable_cpus()
    if count is not None and count > usable:
        # a CPU device is a share of the cores: more devices than cores shard a batch into
        # pieces that wait for a core, and a batch they do not divide is not sharded at all
        raise ValueError(
            f"--cpu-devices must be at most the {usable} CPU core(s) this process may use, "
            f"got {count}"
        )
    if count is None and not (default and hasattr(args, "cpu_devices")):
        return
    try:
        sharding.use_cpu_cores(count)
    except RuntimeError as error:  # JAX already runs in this process: keep its devices
        if count is not None:
            warnings.warn(f"--cpu-devices ignored: {error}", RuntimeWarning, stacklevel=2)


class _Terminated(KeyboardInterrupt):
    """SIGTERM, raised as an interrupt so that ``uqd run`` stops as it does for Ctrl-C."""

    signal = signal.SIGTERM


class _Interrupts:
    """SIGINT and SIGTERM as interrupts for ``uqd run``, held back while its files are written.

    Only for ``uqd run``: a sweep's driver killed by SIGTERM must end at once (its workers
    watch it), not wait for its pool's runs. A signal that comes in a :meth:`deferred` block
    (a log point's rows and checkpoint being written) is raised as the block ends.
    """

    def __init__(self) -> None:
        self.held, self.pending = 0, None

    def _raise(self, signum: int) -> None:
        raise _Terminated if signum == signal.SIGTERM else KeyboardInterrupt

    def _handle(self, signum, frame) -> None:
        if self.held:
            self.pending = signum
        else:
            self._raise(signum)

    @contextlib.contextmanager
    def installed(self, enabled: bool):
        """Handles both signals while the block runs (in the main thread only)."""
        import threading

        if not enabled or threading.current_thread() is not threading.main_thread():
            yield
            return
        previous = {  # a signal the process was told to ignore (a background job) stays so
            sig: signal.signal(sig, self._handle)
            for sig in self.SIGNALS
            if signal.getsignal(sig) is not signal.SIG_IGN
        }
        try:
            yield
        finally:
            for sig, handler in previous.items():
                signal.signal(sig, handler)
            self.held, self.pending = 0, None

    @contextlib.contextmanager
    def deferred(self):
        """A signal that comes while the block runs is raised as it ends."""
        self.held += 1
        try:
            yield
        finally:
            self.held -= 1
            if not self.held and self.pending is not None:
                signum, self.pending = self.pending, None
                self._raise(signum)

    SIGNALS = (signal.SIGINT, signal.SIGTERM)


_INTERRUPTS = _Interrupts()

INTERRUPTED = (128 + signal.SIGINT, 128 + signal.SIGTERM)
"""The exit statuses of an interrupted command (130 for Ctrl-C, 143 for SIGTERM)."""


KEPT = {
    "sweep": "the finished runs and their checkpoints are kept: run the same command again "
    "to resume",
}
"""What a command stopped part way (interrupted, or an ``OSError``) keeps, by command
(``uqd run`` reads it off its checkpoint)."""


def main(argv: Sequence[str] | None = None, *, default_devices: bool = False) -> int:
    """Runs a ``uqd`` command; returns the exit status.

    Every error is one line on stderr: exit status 2 for a bad argument or a file that cannot
    be read or written (a full disk, a read-only directory), 1 for a store another sweep holds
    (and for a run whose results went to a fallback directory). An interrupted command (Ctrl-C;
    SIGTERM too for ``uqd run``) says in one line what it kept: exit status 130 (143).

    Args:
        argv: The arguments (``sys.argv[1:]`` by default).
        default_devices: Give JAX one CPU device per core unless ``--cpu-devices`` says
            otherwise (what the ``uqd`` executable does, see :func:`console`). From Python the
            process's devices are left alone unless ``--cpu-devices`` is given.
    """
    from uqd_algos.experiments.store import StoreInUseError

    args = _parser().parse_args(argv)
    args.interrupted = []  # what an interrupted command keeps: uqd run puts a function here
    try:
        with _INTERRUPTS.installed(args.command == "run"):
            _use_cpu_devices(args, default_devices)
            return args.func(args)
    except KeyboardInterrupt as interrupt:  # Ctrl-C, or SIGTERM for uqd run: one line
        kept = args.interrupted[0]() if args.interrupted else KEPT.get(args.command)
        kept = f": {kept}" if kept else ""
        print(f"uqd {args.command}: interrupted{kept}", file=sys.stderr)
        return 128 + int(getattr(interrupt, "signal", signal.SIGINT))
    except (ValueError, TypeError, FileNotFoundError) as error:
        print(f"uqd {args.command}: error: {error}", file=sys.stderr)
        return 2
    except StoreInUseError as error:
        print(f"uqd {args.command}: error: {error}", file=sys.stderr)
        return 1
    except OSError as error:  # a full disk, a read-only or vanished directory...
        # uqd run: what its last log point left
        kept = args.interrupted[0]() if args.interrupted else KEPT.get(args.command)
        kept = f" ({kept})" if kept else ""
        print(f"uqd {args.command}: error: {error}{kept}", file=sys.stderr)
        return 2


def _one_line_warning(message, category, filename, lineno, file=None, line=None) -> None:
    """Shows a warning as one line naming its kind (Python's shows a file, a line and code)."""
    print(f"uqd: {category.__name__}: {message}", file=sys.stderr if file is None else file)


def console() -> int:
    """The ``uqd`` executable (and ``python -m uqd_algos.cli``).

    Warnings (a damaged store file that is redone, a plugin that failed) are one line each on
    stderr. An interrupted command ends here without the interpreter's teardown: its files are
    written (atomically, flushed), and JAX interrupted in the middle of tracing or compiling can
    crash in its teardown (a segmentation fault after the one-line message).
    """
    warnings.showwarning = _one_line_warning
    status = main(default_devices=True)
    if status in INTERRUPTED:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
    return status


if __name__ == "__main__":
    raise SystemExit(console())
