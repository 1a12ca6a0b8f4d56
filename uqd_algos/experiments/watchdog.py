"""Ends what is left of a local Ray instance when its driver dies.

``uqd sweep --executor ray`` without ``RAY_ADDRESS`` starts a Ray instance of its own. When the
driver is killed (SIGKILL, so that nothing of it runs), Ray's own fate sharing ends the GCS, the
raylet and the workers (the runs stop), but Ray 2.61's dashboard and runtime-env agents outlive
it, orphaned, and rename their processes so that no command line names their instance.

The driver starts this watchdog right after the instance::

    python -m uqd_algos.experiments.watchdog ROOT_PID...

with the instance's processes (the driver's new children) as roots and a pipe on its standard
input. Once a second it notes every process below a root; when its standard input closes (the
driver exited, whichever way) it kills the ones it noted that still run, and exits. It also exits
once no noted process runs any more (after ``ray.shutdown()``). A process id reused by another
process since is recognised by its start time and left alone. It reads ``/proc`` (Linux); where
there is none it watches nothing.
"""

from __future__ import annotations

import os
import select
import signal
import subprocess
import sys
from pathlib import Path

__all__ = ["children", "descendants", "start", "watch"]

PERIOD_S = 1.0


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


def watch(roots: set[int], stdin_fd: int = 0, period_s: float = PERIOD_S) -> list[int]:
    """Watches until ``stdin_fd`` closes or nothing noted runs; returns the pids it killed."""
    noted: dict[int, str] = {}
    while True:
        table = _processes()
        for pid in _below(roots, table):
            noted.setdefault(pid, table[pid][1])
        running = {pid for pid, started in noted.items() if table.get(pid, (0, ""))[1] == started}
        if not running and noted:
            return []  # the instance ended (ray.shutdown): nothing to guard
        ready, _, _ = select.select([stdin_fd], [], [], period_s)
        if ready and not os.read(stdin_fd, 4096):
            break  # the driver is gone
    table = _processes()
    killed = []
    # parents before their children: a parent that saw its child die first could exit on its own
    # (or start another) before its own signal arrived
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


def start(roots: set[int]) -> subprocess.Popen | None:
    """Starts the watchdog over ``roots``; keep the returned process (its pipe) alive."""
    if not roots or not Path("/proc").is_dir():
        return None
    return subprocess.Popen(
        [sys.executable, "-m", "uqd_algos.experiments.watchdog", *map(str, sorted(roots))],
        stdin=subprocess.PIPE,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,  # a signal to the driver's process group does not reach it
    )


if __name__ == "__main__":
    watch({int(pid) for pid in sys.argv[1:]})
