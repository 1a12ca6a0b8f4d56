"""The driver of our algorithms (:class:`~uqd_algos.core.Algorithm`): fused or staged loops.

Each generation's evaluations are counted from the request masks (the log loop checks them
against the sampling size). The fused loop (:mod:`~uqd_algos.runner.fused`) and the staged one
(:mod:`~uqd_algos.runner.staged`) draw the same keys: segment ``s`` of generations after
generation ``done`` plays from ``fold_in(loop key, done)``.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from uqd_algos import executables
from uqd_algos.core import Algorithm
from uqd_algos.records import BudgetExceededError, Checkpoint
from uqd_algos.runner import setup
from uqd_algos.runner.clock import Stopwatch
from uqd_algos.runner.driver import Played
from uqd_algos.runner.fused import FusedGenerations
from uqd_algos.runner.scoring import Scores, score_store
from uqd_algos.runner.staged import StagedGenerations
from uqd_envs import archive

__all__ = ["BuiltinDriver", "builtin_driver", "builtin_state_template", "initial_state"]


def initial_state(algorithm: Algorithm, plan: setup.RunPlan, lookup) -> tuple[Any, Played]:
    """Evaluates and inserts the initial population, compiled ahead of the clock.

    Raises:
        BudgetExceededError: If the initial population used more than ``S`` evaluations.
    """
    task, keys = plan.task, plan.keys
    population = task.init_params(keys.population, algorithm.budget.init_batch_size)
    request = algorithm.init_request(population)
    eval_key, insert_key = jax.random.split(keys.init)
    evaluate, evaluate_s = task.compiled_evaluation(request.mask.shape[0], eval_key)
    with Stopwatch() as evaluation:
        fitness, descriptors = evaluate(request.genotypes, request.mask, eval_key)
        jax.block_until_ready(fitness)
    init, init_s = executables.compiled(
        executables.jitted(algorithm.init), insert_key, lookup, request, fitness, descriptors
    )
    with Stopwatch() as insertion:
        state = init(insert_key, lookup, request, fitness, descriptors)
        jax.block_until_ready(state)
    used = int(jnp.sum(request.mask))
    if used > algorithm.budget.sampling_size:
        raise BudgetExceededError(
            f"the initial population used {used} evaluations > sampling_size "
            f"{algorithm.budget.sampling_size}"
        )
    seconds = evaluation.seconds + insertion.seconds
    return state, Played(np.asarray([used]), seconds, evaluate_s + init_s)


class BuiltinDriver:
    """One of our algorithms over one run (see :class:`~uqd_algos.runner.driver.Driver`).

    The generations' programs are compiled at the first :meth:`advance`, for the state's shapes:
    one fused loop of a segment (:class:`~uqd_algos.runner.fused.FusedGenerations`) or compiled
    round stages (:class:`~uqd_algos.runner.staged.StagedGenerations`).
    """

    longest_advance = None

    def __init__(self, built: setup.Setup, plan: setup.RunPlan, *, fused: bool) -> None:
        self.name, self.config, self.plan = built.algorithm.name, built.config, plan
        self._algorithm, self._fused = built.algorithm, fused
        self._lookup = archive.cell_lookup(plan.centroids)
        self._state = None
        self._generations = None

    def start(self) -> Played:
        """Evaluates and inserts the initial population (see :func:`initial_state`)."""
        self._state, played = initial_state(self._algorithm, self.plan, self._lookup)
        return played

    def resume(self, checkpoint: Checkpoint) -> None:
        """Takes the checkpoint's state."""
        self._state = checkpoint.state

    def advance(self, done: int, length: int) -> Played:
        """Plays a segment from ``fold_in(loop key, done)``, compiling the loop at the first."""
        compile_s = 0.0
        if self._generations is None:
            most, task = self.plan.longest_segment, self.plan.task
            if self._fused:
                self._generations = FusedGenerations(self._algorithm, task, most)
            else:
                loop_key = self.plan.keys.loop
                self._generations = StagedGenerations(
                    self._algorithm, task, self._state, loop_key, most
                )
                compile_s = self._generations.compile_s
        segment_key = jax.random.fold_in(self.plan.keys.loop, done)
        self._state, played = self._generations(self._state, segment_key, length)
        return played._replace(compile_s=compile_s + played.compile_s)

    def evaluations(self) -> int:
        """The state's evaluation counter."""
        return int(self._state.evaluations)

    def state(self) -> Any:
        """The algorithm's state pytree."""
        return self._state

    def scores(self, key) -> Scores:
        """The cell store's scores (see :func:`~uqd_algos.runner.scoring.score_store`)."""
        plan = self.plan
        return score_store(
            self._algorithm, plan.task, self._state.store, plan.centroids, key, plan.num_reevals
        )


def builtin_driver(
    config, task, sampling_size, counts: setup.Counts, *, centroid_seed, fused
) -> BuiltinDriver:
    """The driver of a run of one of our algorithms, its arguments checked.

    Raises:
        TypeError, ValueError: As :func:`uqd_algos.run` says.
    """
    built = setup.build(config, task, sampling_size, counts.num_cells)
    setup.check_evaluation_count(built.algorithm, counts.generations, built.sampling_size)
    fused = setup.fuses(fused, built.task.spec)
    run_plan = setup.plan(built.task, built.sampling_size, counts, centroid_seed)
    return BuiltinDriver(built, run_plan, fused=fused)


def builtin_state_template(config, task, sampling_size, key, num_cells: int, centroid_seed):
    """:func:`uqd_algos.runner.state_template` of one of our algorithms."""
    built = setup.build(config, task, sampling_size, num_cells)
    algorithm, spec = built.algorithm, built.task.spec
    centroids = setup.draw_centroids(setup.run_keys(key).centroids, centroid_seed, num_cells, spec)
    lookup = archive.cell_lookup(centroids)

    def initial(key, population):
        request = algorithm.init_request(population)
        rows = request.genotypes.shape[0]
        fitness = jnp.zeros((rows,), jnp.float32)
        descriptors = jnp.zeros((rows, spec.descriptor_size), jnp.float32)
        return algorithm.init(key, lookup, request, fitness, descriptors)

    population = (algorithm.budget.init_batch_size, spec.genotype_size)
    return jax.eval_shape(initial, jax.random.key(0), jax.ShapeDtypeStruct(population, jnp.float32))
