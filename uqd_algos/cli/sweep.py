"""``uqd sweep``, ``uqd report`` and ``uqd reeval-study``: many runs, and what is made of them."""

from __future__ import annotations

import argparse
import sys
import warnings
from pathlib import Path

from uqd_algos.cli.arguments import task_options
from uqd_algos.cli.outputs import refuse_to_replace, writable_directory, write_or_fall_back

__all__ = ["reeval_study_command", "report_command", "sweep_command"]


def _announce(sweep, store, args: argparse.Namespace) -> int:
    """Prints what the sweep holds and what it skips; returns its runs finished already."""
    from uqd_algos import experiments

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
    return finished


def sweep_command(args: argparse.Namespace) -> int:
    """``uqd sweep``: every run of a config into a result store (resumed where it stopped)."""
    from uqd_algos import experiments

    sweep = experiments.expand(experiments.load_config(args.config))
    writable_directory("--out", Path(args.out))  # a file, or a path below one: before any run
    count = [_announce(sweep, experiments.ResultStore(args.out), args)]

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


def report_command(args: argparse.Namespace) -> int:
    """``uqd report``: the paper's plots and tables of a result store."""
    from uqd_algos.analysis import load_runs, write_report
    from uqd_algos.analysis.report import left_out_runs

    out = Path(args.out)
    existed = out.is_dir()
    writable_directory("--out", out)  # before the report's work, not after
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


def reeval_study_command(args: argparse.Namespace) -> int:
    """``uqd reeval-study``: the paper's Appendix-B study of the re-evaluation count M."""
    from uqd_algos.analysis.reeval_study import STUDY_FILES, reeval_study, write_reeval_study

    if not args.overwrite:
        what = "a re-evaluation study"
        refuse_to_replace("--out", Path(args.out), STUDY_FILES, what)
    out = writable_directory("--out", Path(args.out))  # before the study, not after
    options = task_options(args)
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
    files, status = write_or_fall_back(study, out, write_reeval_study, "uqd-reeval-study-")
    print(f"uqd reeval-study on {study.task}: {study.solutions} solutions, M_max = {study.m_max}")
    for row in study.rows():
        if row["statistic"] == "median":
            print(f"  {row['quantity']:>10} M={row['M']:<6} median error {row['median_error']:.3g}")
    print("written: " + ", ".join(str(f) for f in files))
    return status
