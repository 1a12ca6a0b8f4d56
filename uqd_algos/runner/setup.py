"""A run's set-up from :func:`uqd_algos.run`'s arguments: checks, task, algorithm, keys, cells.

Everything a run draws comes from its key, split once into one key per use
(:func:`run_keys`); the CVT centroids come from the run's own key or from ``centroid_seed``.
:class:`RunPlan` is what the log loop and the drivers share.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple

import jax

from uqd_algos import executables
from uqd_algos.algorithms import make_config
from uqd_algos.core import (
    MAX_SAMPLING_SIZE,
    Algorithm,
    AlgorithmConfig,
    Problem,
    check_int,
    check_sampling_size_int,
)
from uqd_algos.records import Checkpoint
from uqd_envs import archive, validation
from uqd_envs.spec import TaskSpec
from uqd_envs.task import Task

__all__ = [
    "Counts",
    "RunKeys",
    "RunPlan",
    "Setup",
    "build",
    "check_evaluation_count",
    "check_hooks",
    "checked_counts",
    "draw_centroids",
    "fuses",
    "plan",
    "run_keys",
    "task_of",
]


class Counts(NamedTuple):
    """:func:`uqd_algos.run`'s counts and key, checked (see :func:`checked_counts`)."""

    generations: int
    log_every: int
    num_reevals: int
    num_cells: int
    key: jax.Array


def checked_counts(generations, log_every, num_reevals, num_cells, key) -> Counts:
    """The counts as Python ints (``generations >= 0``, the others positive) and a typed key.

    Raises:
        TypeError, ValueError: Naming the argument, for a non-integer or out-of-range count or
            a value that is not a key.
    """
    return Counts(
        generations=check_int("generations", generations, minimum=0),
        log_every=validation.check_int("log_every", log_every),
        num_reevals=validation.check_int("num_reevals", num_reevals),
        num_cells=validation.check_int("num_cells", num_cells),
        key=validation.as_key("key", key),
    )


def check_hooks(on_log: Callable | None, resume: Checkpoint | None, generations: int) -> None:
    """Checks ``on_log`` (a callable or None) and ``resume`` (a checkpoint of this run's range).

    Raises:
        TypeError: For an ``on_log`` that is not callable or a ``resume`` not a checkpoint.
        ValueError: For a checkpoint past ``generations``.
    """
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


def task_of(task) -> Task:
    """The task of a run, from its id or itself."""
    if isinstance(task, str):  # the registry hands out one shared object per jittable task
        import uqd_envs

        task = uqd_envs.make(task)
    if not isinstance(task, Task):
        raise TypeError(f"task must be a task id or a uqd_envs Task, got {type(task).__name__}")
    return task


class Setup(NamedTuple):
    """What a run of one of our algorithms is made of, from :func:`uqd_algos.run`'s arguments.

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


def build(algorithm, task, sampling_size, num_cells: int) -> Setup:
    """The run's task, config and built algorithm (a numpy integer size made an int)."""
    task = task_of(task)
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
    return Setup(task, config, executables.built(config, problem), sampling_size)


def check_evaluation_count(algorithm: Algorithm, generations: int, sampling_size: int) -> None:
    """Refuses a run whose evaluations in all overflow the state's int32 evaluation counter."""
    budget = algorithm.budget
    most = budget.init_batch_size + generations * budget.evaluations_per_generation
    if most > MAX_SAMPLING_SIZE:
        raise ValueError(
            f"{algorithm.name}: {generations} generations at sampling_size={sampling_size} count "
            f"up to {most} evaluations, more than the int32 evaluation counter holds "
            f"({MAX_SAMPLING_SIZE}): run fewer generations or a smaller sampling_size"
        )


def fuses(fused: bool | None, spec: TaskSpec) -> bool:
    """Whether a run fuses its generations: ``fused``, or by default for a task without episode.

    Raises:
        TypeError: For a ``fused`` neither bool nor None.
        ValueError: For ``fused=True`` on a task that simulates on the host.
    """
    if fused is None:
        return spec.jittable and spec.episode_length is None
    if not isinstance(fused, bool):
        raise TypeError(f"fused must be a bool or None, got {type(fused).__name__}")
    if fused and not spec.jittable:
        raise ValueError(f"fused=True needs a jittable task; {spec.id} simulates on the host")
    return fused


class RunKeys(NamedTuple):
    """The keys a run draws from its own: one per use, never reused."""

    centroids: jax.Array
    population: jax.Array
    init: jax.Array
    loop: jax.Array
    metrics: jax.Array


def run_keys(key) -> RunKeys:
    """The run's keys (their order is part of the run's definition: results depend on it)."""
    return RunKeys(*jax.random.split(key, 5))


def draw_centroids(run_centroid_key, centroid_seed, num_cells: int, spec: TaskSpec) -> jax.Array:
    """The CVT centroids, from the run's own key or from ``centroid_seed``."""
    if centroid_seed is None:
        centroid_key = run_centroid_key
    else:
        centroid_key = jax.random.key(check_int("centroid_seed", centroid_seed, minimum=0))
    return archive.cvt_centroids(centroid_key, num_cells, descriptor_bounds=spec.descriptor_bounds)


@dataclasses.dataclass(frozen=True, kw_only=True)
class RunPlan:
    """What the log loop and a run's driver share: the task, the counts, the keys, the cells.

    Attributes:
        task: The task.
        sampling_size: ``S``.
        generations: Generations to run after the initial population.
        log_every: Generations between log points.
        num_reevals: ``M`` for the corrected metrics.
        num_cells: CVT cells of the archive.
        key: The run's key.
        keys: The keys split from it (:func:`run_keys`).
        centroids: float32 ``(C, d)`` the CVT centroids.
    """

    task: Task
    sampling_size: int
    generations: int
    log_every: int
    num_reevals: int
    num_cells: int
    key: jax.Array
    keys: RunKeys
    centroids: Any

    @property
    def longest_segment(self) -> int:
        """The generations of the longest segment between two log points."""
        return min(self.log_every, self.generations)


def plan(task: Task, sampling_size: int, counts: Counts, centroid_seed) -> RunPlan:
    """The :class:`RunPlan` of checked arguments: the run's keys, then its centroids."""
    keys = run_keys(counts.key)
    centroids = draw_centroids(keys.centroids, centroid_seed, counts.num_cells, task.spec)
    cells = dict(keys=keys, centroids=centroids)
    return RunPlan(task=task, sampling_size=sampling_size, **cells, **counts._asdict())
