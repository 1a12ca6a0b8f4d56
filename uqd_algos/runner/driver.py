"""The one protocol the log loop drives: built-in and external algorithms alike.

:func:`uqd_algos.runner.loop.drive` holds the run's log points, budget check, checkpoints,
resumption and progress bar once; a driver holds what differs between an algorithm of ours
(:class:`uqd_algos.runner.builtin.BuiltinDriver`, fused or staged generations) and another
library's (:class:`uqd_algos.runner.external.ExternalDriver`, a host loop over its ``ask`` and
``tell``).
"""

from __future__ import annotations

from typing import Any, NamedTuple, Protocol

import jax
import numpy as np

from uqd_algos.records import Checkpoint
from uqd_algos.runner.scoring import Scores
from uqd_algos.runner.setup import RunPlan

__all__ = ["Driver", "Played"]


class Played(NamedTuple):
    """What one call of a driver played, and what it took.

    Attributes:
        used: int ``(n,)`` the evaluations of each generation played (the initial population's
            for :meth:`Driver.start`).
        algorithm_s: The algorithm's seconds (the clock: compilation excluded).
        compile_s: Seconds spent compiling, ahead of the clock.
    """

    used: np.ndarray
    algorithm_s: float
    compile_s: float


class Driver(Protocol):
    """An algorithm as the log loop drives it over one run.

    Attributes:
        name: The algorithm's name (messages, the progress bar, ``RunResult.algorithm``).
        config: Its config (``RunResult.config``).
        plan: The run's task, counts, keys and centroids.
        longest_advance: The most generations one :meth:`advance` plays (``None``: a whole
            segment between two log points).
    """

    name: str
    config: Any
    plan: RunPlan
    longest_advance: int | None

    def start(self) -> Played:
        """Evaluates and inserts the initial population (generation 0)."""
        ...

    def resume(self, checkpoint: Checkpoint) -> None:
        """Carries on from a checkpoint of this same run instead of :meth:`start`."""
        ...

    def advance(self, done: int, length: int) -> Played:
        """Plays generations ``done + 1 .. done + length``."""
        ...

    def evaluations(self) -> int:
        """Evaluations used so far, the initial population included."""
        ...

    def state(self) -> Any:
        """The checkpointable state (``Checkpoint.state``; ``None`` for none)."""
        ...

    def scores(self, key: jax.Array) -> Scores:
        """The current archive, scored with the metric key ``key``."""
        ...
