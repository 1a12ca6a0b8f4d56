"""MAP-Elites-Low-Spread, ME-LS (Mace et al. 2023; docs/methodology.md: MAP-Elites-Low-Spread).

Each offspring is evaluated ``N = 32`` times. It belongs to the modal cell of its ``N`` samples
(ties: the smallest cell index), with that cell's centroid as its descriptor, its mean fitness,
and its spread, the mean Euclidean distance over the ``N (N - 1) / 2`` pairs of its descriptor
samples. It replaces the elite of its cell iff its mean fitness is strictly higher and its
spread is not larger; among the candidates of one cell that may, the largest mean fitness wins
(the intra-batch resolution QDax leaves to the scatter). ``B = S / N``.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from uqd_algos.compose import Composed, Composition

__all__ = ["MapElitesLowSpreadConfig"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class MapElitesLowSpreadConfig(Composed):
    """MAP-Elites-Low-Spread.

    Attributes:
        num_samples: Evaluations per offspring ``N``.
        batch_ties: Which of several passing candidates of one cell wins: ``"fittest"`` (the
            largest mean fitness) or ``"last"`` (in batch order, what QDax's scatter does on a
            CPU).
    """

    num_samples: int = 32
    batch_ties: Literal["fittest", "last"] = "fittest"

    positive_fields = ("num_samples",)
    name = "map-elites-low-spread"

    @property
    def composition(self) -> Composition:
        """Uniform-top selection, ``N`` samples, ``D = 1``, the low-spread insertion."""
        return self.modules(
            samples=self.num_samples,
            insertion="low-spread",
            batch_ties=self.batch_ties,
        )
