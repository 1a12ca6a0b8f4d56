"""Fused generations: the generations between two log points as one compiled loop.

The default for tasks without a simulated episode (the Arm): a generation then costs no host
round trip. :func:`compiled_segment` is the program; :class:`FusedGenerations` runs it.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from uqd_algos import executables
from uqd_algos.core import Algorithm
from uqd_algos.runner.clock import Stopwatch
from uqd_algos.runner.driver import Played
from uqd_algos.runner.rounds import ask_stage, play_round, tell_stage
from uqd_envs.evaluation import traced_evaluation
from uqd_envs.task import Task

__all__ = ["FusedGenerations", "compiled_segment"]


@functools.lru_cache(maxsize=128)
def compiled_segment(algorithm: Algorithm, task: Task, most: int):
    """The jitted ``(state, segment_key, length) -> (state, used (most,))`` of the fused loop.

    One program runs any segment of up to ``most`` generations (the log interval): the length
    is an argument, not a constant, so the shorter last segment of a run and a segment resumed
    between two log points reuse it instead of compiling one program per length. Generation
    ``g`` plays with ``split(segment_key, most)[g]``, which is ``split(segment_key, length)[g]``
    for every ``length > g`` (JAX's partitionable Threefry split draws each key from its own
    index). ``used[g]`` is the evaluations of generation ``g``, 0 past ``length``.
    """
    rounds = algorithm.budget.requests_per_generation
    ask = functools.partial(ask_stage, algorithm)
    evaluate = functools.partial(traced_evaluation, task)
    tell = functools.partial(tell_stage, algorithm)

    def generation(state, key):
        state, used = jax.lax.scan(
            lambda s, k: play_round(ask, evaluate, tell, s, k), state, jax.random.split(key, rounds)
        )
        return state, jnp.sum(used)

    def skip(state, key):
        return state, jnp.int32(0)

    @jax.jit
    def segment(state, key, length):
        def step(state, indexed_key):
            index, key = indexed_key
            return jax.lax.cond(index < length, generation, skip, state, key)

        keys = jax.random.split(key, most)
        return jax.lax.scan(step, state, (jnp.arange(most), keys))

    return segment


class FusedGenerations:
    """Segments of up to ``most`` generations, each one run of :func:`compiled_segment`.

    The program is compiled (once per algorithm, task and ``most``) ahead of the clock.
    """

    def __init__(self, algorithm: Algorithm, task: Task, most: int) -> None:
        self._program = compiled_segment(algorithm, task, most)

    def __call__(self, state, segment_key, length: int) -> tuple[Any, Played]:
        """Plays ``length`` generations from ``segment_key``: the state and what it took."""
        segment, compile_s = executables.compiled(
            self._program, state, segment_key, np.int32(length)
        )
        with Stopwatch() as watch:
            state, used = segment(state, segment_key, np.int32(length))
            jax.block_until_ready(state)
            used = np.asarray(used)[:length]
        return state, Played(used, watch.seconds, compile_s)
