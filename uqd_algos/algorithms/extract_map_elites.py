"""Extract-MAP-Elites, EME (Flageat et al. 2025; docs/methodology.md: Extract-MAP-Elites).

A depth-``D = 8`` container whose slots keep their last ``E = 500`` samples. Every generation a
share of the budget re-evaluates stored solutions: ``S_x = min(floor(p S), 2048)`` evaluations,
``B_x = S_x // r`` slots drawn archive-wide without replacement with weight ``e^-k`` for the
slot of rank ``k`` in its cell, taken out of the container and re-evaluated ``r`` times; the
rest buys ``B = (S - S_x) // N`` offspring of ``N = 2`` evaluations each. Both are inserted back
by the elitist depth rule on their buffer means; solutions not drawn keep their estimates. With
fewer occupied slots than ``B_x`` all of them are drawn and the surplus goes to offspring. The
initial population has ``floor(S / N)`` individuals; the final archive is the top layer.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from uqd_algos.compose import Composed, Composition
from uqd_algos.modules.extraction import Extraction

__all__ = ["ExtractMapElitesConfig"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class ExtractMapElitesConfig(Composed):
    """Extract-MAP-Elites.

    Attributes:
        depth: Slots per cell ``D``, whose ranks weigh the extraction's draw.
        num_samples: Evaluations per offspring ``N``.
        extraction_share: ``p``, the share of ``S`` spent on re-evaluating stored solutions.
        extraction_cap: The most evaluations spent on them per generation.
        extraction_samples: ``r``, evaluations of each extracted solution.
        extraction_weights: The in-cell rank weight of the draw (``"exponential"``: ``e^-k``;
            ``"harmonic"``, ``"linear"``, ``"uniform"``).
        buffer_size: ``E``, samples each slot keeps.
    """

    depth: int = 8
    num_samples: int = 2
    extraction_share: float = 0.25
    extraction_cap: int = 2048
    extraction_samples: int = 1
    extraction_weights: Literal["exponential", "harmonic", "linear", "uniform"] = "exponential"
    buffer_size: int = 500

    positive_fields = ("depth", "num_samples")
    name = "extract-map-elites"

    @property
    def composition(self) -> Composition:
        """Rank-weighted extraction, ``N`` samples, sample buffers, top-k depth ``D``."""
        return self.modules(
            samples=self.num_samples,
            extraction=Extraction(
                "rank-weighted",
                samples=self.extraction_samples,
                share=self.extraction_share,
                cap=self.extraction_cap,
                weights=self.extraction_weights,
            ),
            depth=self.depth,
            estimates="buffer",
            buffer_size=self.buffer_size,
            insertion="top-k",
            initial_population="sampling-size",
        )
