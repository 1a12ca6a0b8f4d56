"""The driver of another library's algorithm (:mod:`uqd_algos.external`): a host loop.

The same keys as our algorithms' runs where they mean the same: the centroids, the initial
population and the metrics; generation ``g``'s evaluations take one key each from
``fold_in(loop key, g)`` (the initial population's from ``fold_in(loop key, 0)``). The
optimizer's seed is drawn from the run's init key. Each evaluation is compiled ahead of the
clock, once per row count.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from uqd_algos.containers import CellStore
from uqd_algos.core import check_sampling_size_int
from uqd_algos.external import ExternalConfig, HostOptimizer, HostProblem
from uqd_algos.records import BudgetExceededError, Checkpoint
from uqd_algos.runner import setup
from uqd_algos.runner.clock import Stopwatch
from uqd_algos.runner.driver import Played
from uqd_algos.runner.scoring import Scores, score_elites
from uqd_envs import archive
from uqd_envs.spec import TaskSpec
from uqd_envs.task import Task

__all__ = ["ExternalDriver", "external_driver", "external_state_template"]


def external_start(config: ExternalConfig, task: Task, sampling_size: int, keys, centroids):
    """The external algorithm's optimizer for this run, and its problem."""
    budget = config.budget(sampling_size)  # raises for an undefined size
    seed = int(jax.random.bits(keys.init, dtype=jnp.uint32))
    problem = HostProblem(
        spec=task.spec,
        centroids=np.asarray(centroids, np.float32),
        seed=seed,
        batch_size=budget.batch_size,
        sampling_size=sampling_size,
    )
    optimizer = config.make_optimizer(problem)
    if not isinstance(optimizer, HostOptimizer):
        raise TypeError(
            f"{config.name}: make_optimizer must return an optimizer with initialise, ask, tell "
            f"and archive (uqd_algos.external.HostOptimizer), got {type(optimizer).__name__}"
        )
    return optimizer, problem


def external_state_template(config, task, sampling_size, key, num_cells, centroid_seed):
    """An external optimizer's state after an initial population of zeros (shapes only)."""
    if not config.resumable:
        return None
    keys = setup.run_keys(key)
    centroids = setup.draw_centroids(keys.centroids, centroid_seed, num_cells, task.spec)
    optimizer, problem = external_start(config, task, sampling_size, keys, centroids)
    rows, spec = problem.batch_size, task.spec
    optimizer.initialise(
        np.zeros((rows, spec.genotype_size), np.float32),
        np.full(rows, -np.inf, np.float32),
        np.zeros((rows, spec.descriptor_size), np.float32),
    )
    return jax.tree_util.tree_map(
        lambda leaf: jax.ShapeDtypeStruct(np.shape(leaf), leaf.dtype), optimizer.state()
    )


def external_archive(optimizer, num_cells: int, name: str) -> tuple[archive.Archive, CellStore]:
    """The optimizer's archive as our single-depth archive and one-slot store."""
    arrays = optimizer.archive()
    if arrays.fitness.shape != (num_cells,):
        raise ValueError(
            f"{name}: its archive has {arrays.fitness.shape[0]} cells, the run {num_cells}"
        )
    filled = arrays.occupancy
    genotypes = np.where(filled[:, None], arrays.genotypes, 0.0).astype(np.float32)
    fitness = np.where(filled, arrays.fitness, -np.inf).astype(np.float32)
    descriptors = np.where(filled[:, None], arrays.descriptors, 0.0).astype(np.float32)
    elites = archive.Archive(jnp.asarray(genotypes), jnp.asarray(fitness), jnp.asarray(descriptors))
    store = CellStore(
        genotypes=elites.genotypes[:, None],
        fitness=elites.fitness[:, None],
        descriptors=elites.descriptors[:, None],
        counts=jnp.asarray(filled, jnp.int32)[:, None],
    )
    return elites, store


def check_request(
    name: str, generation: int, genotypes: np.ndarray, spec: TaskSpec, sampling_size: int
) -> None:
    """Refuses an external algorithm's request ``(n, G)``: wrong shape, NaN, inf, too many rows.

    :meth:`uqd_envs.Task.evaluate` refuses non-finite genes from users; scored as invalid
    without a word, they would make a broken optimizer's run look like a finished one with an
    empty archive.

    Raises:
        ValueError: Naming the algorithm, the generation and the shape or the rows.
        BudgetExceededError: For more than ``sampling_size`` rows.
    """
    if genotypes.ndim != 2 or genotypes.shape[1] != spec.genotype_size:
        raise ValueError(
            f"{name}: ask() must return genotypes of shape (n, {spec.genotype_size}), got "
            f"{genotypes.shape}"
        )
    bad = ~np.isfinite(genotypes).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise ValueError(
            f"{name}: ask() at generation {generation} returned genotypes with NaN or inf "
            f"(beyond float32's range) in rows {rows[:10].tolist()} ({rows.size} of "
            f"{genotypes.shape[0]}); a genotype must be finite"
        )
    if genotypes.shape[0] > sampling_size:
        raise BudgetExceededError(
            f"{name}: generation {generation} asked for {genotypes.shape[0]} "
            f"evaluations > sampling_size {sampling_size}"
        )


class ExternalDriver:
    """Another library's optimizer over one run (see :class:`~uqd_algos.runner.driver.Driver`).

    One generation per :meth:`advance`: ask, check the request, evaluate, tell.

    Raises:
        ValueError: When resuming an optimizer that keeps no checkpointable state.
    """

    longest_advance = 1

    def __init__(self, config: ExternalConfig, plan: setup.RunPlan, *, resuming: bool) -> None:
        self.name, self.config, self.plan = config.name, config, plan
        self._optimizer, self._problem = external_start(
            config, plan.task, plan.sampling_size, plan.keys, plan.centroids
        )
        if resuming and not (config.resumable and hasattr(self._optimizer, "load_state")):
            raise ValueError(
                f"resume: {config.name} ({config.library or 'external'}) keeps no checkpointable "
                "state; run it again from generation 0"
            )
        self._evaluations: dict[int, Callable] = {}
        self._used = 0

    def _evaluate(self, genotypes: np.ndarray, eval_key) -> tuple[np.ndarray, np.ndarray, Played]:
        """The rows' outcomes, one key each, compiled ahead of the clock (per row count)."""
        count = genotypes.shape[0]
        mask = np.ones(count, bool)
        compile_s = 0.0
        if count not in self._evaluations:
            self._evaluations[count], compile_s = self.plan.task.compiled_evaluation(
                count, eval_key
            )
        with Stopwatch() as watch:
            fitness, descriptors = self._evaluations[count](jnp.asarray(genotypes), mask, eval_key)
            fitness, descriptors = np.asarray(fitness), np.asarray(descriptors)
        return fitness, descriptors, Played(np.asarray([count]), watch.seconds, compile_s)

    def start(self) -> Played:
        """Evaluates the initial population and hands it to the optimizer's ``initialise``."""
        plan = self.plan
        population = plan.task.init_params(plan.keys.population, self._problem.batch_size)
        population = np.asarray(population)
        key = jax.random.fold_in(plan.keys.loop, 0)
        fitness, descriptors, evaluated = self._evaluate(population, key)
        with Stopwatch() as watch:
            self._optimizer.initialise(population, fitness, descriptors)
        self._used = population.shape[0]
        return evaluated._replace(algorithm_s=evaluated.algorithm_s + watch.seconds)

    def resume(self, checkpoint: Checkpoint) -> None:
        """Loads the checkpoint's state into the optimizer."""
        self._optimizer.load_state(checkpoint.state)
        self._used = checkpoint.rows[-1].evaluations

    def advance(self, done: int, length: int) -> Played:
        """Plays generations ``done + 1 .. done + length``, one at a time."""
        played = [self._generation(generation) for generation in range(done + 1, done + length + 1)]
        return Played(
            np.concatenate([p.used for p in played]),
            sum(p.algorithm_s for p in played),
            sum(p.compile_s for p in played),
        )

    def _generation(self, generation: int) -> Played:
        """Generation ``generation``: ask, check, evaluate, tell."""
        # a gene beyond float32's range is inf: refused
        with Stopwatch() as asking, np.errstate(over="ignore"):
            genotypes = np.asarray(self._optimizer.ask(), np.float32)
        spec, sampling_size = self.plan.task.spec, self.plan.sampling_size
        check_request(self.name, generation, genotypes, spec, sampling_size)
        key = jax.random.fold_in(self.plan.keys.loop, generation)
        fitness, descriptors, evaluated = self._evaluate(genotypes, key)
        with Stopwatch() as telling:
            self._optimizer.tell(genotypes, fitness, descriptors)
        self._used += genotypes.shape[0]
        seconds = asking.seconds + evaluated.algorithm_s + telling.seconds
        return evaluated._replace(algorithm_s=seconds)

    def evaluations(self) -> int:
        """Evaluations asked for so far, the initial population included."""
        return self._used

    def state(self) -> Any:
        """The optimizer's state (``None`` for an optimizer that keeps none)."""
        return self._optimizer.state() if self.config.resumable else None

    def scores(self, key) -> Scores:
        """The optimizer's archive, scored as a single-depth archive."""
        plan = self.plan
        elites, store = external_archive(self._optimizer, plan.num_cells, self.name)
        return score_elites(plan.task, store, elites, plan.centroids, key, plan.num_reevals)


def external_driver(
    config: ExternalConfig,
    task,
    sampling_size,
    counts: setup.Counts,
    *,
    centroid_seed,
    fused,
    resuming: bool,
) -> ExternalDriver:
    """The driver of a run of an external algorithm, its arguments checked.

    Raises:
        TypeError, ValueError: As :func:`uqd_algos.run` says (``fused=True`` among them).
    """
    if fused:
        raise ValueError(f"fused=True needs one of our algorithms; {config.name} is not")
    task = setup.task_of(task)
    run_plan = setup.plan(task, check_sampling_size_int(sampling_size), counts, centroid_seed)
    return ExternalDriver(config, run_plan, resuming=resuming)
