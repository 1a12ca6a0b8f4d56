"""One cell store, several insertion rules.

See docs/methodology.md: MAP-Elites; Deep-Grid; Elitist depth container.

A :class:`CellStore` holds ``D`` slots per cell (``D = 1`` for MAP-Elites). The insertion rules
are pure functions returning a new store:

* :func:`insert_elitist`: MAP-Elites, single depth (the best candidate replaces the elite if it is
  strictly better);
* :func:`insert_top_depth`: elitist depth-``D`` with evaluation counts: each cell keeps its ``D``
  best solutions among old and new, sorted best first (the container of Archive-sampling and
  Parallel-Adaptive-Sampling; with ``D = 1`` it is :func:`insert_elitist`);
* :func:`insert_add_all`: Deep-Grid's rule: every valid newcomer is written, at most ``D`` per
  cell per batch, into the cell's empty slots first and then over randomly chosen occupants.

Selection helpers draw cells uniformly among the filled ones, and then the best slot
(:func:`select_best`) or Deep-Grid's in-cell roulette (:func:`select_roulette`).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from uqd_envs import archive
from uqd_envs.metrics import roulette_selector

__all__ = [
    "CellStore",
    "empty_store",
    "top_layer",
    "insert_elitist",
    "insert_top_depth",
    "insert_add_all",
    "select_cells",
    "select_best",
    "select_roulette",
]


class CellStore(NamedTuple):
    """``C`` cells of ``D`` slots each (a pytree).

    Attributes:
        genotypes: float32 ``(C, D, G)``.
        fitness: float32 ``(C, D)``; ``-inf`` in empty slots. For Archive-sampling and PAS, the
            running mean over every evaluation the solution received.
        descriptors: float32 ``(C, D, d)``; the running mean likewise.
        counts: int32 ``(C, D)`` evaluations behind each slot's estimate; 0 when empty.
    """

    genotypes: jax.Array
    fitness: jax.Array
    descriptors: jax.Array
    counts: jax.Array

    @property
    def occupancy(self) -> jax.Array:
        """Filled slots, bool ``(C, D)``."""
        return self.fitness > -jnp.inf

    @property
    def num_cells(self) -> int:
        """Number of cells ``C``."""
        return self.fitness.shape[0]

    @property
    def depth(self) -> int:
        """Slots per cell ``D``."""
        return self.fitness.shape[1]


def empty_store(num_cells: int, depth: int, genotype_size: int, descriptor_size: int) -> CellStore:
    """A store with every slot empty."""
    return CellStore(
        genotypes=jnp.zeros((num_cells, depth, genotype_size), jnp.float32),
        fitness=jnp.full((num_cells, depth), -jnp.inf, jnp.float32),
        descriptors=jnp.zeros((num_cells, depth, descriptor_size), jnp.float32),
        counts=jnp.zeros((num_cells, depth), jnp.int32),
    )


def top_layer(store: CellStore) -> archive.Archive:
    """The best slot of every cell, as a single-depth :class:`~uqd_envs.archive.Archive`."""
    best = jnp.argmax(store.fitness, axis=1)

    def take(x):
        return jnp.take_along_axis(x, best.reshape((-1, 1) + (1,) * (x.ndim - 2)), axis=1)[:, 0]

    return archive.Archive(
        genotypes=take(store.genotypes),
        fitness=take(store.fitness),
        descriptors=take(store.descriptors),
    )


def _valid(store: CellStore, cells, fitness, descriptors) -> jax.Array:
    return (
        jnp.isfinite(fitness)
        & jnp.all(jnp.isfinite(descriptors), axis=-1)
        & (cells >= 0)
        & (cells < store.num_cells)
    )


def insert_elitist(store: CellStore, cells, genotypes, fitness, descriptors, counts) -> CellStore:
    """MAP-Elites insertion into a single-depth store (see :func:`uqd_envs.archive.insert_elitist`).

    Args:
        store: A store with ``D = 1``.
        cells: int32 ``(B,)`` cell of each candidate.
        genotypes: float32 ``(B, G)``.
        fitness: float32 ``(B,)``.
        descriptors: float32 ``(B, d)``.
        counts: int32 ``(B,)`` evaluations behind each candidate's estimate.
    """
    flat = archive.Archive(store.genotypes[:, 0], store.fitness[:, 0], store.descriptors[:, 0])
    # the counts ride along as an extra gene so that they follow the winner
    extended = archive.Archive(
        jnp.concatenate([flat.genotypes, store.counts[:, :1].astype(jnp.float32)], axis=1),
        flat.fitness,
        flat.descriptors,
    )
    candidates = jnp.concatenate([genotypes, counts[:, None].astype(jnp.float32)], axis=1)
    updated = archive.insert_elitist(extended, cells, candidates, fitness, descriptors)
    return CellStore(
        genotypes=updated.genotypes[:, None, :-1],
        fitness=updated.fitness[:, None],
        descriptors=updated.descriptors[:, None],
        counts=updated.genotypes[:, -1:].astype(jnp.int32),
    )


def _rank_in_cell(cells: jax.Array, order: jax.Array) -> tuple[jax.Array, jax.Array]:
    """For candidates sorted by ``order`` (cells grouped), each one's rank inside its cell."""
    sorted_cells = cells[order]
    first = jnp.searchsorted(sorted_cells, sorted_cells, side="left")
    return sorted_cells, jnp.arange(cells.shape[0]) - first


def insert_top_depth(store: CellStore, cells, genotypes, fitness, descriptors, counts) -> CellStore:
    """Elitist depth-``D`` insertion: every cell keeps its ``D`` best among old and new.

    The result is sorted best first inside each cell (slot 0 is the elite). Ties keep the
    incumbents, then the lowest batch index, so the rule is deterministic. Invalid candidates
    (non-finite fitness or descriptor) are dropped.

    Args:
        store: The store.
        cells: int32 ``(B,)``.
        genotypes: float32 ``(B, G)``.
        fitness: float32 ``(B,)`` the candidates' estimates.
        descriptors: float32 ``(B, d)``.
        counts: int32 ``(B,)`` evaluations behind each estimate.
    """
    num_cells, depth = store.fitness.shape
    batch = fitness.shape[0]
    valid = _valid(store, cells, fitness, descriptors)
    fitness = jnp.where(valid, fitness, -jnp.inf)
    cells = jnp.where(valid, cells, num_cells)  # invalid candidates sort last, then drop
    index = jnp.arange(batch)
    order = jnp.lexsort((index, -fitness, cells))  # by cell, best first, then batch order
    sorted_cells, rank = _rank_in_cell(cells, order)
    keep = (sorted_cells < num_cells) & (rank < depth)
    row = jnp.where(keep, sorted_cells, num_cells)  # out of range: dropped by the scatter
    slot = jnp.where(keep, rank, 0)

    def scatter(buffer, values):
        return buffer.at[row, slot].set(values[order], mode="drop")

    new = CellStore(
        genotypes=scatter(jnp.zeros_like(store.genotypes), genotypes),
        fitness=scatter(jnp.full_like(store.fitness, -jnp.inf), fitness),
        descriptors=scatter(jnp.zeros_like(store.descriptors), descriptors),
        counts=scatter(jnp.zeros_like(store.counts), counts),
    )
    both = jax.tree_util.tree_map(lambda old, fresh: jnp.concatenate([old, fresh], 1), store, new)
    _, best = jax.lax.top_k(both.fitness, depth)  # ties: lower index, so incumbents first
    return jax.tree_util.tree_map(
        lambda x: jnp.take_along_axis(x, best.reshape(best.shape + (1,) * (x.ndim - 2)), 1),
        both,
    )


def insert_add_all(
    store: CellStore, key: jax.Array, cells, genotypes, fitness, descriptors, counts
) -> CellStore:
    """Deep-Grid's add-all insertion, without any fitness comparison.

    See docs/methodology.md: Deep-Grid.

    The ``k``-th valid newcomer of a cell in batch order (``k < D``; later ones are dropped) is
    written into the ``k``-th slot of the cell's slot order: its empty slots first, then its
    filled slots in a uniformly random order (drawn per cell from ``key``).

    Args:
        store: The store.
        key: PRNG key for the slot orders.
        cells: int32 ``(B,)``.
        genotypes: float32 ``(B, G)``.
        fitness: float32 ``(B,)``.
        descriptors: float32 ``(B, d)``.
        counts: int32 ``(B,)``.
    """
    num_cells, depth = store.fitness.shape
    valid = _valid(store, cells, fitness, descriptors)
    cells = jnp.where(valid, cells, num_cells)
    order = jnp.argsort(cells, stable=True)  # cells grouped, batch order inside a cell
    sorted_cells, occurrence = _rank_in_cell(cells, order)
    keep = (sorted_cells < num_cells) & (occurrence < depth)
    priority = jnp.where(store.occupancy, jax.random.uniform(key, store.fitness.shape), -1.0)
    slot_order = jnp.argsort(priority, axis=1)  # empty (-1) first, then a random permutation
    row = jnp.where(keep, sorted_cells, num_cells)
    slot = slot_order[jnp.minimum(row, num_cells - 1), jnp.where(keep, occurrence, 0)]

    def write(buffer, values):
        return buffer.at[row, slot].set(values[order], mode="drop")

    return CellStore(
        genotypes=write(store.genotypes, genotypes),
        fitness=write(store.fitness, fitness),
        descriptors=write(store.descriptors, descriptors),
        counts=write(store.counts, counts),
    )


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
