"""The three rules of the performance-reproducibility algorithms, shared by their configs.

See docs/methodology.md: Performance and reproducibility.

``reprod`` orders by reproducibility, ``weighted`` by ``f + w r`` and ``delta`` inserts by the
Delta rule; :class:`ReproducibilityRule` checks a config's ``rule``, names the config after it
and gives the modules it sets (ordering, insertion and the preference).
"""

from __future__ import annotations

import dataclasses
from typing import Any, ClassVar, Literal

from uqd_algos.compose import Composed

__all__ = ["RULES", "ReproducibilityRule"]

RULES = ("reprod", "weighted", "delta")
_ORDERINGS = {"reprod": "reproducibility", "weighted": "weighted", "delta": "fitness"}


@dataclasses.dataclass(frozen=True, kw_only=True)
class ReproducibilityRule(Composed):
    """Base of the composed configs with a ``rule``, a ``preference`` and a ``rho``.

    A subclass gives ``rule_names``, the registry name of each rule, and ``ordered_insertion``,
    the insertion of the ``reprod`` and ``weighted`` orderings (``"elitist"`` for one slot per
    cell, ``"top-k"`` for a depth).

    Attributes:
        rule: ``"reprod"``, ``"weighted"`` or ``"delta"`` (see the config's module docstring).
        preference: ``(delta_f, delta_r)``; ``None`` takes the task's.
        rho: ``rho`` of the weighted rule's ``w``.
    """

    rule: Literal["reprod", "weighted", "delta"] = "weighted"
    preference: tuple[float, float] | None = None
    rho: float = 1e-4

    rule_names: ClassVar[dict[str, str]]
    ordered_insertion: ClassVar[str]

    def __post_init__(self) -> None:
        if self.rule not in RULES:
            raise ValueError(f"rule must be one of {RULES}, got {self.rule!r}")
        super().__post_init__()

    @property
    def name(self) -> str:
        """The registry name of this rule."""
        return self.rule_names[self.rule]

    def rule_modules(self) -> dict[str, Any]:
        """The ordering, insertion, preference and ``rho`` modules of this rule."""
        return {
            "ordering": _ORDERINGS[self.rule],
            "insertion": "delta" if self.rule == "delta" else self.ordered_insertion,
            "preference": self.preference,
            "rho": self.rho,
        }
