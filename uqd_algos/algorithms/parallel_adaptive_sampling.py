"""Parallel-Adaptive-Sampling, PAS (docs/methodology.md: Parallel-Adaptive-Sampling).

Archive-sampling whose offspring are each evaluated ``N_t`` times, where ``N_t`` is the floor of
the median evaluation count of the filled archive slots, recomputed every generation, and
``B_t = (S - C * D) // N_t``. The request always has ``S`` rows: offspring ``b < B_t`` fills rows
``[b N_t, (b + 1) N_t)`` of the offspring part and the remaining rows are masked padding, so a
new ``N_t`` never recompiles anything. Counts are aligned with their solutions (the authors'
code misaligns them when ``N_t > 1``, docs/methodology.md: Parallel-Adaptive-Sampling).
"""

from __future__ import annotations

import dataclasses

from uqd_algos.algorithms.archive_sampling import build_resampling
from uqd_algos.core import Algorithm, Budget, Problem, check_positive_int, check_sampling_size

__all__ = ["ParallelAdaptiveSamplingConfig"]


@dataclasses.dataclass(frozen=True)
class ParallelAdaptiveSamplingConfig:
    """Parallel-Adaptive-Sampling.

    Attributes:
        depth: Slots per cell ``D``.
        max_samples: Optional cap on ``N_t``.
        iso_sigma: Iso+LineDD isotropic std.
        line_sigma: Iso+LineDD line std.
    """

    depth: int = 2
    max_samples: int | None = None
    iso_sigma: float = 0.005
    line_sigma: float = 0.05

    name = "parallel-adaptive-sampling"

    def __post_init__(self) -> None:
        check_positive_int("depth", self.depth)
        if self.max_samples is not None and (
            not isinstance(self.max_samples, int) or self.max_samples < 1
        ):
            raise ValueError(
                f"max_samples must be None or a positive int, got {self.max_samples!r}"
            )

    def budget(self, sampling_size: int, num_cells: int = 1024) -> Budget:
        """At most ``S``: ``C * D`` re-evaluations plus ``B_t * N_t <= S - C * D``."""
        reserved = num_cells * self.depth
        batch = check_sampling_size(self.name, sampling_size, reserved, 1)
        return Budget(sampling_size, batch, batch, sampling_size, sampling_size)

    def build(self, problem: Problem) -> Algorithm:
        """The pure functions for one problem."""
        return build_resampling(self, problem, adaptive=True)
