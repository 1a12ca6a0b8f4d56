"""Archive-sampling (docs/methodology.md: Archive-sampling).

Every generation, one call evaluates all ``C * D`` archive slots once more *and* the offspring
(generated from the archive before this re-evaluation, as the authors' code does; App. E of the
paper). Each archive member's fitness and descriptor are exact count-weighted running means over
every evaluation it received since it entered the archive; the archive is emptied and every
member and offspring re-inserted by the elitist depth-``D`` rule, so members can drift to other
cells and unlucky ones survive in the depth. The initial population is evaluated and inserted
once; archive re-evaluation starts at the first generation. ``B = S - C * D``.

``num_samples = N`` evaluates each offspring ``N`` times (``B = (S - C D) // N``; the authors'
newer code uses ``N = 2``, the paper 1).
"""

from __future__ import annotations

import dataclasses

from uqd_algos.compose import Composed, Composition
from uqd_algos.modules.extraction import Extraction

__all__ = ["ArchiveSamplingConfig"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class ArchiveSamplingConfig(Composed):
    """Archive-sampling.

    Attributes:
        depth: Slots per cell ``D``, every one re-evaluated each generation.
        num_samples: Evaluations per offspring ``N`` (the paper's 1; 2 in the authors' newer
            code).
    """

    depth: int = 2
    num_samples: int = 1

    positive_fields = ("depth", "num_samples")
    name = "archive-sampling"

    @property
    def composition(self) -> Composition:
        """Extract every slot, ``N`` samples per offspring, cumulative means, top-k depth."""
        return self.modules(
            samples=self.num_samples,
            extraction=Extraction("all"),
            depth=self.depth,
            insertion="top-k",
        )
