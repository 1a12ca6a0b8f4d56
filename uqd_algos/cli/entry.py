"""The entry points: :func:`main` runs one command, :func:`console` is the ``uqd`` executable."""

from __future__ import annotations

import os
import signal
import sys
import warnings
from collections.abc import Sequence

from uqd_algos.cli.devices import use_cpu_devices
from uqd_algos.cli.interrupts import INTERRUPTED, INTERRUPTS, KEPT
from uqd_algos.cli.parser import build_parser

__all__ = ["console", "main"]


def _kept(args) -> str | None:
    """What the stopped command keeps: ``uqd run``'s function in ``args.interrupted``, or KEPT."""
    return args.interrupted[0]() if args.interrupted else KEPT.get(args.command)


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

    args = build_parser().parse_args(argv)
    args.interrupted = []  # what an interrupted command keeps: uqd run puts a function here
    try:
        with INTERRUPTS.installed(args.command == "run"):
            use_cpu_devices(args, default_devices)
            return args.func(args)
    except KeyboardInterrupt as interrupt:  # Ctrl-C, or SIGTERM for uqd run: one line
        kept = _kept(args)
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
        kept = _kept(args)  # uqd run: what its last log point left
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
