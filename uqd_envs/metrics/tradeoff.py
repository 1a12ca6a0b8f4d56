"""Trade-off metrics from a task's ground truth (docs/methodology.md: Trade-off metrics).

Where a task knows each solution's true descriptor spread (:meth:`uqd_envs.Task.ground_truth`),
an archive's reproducibility needs no sampling:

* :func:`mean_true_spread`: the mean over the filled cells of the true spread (the mean over the
  descriptor dimensions of the descriptor std: minus the true reproducibility);
* :func:`low_noise_share`: the share of the filled cells whose true spread is at most a bound,
  the performance-reproducibility paper's "additional" metric on its two-variance tasks (bound
  0.01 on ``arm-two-var-v0``: the share of its low-noise genotypes).

An archive with no filled cell has no mean: both return NaN.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from uqd_envs import validation
from uqd_envs.task import Task

__all__ = ["low_noise_share", "mean_true_spread"]


def _true_spreads(task: Task, genotypes: Any, occupancy: Any | None) -> np.ndarray:
    if not isinstance(task, Task):
        raise TypeError(f"task must be a uqd_envs Task, got {type(task).__name__}")
    genotypes = np.asarray(validation.as_float_array("genotypes", genotypes), np.float32)
    if genotypes.ndim != 2 or genotypes.shape[1] != task.spec.genotype_size:
        raise ValueError(
            f"genotypes must have shape (N, {task.spec.genotype_size}), got {genotypes.shape}"
        )
    if occupancy is None:
        filled = np.ones(genotypes.shape[0], bool)
    else:
        filled = np.asarray(occupancy)
        if filled.dtype != bool or filled.shape != genotypes.shape[:1]:
            raise ValueError(
                f"occupancy must be a bool array of shape {genotypes.shape[:1]}, got "
                f"{filled.dtype} {filled.shape}"
            )
    if not filled.any():
        return np.zeros(0, np.float32)
    # every row, then the filled ones: one compiled program per archive size, not one per
    # number of filled cells (a report scores hundreds of archives of one size)
    return np.asarray(task.ground_truth(genotypes).spread)[filled]


def mean_true_spread(task: Task, genotypes: Any, occupancy: Any | None = None) -> float:
    """The mean true descriptor spread of an archive's filled cells.

    Args:
        task: A task with a ground truth (``task.spec.has_ground_truth``).
        genotypes: float ``(N, G)``, one solution per cell.
        occupancy: bool ``(N,)`` the filled cells; all by default.

    Returns:
        The mean of ``Task.ground_truth(...).spread`` over the filled cells (NaN for none).

    Raises:
        TypeError: If ``task`` is not a Task or ``genotypes`` not floating-point.
        ValueError: For a wrong shape, or a task without a ground truth.
    """
    spreads = _true_spreads(task, genotypes, occupancy)
    return float(spreads.mean()) if spreads.size else math.nan


def low_noise_share(
    task: Task, genotypes: Any, occupancy: Any | None = None, *, max_spread: float
) -> float:
    """The share of an archive's filled cells whose true spread is at most ``max_spread``.

    Args:
        task: A task with a ground truth (``task.spec.has_ground_truth``).
        genotypes: float ``(N, G)``, one solution per cell.
        occupancy: bool ``(N,)`` the filled cells; all by default.
        max_spread: The bound of the low-noise region (``>= 0``).

    Returns:
        A fraction in ``[0, 1]`` (NaN for an archive with no filled cell).

    Raises:
        TypeError: If ``task`` is not a Task or ``genotypes`` not floating-point.
        ValueError: For a wrong shape, a negative or non-finite bound, or a task without a
            ground truth.
    """
    if isinstance(max_spread, bool) or not isinstance(max_spread, int | float | np.floating):
        raise TypeError(f"max_spread must be a number, got {type(max_spread).__name__}")
    if not (math.isfinite(max_spread) and max_spread >= 0):
        raise ValueError(f"max_spread must be a finite number >= 0, got {max_spread!r}")
    spreads = _true_spreads(task, genotypes, occupancy)
    # (a spread computed in float32: the bound gets the same rounding)
    return float(np.mean(spreads <= np.float32(max_spread))) if spreads.size else math.nan
