"""The order of a cell's slots, and the final archive it gives.

See docs/methodology.md: Composing an algorithm; Performance and reproducibility; MOME-R. The
``ordering`` of a composition is the score its elitist and top-k insertions keep the best of
(:data:`ORDERINGS`); the slot of the largest such score is the cell's top layer, which the
uniform-top selection draws parents from and the final archive keeps (:data:`FINALS`; MOME-R's
archives are the projections of its fronts, :func:`~uqd_algos.modules.pareto.projection_scores`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp

from uqd_algos.containers import CellStore, top_layer
from uqd_algos.modules import pareto
from uqd_envs.metrics import Selector, roulette_selector

if TYPE_CHECKING:
    from uqd_algos.compose.composition import Composition
    from uqd_algos.compose.plan import Plan

__all__ = ["FINALS", "ORDERINGS", "final_archive", "metric_selector", "score", "top_score"]

ORDERINGS = ("fitness", "reproducibility", "weighted")
"""What the elitist and top-k insertions keep the best of."""
FINALS = ("top-layer", "roulette", "preference", "fitness", "reproducibility")
"""The final archives: the top layer, Deep-Grid's in-cell draw, MOME-R's three projections."""


def score(plan: Plan, slots: Any) -> jax.Array:
    """The ordering score of slots or candidates (``-inf`` where empty).

    ``r`` for ``"reproducibility"``; ``f + w r`` with ``w = (delta_f + rho) / (delta_r + rho)``
    for ``"weighted"``.
    """
    composition = plan.composition
    reproducibility = slots.extra["reproducibility"]
    filled = slots.fitness > -jnp.inf
    if composition.ordering == "reproducibility":
        return jnp.where(filled, reproducibility, -jnp.inf)
    delta_f, delta_r = plan.preference
    weight = (delta_f + composition.rho) / (delta_r + composition.rho)
    return slots.fitness + weight * jnp.where(filled, reproducibility, 0.0)


def top_score(plan: Plan, slots: CellStore) -> jax.Array:
    """The slots' order inside a cell ``(C, D)``: the top layer is its argmax."""
    composition = plan.composition
    if composition.ordering != "fitness":
        return score(plan, slots)
    if composition.insertion == "delta":  # the walk keeps the top layer in the first slot
        return jnp.where(slots.occupancy, -jnp.arange(plan.depth, dtype=jnp.float32), -jnp.inf)
    return slots.fitness


def final_archive(plan: Plan, store: CellStore):
    """The final archive of one solution per cell: the top layer, or a front's projection."""
    final = plan.composition.final
    if final in pareto.PROJECTIONS:
        return top_layer(store, lambda s: pareto.projection_scores(s, final, plan.preference))
    return top_layer(store, lambda s: top_score(plan, s))


def metric_selector(composition: Composition) -> Selector | None:
    """The in-cell selector of the corrected metrics: Deep-Grid's roulette, or ``None``."""
    return roulette_selector if composition.final == "roulette" else None
