"""The ``uqd`` argument parser: one ``add_*_arguments`` function per command.

Each command's parser sets ``func``, the function of its command module that runs it.
"""

from __future__ import annotations

import argparse

from uqd_algos.cli import demo, info, score, sweep
from uqd_algos.cli import run as run_command
from uqd_algos.cli.arguments import (
    DEFAULT_TASK,
    non_negative_int,
    positive_int,
    seed,
    task_option,
)

__all__ = ["build_parser"]


def _command(commands, name: str, help: str) -> argparse.ArgumentParser:
    """A command's parser, its help line its description, every flag's default shown."""
    return commands.add_parser(
        name, help=help, description=help, formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )


def _task_arguments(sub, *, task_help="a registered task id (uqd tasks)", default=DEFAULT_TASK):
    """``--task`` and the repeatable ``--task-option KEY=VALUE``."""
    sub.add_argument("--task", default=default, help=task_help)
    sub.add_argument(
        "--task-option",
        type=task_option,
        action="append",
        metavar="KEY=VALUE",
        help="a task option, repeatable: episode_length=100, backend=mujoco, threads=2, "
        "pipeline=mjx (the task checks them)",
    )


def _devices_argument(sub) -> None:
    """``--cpu-devices`` (see :mod:`uqd_algos.cli.devices`)."""
    sub.add_argument(
        "--cpu-devices",
        type=int,
        default=None,
        metavar="N",
        help="CPU devices to shard evaluations over, at most the usable cores (None: one "
        "per core; see uqd_envs.sharding)",
    )


def _run_arguments(sub, *, sampling_size, generations, log_every, out, out_help, quiet_help):
    """The arguments of one run (``uqd run``, ``uqd demo``): task, S, generations, seed..."""
    _task_arguments(sub)
    sub.add_argument(
        "--sampling-size",
        type=positive_int,
        default=sampling_size,
        help="S, evaluations per generation",
    )
    sub.add_argument(
        "--generations",
        type=non_negative_int,
        default=generations,
        help="generations after the initial population",
    )
    sub.add_argument("--seed", type=seed, default=0, help="the run's seed, in [0, 2**32)")
    sub.add_argument(
        "--log-every", type=positive_int, default=log_every, help="generations between logs"
    )
    sub.add_argument(
        "--num-reevals",
        type=positive_int,
        default=512,
        help="M, the corrected metrics' re-evaluations per cell",
    )
    sub.add_argument("--num-cells", type=positive_int, default=1024, help="CVT cells")
    sub.add_argument("--out", default=out, help=out_help)
    sub.add_argument("--quiet", action="store_true", help=quiet_help)
    _devices_argument(sub)


def add_info_arguments(commands) -> None:
    """``uqd tasks`` and ``uqd algorithms``."""
    tasks = _command(commands, "tasks", "list the registered tasks")
    tasks.add_argument("--markdown", action="store_true", help="print the docs/tasks.md catalogue")
    tasks.set_defaults(func=info.tasks_command)
    algorithms = _command(commands, "algorithms", "list the registered algorithms")
    algorithms.add_argument(
        "--sampling-size", type=positive_int, default=4096, help="S, for the budget columns"
    )
    algorithms.add_argument(
        "--num-cells", type=positive_int, default=1024, help="archive cells, for the budgets"
    )
    algorithms.set_defaults(func=info.algorithms_command)


def add_run_arguments(commands) -> None:
    """``uqd run``."""
    sub = _command(commands, "run", "run one algorithm on one task")
    _run_arguments(
        sub,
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
    sub.add_argument("--algorithm", required=True, help="a registered algorithm (uqd algorithms)")
    sub.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the run already in --out, finished or interrupted: its files are "
        "removed as the new run starts (without it, a finished run's --out is refused before "
        "the run starts, and an interrupted one is resumed)",
    )
    sub.set_defaults(func=run_command.command)


def add_sweep_arguments(commands) -> None:
    """``uqd sweep`` and ``uqd report``."""
    sub = _command(commands, "sweep", "run (or resume) every run of a config")
    sub.add_argument("config", help="a .yaml or .toml sweep config, e.g. configs/smoke.yaml")
    sub.add_argument("--out", required=True, help="the result store's directory")
    sub.add_argument("--workers", type=positive_int, default=1, help="local worker processes")
    sub.add_argument(
        "--executor", choices=["local", "ray"], default="local", help="where the runs run"
    )
    sub.add_argument("--quiet", action="store_true", help="do not list the skipped runs")
    cache = sub.add_mutually_exclusive_group()
    cache.add_argument(
        "--compilation-cache",
        metavar="DIR",
        help="JAX's persistent compilation cache (default: JAX_COMPILATION_CACHE_DIR if set, "
        "else OUT/compilation-cache)",
    )
    cache.add_argument(
        "--no-compilation-cache", action="store_true", help="compile in every worker"
    )
    sub.set_defaults(func=sweep.sweep_command)
    report = _command(commands, "report", "the paper's plots and tables of a result store")
    report.add_argument("results", help="a result store (the --out of uqd sweep)")
    report.add_argument("--out", required=True, help="the report's directory")
    report.set_defaults(func=sweep.report_command)


def add_reeval_study_arguments(commands) -> None:
    """``uqd reeval-study``."""
    sub = _command(
        commands, "reeval-study", "the paper's Appendix-B study of the re-evaluation count M"
    )
    _task_arguments(sub)
    sub.add_argument("--replications", type=positive_int, default=3, help="archives (runs) studied")
    sub.add_argument(
        "--sampling-size", type=positive_int, default=1024, help="S of the archives' runs"
    )
    sub.add_argument(
        "--generations", type=non_negative_int, default=100, help="generations of those runs"
    )
    sub.add_argument("--num-cells", type=positive_int, default=1024, help="CVT cells")
    sub.add_argument(
        "--m-values",
        type=positive_int,
        nargs="+",
        default=[16, 32, 64, 128, 256, 512, 1024, 2048, 4096, 8192, 16384],
        help="the re-evaluation counts M studied",
    )
    sub.add_argument(
        "--m-max", type=positive_int, default=16384, help="ground-truth re-evaluations"
    )
    sub.add_argument(
        "--episode-length",
        type=positive_int,
        default=None,
        help="physics tasks only (same as --task-option episode_length=N)",
    )
    sub.add_argument("--seed", type=seed, default=0, help="the study's seed, in [0, 2**32)")
    sub.add_argument(
        "--out",
        default="uqd-reeval-study",
        help="the output directory (one that holds a study is refused: see --overwrite)",
    )
    sub.add_argument(
        "--overwrite",
        action="store_true",
        help="replace the study already in --out (without it, such an --out is refused "
        "before the study starts)",
    )
    _devices_argument(sub)
    sub.set_defaults(func=sweep.reeval_study_command)


def add_score_arguments(commands) -> None:
    """``uqd score``."""
    sub = _command(
        commands, "score", "the corrected metrics of an archive saved by another library"
    )
    sub.add_argument(
        "archive",
        help="pyribs archive.data(return_type='pandas') as .csv/.parquet, a QDax repertoire's "
        "directory (genotypes.npy, fitnesses.npy, descriptors.npy, centroids.npy), or our "
        "archives.npz or result.npz (or the run directory that holds it)",
    )
    _task_arguments(
        sub,
        task_help=f"a registered task id (uqd tasks), warned about if it is not the task that "
        f"run.json or spec.json beside one of our archives records; None: that task (its options "
        f"under --task-option's), else {DEFAULT_TASK}",
        default=None,
    )
    sub.add_argument(
        "--num-reevals", type=positive_int, default=512, help="M, re-evaluations per solution"
    )
    sub.add_argument(
        "--seed", type=seed, default=0, help="seed of the re-evaluations, in [0, 2**32)"
    )
    sub.add_argument("--json", action="store_true", help="print the scores as JSON")
    sub.add_argument(
        "--centroids",
        default=None,
        help="pyribs files only (the other formats hold their own): the cells' centroids "
        "(.npy or .csv); None: the CVT of --num-cells and --centroid-seed, with a warning",
    )
    sub.add_argument(
        "--num-cells", type=positive_int, default=1024, help="pyribs files only: CVT cells"
    )
    sub.add_argument(
        "--centroid-seed",
        type=seed,
        default=0,
        help="pyribs files only: the CVT's seed (a sweep's centroid_seed)",
    )
    sub.set_defaults(func=score.command)


def add_demo_arguments(commands) -> None:
    """``uqd demo``."""
    sub = _command(commands, "demo", "compare every algorithm on the noisy Arm")
    _run_arguments(
        sub,
        sampling_size=4096,
        generations=100,
        log_every=50,
        out="uqd-demo",
        out_help="the output directory (an earlier demo's files in it are replaced)",
        quiet_help="no progress bar",
    )
    sub.set_defaults(func=demo.command)


def build_parser() -> argparse.ArgumentParser:
    """The parser of every ``uqd`` command (``args.func`` runs the command given)."""
    parser = argparse.ArgumentParser(prog="uqd", description="Uncertain Quality-Diversity")
    commands = parser.add_subparsers(dest="command", required=True)
    add_info_arguments(commands)
    add_run_arguments(commands)
    add_sweep_arguments(commands)
    add_reeval_study_arguments(commands)
    add_score_arguments(commands)
    add_demo_arguments(commands)
    return parser
