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

_RUN_OUT_HELP = (
    "the output directory: its rows and a checkpoint are written at every log point, so an "
    "interrupted run (Ctrl-C, SIGTERM, a crash) keeps its rows, and the same command run again "
    "resumes it (bit for bit, times aside); one that holds a finished run, or an interrupted run "
    "of other arguments, is refused: see --overwrite"
)
_RUN_QUIET_HELP = "no progress bar; the line per log point on stderr stays"
_DEMO_OUT_HELP = "the output directory (an earlier demo's files in it are replaced)"
_GENERATIONS_HELP = "generations after the initial population"
_EPISODE_LENGTH_HELP = "physics tasks only (same as --task-option episode_length=N)"


def _command(commands, name: str, help: str) -> argparse.ArgumentParser:
    """A command's parser, its help line its description, every flag's default shown."""
    return commands.add_parser(
        name, help=help, description=help, formatter_class=argparse.ArgumentDefaultsHelpFormatter
    )


def _typed_options(sub, *options: tuple[str, object, object, str]) -> None:
    """Options of one value each, given as ``(flag, type, default, help)``."""
    for flag, kind, default, help in options:
        sub.add_argument(flag, type=kind, default=default, help=help)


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


def _run_arguments(sub, *, generations: int, out: str, out_help: str, quiet_help: str) -> None:
    """The arguments of one run (``uqd run``, ``uqd demo``): task, S, generations, seed..."""
    _task_arguments(sub)
    _typed_options(
        sub,
        ("--sampling-size", positive_int, 4096, "S, evaluations per generation"),
        ("--generations", non_negative_int, generations, _GENERATIONS_HELP),
        ("--seed", seed, 0, "the run's seed, in [0, 2**32)"),
        ("--log-every", positive_int, 50, "generations between logs"),
        ("--num-reevals", positive_int, 512, "M, the corrected metrics' re-evaluations per cell"),
        ("--num-cells", positive_int, 1024, "CVT cells"),
    )
    sub.add_argument("--out", default=out, help=out_help)
    sub.add_argument("--quiet", action="store_true", help=quiet_help)
    _devices_argument(sub)


def add_info_arguments(commands) -> None:
    """``uqd tasks`` and ``uqd algorithms``."""
    tasks = _command(commands, "tasks", "list the registered tasks")
    tasks.add_argument("--markdown", action="store_true", help="print the docs/tasks.md catalogue")
    tasks.set_defaults(func=info.tasks_command)
    algorithms = _command(commands, "algorithms", "list the registered algorithms")
    _typed_options(
        algorithms,
        ("--sampling-size", positive_int, 4096, "S, for the budget columns"),
        ("--num-cells", positive_int, 1024, "archive cells, for the budgets"),
    )
    algorithms.set_defaults(func=info.algorithms_command)


def add_run_arguments(commands) -> None:
    """``uqd run``."""
    sub = _command(commands, "run", "run one algorithm on one task")
    _run_arguments(
        sub, generations=500, out="uqd-run", out_help=_RUN_OUT_HELP, quiet_help=_RUN_QUIET_HELP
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


def add_demo_arguments(commands) -> None:
    """``uqd demo``."""
    sub = _command(commands, "demo", "compare every algorithm on the noisy Arm")
    _run_arguments(
        sub, generations=100, out="uqd-demo", out_help=_DEMO_OUT_HELP, quiet_help="no progress bar"
    )
    sub.set_defaults(func=demo.command)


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
    _typed_options(
        sub,
        ("--replications", positive_int, 3, "archives (runs) studied"),
        ("--sampling-size", positive_int, 1024, "S of the archives' runs"),
        ("--generations", non_negative_int, 100, "generations of those runs"),
        ("--num-cells", positive_int, 1024, "CVT cells"),
    )
    sub.add_argument(
        "--m-values",
        type=positive_int,
        nargs="+",
        default=[16, 32, 64, 128, 256, 512, 1024, 2048, 4096, 8192, 16384],
        help="the re-evaluation counts M studied",
    )
    _typed_options(
        sub,
        ("--m-max", positive_int, 16384, "ground-truth re-evaluations"),
        ("--episode-length", positive_int, None, _EPISODE_LENGTH_HELP),
        ("--seed", seed, 0, "the study's seed, in [0, 2**32)"),
    )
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
    _typed_options(
        sub,
        ("--num-reevals", positive_int, 512, "M, re-evaluations per solution"),
        ("--seed", seed, 0, "seed of the re-evaluations, in [0, 2**32)"),
    )
    sub.add_argument("--json", action="store_true", help="print the scores as JSON")
    sub.add_argument(
        "--centroids",
        default=None,
        help="pyribs files only (the other formats hold their own): the cells' centroids "
        "(.npy or .csv); None: the CVT of --num-cells and --centroid-seed, with a warning",
    )
    _typed_options(
        sub,
        ("--num-cells", positive_int, 1024, "pyribs files only: CVT cells"),
        ("--centroid-seed", seed, 0, "pyribs files only: the CVT's seed (a sweep's centroid_seed)"),
    )
    sub.set_defaults(func=score.command)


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
