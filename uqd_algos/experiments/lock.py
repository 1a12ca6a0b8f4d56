"""One sweep at a time on a store: :class:`StoreLock`, an advisory ``flock`` naming its holder."""

from __future__ import annotations

import contextlib
import errno
import os
from pathlib import Path

__all__ = ["StoreInUseError", "StoreLock"]


class StoreInUseError(RuntimeError):
    """Another live process holds the store's lock."""


class StoreLock:
    """One sweep at a time on a store: an advisory ``flock`` on a lock file naming its holder.

    Entering opens (or creates) ``path`` and takes an exclusive, non-blocking ``fcntl.flock`` on
    it: the kernel gives it to one process only, however many start at the same instant (a job
    array of sweeps on one store), and releases it when its holder exits, however it exits, so a
    killed sweep's lock is simply taken over. The holder then writes its host and PID into the
    file, which :class:`StoreInUseError` quotes to the others. Leaving removes the file and
    releases the lock; a process that locked the file just as it was removed sees that the path
    now names another file (or none) and tries again, so two processes never hold locks on
    two files of one path. The file gets the store's permissions (``0666`` less the umask), and
    a user who may not write it (another user's sweep on a shared store) locks it read-only.

    Across the nodes of a cluster the lock holds where the shared file system makes ``flock``
    global: Linux's NFS client does (with the server's byte-range locks) unless mounted
    ``nolock`` or ``local_lock=flock``; Lustre only with ``flock`` (``localflock`` keeps it per
    node); BeeGFS only with global locks on. Elsewhere, start the sweeps of one store from one
    node. A file system without ``flock`` at all is refused with a one-line error.
    """

    def __init__(self, path: Path) -> None:
        self.path = Path(path)
        self._handle: int | None = None

    def _holder(self) -> str:
        try:
            host, pid = self.path.read_text().split()
            return f"process {int(pid)} on {host}"
        except (OSError, ValueError):  # it has not written its name yet
            return "another process"

    def __enter__(self) -> StoreLock:
        import fcntl
        import socket

        self.path.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(100):
            try:
                handle = os.open(self.path, os.O_CREAT | os.O_RDWR, 0o666)
            except PermissionError:  # another user's lock file: flock needs no write access
                handle = os.open(self.path, os.O_RDONLY)
            try:
                fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(handle)
                raise StoreInUseError(
                    f"{self.path.parent} is in use by {self._holder()} (its lock {self.path}); "
                    "wait for that sweep to end"
                ) from None
            except OSError as error:
                os.close(handle)
                if error.errno in (errno.ENOLCK, errno.ENOSYS, errno.EOPNOTSUPP, errno.EINVAL):
                    raise StoreInUseError(
                        f"cannot lock {self.path}: its file system does not support flock "
                        f"({error.strerror}); put the store on a file system that does (see "
                        "StoreLock), so that two sweeps never write it at once"
                    ) from None
                raise
            except BaseException:
                os.close(handle)
                raise
            try:
                same = os.stat(self.path).st_ino == os.fstat(handle).st_ino
            except FileNotFoundError:  # its holder removed it as we locked it
                same = False
            if not same:
                os.close(handle)
                continue
            with contextlib.suppress(OSError):  # read-only: the name stays the last holder's
                os.ftruncate(handle, 0)
                os.write(handle, f"{socket.gethostname()} {os.getpid()}\n".encode())
            self._handle = handle
            return self
        raise StoreInUseError(f"could not take the lock {self.path}: other processes race for it")

    def __exit__(self, *exc) -> None:
        if self._handle is None:
            return
        try:  # still locked: no one else holds this file
            with contextlib.suppress(PermissionError):  # another user's, in a sticky directory
                self.path.unlink(missing_ok=True)
        finally:
            os.close(self._handle)  # releases the lock
            self._handle = None
