"""Staged generations: a host loop over compiled ``ask``, ``evaluate`` and ``tell``.

The default for the physics tasks, and the only way for host-simulated ones. The simulation,
which dominates compile time (about 10 s for a Brax episode on a CPU), is then the task's own
program (see :attr:`uqd_envs.Task.stages_evaluation`), compiled once per task and request size
and shared by every algorithm and run of the process and by the re-evaluations of the same
size, instead of once per algorithm, sampling size and log interval; a host round trip per
generation is negligible next to an episode. The keys are those of the fused loop
(:func:`uqd_algos.runner.fused.compiled_segment`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import numpy as np

from uqd_algos import executables
from uqd_algos.core import Algorithm
from uqd_algos.runner.clock import Stopwatch
from uqd_algos.runner.driver import Played
from uqd_algos.runner.rounds import ask_stage, play_round, tell_stage
from uqd_envs.evaluation import outcome_shapes
from uqd_envs.task import Task

__all__ = ["StagedGenerations", "round_keys", "round_stages"]


@functools.lru_cache(maxsize=256)
def round_keys(length: int, rounds: int) -> Callable:
    """The jitted ``segment key -> (length * rounds, ...) round key data``, the fused keys.

    ``split(key, length)``, then ``split(generation_key, rounds)``: the keys the scans of
    :func:`~uqd_algos.runner.fused.compiled_segment` draw, in generation order, as one array of
    their raw key data (``jax.random.key_data``), which the host loop hands row by row to the
    ask stage of :func:`round_stages`. One output whatever the count: a program with one output
    per round (a tuple of keys) takes superlinear time and memory to compile (2 s for 1024
    rounds, 15 s for 4096 on one core), and Adaptive-sampling's segments have
    ``log_every * sampling_size`` rounds.
    """

    def keys(key):
        generation_keys = jax.random.split(key, length)
        round_keys = jax.vmap(lambda k: jax.random.split(k, rounds))(generation_keys)
        return jax.random.key_data(round_keys.reshape(-1))

    return jax.jit(keys)


def _ask_stage_of_key_data(algorithm: Algorithm, impl, round_key_data, state):
    """:func:`ask_stage` of a round key given as its raw data (a row of :func:`round_keys`)."""
    return ask_stage(algorithm, jax.random.wrap_key_data(round_key_data, impl=impl), state)


@functools.lru_cache(maxsize=64)
def round_stages(algorithm: Algorithm, impl) -> tuple[Callable, Callable]:
    """The jitted halves of a staged round around the evaluation (see ``play_round``).

    The ask stage takes its round key as raw key data of the PRNG implementation ``impl``
    (``jax.random.key_impl``), so that the host loop passes rows of one host array: no program
    runs (or compiles) on the clock to pick a round's key.
    """
    return (
        jax.jit(functools.partial(_ask_stage_of_key_data, algorithm, impl)),
        jax.jit(functools.partial(tell_stage, algorithm)),
    )


class StagedGenerations:
    """Segments of up to ``most`` generations as a host loop over compiled round stages.

    Every stage is compiled ahead of the clock: the round stages and the simulation when the
    object is made (for the shapes of ``state``), the key derivation of the longest segment at
    the first segment. The simulation is compiled per task and request size (see
    :meth:`uqd_envs.Task.compiled_evaluation`), not per algorithm and log
    interval as in the fused loop.

    Attributes:
        compile_s: Seconds spent compiling when the object was made.
        rounds: Requests per generation.
    """

    def __init__(self, algorithm: Algorithm, task: Task, state, key, most: int) -> None:
        # the ask stage's round key arrives as raw key data, one row of round_keys' array
        round_key = jax.ShapeDtypeStruct(jax.random.key_data(key).shape, np.uint32)
        ask, tell = round_stages(algorithm, jax.random.key_impl(key))
        self._ask, ask_s = executables.compiled(ask, round_key, state)
        request, eval_key, tell_key = jax.eval_shape(ask, round_key, state)
        self._evaluate, evaluate_s = task.compiled_evaluation(request.mask.shape[0], eval_key)
        outcome = outcome_shapes(task, request.mask.shape[0])
        self._tell, tell_s = executables.compiled(tell, tell_key, state, request, *outcome)
        self.rounds = algorithm.budget.requests_per_generation
        self._keys = round_keys(most, self.rounds)
        self._key = key
        self.compile_s = ask_s + evaluate_s + tell_s

    def __call__(self, state, segment_key, length: int) -> tuple[Any, Played]:
        """Plays ``length`` generations from ``segment_key``: the state and what it took.

        The key derivation's output is copied to the host, whose rows (a prefix of them, for a
        segment shorter than ``most``: see ``compiled_segment``) are taken without running a
        program.
        """
        keys, compile_s = executables.compiled(self._keys, self._key)
        with Stopwatch() as watch:
            rows = np.asarray(keys(segment_key))[: length * self.rounds]
            state, used = self._play(state, rows)
            jax.block_until_ready(state)
        return state, Played(used, watch.seconds, compile_s)

    def _play(self, state, round_keys) -> tuple[Any, np.ndarray]:
        """Runs the rounds of ``round_keys``: the state and the evaluations per generation."""
        counts = []
        for round_key in round_keys:
            state, used = play_round(self._ask, self._evaluate, self._tell, state, round_key)
            counts.append(used)
        used = np.asarray([np.asarray(count) for count in counts], np.int64)
        return state, used.reshape(-1, self.rounds).sum(axis=1)
