"""The runner's entry points: :func:`run` and :func:`state_template`."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from uqd_algos.algorithms import make_config
from uqd_algos.core import AlgorithmConfig
from uqd_algos.external import ExternalConfig
from uqd_algos.records import Checkpoint, RunResult
from uqd_algos.runner import loop, setup
from uqd_algos.runner.builtin import builtin_driver, builtin_state_template
from uqd_algos.runner.driver import Driver
from uqd_algos.runner.external import external_driver, external_state_template
from uqd_envs import validation
from uqd_envs.task import Task

__all__ = ["run", "state_template"]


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
    the same arguments, for restoring a :class:`~uqd_algos.records.Checkpoint` from plain arrays
    (see :mod:`uqd_algos.experiments`). It draws the run's centroids (their cell lookup has
    data-dependent shapes), nothing else. ``None`` for an external algorithm that keeps no
    checkpointable state (a pyribs scheduler: see :mod:`uqd_algos.external`).
    """
    key = validation.as_key("key", key)
    num_cells = validation.check_int("num_cells", num_cells)
    if isinstance(algorithm, str):
        algorithm = make_config(algorithm)
    if isinstance(algorithm, ExternalConfig):
        task = setup.task_of(task)
        return external_state_template(
            algorithm, task, sampling_size, key, num_cells, centroid_seed
        )
    return builtin_state_template(algorithm, task, sampling_size, key, num_cells, centroid_seed)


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
        on_log: Called with a :class:`~uqd_algos.records.Checkpoint` after every log point (a
            result store saves it); the time it takes is not counted.
        resume: A checkpoint of this same run (same arguments) to carry on from.
        fused: Compile the generations between two log points into one loop (True)
            or loop over compiled ``ask``, ``evaluate`` and ``tell`` on the host (False).
            Both draw the same keys. ``None`` fuses tasks without a simulated episode (the
            Arm, where a generation takes microseconds) and stages the others, whose
            simulation is then compiled once per request size and shared by every algorithm
            of the process (see :mod:`uqd_algos.runner`). Fusing needs a jittable task.

    Returns:
        A :class:`~uqd_algos.records.RunResult`.

    Raises:
        TypeError: For an argument of the wrong type (an ``on_log`` that is not callable).
        ValueError: For an unknown task or algorithm, a non-positive count, a sampling size
            for which the algorithm is undefined (the message gives the smallest valid one) or
            above :data:`~uqd_algos.core.MAX_SAMPLING_SIZE`, or more evaluations in all than
            the int32 evaluation counter holds.
    """
    counts = setup.checked_counts(generations, log_every, num_reevals, num_cells, key)
    setup.check_hooks(on_log, resume, counts.generations)
    driver = _driver(algorithm, task, sampling_size, counts, centroid_seed, fused, resume)
    return loop.drive(driver, progress=progress, on_log=on_log, resume=resume)


def _driver(algorithm, task, sampling_size, counts, centroid_seed, fused, resume) -> Driver:
    """The driver of a run: an external algorithm's, or one of ours."""
    config = make_config(algorithm) if isinstance(algorithm, str) else algorithm
    if isinstance(config, ExternalConfig):
        return external_driver(
            config,
            task,
            sampling_size,
            counts,
            centroid_seed=centroid_seed,
            fused=fused,
            resuming=resume is not None,
        )
    return builtin_driver(
        config, task, sampling_size, counts, centroid_seed=centroid_seed, fused=fused
    )
