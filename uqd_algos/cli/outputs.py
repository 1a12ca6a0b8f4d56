"""The output directories of the commands: checked before any work, never lost after it."""

from __future__ import annotations

import sys
import tempfile
from collections.abc import Callable, Sequence
from pathlib import Path

__all__ = ["refuse_to_replace", "writable_directory", "write_or_fall_back"]


def writable_directory(flag: str, path: Path) -> Path:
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


def refuse_to_replace(
    flag: str, path: Path, files: Sequence[str] | None = None, what: str = "a run"
) -> None:
    """Refuses an output directory that already holds results (by default a run's).

    Args:
        flag: The option that named the directory.
        path: The directory.
        files: The files that the results are (``None``: a run's,
            :data:`~uqd_algos.experiments.store.RUN_FILES`).
        what: What the error calls those results.

    Raises:
        ValueError: Naming the directory and the files found in it.
    """
    if files is None:
        from uqd_algos.experiments.store import RUN_FILES

        files = RUN_FILES
    found = []
    for name in files:
        try:
            if (path / name).exists():
                found.append(name)
        except OSError:  # an unreadable directory: writable_directory says why
            break
    if found:
        raise ValueError(
            f"{flag} {path} already holds {what} ({', '.join(found)}): choose another "
            "directory, or pass --overwrite to replace it"
        )


def write_or_fall_back(
    result, out: Path, write: Callable[[object, Path], list[Path]], prefix: str = "uqd-run-"
) -> tuple[list[Path], int]:
    """``write(result, out)``; if it fails, the results go to a fresh temporary directory.

    A finished run (or study) is never lost to a full disk or a directory removed under it.

    Args:
        result: What is written.
        out: The directory asked for.
        write: ``write(result, directory) -> files``.
        prefix: The temporary directory's name prefix.

    Returns:
        The files and the exit status (1 when the fallback was used).
    """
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
