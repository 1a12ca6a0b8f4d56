"""Deep-Grid and Deep-Grid-sampling (docs/methodology.md: Deep-Grid; Deep-Grid-sampling).

Each cell keeps ``D = 32`` solutions. Parents are drawn from a uniformly chosen filled cell by
the in-cell roulette (min-max normalised fitness, uniform fallback), and every valid offspring is
added (:func:`~uqd_algos.modules.insertion.insert_add_all`): at most ``D`` newcomers per cell per
generation, into empty slots first, then over random occupants. ``num_samples = N > 1`` is
Deep-Grid-sampling (``B = S / N``, means over the ``N`` samples). The initial population is
inserted once. The corrected metrics use the in-cell selector (docs/methodology.md: In-cell
corrected archive (Deep-Grid)).
"""

from __future__ import annotations

import dataclasses

from uqd_algos.compose import Composed, Composition

__all__ = ["DeepGridConfig"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class DeepGridConfig(Composed):
    """Deep-Grid (``num_samples = 1``) and Deep-Grid-sampling.

    Attributes:
        depth: Slots per cell ``D``; newcomers to a full cell overwrite random occupants.
        num_samples: Evaluations per offspring ``N``: 1 is Deep-Grid, more is Deep-Grid-sampling.
    """

    depth: int = 32
    num_samples: int = 1

    positive_fields = ("depth", "num_samples")

    @property
    def name(self) -> str:
        """The registry name of this variant."""
        return "deep-grid-sampling" if self.num_samples > 1 else "deep-grid"

    @property
    def composition(self) -> Composition:
        """Roulette selection, ``N`` samples, no extraction, add-all insertion, in-cell final."""
        return self.modules(
            selection="roulette",
            samples=self.num_samples,
            depth=self.depth,
            insertion="add-all",
            final="roulette",
        )
