"""MOME-R: performance and reproducibility chosen after the run (docs/methodology.md: MOME-R).

Multi-objective MAP-Elites over ``(f, r)``, the mean fitness and the reproducibility (``r = -``
the mean over the descriptor dimensions of the std of the descriptor samples) of each offspring's
``N = 32`` samples, ``B = S // N``, no re-evaluation. Each cell holds a Pareto front of at most
``P = 50`` members. A parent is a uniform member of a uniform filled cell, or, in the biased
variant (``crowding=True``), a member drawn in proportion to its crowding distance in the front;
a full front then keeps the ``P`` largest crowding distances instead of its oldest members.

The preference is given after the run: the final archive holds, per cell, the member of the
largest ``f + (delta_f / delta_r) r`` (``projection="preference"``, the task's preference unless
the config gives one), of the largest ``f`` (``"fitness"``: MOME-R-fit) or of the largest ``r``
(``"reproducibility"``: MOME-R-reprod), at its mean descriptor with its mean fitness.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

from uqd_algos.compose import Composed, Composition
from uqd_algos.modules import pareto

__all__ = ["MomeReproducibilityConfig"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class MomeReproducibilityConfig(Composed):
    """MOME-R.

    Attributes:
        front_size: ``P``, the most members a cell's front holds.
        num_samples: Evaluations per offspring ``N``.
        crowding: The biased variant: parents by crowding distance, and a full front keeps the
            largest crowding distances (otherwise its oldest members).
        projection: The final archive: ``"preference"``, ``"fitness"`` or ``"reproducibility"``.
        preference: ``(delta_f, delta_r)`` of the preference projection; ``None`` takes the
            task's.
    """

    front_size: int = 50
    num_samples: int = 32
    crowding: bool = False
    projection: Literal["preference", "fitness", "reproducibility"] = "preference"
    preference: tuple[float, float] | None = None

    positive_fields = ("front_size", "num_samples")
    name = "mome-r"

    def __post_init__(self) -> None:
        if self.projection not in pareto.PROJECTIONS:
            raise ValueError(
                f"projection must be one of {pareto.PROJECTIONS}, got {self.projection!r}"
            )
        if not isinstance(self.crowding, bool):
            raise TypeError(f"crowding must be a bool, got {self.crowding!r}")
        super().__post_init__()

    @property
    def composition(self) -> Composition:
        """Uniform-member (or crowding) selection, ``N`` samples, Pareto fronts of ``P``."""
        return self.modules(
            selection="crowding" if self.crowding else "uniform-member",
            samples=self.num_samples,
            depth=self.front_size,
            insertion="pareto",
            overflow="crowding" if self.crowding else "first",
            final=self.projection,
            preference=self.preference,
        )
