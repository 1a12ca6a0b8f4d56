"""The store's files: atomic writes, and reads that tell a damaged file from a good one.

Every file is written to a temporary name in the same directory and moved into place with
``os.replace`` (:func:`atomic_write`), so a killed process leaves either the old or the new file,
never half of one; :func:`remove_temporaries` clears what a killed write left. Files get the
usual permissions (``0666`` less the umask), not the ``0600`` of a temporary file. Arrays are
stored as ``.npz`` without pickles.

What reading a damaged file raises is :data:`DAMAGE_ERRORS` (:data:`MISREAD_ERRORS` with a file
of the wrong content); :func:`warn_damaged` names such a file in a :class:`DamagedFileWarning`
(see :mod:`uqd_algos.experiments.store`, where each is redone).
"""

from __future__ import annotations

import json
import os
import tempfile
import zipfile
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

__all__ = [
    "DAMAGE_ERRORS",
    "MISREAD_ERRORS",
    "DamagedFileWarning",
    "atomic_write",
    "read_npz",
    "remove_temporaries",
    "warn_damaged",
    "write_csv",
    "write_json",
    "write_npz",
    "write_parquet",
    "write_text",
]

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


class DamagedFileWarning(UserWarning):
    """A store file could not be read (a disk error, a file damaged by hand); it is redone."""


def warn_damaged(path: Path, error: BaseException, action: str) -> None:
    """A :class:`DamagedFileWarning`: ``path`` is unreadable (``error``), and what is done."""
    import warnings

    warnings.warn(
        f"{path} is unreadable ({type(error).__name__}: {error}); {action}",
        DamagedFileWarning,
        stacklevel=3,
    )


def _damage_errors() -> tuple[type[BaseException], ...]:
    """What reading a damaged ``.npz``, ``.json`` or ``.parquet`` file raises.

    ``OSError`` (a missing or unreadable file, a corrupt compressed page), ``ValueError`` (bad
    JSON, text that is not UTF-8, a parquet file without its footer, an array of the wrong
    size), ``KeyError`` (a missing array or field), ``EOFError``, ``zipfile.BadZipFile`` (a
    truncated ``.npz``, or one whose CRC fails) and pyarrow's own errors.
    """
    import pyarrow as pa

    return (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile, pa.ArrowException)


DAMAGE_ERRORS = _damage_errors()
MISREAD_ERRORS = (*DAMAGE_ERRORS, TypeError, AttributeError)
"""What reading a file of the wrong content raises too: JSON that parses but holds no spec or row
(``{}``, ``null``, a list)."""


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


def write_json(path: Path, record: Any) -> Path:
    """Writes ``record`` as indented JSON with sorted keys, atomically."""
    return write_text(path, json.dumps(record, indent=2, sort_keys=True, allow_nan=True) + "\n")


def write_npz(path: Path, arrays: Mapping[str, np.ndarray]) -> Path:
    """Writes ``arrays`` as an ``.npz`` file (no pickles), atomically."""
    return atomic_write(path, lambda stream: np.savez(stream, **arrays))


def read_npz(path: Path, *, skip_prefix: str | None = None) -> dict[str, np.ndarray]:
    """Every array of an ``.npz`` file (each read checks its CRC).

    Args:
        path: The file.
        skip_prefix: Arrays whose names start with it are not read, only checked to be whole:
            their bytes lie inside the file (a truncated file has no directory, and fails to
            open at all).

    Raises:
        OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile: If it is damaged.
    """
    with np.load(path, allow_pickle=False) as data:
        if skip_prefix is not None:
            size = os.path.getsize(path)
            for info in data.zip.infolist():
                if info.header_offset + info.compress_size > size:
                    raise zipfile.BadZipFile(f"{info.filename} runs past the end of the file")
        return {
            name: data[name]
            for name in data.files
            if skip_prefix is None or not name.startswith(skip_prefix)
        }


def write_parquet(path: Path, columns: Mapping[str, Any]) -> Path:
    """Writes ``columns`` (equal-length sequences) as a parquet table, atomically."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    table = pa.table({name: pa.array(np.asarray(values)) for name, values in columns.items()})
    return atomic_write(path, lambda stream: pq.write_table(table, stream))
