"""The one log loop of a run: log points, budget check, checkpoints, resumption, progress.

Whatever the algorithm (a driver: :class:`~uqd_algos.runner.driver.Driver`), a run starts
from its initial population (or resumes from a checkpoint) and plays the generations between
two log points; each generation's evaluations are checked against the sampling size. At
generation 0, every ``log_every`` generations and at the end, the archive is scored outside the
clock (:mod:`uqd_algos.runner.scoring`), a :class:`~uqd_algos.records.LogRow` is written and
``on_log`` is handed a :class:`~uqd_algos.records.Checkpoint`.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import numpy as np

from uqd_algos.records import BudgetExceededError, Checkpoint, LogRow, RunResult
from uqd_algos.runner.clock import Clock
from uqd_algos.runner.driver import Driver
from uqd_algos.runner.progress import Progress
from uqd_algos.runner.scoring import Scores, log_row, run_result

__all__ = ["check_budget", "drive", "log_point"]


def drive(
    driver: Driver,
    *,
    progress: bool,
    on_log: Callable[[Checkpoint], None] | None,
    resume: Checkpoint | None,
) -> RunResult:
    """Runs ``driver`` over its plan's generations, from the start or from ``resume``.

    Raises:
        BudgetExceededError: If a generation used more evaluations than the sampling size.
    """
    plan = driver.plan
    if resume is None:
        played = driver.start()
        clock, done, rows = Clock().plus(played.algorithm_s, played.compile_s), 0, []
        scores = log_point(driver, 0, clock, rows, on_log)
    else:
        driver.resume(resume)
        clock, done, rows = Clock.resumed(resume), resume.generation, list(resume.rows)
        scores = None
    description = f"{driver.name} on {plan.task.spec.id}"
    with Progress(progress, description, plan.generations, done) as advance:
        while done < plan.generations:
            length = min(plan.log_every - done % plan.log_every, plan.generations - done)
            if driver.longest_advance is not None:
                length = min(length, driver.longest_advance)
            played = driver.advance(done, length)
            clock = clock.plus(played.algorithm_s, played.compile_s)
            check_budget(driver.name, done, played.used, plan.sampling_size)
            done += length
            advance(length)
            if done % plan.log_every == 0 or done == plan.generations:
                scores = log_point(driver, done, clock, rows, on_log)
    if scores is None:  # resumed at the end: the last row exists; score the archive again
        scores = driver.scores(jax.random.fold_in(plan.keys.metrics, done))
    return run_result(driver.name, driver.config, plan, rows, scores, clock.compile_s)


def log_point(
    driver: Driver,
    generation: int,
    clock: Clock,
    rows: list[LogRow],
    on_log: Callable[[Checkpoint], None] | None,
) -> Scores:
    """Scores the archive at ``generation``, appends its row to ``rows`` and calls ``on_log``.

    The metric key is ``fold_in(metrics key, generation)``; the time ``on_log`` takes is not
    counted.
    """
    scores = driver.scores(jax.random.fold_in(driver.plan.keys.metrics, generation))
    rows.append(log_row(generation, driver.evaluations(), clock, scores))
    if on_log is not None:
        checkpoint = Checkpoint(
            generation=generation,
            time_s=clock.algorithm_s,
            state=driver.state(),
            rows=tuple(rows),
            wall_s=clock.wall_s,
        )
        on_log(checkpoint)
    return scores


def check_budget(name: str, done: int, used: np.ndarray, sampling_size: int) -> None:
    """Refuses generations ``done + 1 ..`` if one used more than ``sampling_size`` evaluations.

    Raises:
        BudgetExceededError: Naming the algorithm, the generation and its count.
    """
    used = np.asarray(used)
    if np.any(used > sampling_size):
        worst = int(np.argmax(used))
        raise BudgetExceededError(
            f"{name}: generation {done + worst + 1} used {int(used[worst])} "
            f"evaluations > sampling_size {sampling_size}"
        )
