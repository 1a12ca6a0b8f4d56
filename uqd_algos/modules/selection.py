"""Parent selection: which stored solutions the variation operator starts from.

See docs/methodology.md: Composing an algorithm.

Every rule first draws cells uniformly among the filled ones (:func:`select_cells`), then a slot
inside each: the best one (:func:`select_best`, the top layer; MAP-Elites, Archive-sampling,
Extract-ME) or Deep-Grid's in-cell roulette (:func:`select_roulette`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from uqd_algos.containers import CellStore
from uqd_envs.metrics import roulette_selector

__all__ = ["SELECTIONS", "select_cells", "select_best", "select_roulette"]


def select_cells(key: jax.Array, store: CellStore, num: int) -> jax.Array:
    """``num`` cells drawn uniformly, with replacement, among the filled ones (``O(num + C)``).

    An empty store gives cell 0 (its empty slot then yields a zero genotype).
    """
    filled = jnp.any(store.occupancy, axis=1)
    (indices,) = jnp.nonzero(filled, size=filled.shape[0], fill_value=0)
    count = jnp.maximum(jnp.sum(filled), 1)
    return indices[jax.random.randint(key, (num,), 0, count)]


def select_best(key: jax.Array, store: CellStore, num: int) -> jax.Array:
    """``num`` parents: uniform filled cells, then each cell's best slot. ``(num, G)``."""
    cells = select_cells(key, store, num)
    best = jnp.argmax(store.fitness[cells], axis=1)
    return store.genotypes[cells, best]


def select_roulette(key: jax.Array, store: CellStore, num: int) -> jax.Array:
    """``num`` parents: uniform filled cells, then Deep-Grid's in-cell roulette. ``(num, G)``."""
    cell_key, slot_key = jax.random.split(key)
    cells = select_cells(cell_key, store, num)
    slot_keys = jax.random.split(slot_key, num)
    slots = jax.vmap(lambda k, f: roulette_selector(k, f, 1)[0])(slot_keys, store.fitness[cells])
    return store.genotypes[cells, slots]


SELECTIONS = {"uniform-top": select_best, "roulette": select_roulette}
"""The parent selections by name: ``(key, store, num) -> genotypes (num, G)``."""
