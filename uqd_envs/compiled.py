"""Keeping a long-lived process's compiled programs within the kernel's memory-mapping limit.

XLA's CPU backend maps the machine code of every compiled program into memory regions of its
own, and JAX keeps every program it compiled (per jitted function and input shape) for the life
of the process. Linux caps the regions of one process at ``vm.max_map_count`` (65530 by
default); past it the next compilation cannot map its code and XLA crashes the process (a
segmentation fault or an abort inside ``backend_compile_and_load``). A process that compiles
many different programs, such as a sweep worker going through tasks, algorithms and sampling
sizes, or a test session, gets there: the physics tasks take hundreds of regions per program.

:func:`release_if_crowded` is the guard: when the process holds more than a fraction of the
limit (:data:`DEFAULT_FRACTION`), it drops every compiled program (JAX's caches and those
registered with :func:`register_cache`, such as the runner's ahead-of-time executables), so that
the next compilations start afresh instead of crashing. Programs are then compiled again on
their next use; results never change. :func:`compiled` calls it before each compilation of its
own, and :func:`uqd_envs.metrics.reevaluate` before it re-evaluates.

:func:`compiled` is the ahead-of-time compile cache with the compile seconds: the task's compiled
evaluation (:mod:`uqd_envs.evaluation`) and the runner (``uqd_algos.executables.compiled``, the
same function) compile every program ahead of their clocks through it (docs/methodology.md: Run
loop and log points), so a process compiles a program once, whichever run, algorithm, sweep or
re-evaluation asks for it again.
"""

from __future__ import annotations

import collections
import gc
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

__all__ = [
    "CAPACITY",
    "DEFAULT_FRACTION",
    "clear",
    "compiled",
    "mapping_count",
    "mapping_limit",
    "register_cache",
    "release_if_crowded",
]

DEFAULT_FRACTION = 0.75
"""The share of ``vm.max_map_count`` above which :func:`release_if_crowded` clears.

A quarter of the default limit (16,000 mappings) is left for what runs between two checks: a
Brax episode program maps a few thousand regions, and the checks come before every compilation
of the runner and every re-evaluation. Clearing costs the recompilation of what is used again.
"""

_CACHES: list[Callable[[], None]] = []


def register_cache(clear_fn: Callable[[], None]) -> None:
    """Registers ``clear_fn``, which drops a cache of compiled programs, for :func:`clear`."""
    if not callable(clear_fn):
        raise TypeError(f"clear_fn must be callable, got {type(clear_fn).__name__}")
    if clear_fn not in _CACHES:
        _CACHES.append(clear_fn)


def mapping_limit() -> int | None:
    """The kernel's cap on a process's memory mappings, or ``None`` where it cannot be read."""
    try:
        return int(Path("/proc/sys/vm/max_map_count").read_text())
    except (OSError, ValueError):
        return None


def mapping_count() -> int | None:
    """The memory mappings this process holds, or ``None`` where it cannot be read."""
    try:
        return Path("/proc/self/maps").read_bytes().count(b"\n")
    except OSError:
        return None


def clear() -> None:
    """Drops every compiled program this process keeps: JAX's and the registered caches'."""
    import jax

    for clear_fn in _CACHES:
        clear_fn()
    jax.clear_caches()
    gc.collect()  # the executables are freed, and their mappings unmapped, with their owners


def release_if_crowded(fraction: float = DEFAULT_FRACTION) -> bool:
    """Clears the compiled programs (see :func:`clear`) if the process holds many mappings.

    Args:
        fraction: Clear above this share of ``vm.max_map_count``, in ``(0, 1]``.

    Returns:
        Whether it cleared. Where the counts cannot be read (not Linux), it never clears.

    Raises:
        ValueError: If ``fraction`` is not in ``(0, 1]``.
    """
    if isinstance(fraction, bool) or not isinstance(fraction, int | float):
        raise TypeError(f"fraction must be a number, got {type(fraction).__name__}")
    if not 0 < fraction <= 1:
        raise ValueError(f"fraction must be in (0, 1], got {fraction!r}")
    limit, count = mapping_limit(), mapping_count()
    if limit is None or count is None or count <= fraction * limit:
        return False
    clear()
    return True


CAPACITY = 256
"""Ahead-of-time executables :func:`compiled` keeps (the most recently used)."""

_EXECUTABLES: collections.OrderedDict = collections.OrderedDict()
register_cache(_EXECUTABLES.clear)


def compiled(function: Any, *args: Any) -> tuple[Callable, float]:
    """``function`` (jitted) compiled ahead of time for the shapes of ``args``, and the seconds.

    The executables are kept per function and input signature (at most :data:`CAPACITY`).

    Args:
        function: A jitted function.
        *args: Arrays or ``jax.ShapeDtypeStruct``s (any pytree) of its inputs.

    Returns:
        The executable, and the seconds its compilation took (0 when it was cached).
    """
    import jax

    leaves, tree = jax.tree_util.tree_flatten(args)
    signature = (function, tree, tuple((leaf.shape, str(leaf.dtype)) for leaf in leaves))
    if signature in _EXECUTABLES:
        _EXECUTABLES.move_to_end(signature)
        return _EXECUTABLES[signature], 0.0
    release_if_crowded()  # (a process near its memory-mapping limit)
    start = time.perf_counter()
    executable = function.lower(*args).compile()
    seconds = time.perf_counter() - start
    _EXECUTABLES[signature] = executable
    if len(_EXECUTABLES) > CAPACITY:
        _EXECUTABLES.popitem(last=False)
    return executable, seconds
