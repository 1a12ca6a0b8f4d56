"""Extraction: which stored solutions are re-evaluated each generation, and how many.

See docs/methodology.md: Composing an algorithm; Archive-sampling; Extract-MAP-Elites.

* ``"none"``: nothing is re-evaluated (MAP-Elites, Deep-Grid and their sampling variants).
* ``"all"``: every one of the ``C * D`` slots, each generation (Archive-sampling, PAS). The
  budget charges all of them; the empty ones are masked, not evaluated.
* ``"rank-weighted"``: ``B_x = min(floor(p S), cap) // r`` occupied slots drawn archive-wide
  without replacement, with weight ``w(k)`` for the slot of rank ``k`` in its cell
  (Extract-MAP-Elites: ``e^-k``). With fewer occupied slots than ``B_x``, all of them are drawn
  and the surplus evaluations go to offspring.

Extracted solutions leave the container, are evaluated ``r`` times more and re-enter it with the
offspring; solutions not extracted keep their estimates.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import jax
import jax.numpy as jnp

from uqd_algos.containers import CellStore
from uqd_algos.core import check_int

__all__ = ["Extraction", "RANK_WEIGHTS", "extract"]

RANK_WEIGHTS = ("exponential", "harmonic", "linear", "uniform")


@dataclasses.dataclass(frozen=True)
class Extraction:
    """The extraction module (its ``kind`` may be given by position, the rest by keyword).

    Attributes:
        kind: ``"none"``, ``"all"`` or ``"rank-weighted"``.
        samples: ``r``, evaluations of each extracted solution per generation.
        share: ``p``, the share of ``S`` spent on extracted solutions (``"rank-weighted"``).
        cap: The most evaluations spent on them per generation (``"rank-weighted"``).
        weights: The rank weight, ``"exponential"`` (``e^-k``), ``"harmonic"`` (``1/(k+1)``),
            ``"linear"`` (``D - k``) or ``"uniform"``.
    """

    kind: Literal["none", "all", "rank-weighted"] = "none"
    _: dataclasses.KW_ONLY
    samples: int = 1
    share: float = 0.25
    cap: int = 2048
    weights: Literal["exponential", "harmonic", "linear", "uniform"] = "exponential"

    def __post_init__(self) -> None:
        if self.kind not in ("none", "all", "rank-weighted"):
            raise ValueError(
                f"extraction kind must be 'none', 'all' or 'rank-weighted', got {self.kind!r}"
            )
        check_int("extraction samples", self.samples)
        if not (isinstance(self.share, (int, float)) and 0 < self.share < 1):
            raise ValueError(f"extraction share must be in (0, 1), got {self.share!r}")
        check_int("extraction cap", self.cap)
        if self.weights not in RANK_WEIGHTS:
            raise ValueError(
                f"extraction weights must be one of {list(RANK_WEIGHTS)}, got {self.weights!r}"
            )

    def evaluations(self, sampling_size: int, num_slots: int) -> int:
        """Evaluations reserved for extraction per generation: 0, ``C D r`` or ``S_x``."""
        if self.kind == "none":
            return 0
        if self.kind == "all":
            return num_slots * self.samples
        return min(math.floor(self.share * sampling_size), self.cap)

    def size(self, sampling_size: int, num_slots: int) -> int:
        """Extraction entries per generation: 0, ``C * D`` or ``B_x = S_x // r``."""
        return self.evaluations(sampling_size, num_slots) // self.samples


def rank_weights(depth: int, weights: str) -> jax.Array:
    """``(D,)`` the weight of each in-cell rank ``k = 0 .. D - 1``."""
    rank = jnp.arange(depth, dtype=jnp.float32)
    return {
        "exponential": jnp.exp(-rank),
        "harmonic": 1.0 / (rank + 1.0),
        "linear": depth - rank,
        "uniform": jnp.ones_like(rank),
    }[weights]


def extract(
    key: jax.Array, extraction: Extraction, store: CellStore, size: int
) -> tuple[jax.Array, jax.Array]:
    """The slots extracted this generation.

    Args:
        key: PRNG key (used by ``"rank-weighted"``).
        extraction: The module.
        store: The container; each cell sorted best first (slot ``k`` has rank ``k``).
        size: :meth:`Extraction.size`.

    Returns:
        ``(slots (size,), valid (size,))``: flat slot indices ``cell * D + k`` and which of
        them are real extractions (occupied slots, listed first for ``"rank-weighted"``).
    """
    occupied = store.occupancy.reshape(-1)
    if extraction.kind == "all":
        return jnp.arange(occupied.shape[0]), occupied
    weight = jnp.tile(rank_weights(store.depth, extraction.weights), store.num_cells)
    logits = jnp.where(occupied, jnp.log(weight), -jnp.inf)
    # Gumbel top-k: a draw without replacement with probabilities proportional to the weights
    perturbed = logits + jax.random.gumbel(key, logits.shape)
    drawn, slots = jax.lax.top_k(perturbed, size)
    return slots, drawn > -jnp.inf
