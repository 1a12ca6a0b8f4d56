"""The runner's compile cache: built algorithms, jitted functions, ahead-of-time executables.

A run compiles every stage before its clock starts (docs/methodology.md: Run loop and log
points); the executables are kept per function and input signature, so a process compiles a
program once, whichever run, algorithm or sweep asks for it again. :mod:`uqd_envs.compiled`
can empty the cache (a process near its memory-mapping limit).
"""

from __future__ import annotations

import collections
import functools
import time
from collections.abc import Callable
from typing import Any

import jax

from uqd_algos.core import Algorithm, AlgorithmConfig, Problem
from uqd_envs import compiled as uqd_compiled

__all__ = ["built", "compiled", "jitted"]

CAPACITY = 256
"""Executables kept (the most recently used)."""

_EXECUTABLES: collections.OrderedDict = collections.OrderedDict()
uqd_compiled.register_cache(_EXECUTABLES.clear)


@functools.lru_cache(maxsize=64)
def built(config: AlgorithmConfig, problem: Problem) -> Algorithm:
    """``config.build(problem)``, once per config and problem (both frozen)."""
    return config.build(problem)


@functools.lru_cache(maxsize=256)
def jitted(fn: Callable) -> Callable:
    """``jax.jit(fn)``, one jitted function per ``fn``."""
    return jax.jit(fn)


def compiled(function: Any, *args: Any) -> tuple[Callable, float]:
    """``function`` (jitted) compiled ahead of time for the shapes of ``args``, and the seconds.

    Args:
        function: A jitted function.
        *args: Arrays or ``jax.ShapeDtypeStruct``s (any pytree) of its inputs.

    Returns:
        The executable, and the seconds its compilation took (0 when it was cached).
    """
    leaves, tree = jax.tree_util.tree_flatten(args)
    signature = (function, tree, tuple((leaf.shape, str(leaf.dtype)) for leaf in leaves))
    if signature in _EXECUTABLES:
        _EXECUTABLES.move_to_end(signature)
        return _EXECUTABLES[signature], 0.0
    uqd_compiled.release_if_crowded()  # (a process near its memory-mapping limit)
    start = time.perf_counter()
    executable = function.lower(*args).compile()
    seconds = time.perf_counter() - start
    _EXECUTABLES[signature] = executable
    if len(_EXECUTABLES) > CAPACITY:
        _EXECUTABLES.popitem(last=False)
    return executable, seconds
