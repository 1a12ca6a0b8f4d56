"""MAP-Elites for performance and reproducibility: ME-Sampling-Reprod, ME-Weighted, ME-Delta.

See docs/methodology.md: Performance and reproducibility.

One elite per cell, each offspring evaluated ``N = 32`` times (``B = S / N``), no
re-evaluation: MAP-Elites-sampling with another rule for who keeps a cell. A solution's
reproducibility is ``r = -`` the mean over the descriptor dimensions of the (population) std of
its ``N`` descriptor samples; its fitness and descriptor are the means. The rules:

* ``reprod`` (ME-Sampling-Reprod): the most reproducible solution keeps the cell (its stored
  fitness stays the mean fitness, so the uncorrected metrics keep their meaning);
* ``weighted`` (ME-Weighted): the largest ``f + w r``, ``w = (delta_f + rho) / (delta_r + rho)``;
* ``delta`` (ME-Delta): the Delta rule, one offspring at a time in batch order
  (:func:`uqd_algos.modules.insertion.delta_rule`).

``(delta_f, delta_r)`` is the task's declared preference unless the config gives one.
"""

from __future__ import annotations

import dataclasses
from typing import ClassVar

from uqd_algos.algorithms.reproducibility_rules import ReproducibilityRule
from uqd_algos.compose import Composition

__all__ = ["MapElitesReproducibilityConfig"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class MapElitesReproducibilityConfig(ReproducibilityRule):
    """MAP-Elites-sampling with a reproducibility-aware rule for the cell's elite.

    Attributes:
        num_samples: Evaluations per offspring ``N``.
    """

    num_samples: int = 32

    positive_fields = ("num_samples",)
    rule_names: ClassVar[dict[str, str]] = {
        "reprod": "map-elites-sampling-reprod",
        "weighted": "map-elites-weighted",
        "delta": "map-elites-delta",
    }
    ordered_insertion = "elitist"

    @property
    def composition(self) -> Composition:
        """Uniform-top selection, ``N`` samples, no extraction, ``D = 1``, the rule's insertion."""
        return self.modules(samples=self.num_samples, **self.rule_modules())
