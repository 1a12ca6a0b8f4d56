"""Archive-sampling for performance and reproducibility: AS-Reprod, AS-Weighted, AS-Delta.

See docs/methodology.md: Performance and reproducibility.

Archive-sampling as the authors' newer code runs it (``D = 2``, ``N = 2``, each slot keeping the
window of its last ``E = 500`` samples, every slot re-evaluated ``r = 1`` time per generation,
``B = (S - C D r) // N``, an initial population of ``S // N``), with another order of the
depth. A slot's fitness and descriptor are the means of its window, its reproducibility ``r = -``
the mean over the descriptor dimensions of the std of the window's descriptors. The rules:

* ``reprod`` (AS-Reprod): each cell keeps its ``D`` most reproducible solutions. The authors'
  version ordered by a buffer of ``N``-sample reproducibilities, which costs ``2 S`` a generation;
  ordering by the reproducibility of the raw window costs exactly ``S``;
* ``weighted`` (AS-Weighted): the ``D`` largest ``f + w r``, ``w = (delta_f + rho) / (delta_r +
  rho)``;
* ``delta`` (AS-Delta): the Delta rule, one solution at a time, the re-evaluated slots first (cell
  by cell, top slot first) and then the offspring in batch order; a solution that takes a slot
  pushes its occupant down, and whatever falls past the last slot is dropped.

The archive is emptied every generation and everything re-inserted, as in Archive-sampling; the
empty slots are charged to the budget and not evaluated. The final archive and the parents are
the top layer (each cell's first slot by the rule).
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from uqd_algos.algorithms.reproducibility_rules import ReproducibilityRule
from uqd_algos.compose import Composition
from uqd_algos.modules.extraction import Extraction

__all__ = ["ArchiveSamplingReproducibilityConfig"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class ArchiveSamplingReproducibilityConfig(ReproducibilityRule):
    """Archive-sampling with a reproducibility-aware order of each cell's depth.

    Attributes:
        depth: Slots per cell ``D``, in the order of the rule.
        num_samples: Evaluations per offspring ``N``, and per initial individual.
        reevaluations: ``r``, evaluations of each stored slot per generation.
        buffer_size: ``E``, samples each slot keeps.
    """

    depth: int = 2
    num_samples: int = 2
    reevaluations: int = 1
    buffer_size: int = 500

    positive_fields = ("depth", "num_samples", "reevaluations", "buffer_size")
    rule_names: ClassVar[dict[str, str]] = {
        "reprod": "archive-sampling-reprod",
        "weighted": "archive-sampling-weighted",
        "delta": "archive-sampling-delta",
    }
    ordered_insertion = "top-k"

    @property
    def composition(self) -> Composition:
        """Extract every slot, ``N`` samples, sample windows, the rule's depth order."""
        return self.modules(
            samples=self.num_samples,
            extraction=Extraction("all", samples=self.reevaluations),
            depth=self.depth,
            estimates="buffer",
            buffer_size=self.buffer_size,
            initial_population="sampling-size",
            **self.rule_modules(),
        )
