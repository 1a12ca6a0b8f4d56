"""The experiment runner: algorithm + task + sampling-size budget, metrics outside the clock.

:func:`run` builds the algorithm for the task and sampling size, draws seeded CVT centroids,
evaluates the initial population and then runs generations of ``ask -> evaluate -> tell``. Each
generation's evaluations are counted from the request masks and checked against the sampling
size. Two ways of running the generations draw the same keys:

* **fused** (the default for tasks without a simulated episode, the Arm): the generations between
  two log points are one compiled loop, so a generation costs no host round trip;
* **staged** (the default for the physics tasks, and the only way for host-simulated ones): a
  host loop over compiled ``ask``, ``evaluate`` and ``tell``. The simulation, which dominates
  compile time (about 10 s for a Brax episode on a CPU), is then the task's own program (see
  :attr:`uqd_envs.Task.stages_evaluation`), compiled once per task and request size and shared
  by every algorithm and run of the process and by the re-evaluations of the same size, instead
  of once per algorithm, sampling size and log interval; a host round trip per generation is
  negligible next to an episode.

At generation 0, every ``log_every`` generations and at the end, the archive is scored: QD-Score,
coverage and max fitness of its best solutions, the same three on the corrected archive (M
re-evaluations, median), and the QD-Score loss. For Deep-Grid(-sampling) both sides are in-cell
(docs/methodology.md: In-cell corrected archive (Deep-Grid)): each cell's M samples come from slots
drawn by the in-cell selector, and the uncorrected side takes the same statistic of the *stored*
values of the same draws, so that the loss compares like with like (and is exactly zero on a
deterministic task). Deep-Grid's rows also hold the best-solution series of the paper's appendix
(each cell's best solution re-evaluated, ``best_*``); for the other algorithms it is the main one.
The time column is the algorithm's own wall-clock time. Metric computation is
excluded, and so is XLA compilation (the paper's times include it): every compiled stage of a
jittable task is compiled ahead of the clock, so a run's times do not depend on what its process
compiled before, and runs of one sweep compare fairly. :attr:`RunResult.compile_s` reports the
compilation time apart.

The run's records (:class:`~uqd_algos.records.LogRow`, :class:`~uqd_algos.records.RunResult`,
:class:`~uqd_algos.records.Checkpoint`) live in :mod:`uqd_algos.records`, the compile cache in
:mod:`uqd_algos.executables`; both loops play the same round (:func:`play_round`).
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from uqd_algos import executables
from uqd_algos.algorithms import make_config
from uqd_algos.containers import CellStore, top_layer
from uqd_algos.core import (
    MAX_SAMPLING_SIZE,
    Algorithm,
    AlgorithmConfig,
    Problem,
    check_int,
    check_sampling_size_int,
)
from uqd_algos.external import ExternalConfig, HostOptimizer, HostProblem
from uqd_algos.records import BudgetExceededError, Checkpoint, LogRow, RunResult
from uqd_envs import _validation, archive, metrics, sharding
from uqd_envs.task import Task

__all__ = ["BudgetExceededError", "Checkpoint", "LogRow", "RunResult", "run", "state_template"]


def _masked_evaluation(task: Task, genotypes, mask, keys):
    fitness, descriptors = task.evaluate_fn(genotypes, keys)
    return jnp.where(mask, fitness, -jnp.inf), descriptors


def _ask_stage(algorithm: Algorithm, round_key, state):
    """The half of a round before the evaluation: ``(request, eval_key, tell_key)``."""
    ask_key, eval_key, tell_key = jax.random.split(round_key, 3)
    return algorithm.ask(ask_key, state), eval_key, tell_key


def _tell_stage(algorithm: Algorithm, tell_key, state, request, fitness, descriptors):
    """The half of a round after the evaluation: ``(state, evaluations used)``."""
    state = algorithm.tell(tell_key, state, request, fitness, descriptors)
    return state, jnp.sum(request.mask, dtype=jnp.int32)


def play_round(ask: Callable, evaluate: Callable, tell: Callable, state, round_key):
    """One ``ask -> evaluate -> tell`` round: ``(state, evaluations used)``.

    Both loops play it: the fused segment with traced stages, the staged loop with compiled
    ones (:func:`_round_stages`, :func:`_compiled_evaluation`).

    Args:
        ask: ``(round_key, state) -> (request, eval_key, tell_key)`` (:func:`_ask_stage`).
        evaluate: ``(genotypes, mask, eval_key) -> (fitness, descriptors)``, padding ``-inf``.
        tell: ``(tell_key, state, request, fitness, descriptors) -> (state, used)``.
        state: The algorithm's state.
        round_key: This round's key (its raw key data in the staged loop: see
            :func:`_round_stages`).
    """
    request, eval_key, tell_key = ask(round_key, state)
    fitness, descriptors = evaluate(request.genotypes, request.mask, eval_key)
    return tell(tell_key, state, request, fitness, descriptors)


def _traced_evaluation(task: Task, genotypes, mask, key):
    """A request's masked evaluation inside a traced program (one key per row from ``key``)."""
    return _masked_evaluation(task, genotypes, mask, jax.random.split(key, genotypes.shape[0]))


@functools.lru_cache(maxsize=128)
def _compiled_segment(algorithm: Algorithm, task: Task, most: int):
    """The jitted ``(state, segment_key, length) -> (state, used (most,))`` of the fused loop.

    One program runs any segment of up to ``most`` generations (the log interval): the length
    is an argument, not a constant, so the shorter last segment of a run and a segment resumed
    between two log points reuse it instead of compiling one program per length. Generation
    ``g`` plays with ``split(segment_key, most)[g]``, which is ``split(segment_key, length)[g]``
    for every ``length > g`` (JAX's partitionable Threefry split draws each key from its own
    index). ``used[g]`` is the evaluations of generation ``g``, 0 past ``length``.
    """
    rounds = algorithm.budget.requests_per_generation
    ask = functools.partial(_ask_stage, algorithm)
    evaluate = functools.partial(_traced_evaluation, task)
    tell = functools.partial(_tell_stage, algorithm)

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


@functools.lru_cache(maxsize=64)
def _request_evaluation(task: Task) -> Callable:
    """The jitted ``(genotypes (R, G), mask (R,), keys (R,)) -> (fitness, descriptors)``.

    One function per (unstaged) task, so every algorithm and run of a process that evaluates
    requests of the same size shares one compiled program. Padding rows get fitness ``-inf``.
    """
    return jax.jit(functools.partial(_masked_evaluation, task))


def _split_rows(key, rows: int):
    return jax.random.split(key, rows)


@functools.lru_cache(maxsize=256)
def _row_splitter(rows: int) -> Callable:
    """The jitted ``key -> (rows,) keys`` (one function per row count, compiled once)."""
    return jax.jit(functools.partial(_split_rows, rows=rows))


def _outcome_shapes(task: Task, rows: int) -> tuple[jax.ShapeDtypeStruct, jax.ShapeDtypeStruct]:
    """The fitness ``(R,)`` and descriptors ``(R, d)`` of a request, from the declared spec.

    Never from tracing the task: a host-simulated task cannot be traced.
    """
    return (
        jax.ShapeDtypeStruct((rows,), jnp.float32),
        jax.ShapeDtypeStruct((rows, task.spec.descriptor_size), jnp.float32),
    )


@functools.lru_cache(maxsize=64)
def _staged_halves(task: Task) -> tuple[Callable, Callable]:
    """The jitted JAX halves around a staged simulation: its inputs, and its masked outcomes."""

    def inputs(genotypes, key):
        keys = jax.random.split(key, genotypes.shape[0])
        return task.simulation_inputs(genotypes, keys)

    def outcomes(outcome_keys, genotypes, mask, fitness, descriptors):
        fitness, descriptors = task.apply_outcome_noise(
            outcome_keys, genotypes, fitness, descriptors
        )
        return jnp.where(mask, fitness, -jnp.inf), descriptors

    return jax.jit(inputs), jax.jit(outcomes)


def _shaped(*arrays, sharding=None):
    """``jax.ShapeDtypeStruct`` of each array (``None`` stays ``None``)."""
    return tuple(
        None if x is None else jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding)
        for x in arrays
    )


def _compiled_evaluation(task: Task, genotypes, mask, key) -> tuple[Callable, float]:
    """``evaluate(genotypes, mask, key) -> (fitness, descriptors)`` for requests of this shape.

    ``key`` is split into one key per row. Everything JAX computes is compiled here, ahead of
    the clock, sharded over the local devices when there are several (see
    :mod:`uqd_envs.sharding`) and returning the outcomes to the default device. A task that
    stages its evaluation (:attr:`~uqd_envs.Task.stages_evaluation`: the physics tasks, and
    every host-simulated task) runs as three stages: the key derivation and the simulation's
    inputs, the task's own simulation program, which the task's other callers (re-evaluation,
    other algorithms and runs) share for requests of the same size, and the outcome noise with
    the mask. The shapes of a host simulation's outcomes come from the declared spec. Any other
    task is one fused program.

    Returns:
        The function and the compile seconds.
    """
    rows = genotypes.shape[0]
    key = jax.ShapeDtypeStruct(key.shape, key.dtype)
    placement = None
    if task.spec.jittable:
        placement = sharding.batch_sharding(rows, on_cpu=task.shards_on_cpu)
    if task.stages_evaluation:
        inputs, outcomes = _staged_halves(task)
        genotype_shape = jax.ShapeDtypeStruct(genotypes.shape, jnp.float32)
        prepare, prepare_s = executables.compiled(inputs, genotype_shape, key)
        *simulation_inputs, outcome_keys = jax.eval_shape(inputs, genotype_shape, key)
        simulate, simulate_s = task.simulate_stage, 0.0
        if task.spec.jittable:
            simulate, simulate_s = executables.compiled(
                simulate, *_shaped(*simulation_inputs, sharding=placement)
            )
        finish, finish_s = executables.compiled(
            outcomes,
            outcome_keys,
            genotype_shape,
            jax.ShapeDtypeStruct(mask.shape, mask.dtype),
            *_outcome_shapes(task, rows),
        )

        def staged(genotypes, mask, key):
            simulated, simulation_keys, outcome_keys = prepare(genotypes, key)
            if placement is not None:
                simulated, simulation_keys = sharding.shard_batch(
                    simulated, simulation_keys, on_cpu=task.shards_on_cpu
                )
            fitness, descriptors = simulate(simulated, simulation_keys)
            if placement is not None:
                fitness, descriptors = sharding.gather(fitness, descriptors)
            return finish(outcome_keys, genotypes, mask, fitness, descriptors)

        return staged, prepare_s + simulate_s + finish_s
    split, split_s = executables.compiled(_row_splitter(rows), key)
    inputs = _shaped(genotypes, mask, jax.ShapeDtypeStruct((rows,), key.dtype), sharding=placement)
    compiled, seconds = executables.compiled(_request_evaluation(task), *inputs)

    def evaluate(genotypes, mask, key):
        inputs = (genotypes, mask, split(key))
        outcome = compiled(*sharding.shard_batch(*inputs, on_cpu=task.shards_on_cpu))
        return outcome if placement is None else sharding.gather(*outcome)

    return evaluate, split_s + seconds


@functools.lru_cache(maxsize=256)
def _round_keys(length: int, rounds: int) -> Callable:
    """The jitted ``segment key -> (length * rounds, ...) round key data``, the fused keys.

    ``split(key, length)``, then ``split(generation_key, rounds)``: the keys the scans of
    :func:`_compiled_segment` draw, in generation order, as one array of their raw key data
    (``jax.random.key_data``), which the host loop hands row by row to the ask stage of
    :func:`_round_stages`. One output whatever the count: a program with one output per round
    (a tuple of keys) takes superlinear time and memory to compile (2 s for 1024 rounds, 15 s
    for 4096 on one core), and Adaptive-sampling's segments have ``log_every * sampling_size``
    rounds.
    """

    def keys(key):
        generation_keys = jax.random.split(key, length)
        round_keys = jax.vmap(lambda k: jax.random.split(k, rounds))(generation_keys)
        return jax.random.key_data(round_keys.reshape(-1))

    return jax.jit(keys)


def _ask_stage_of_key_data(algorithm: Algorithm, impl, round_key_data, state):
    """:func:`_ask_stage` of a round key given as its raw data (a row of :func:`_round_keys`)."""
    return _ask_stage(algorithm, jax.random.wrap_key_data(round_key_data, impl=impl), state)


@functools.lru_cache(maxsize=64)
def _round_stages(algorithm: Algorithm, impl) -> tuple[Callable, Callable]:
    """The jitted halves of a staged round around the evaluation (see :func:`play_round`).

    The ask stage takes its round key as raw key data of the PRNG implementation ``impl``
    (``jax.random.key_impl``), so that the host loop passes rows of one host array: no program
    runs (or compiles) on the clock to pick a round's key.
    """
    return (
        jax.jit(functools.partial(_ask_stage_of_key_data, algorithm, impl)),
        jax.jit(functools.partial(_tell_stage, algorithm)),
    )


class _StagedSegment:
    """Generations as a host loop over compiled ``ask``, ``evaluate`` and ``tell``.

    Every stage is compiled ahead of the clock: the round stages and the simulation when the
    segment is made, the key derivation of the longest segment by :meth:`keys`. The simulation is
    compiled per task and request size (see :func:`_compiled_evaluation`), not per algorithm
    and log interval as in the fused segment. The keys are those of :func:`_compiled_segment`.

    Attributes:
        compile_s: Seconds spent compiling so far.
        rounds: Requests per generation.
    """

    def __init__(self, algorithm: Algorithm, task: Task, state, key) -> None:
        # the ask stage's round key arrives as raw key data, one row of _round_keys' array
        round_key = jax.ShapeDtypeStruct(jax.random.key_data(key).shape, np.uint32)
        ask, tell = _round_stages(algorithm, jax.random.key_impl(key))
        self._ask, ask_s = executables.compiled(ask, round_key, state)
        request, eval_key, tell_key = jax.eval_shape(ask, round_key, state)
        self._evaluate, evaluate_s = _compiled_evaluation(
            task, request.genotypes, request.mask, eval_key
        )
        outcome = _outcome_shapes(task, request.mask.shape[0])
        self._tell, tell_s = executables.compiled(tell, tell_key, state, request, *outcome)
        self.rounds = algorithm.budget.requests_per_generation
        self._key = key
        self.compile_s = ask_s + evaluate_s + tell_s

    def keys(self, length: int) -> Callable:
        """``segment_key -> round key data`` (a host array) for ``length`` generations.

        The key derivation is compiled now; its output is copied to the host, whose rows (and
        their prefixes, for a shorter segment) are taken without running a program.
        """
        keys, seconds = executables.compiled(_round_keys(length, self.rounds), self._key)
        self.compile_s += seconds
        return lambda segment_key: np.asarray(keys(segment_key))

    def __call__(self, state, round_keys) -> tuple[Any, np.ndarray]:
        """Runs the generations of ``round_keys``, rows of round key data (see :meth:`keys`).

        Returns:
            The state and the evaluations used in each generation.
        """
        counts = []
        for round_key in round_keys:
            state, used = play_round(self._ask, self._evaluate, self._tell, state, round_key)
            counts.append(used)
        used = np.asarray([np.asarray(count) for count in counts], np.int64)
        return state, used.reshape(-1, self.rounds).sum(axis=1)


class _Scores(NamedTuple):
    """The metrics of one log point (see :class:`LogRow`)."""

    elites: Any
    result: Any
    plain: Any
    corrected: Any
    loss: Any
    best_plain: Any
    best_corrected: Any
    best_loss: Any


def _score(algorithm: Algorithm, task: Task, state, centroids, key, num_reevals) -> _Scores:
    store = state.store
    elites = (algorithm.final_archive or top_layer)(store)
    offset = task.spec.qd_offset

    if algorithm.metric_selector is not None and store.depth > 1:
        # in-cell metrics (docs/methodology.md: In-cell corrected archive (Deep-Grid)): M slots per
        # cell drawn by the selector; the uncorrected side is the same statistic of the stored
        # values of the same draws. The best-solution series is logged beside them.
        best_key = jax.random.fold_in(key, 1)
        result = metrics.reevaluate(
            task,
            store.genotypes,
            key=key,
            centroids=centroids,
            fitness=store.fitness,
            descriptors=store.descriptors,
            num_reevals=num_reevals,
            selector=algorithm.metric_selector,
        )
        plain, corrected, loss = _qd_and_loss(result.uncorrected.fitness, result, offset)
        best = _score_elites(task, elites, centroids, best_key, num_reevals)
        return _Scores(
            elites, result, plain, corrected, loss, best.plain, best.corrected, best.loss
        )
    # one solution per cell: the best-solution metrics are the metrics
    return _score_elites(task, elites, centroids, key, num_reevals)


def _log_row(generation: int, evaluations: int, time_s: float, wall_s: float, scored) -> LogRow:
    """The log row of a scored archive (see :class:`LogRow`)."""
    return LogRow(
        generation=generation,
        evaluations=evaluations,
        time_s=time_s,
        wall_s=wall_s,
        qd_score=float(scored.plain.qd_score),
        coverage=float(scored.plain.coverage),
        max_fitness=float(scored.plain.max_fitness),
        corrected_qd_score=float(scored.corrected.qd_score),
        corrected_coverage=float(scored.corrected.coverage),
        corrected_max_fitness=float(scored.corrected.max_fitness),
        qd_score_loss=float(scored.loss),
        best_qd_score=float(scored.best_plain.qd_score),
        best_corrected_qd_score=float(scored.best_corrected.qd_score),
        best_qd_score_loss=float(scored.best_loss),
    )


def _run_result(
    name, config, task, sampling_size, generations, rows, centroids, *, store, scored, compile_s
) -> RunResult:
    """The :class:`RunResult` of a run, from its facts, final store and scores."""
    spec = task.spec
    return RunResult(
        algorithm=name,
        config=config,
        task_id=spec.id,
        task_options=dict(task.options),
        backend=spec.backends[0],
        sampling_size=sampling_size,
        generations=generations,
        rows=tuple(rows),
        centroids=np.asarray(centroids),
        store=store,
        archive=scored.elites,
        corrected=scored.result.corrected,
        dispersion=metrics.dispersion_archives(scored.result),
        compile_s=compile_s,
    )


def _score_elites(task: Task, elites, centroids, key, num_reevals) -> _Scores:
    """The metrics of a single-depth archive: one solution per cell, each re-evaluated."""
    offset = task.spec.qd_offset
    result = metrics.reevaluate(
        task,
        elites.genotypes,
        key=key,
        centroids=centroids,
        occupancy=elites.occupancy,
        num_reevals=num_reevals,
    )
    plain, corrected, loss = _qd_and_loss(elites.fitness, result, offset)
    return _Scores(elites, result, plain, corrected, loss, plain, corrected, loss)


def _qd_and_loss(uncorrected_fitness, result, offset):
    """The uncorrected and corrected QD metrics of a re-evaluation, and the QD-Score loss."""
    plain = metrics.qd_metrics(uncorrected_fitness, qd_offset=offset)
    corrected = metrics.qd_metrics(result.corrected.fitness, qd_offset=offset)
    return plain, corrected, metrics.qd_score_loss(plain.qd_score, corrected.qd_score)


class _Setup(NamedTuple):
    """What a run is made of, from :func:`run`'s arguments.

    Attributes:
        task: The task.
        config: The algorithm's config.
        algorithm: The built algorithm.
        sampling_size: ``S`` as a Python int.
    """

    task: Task
    config: AlgorithmConfig
    algorithm: Algorithm
    sampling_size: int


def _task(task) -> Task:
    """The task of a run, from its id or itself."""
    if isinstance(task, str):  # the registry hands out one shared object per jittable task
        import uqd_envs

        task = uqd_envs.make(task)
    if not isinstance(task, Task):
        raise TypeError(f"task must be a task id or a uqd_envs Task, got {type(task).__name__}")
    return task


def _setup(algorithm, task, sampling_size, num_cells) -> _Setup:
    """The run's task, config and built algorithm (a numpy integer size made an int)."""
    task = _task(task)
    config = make_config(algorithm) if isinstance(algorithm, str) else algorithm
    if not isinstance(config, AlgorithmConfig):
        raise TypeError(
            f"algorithm must be a registered name or an algorithm config, got {config!r}"
        )
    sampling_size = check_sampling_size_int(sampling_size)  # the budget: the rest
    spec = task.spec
    problem = Problem(
        sampling_size=sampling_size,
        num_cells=num_cells,
        genotype_size=spec.genotype_size,
        descriptor_size=spec.descriptor_size,
        genotype_bounds=spec.genotype_bounds,
        preference=spec.preference,
    )
    # the build raises for an undefined size (or a missing preference)
    return _Setup(task, config, executables.built(config, problem), sampling_size)


class _RunKeys(NamedTuple):
    """The keys a run draws from its own: one per use, never reused."""

    centroids: jax.Array
    population: jax.Array
    init: jax.Array
    loop: jax.Array
    metrics: jax.Array


def _run_keys(key) -> _RunKeys:
    """The run's keys (their order is part of the run's definition: results depend on it)."""
    return _RunKeys(*jax.random.split(key, 5))


def _centroids(run_centroid_key, centroid_seed, num_cells: int, spec):
    """The CVT centroids and their lookup, from the run's own key or from ``centroid_seed``."""
    if centroid_seed is None:
        centroid_key = run_centroid_key
    else:
        centroid_key = jax.random.key(check_int("centroid_seed", centroid_seed, minimum=0))
    centroids = archive.cvt_centroids(
        centroid_key, num_cells, descriptor_bounds=spec.descriptor_bounds
    )
    return centroids, archive.cell_lookup(centroids)


class _Start(NamedTuple):
    """A run after its initial population: the state, the clock and the compile seconds."""

    state: Any
    time_s: float
    compile_s: float


def _initial_state(built: Algorithm, task: Task, population_key, init_key, lookup) -> _Start:
    """Evaluates and inserts the initial population, compiled ahead of the clock.

    Raises:
        BudgetExceededError: If the initial population used more than ``S`` evaluations.
    """
    population = task.init_params(population_key, built.budget.init_batch_size)
    request = built.init_request(population)
    eval_key, insert_key = jax.random.split(init_key)
    evaluate, evaluate_s = _compiled_evaluation(task, request.genotypes, request.mask, eval_key)
    start = time.perf_counter()
    fitness, descriptors = evaluate(request.genotypes, request.mask, eval_key)
    jax.block_until_ready(fitness)
    clock = time.perf_counter() - start
    init, init_s = executables.compiled(
        executables.jitted(built.init), insert_key, lookup, request, fitness, descriptors
    )
    start = time.perf_counter()
    state = init(insert_key, lookup, request, fitness, descriptors)
    jax.block_until_ready(state)
    clock += time.perf_counter() - start
    used = int(jnp.sum(request.mask))
    if used > built.budget.sampling_size:
        raise BudgetExceededError(
            f"the initial population used {used} evaluations > sampling_size "
            f"{built.budget.sampling_size}"
        )
    return _Start(state, clock, evaluate_s + init_s)


def state_template(
    algorithm: str | AlgorithmConfig,
    task: str | Task,
    sampling_size: int,
    key: Any,
    *,
    num_cells: int = 1024,
    centroid_seed: int | None = None,
) -> Any:
    """The shapes and dtypes of a run's algorithm state, without running the algorithm.

    A pytree of ``jax.ShapeDtypeStruct`` with the structure of the state :func:`run` carries for
    the same arguments, for restoring a :class:`Checkpoint` from plain arrays (see
    :mod:`uqd_algos.experiments`). It draws the run's centroids (their cell lookup has
    data-dependent shapes), nothing else. ``None`` for an external algorithm that keeps no
    checkpointable state (a pyribs scheduler: see :mod:`uqd_algos.external`).
    """
    key = _validation.as_key("key", key)
    num_cells = _validation.as_positive_int("num_cells", num_cells)
    if isinstance(algorithm, str):
        algorithm = make_config(algorithm)
    if isinstance(algorithm, ExternalConfig):
        return _external_state_template(
            algorithm, _task(task), sampling_size, key, num_cells, centroid_seed
        )
    setup = _setup(algorithm, task, sampling_size, num_cells)
    task, built, spec = setup.task, setup.algorithm, setup.task.spec
    _, lookup = _centroids(_run_keys(key).centroids, centroid_seed, num_cells, spec)

    def initial(key, population):
        request = built.init_request(population)
        rows = request.genotypes.shape[0]
        fitness = jnp.zeros((rows,), jnp.float32)
        descriptors = jnp.zeros((rows, spec.descriptor_size), jnp.float32)
        return built.init(key, lookup, request, fitness, descriptors)

    population = (built.budget.init_batch_size, spec.genotype_size)
    return jax.eval_shape(initial, jax.random.key(0), jax.ShapeDtypeStruct(population, jnp.float32))


def run(
    algorithm: str | AlgorithmConfig,
    task: str | Task,
    sampling_size: int,
    generations: int,
    key: Any,
    log_every: int = 50,
    num_reevals: int = 512,
    *,
    num_cells: int = 1024,
    centroid_seed: int | None = None,
    progress: bool = True,
    on_log: Callable[[Checkpoint], None] | None = None,
    resume: Checkpoint | None = None,
    fused: bool | None = None,
) -> RunResult:
    """Runs one algorithm on one task under a per-generation sampling-size budget.

    Args:
        algorithm: A registered name (paper defaults) or a config from
            :func:`uqd_algos.make_config`.
        task: A task id or a :class:`~uqd_envs.Task`.
        sampling_size: ``S``, evaluations per generation.
        generations: Generations to run after the initial population.
        key: A PRNG key (typed or raw); everything is derived from it.
        log_every: Generations between log points.
        num_reevals: ``M`` for the corrected metrics.
        num_cells: CVT cells of the archive.
        centroid_seed: Draw the CVT centroids from ``jax.random.key(centroid_seed)``, so that
            runs with different keys share one archive geometry (as the comparisons of a sweep
            need); ``None`` draws them from ``key``.
        progress: Show a progress bar.
        on_log: Called with a :class:`Checkpoint` after every log point (a result store saves
            it); the time it takes is not counted.
        resume: A checkpoint of this same run (same arguments) to carry on from.
        fused: Compile the generations between two log points into one loop (True)
            or loop over compiled ``ask``, ``evaluate`` and ``tell`` on the host (False).
            Both draw the same keys. ``None`` fuses tasks without a simulated episode (the
            Arm, where a generation takes microseconds) and stages the others, whose
            simulation is then compiled once per request size and shared by every algorithm
            of the process (see the module docstring). Fusing needs a jittable task.

    Returns:
        A :class:`RunResult`.

    Raises:
        TypeError: For an argument of the wrong type (an ``on_log`` that is not callable).
        ValueError: For an unknown task or algorithm, a non-positive count, a sampling size
            for which the algorithm is undefined (the message gives the smallest valid one) or
            above :data:`~uqd_algos.core.MAX_SAMPLING_SIZE`, or more evaluations in all than
            the int32 evaluation counter holds.
    """
    generations = check_int("generations", generations, minimum=0)
    log_every = _validation.as_positive_int("log_every", log_every)
    num_reevals = _validation.as_positive_int("num_reevals", num_reevals)
    num_cells = _validation.as_positive_int("num_cells", num_cells)
    key = _validation.as_key("key", key)
    if on_log is not None and not callable(on_log):
        raise TypeError(
            f"on_log must be a callable taking a Checkpoint, or None, got {type(on_log).__name__} "
            f"{on_log!r}"
        )
    if resume is not None and not isinstance(resume, Checkpoint):
        raise TypeError(f"resume must be a Checkpoint, got {type(resume).__name__}")
    if resume is not None and not 0 <= resume.generation <= generations:
        raise ValueError(
            f"resume: the checkpoint is at generation {resume.generation}, outside this run's "
            f"0..{generations}"
        )
    if isinstance(algorithm, str):
        algorithm = make_config(algorithm)
    if isinstance(algorithm, ExternalConfig):
        if fused:
            raise ValueError(f"fused=True needs one of our algorithms; {algorithm.name} is not")
        return _run_external(
            algorithm,
            _task(task),
            check_sampling_size_int(sampling_size),
            generations,
            key,
            log_every=log_every,
            num_reevals=num_reevals,
            num_cells=num_cells,
            centroid_seed=centroid_seed,
            progress=progress,
            on_log=on_log,
            resume=resume,
        )
    task, config, built, sampling_size = _setup(algorithm, task, sampling_size, num_cells)
    spec = task.spec
    budget = built.budget
    most = budget.init_batch_size + generations * budget.evaluations_per_generation
    if most > MAX_SAMPLING_SIZE:  # the state's evaluation counter is an int32
        raise ValueError(
            f"{built.name}: {generations} generations at sampling_size={sampling_size} count up "
            f"to {most} evaluations, more than the int32 evaluation counter holds "
            f"({MAX_SAMPLING_SIZE}): run fewer generations or a smaller sampling_size"
        )
    if fused is None:
        fused = spec.jittable and spec.episode_length is None
    elif not isinstance(fused, bool):
        raise TypeError(f"fused must be a bool or None, got {type(fused).__name__}")
    elif fused and not spec.jittable:
        raise ValueError(f"fused=True needs a jittable task; {spec.id} simulates on the host")

    keys = _run_keys(key)
    centroids, lookup = _centroids(keys.centroids, centroid_seed, num_cells, spec)

    rows: list[LogRow] = []
    done = 0

    def log(generation: int, state) -> tuple:
        scored = _score(
            built, task, state, centroids, jax.random.fold_in(keys.metrics, generation), num_reevals
        )
        rows.append(_log_row(generation, int(state.evaluations), clock, wall(), scored))
        if on_log is not None:
            on_log(Checkpoint(generation, clock, state, tuple(rows), wall_s=wall()))
        return scored

    def wall() -> float:
        """The paper's clock: the algorithm's time with the compilation seconds so far."""
        compiled = compile_s + (staged.compile_s if staged is not None else 0.0)
        return clock + compiled + carried_compile_s

    compile_s = 0.0
    staged = None
    carried_compile_s = 0.0  # the compilation seconds of the process a resumed run began in
    if resume is None:
        state, clock, compile_s = _initial_state(built, task, keys.population, keys.init, lookup)
        scored = log(0, state)
    else:
        state, clock, done = resume.state, float(resume.time_s), resume.generation
        if resume.wall_s is not None:
            carried_compile_s = float(resume.wall_s) - clock
        rows.extend(resume.rows)
        scored = None
    if not fused and done < generations:
        staged = _StagedSegment(built, task, state, keys.loop)
    most = min(log_every, generations)  # the longest segment: every one runs its program
    with _Progress(progress, f"{built.name} on {spec.id}", generations, done) as advance:
        while done < generations:
            length = min(log_every - done % log_every, generations - done)
            segment_key = jax.random.fold_in(keys.loop, done)
            if staged is not None:
                round_keys = staged.keys(most)  # (a prefix of them: see _compiled_segment)
                start = time.perf_counter()
                state, used = staged(state, round_keys(segment_key)[: length * staged.rounds])
                jax.block_until_ready(state)
            else:
                segment, seconds = executables.compiled(
                    _compiled_segment(built, task, most), state, segment_key, np.int32(length)
                )
                compile_s += seconds
                start = time.perf_counter()
                state, used = segment(state, segment_key, np.int32(length))
                jax.block_until_ready(state)
                used = np.asarray(used)[:length]
            clock += time.perf_counter() - start
            used = np.asarray(used)
            if np.any(used > sampling_size):
                worst = int(np.argmax(used))
                raise BudgetExceededError(
                    f"{built.name}: generation {done + worst + 1} used {int(used[worst])} "
                    f"evaluations > sampling_size {sampling_size}"
                )
            done += length
            advance(length)
            if done % log_every == 0 or done == generations:
                scored = log(done, state)
    if scored is None:  # resumed at the end: the last row exists; score the archive again
        scored = _score(
            built, task, state, centroids, jax.random.fold_in(keys.metrics, done), num_reevals
        )
    compile_s += staged.compile_s if staged is not None else 0.0
    return _run_result(
        built.name,
        config,
        task,
        sampling_size,
        generations,
        rows,
        centroids,
        store=state.store,
        scored=scored,
        compile_s=compile_s,
    )


def _external_start(config: ExternalConfig, task: Task, sampling_size: int, keys, centroids):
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


def _external_state_template(config, task, sampling_size, key, num_cells, centroid_seed):
    """An external optimizer's state after an initial population of zeros (shapes only)."""
    if not config.resumable:
        return None
    keys = _run_keys(key)
    centroids, _ = _centroids(keys.centroids, centroid_seed, num_cells, task.spec)
    optimizer, problem = _external_start(config, task, sampling_size, keys, centroids)
    rows, spec = problem.batch_size, task.spec
    optimizer.initialise(
        np.zeros((rows, spec.genotype_size), np.float32),
        np.full(rows, -np.inf, np.float32),
        np.zeros((rows, spec.descriptor_size), np.float32),
    )
    return jax.tree_util.tree_map(
        lambda leaf: jax.ShapeDtypeStruct(np.shape(leaf), leaf.dtype), optimizer.state()
    )


def _external_archive(optimizer, num_cells: int, name: str):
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


def _check_finite_request(name: str, generation: int, genotypes: np.ndarray) -> None:
    """Refuses an external algorithm's request ``(n, G)`` with NaN or inf genes.

    :meth:`uqd_envs.Task.evaluate` refuses them from users; scored as invalid without a word,
    they would make a broken optimizer's run look like a finished one with an empty archive.

    Raises:
        ValueError: Naming the algorithm, the generation and the rows.
    """
    bad = ~np.isfinite(genotypes).all(axis=1)
    if bad.any():
        rows = np.flatnonzero(bad)
        raise ValueError(
            f"{name}: ask() at generation {generation} returned genotypes with NaN or inf "
            f"(beyond float32's range) in rows {rows[:10].tolist()} ({rows.size} of "
            f"{genotypes.shape[0]}); a genotype must be finite"
        )


def _run_external(
    config: ExternalConfig,
    task: Task,
    sampling_size: int,
    generations: int,
    key,
    *,
    log_every: int,
    num_reevals: int,
    num_cells: int,
    centroid_seed: int | None,
    progress: bool,
    on_log: Callable[[Checkpoint], None] | None,
    resume: Checkpoint | None,
) -> RunResult:
    """:func:`run` for an external algorithm (see :mod:`uqd_algos.external`).

    The same keys as our algorithms' runs where they mean the same: the centroids, the initial
    population and the metrics; generation ``g``'s evaluations take one key each from
    ``fold_in(loop key, g)``. The optimizer's seed is drawn from the run's init key.
    """
    spec = task.spec
    keys = _run_keys(key)
    centroids, _ = _centroids(keys.centroids, centroid_seed, num_cells, spec)
    optimizer, problem = _external_start(config, task, sampling_size, keys, centroids)
    if resume is not None and not (config.resumable and hasattr(optimizer, "load_state")):
        raise ValueError(
            f"resume: {config.name} ({config.library or 'external'}) keeps no checkpointable "
            "state; run it again from generation 0"
        )
    compile_s = 0.0  # this process's, as for our algorithms
    carried_compile_s = 0.0  # the compilation seconds of the process a resumed run began in
    evaluations: dict[int, Callable] = {}
    rows: list[LogRow] = []

    def evaluate(genotypes: np.ndarray, eval_key) -> tuple[np.ndarray, np.ndarray]:
        """The rows' outcomes, one key each, compiled ahead of the clock (per row count)."""
        nonlocal compile_s
        count = genotypes.shape[0]
        mask = np.ones(count, bool)
        if count not in evaluations:
            evaluations[count], seconds = _compiled_evaluation(task, genotypes, mask, eval_key)
            compile_s += seconds
        start = time.perf_counter()
        fitness, descriptors = evaluations[count](jnp.asarray(genotypes), mask, eval_key)
        outcome = np.asarray(fitness), np.asarray(descriptors)
        return outcome, time.perf_counter() - start

    def state():
        return optimizer.state() if config.resumable else None

    def log(generation: int) -> _Scores:
        elites, store = _external_archive(optimizer, num_cells, config.name)
        scored = _score_elites(
            task, elites, centroids, jax.random.fold_in(keys.metrics, generation), num_reevals
        )
        wall_s = clock + compile_s + carried_compile_s
        rows.append(_log_row(generation, used_total, clock, wall_s, scored))
        if on_log is not None:
            on_log(Checkpoint(generation, clock, state(), tuple(rows), wall_s=wall_s))
        return scored, store

    if resume is None:
        population = np.asarray(task.init_params(keys.population, problem.batch_size))
        (fitness, descriptors), clock = evaluate(population, jax.random.fold_in(keys.loop, 0))
        start = time.perf_counter()
        optimizer.initialise(population, fitness, descriptors)
        clock += time.perf_counter() - start
        used_total, done = population.shape[0], 0
        scored, store = log(0)
    else:
        optimizer.load_state(resume.state)
        clock, done = float(resume.time_s), resume.generation
        rows.extend(resume.rows)
        used_total = rows[-1].evaluations
        if resume.wall_s is not None:
            carried_compile_s = float(resume.wall_s) - clock
        scored = None
    with _Progress(progress, f"{config.name} on {spec.id}", generations, done) as advance:
        while done < generations:
            start = time.perf_counter()
            with np.errstate(over="ignore"):  # a gene beyond float32's range is inf: refused
                genotypes = np.asarray(optimizer.ask(), np.float32)
            clock += time.perf_counter() - start
            if genotypes.ndim != 2 or genotypes.shape[1] != spec.genotype_size:
                raise ValueError(
                    f"{config.name}: ask() must return genotypes of shape (n, "
                    f"{spec.genotype_size}), got {genotypes.shape}"
                )
            _check_finite_request(config.name, done + 1, genotypes)
            if genotypes.shape[0] > sampling_size:
                raise BudgetExceededError(
                    f"{config.name}: generation {done + 1} asked for {genotypes.shape[0]} "
                    f"evaluations > sampling_size {sampling_size}"
                )
            eval_key = jax.random.fold_in(keys.loop, done + 1)
            (fitness, descriptors), seconds = evaluate(genotypes, eval_key)
            start = time.perf_counter()
            optimizer.tell(genotypes, fitness, descriptors)
            clock += seconds + time.perf_counter() - start
            used_total += genotypes.shape[0]
            done += 1
            advance(1)
            if done % log_every == 0 or done == generations:
                scored, store = log(done)
    if scored is None:  # resumed at the end: score the archive again
        elites, store = _external_archive(optimizer, num_cells, config.name)
        scored = _score_elites(
            task, elites, centroids, jax.random.fold_in(keys.metrics, done), num_reevals
        )
    return _run_result(
        config.name,
        config,
        task,
        sampling_size,
        generations,
        rows,
        centroids,
        store=store,
        scored=scored,
        compile_s=compile_s,
    )


class _Progress:
    """A rich progress bar (or nothing), yielding an ``advance(n)`` callable.

    Only on a terminal or in a notebook: elsewhere (a log file, a pipe, CI) a transient bar
    would leave an empty line per run.
    """

    def __init__(self, enabled: bool, description: str, total: int, completed: int = 0) -> None:
        self.enabled, self.description, self.total = enabled, description, total
        self.completed = completed

    def __enter__(self):
        if self.enabled:
            from rich.console import Console

            console = Console()
            self.enabled = console.is_terminal or console.is_jupyter
        if not self.enabled:
            return lambda n: None
        from rich.progress import Progress

        self._bar = Progress(transient=True, console=console)
        self._bar.__enter__()
        task_id = self._bar.add_task(self.description, total=self.total, completed=self.completed)
        return lambda n: self._bar.advance(task_id, n)

    def __exit__(self, *exc) -> None:
        if self.enabled:
            self._bar.__exit__(*exc)
