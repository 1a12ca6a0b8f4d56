"""Ends what is left of a local Ray instance when its driver dies.

``uqd sweep --executor ray`` without ``RAY_ADDRESS`` starts a Ray instance of its own. When the
driver is killed (SIGKILL, so that nothing of it runs), Ray's own fate sharing ends the GCS, the
raylet and the workers (the runs stop), but Ray 2.61's dashboard and runtime-env agents outlive
it, orphaned, and rename their processes so that no command line names their instance.

The driver starts this watchdog *before* the instance (:func:`start`), as a script of its own
(no package import, so it is watching within a few tens of milliseconds)::

    python -I .../watchdog.py --parent DRIVER_PID [EXCLUDED_PID...]

with a pipe on its standard input, and waits until it says it is watching. Until told otherwise
it notes, every :data:`STARTING_PERIOD_S`, each process below a new child of the driver (one not
excluded: the children the driver had before); once the instance has started, the driver names
its processes (:func:`tell_roots`) and the watchdog keeps to the trees below them, once a
second. When its standard input closes (the driver exited, whichever way, even in the middle of
``ray.init``) it kills the processes it noted that still run, and exits. It also exits once no
noted process runs any more (after ``ray.shutdown()``). A process id reused by another process
since is recognised by its start time and left alone. It reads ``/proc`` (Linux); where there is
none it watches nothing. What a killed driver can still leave: a process started in its last
:data:`STARTING_PERIOD_S` before the kill, which the watchdog had not seen yet.
"""

from __future__ import annotations

import contextlib
import os
import select
import signal
import subprocess
import sys
from pathlib import Path

__all__ = ["children", "descendants", "start", "stop", "tell_roots", "watch"]

PERIOD_S = 1.0
STARTING_PERIOD_S = 0.05
"""How often the watchdog looks for the driver's new children while the instance starts."""


def _processes() -> dict[int, tuple[int, str]]:
    """``pid -> (parent pid, start time)`` of every running process (zombies left out)."""
    table = {}
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except (OSError, IndexError):  # it exited meanwhile
            continue
        if fields[0] != "Z":  # a zombie has exited: only its parent's wait is missing
            table[int(stat.parent.name)] = (int(fields[1]), fields[19])  # ppid, starttime
    return table


def _below(roots: set[int], table: dict[int, tuple[int, str]]) -> set[int]:
    found, queue = set(roots & table.keys()), list(roots & table.keys())
    while queue:
        parent = queue.pop()
        children = [pid for pid, (ppid, _) in table.items() if ppid == parent]
        found.update(children)
        queue += children
    return found


def watch(
    roots: set[int] | None,
    stdin_fd: int = 0,
    period_s: float = PERIOD_S,
    *,
    parent: int | None = None,
    excluded: frozenset[int] = frozenset(),
    ready_fd: int | None = None,
) -> list[int]:
    """Watches until ``stdin_fd`` closes or nothing noted runs; returns the pids it killed.

    Args:
        roots: The trees to watch; ``None``: the trees below each child of ``parent`` not in
            ``excluded`` (nor this process), until a line ``roots PID...`` on ``stdin_fd``
            names the roots.
        stdin_fd: The driver's pipe: a line names the roots, its end means the driver is gone.
        period_s: How often to look, once the roots are known (:data:`STARTING_PERIOD_S`
            before).
        parent: The driver's pid, with ``roots=None``.
        excluded: ``parent``'s children that are not the instance's.
        ready_fd: Where to write ``ready`` once the first look is done (then it is closed).
    """
    noted: dict[int, str] = {}
    pending = b""
    excluded = excluded | {os.getpid()}
    while True:
        table = _processes()
        watched = _children_of(parent, table, excluded) if roots is None else roots
        for pid in _below(watched, table):
            noted.setdefault(pid, table[pid][1])
        if ready_fd is not None:
            os.write(ready_fd, b"ready\n")
            os.close(ready_fd)
            ready_fd = None
        running = {pid for pid, started in noted.items() if table.get(pid, (0, ""))[1] == started}
        if not running and noted and roots is not None:
            return []  # the instance ended (ray.shutdown): nothing to guard
        wait_s = STARTING_PERIOD_S if roots is None else period_s
        ready, _, _ = select.select([stdin_fd], [], [], wait_s)
        if not ready:
            continue
        data = os.read(stdin_fd, 4096)
        if not data:
            break  # the driver is gone
        pending += data
        *lines, pending = pending.split(b"\n")
        roots, noted = _told_roots(lines, roots, noted)
    return _kill_noted(noted)


def _children_of(
    parent: int | None, table: dict[int, tuple[int, str]], excluded: frozenset[int]
) -> set[int]:
    """The children of ``parent`` in ``table``, less those in ``excluded``."""
    return {pid for pid, (ppid, _) in table.items() if ppid == parent and pid not in excluded}


def _told_roots(
    lines: list[bytes], roots: set[int] | None, noted: dict[int, str]
) -> tuple[set[int] | None, dict[int, str]]:
    """The roots (and the processes noted below them) after the driver's ``lines``.

    A line ``roots PID...`` names the roots; the processes noted so far that are not below them
    are forgotten (the driver's other new children are not Ray's).
    """
    for line in lines:
        words = line.split()
        if words[:1] == [b"roots"]:
            roots = {int(pid) for pid in words[1:]}
            keep = _below(roots, _processes())
            noted = {pid: started for pid, started in noted.items() if pid in keep}
    return roots, noted


def _kill_noted(noted: dict[int, str]) -> list[int]:
    """Kills each noted process that still runs (``pid -> start time``); returns their pids.

    Parents before their children: a parent that saw its child die first could exit on its own
    (or start another) before its own signal arrived.
    """
    table = _processes()
    killed = []
    for pid in sorted(noted, key=lambda pid: _depth(pid, table)):
        if table.get(pid, (0, ""))[1] == noted[pid]:
            try:
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
            except ProcessLookupError:
                pass
    return killed


def _depth(pid: int, table: dict[int, tuple[int, str]]) -> int:
    """How many of ``pid``'s ancestors ``table`` lists (a root of the watched tree has fewest)."""
    depth = 0
    while pid in table and depth < len(table):
        pid, depth = table[pid][0], depth + 1
    return depth


def descendants(pid: int) -> set[int]:
    """Every running process below ``pid`` (all threads' children); empty without ``/proc``."""
    return _below({pid}, _processes()) - {pid}


def children(pid: int | None = None) -> set[int]:
    """The direct children of ``pid`` (this process by default); empty without ``/proc``."""
    pid = os.getpid() if pid is None else pid
    return {child for child, (ppid, _) in _processes().items() if ppid == pid}


def start(excluded: set[int] | None = None) -> subprocess.Popen | None:
    """Starts the watchdog over this process's children to come, and waits until it watches.

    Call it before starting the instance, then :func:`tell_roots` once it has started; keep the
    returned process (its pipe) alive as long as the instance.

    Args:
        excluded: This process's children that are not the instance's; by default those it
            has now.
    """
    if not Path("/proc").is_dir():
        return None
    excluded = children() if excluded is None else excluded
    watchdog = subprocess.Popen(
        # the file itself, not ``-m``: importing the package would take seconds, during which a
        # killed driver would leave the instance's first processes unwatched
        [sys.executable, "-I", __file__, "--parent", str(os.getpid()), *map(str, sorted(excluded))],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # a signal to the driver's process group does not reach it
    )
    watchdog.stdout.readline()  # "ready" (or nothing, if it failed: it then watches nothing)
    watchdog.stdout.close()
    return watchdog


def tell_roots(watchdog: subprocess.Popen | None, roots: set[int]) -> None:
    """Tells a started watchdog which processes are the instance's (their trees are watched)."""
    if watchdog is None:
        return
    try:
        watchdog.stdin.write(("roots " + " ".join(map(str, sorted(roots))) + "\n").encode())
        watchdog.stdin.flush()
    except OSError:  # it failed to start, or died: it watches nothing, and says nothing
        pass


def stop(watchdog: subprocess.Popen | None) -> None:
    """Closes a started watchdog's pipe: it kills what it noted that still runs, and exits.

    For an instance that failed to start (its half-started processes go with it).
    """
    if watchdog is None:
        return
    with contextlib.suppress(OSError):
        watchdog.stdin.close()
    with contextlib.suppress(subprocess.TimeoutExpired):
        watchdog.wait(timeout=10)


def _main(arguments: list[str]) -> None:
    if arguments[:1] == ["--parent"]:
        parent, *excluded = (int(pid) for pid in arguments[1:])
        watch(None, parent=parent, excluded=frozenset(excluded), ready_fd=1)
    else:  # ROOT_PID...: the trees below them
        watch({int(pid) for pid in arguments}, ready_fd=1)


if __name__ == "__main__":
    _main(sys.argv[1:])
