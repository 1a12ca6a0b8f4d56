"""Parent selection: which stored solutions the variation operator starts from.

See docs/methodology.md: Composing an algorithm.

Every rule first draws cells uniformly among the filled ones (:func:`select_cells`), then a slot
inside each: the best one (:func:`select_best`, the top layer; MAP-Elites, Archive-sampling,
Extract-ME), Deep-Grid's in-cell roulette (:func:`select_roulette`) or a uniform filled slot
(:func:`select_member`, MOME-R) or a front member drawn by crowding distance
(:func:`select_crowding`, MOME-R's biased variant).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from uqd_algos.containers import CellStore
from uqd_algos.modules.pareto import crowding_distances
from uqd_envs.metrics import roulette_selector

__all__ = [
    "SELECTIONS",
    "select_best",
    "select_cells",
    "select_crowding",
    "select_member",
    "select_roulette",
]


def select_cells(key: jax.Array, store: CellStore, num: int) -> jax.Array:
    """``num`` cells drawn uniformly, with replacement, among the filled ones (``O(num + C)``).

    An empty store gives cell 0 (its empty slot then yields a zero genotype).
    """
    filled = jnp.any(store.occupancy, axis=1)
    (indices,) = jnp.nonzero(filled, size=filled.shape[0], fill_value=0)
    count = jnp.maximum(jnp.sum(filled), 1)
    return indices[jax.random.randint(key, (num,), 0, count)]


def select_best(
    key: jax.Array,
    store: CellStore,
    num: int,
    score: Callable[[CellStore], jax.Array] | None = None,
) -> jax.Array:
    """``num`` parents: uniform filled cells, then each cell's best slot. ``(num, G)``.

    Args:
        key: PRNG key.
        store: The container.
        num: Parents drawn.
        score: The slots' ordering score ``(C, D)``; ``None`` takes the fitness (the top layer
            of a container ordered by another score is its best slot by that score).
    """
    cells = select_cells(key, store, num)
    values = store.fitness if score is None else score(store)
    best = jnp.argmax(values[cells], axis=1)
    return store.genotypes[cells, best]


def select_member(key: jax.Array, store: CellStore, num: int) -> jax.Array:
    """``num`` parents: uniform filled cells, then a uniform filled slot of each. ``(num, G)``.

    MOME-R's selection: a uniform member of a uniform front.
    """
    cell_key, slot_key = jax.random.split(key)
    cells = select_cells(cell_key, store, num)
    logits = jnp.where(store.occupancy[cells], 0.0, -jnp.inf)
    slots = jax.random.categorical(slot_key, logits, axis=1)
    return store.genotypes[cells, slots]


def select_roulette(key: jax.Array, store: CellStore, num: int) -> jax.Array:
    """``num`` parents: uniform filled cells, then Deep-Grid's in-cell roulette. ``(num, G)``."""
    cell_key, slot_key = jax.random.split(key)
    cells = select_cells(cell_key, store, num)
    slot_keys = jax.random.split(slot_key, num)
    slots = jax.vmap(lambda k, f: roulette_selector(k, f, 1)[0])(slot_keys, store.fitness[cells])
    return store.genotypes[cells, slots]


def select_crowding(key: jax.Array, store: CellStore, num: int) -> jax.Array:
    """``num`` parents: uniform filled cells, then a member drawn by crowding distance.

    A member's weight is its crowding distance in its front; the two ends (``+inf``) weigh as
    the largest finite distance of the front, and a front whose weights are all 0 or infinite
    (at most two members) is drawn uniformly. ``(num, G)``.
    """
    cell_key, slot_key = jax.random.split(key)
    cells = select_cells(cell_key, store, num)
    fronts = jax.tree_util.tree_map(lambda x: x[cells], store)
    filled = fronts.fitness > -jnp.inf
    objectives = jnp.stack([fronts.fitness, fronts.extra["reproducibility"]], axis=-1)
    distance = jax.vmap(crowding_distances)(objectives, filled)
    finite = jnp.isfinite(distance)
    largest = jnp.max(jnp.where(finite, distance, 0.0), axis=1, keepdims=True)
    weight = jnp.where(filled, jnp.where(finite, distance, largest), 0.0)
    weight = jnp.where(jnp.sum(weight, axis=1, keepdims=True) > 0, weight, filled)
    logits = jnp.where(weight > 0, jnp.log(jnp.where(weight > 0, weight, 1.0)), -jnp.inf)
    slots = jax.random.categorical(slot_key, logits, axis=1)
    return store.genotypes[cells, slots]


SELECTIONS = {
    "uniform-top": select_best,
    "roulette": select_roulette,
    "uniform-member": select_member,
    "crowding": select_crowding,
}
"""The parent selections by name: ``(key, store, num) -> genotypes (num, G)``."""
