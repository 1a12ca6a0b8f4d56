"""The insertion rules of a composition by name, as :data:`~uqd_algos.modules.selection.SELECTIONS`.

See docs/methodology.md: Composing an algorithm. Each rule of :data:`INSERTION_RULES` is
``(plan, key, store, cells, candidates) -> store`` over the rules of
:mod:`uqd_algos.modules.insertion` and :mod:`uqd_algos.modules.pareto`; :func:`insert` applies
a composition's, or the elitist depth rule on its ordering score when it orders by another
score than the fitness (:mod:`~uqd_algos.compose.ordering`).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TYPE_CHECKING

import jax

from uqd_algos.compose import ordering
from uqd_algos.containers import Candidates, CellStore
from uqd_algos.modules import insertion, pareto

if TYPE_CHECKING:
    from uqd_algos.compose.plan import Plan

__all__ = ["INSERTIONS", "INSERTION_RULES", "insert"]

Rule = Callable[["Plan", jax.Array, CellStore, jax.Array, Candidates], CellStore]


def _elitist(plan: Plan, key, store, cells, candidates) -> CellStore:
    return insertion.insert_elitist(store, cells, candidates)


def _top_k(plan: Plan, key, store, cells, candidates) -> CellStore:
    return insertion.insert_top_depth(store, cells, candidates)


def _add_all(plan: Plan, key, store, cells, candidates) -> CellStore:
    return insertion.insert_add_all(store, key, cells, candidates)


def _low_spread(plan: Plan, key, store, cells, candidates) -> CellStore:
    return insertion.insert_low_spread(store, cells, candidates, plan.composition.batch_ties)


def _delta(plan: Plan, key, store, cells, candidates) -> CellStore:
    return insertion.insert_delta(store, cells, candidates, *plan.preference)


def _pareto(plan: Plan, key, store, cells, candidates) -> CellStore:
    return pareto.insert_pareto(store, cells, candidates, plan.composition.overflow)


INSERTION_RULES: dict[str, Rule] = {
    "elitist": _elitist,
    "top-k": _top_k,
    "add-all": _add_all,
    "low-spread": _low_spread,
    "delta": _delta,
    "pareto": _pareto,
}
"""The insertion rules by name: ``(plan, key, store, cells, candidates) -> store``."""

INSERTIONS = tuple(INSERTION_RULES)
"""The names of the insertion rules."""


def insert(
    plan: Plan, key: jax.Array, store: CellStore, cells: jax.Array, candidates: Candidates
) -> CellStore:
    """Inserts ``candidates`` into their ``cells`` by the composition's rule.

    An ordering other than the fitness (with the elitist or top-k insertion) keeps the ``D``
    best by its score (with ``D = 1``, the elitist rule on the score).
    """
    composition = plan.composition
    if composition.ordering != "fitness":
        score = functools.partial(ordering.score, plan)
        return insertion.insert_top_depth(store, cells, candidates, score)
    return INSERTION_RULES[composition.insertion](plan, key, store, cells, candidates)
