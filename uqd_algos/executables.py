"""The runner's compile cache: built algorithms, jitted functions, ahead-of-time executables.

A run compiles every stage before its clock starts (docs/methodology.md: Run loop and log
points). The ahead-of-time cache, :func:`compiled`, is :func:`uqd_envs.compiled.compiled`: one
cache serves the runner and the task's compiled evaluation (:mod:`uqd_envs.evaluation`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable

import jax

from uqd_algos.core import Algorithm, AlgorithmConfig, Problem
from uqd_envs.compiled import CAPACITY, compiled

__all__ = ["CAPACITY", "built", "compiled", "jitted"]


@functools.lru_cache(maxsize=64)
def built(config: AlgorithmConfig, problem: Problem) -> Algorithm:
    """``config.build(problem)``, once per config and problem (both frozen)."""
    return config.build(problem)


@functools.lru_cache(maxsize=256)
def jitted(fn: Callable) -> Callable:
    """``jax.jit(fn)``, one jitted function per ``fn``."""
    return jax.jit(fn)
