"""Parallel-Adaptive-Sampling, PAS (docs/methodology.md: Parallel-Adaptive-Sampling).

Archive-sampling whose offspring are each evaluated ``N_t`` times, where ``N_t`` is the floor of
the median evaluation count of the filled archive slots, recomputed every generation, and
``B_t = (S - C * D) // N_t``. The request always has ``S`` rows: offspring ``b < B_t`` fills rows
``[b N_t, (b + 1) N_t)`` of the offspring part and the remaining rows are masked padding, so a
new ``N_t`` never recompiles anything. Counts are aligned with their solutions (the authors'
code misaligns them when ``N_t > 1``, docs/methodology.md: Parallel-Adaptive-Sampling).
``max_samples`` caps ``N_t`` (the authors' newer code uses 8).
"""

from __future__ import annotations

import dataclasses

from uqd_algos.compose import Composed, Composition
from uqd_algos.modules.extraction import Extraction

__all__ = ["ParallelAdaptiveSamplingConfig"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class ParallelAdaptiveSamplingConfig(Composed):
    """Parallel-Adaptive-Sampling.

    Attributes:
        depth: Slots per cell ``D`` (as in Archive-sampling).
        max_samples: Optional cap on ``N_t`` (8 in the authors' newer code).
    """

    depth: int = 2
    max_samples: int | None = None

    positive_fields = ("depth",)
    name = "parallel-adaptive-sampling"

    @property
    def composition(self) -> Composition:
        """Archive-sampling's modules with the median-count samples per offspring."""
        return self.modules(
            adaptive_samples=True,
            max_samples=self.max_samples,
            extraction=Extraction("all"),
            depth=self.depth,
            insertion="top-k",
        )
