"""MAP-Elites, MAP-Elites-Random and MAP-Elites-sampling.

See docs/methodology.md: MAP-Elites; MAP-Elites-Random; MAP-Elites-sampling.

One elite per cell, elitist insertion, no re-evaluation. ``num_samples = N > 1`` evaluates every
offspring (and the initial population) ``N`` times and keeps the means (MAP-Elites-sampling,
``B = S / N``); ``emitter = "random"`` replaces the Iso+LineDD offspring by uniform random
genotypes (MAP-Elites-Random).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from uqd_algos.compose import Composed, Composition

__all__ = ["MapElitesConfig"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class MapElitesConfig(Composed):
    """MAP-Elites and its single-depth variants.

    Attributes:
        num_samples: Evaluations per offspring ``N`` (1 for MAP-Elites, 32 for ME-sampling).
        emitter: ``"isoline"`` (Iso+LineDD from the archive) or ``"random"`` (uniform in the
            genotype bounds).
    """

    num_samples: int = 1
    emitter: Literal["isoline", "random"] = "isoline"

    positive_fields = ("num_samples",)

    def __post_init__(self) -> None:
        if self.emitter not in ("isoline", "random"):
            raise ValueError(f"emitter must be 'isoline' or 'random', got {self.emitter!r}")
        super().__post_init__()

    @property
    def name(self) -> str:
        """The registry name of this variant."""
        if self.emitter == "random":
            return "map-elites-random"
        return "map-elites-sampling" if self.num_samples > 1 else "map-elites"

    @property
    def composition(self) -> Composition:
        """Uniform-top selection, ``N`` samples, no extraction, ``D = 1``, elitist insertion."""
        return self.modules(
            variation=self.emitter,
            samples=self.num_samples,
        )
