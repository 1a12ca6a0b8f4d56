"""Insertion rules: how a batch of candidates enters the container (the depth ordering).

See docs/methodology.md: MAP-Elites; Deep-Grid; Elitist depth container; MAP-Elites-Low-Spread.

Each rule is a pure function ``(store, cells, candidates) -> store`` (Deep-Grid's also takes a
key); everything a slot holds, its :attr:`~uqd_algos.containers.CellStore.extra` fields
included, moves with it:

* :func:`insert_elitist`: MAP-Elites, single depth (the best candidate replaces the elite if it is
  strictly better);
* :func:`insert_top_depth`: the elitist depth-``D`` rule: each cell keeps its ``D`` best solutions
  among old and new by an ordering score (fitness unless told otherwise), sorted best first, so
  slot 0 is the top layer (Archive-sampling, Parallel-Adaptive-Sampling, Extract-ME; with
  ``D = 1`` it is :func:`insert_elitist`);
* :func:`insert_add_all`: Deep-Grid's rule: every valid newcomer is written, at most ``D`` per
  cell per batch, into the cell's empty slots first and then over randomly chosen occupants;
* :func:`insert_low_spread`: MAP-Elites-Low-Spread's rule: the elitist rule among the
  candidates whose descriptor spread is not larger than the elite's.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable
from typing import Literal

import jax
import jax.numpy as jnp

from uqd_algos.containers import Candidates, CellStore, empty_like
from uqd_envs import archive

__all__ = [
    "delta_rule",
    "insert_add_all",
    "insert_delta",
    "insert_elitist",
    "insert_low_spread",
    "insert_top_depth",
]


def _valid(store: CellStore, cells, candidates: Candidates) -> jax.Array:
    return (
        jnp.isfinite(candidates.fitness)
        & jnp.all(jnp.isfinite(candidates.descriptors), axis=-1)
        & (cells >= 0)
        & (cells < store.num_cells)
    )


def _rank_in_cell(cells: jax.Array, order: jax.Array) -> tuple[jax.Array, jax.Array]:
    """For candidates sorted by ``order`` (cells grouped), each one's rank inside its cell."""
    sorted_cells = cells[order]
    first = jnp.searchsorted(sorted_cells, sorted_cells, side="left")
    return sorted_cells, jnp.arange(cells.shape[0]) - first


def insert_elitist(store: CellStore, cells: jax.Array, candidates: Candidates) -> CellStore:
    """MAP-Elites insertion into a single-depth store (see :func:`uqd_envs.archive.insert_elitist`).

    Args:
        store: A store with ``D = 1``.
        cells: int32 ``(B,)`` cell of each candidate.
        candidates: The batch, with the evaluation count (and any extra field) of each.
    """
    # the counts and the extra fields ride along as extra genes so that they follow the winner
    riders = [store.counts[:, :1]] + [
        leaf.reshape(leaf.shape[0], -1) for leaf in jax.tree_util.tree_leaves(store.extra)
    ]
    incoming = [candidates.counts[:, None]] + [
        leaf.reshape(leaf.shape[0], -1) for leaf in jax.tree_util.tree_leaves(candidates.extra)
    ]
    genes = store.genotypes.shape[-1]
    extended = archive.Archive(
        jnp.concatenate([store.genotypes[:, 0]] + [r.astype(jnp.float32) for r in riders], 1),
        store.fitness[:, 0],
        store.descriptors[:, 0],
    )
    batch = jnp.concatenate([candidates.genotypes] + [r.astype(jnp.float32) for r in incoming], 1)
    updated = archive.insert_elitist(
        extended, cells, batch, candidates.fitness, candidates.descriptors
    )
    columns = updated.genotypes[:, genes:]
    pieces = jnp.split(columns, list(itertools.accumulate(r.shape[1] for r in riders))[:-1], 1)
    leaves, treedef = jax.tree_util.tree_flatten(store.extra)
    extra = jax.tree_util.tree_unflatten(
        treedef,
        [
            p.reshape(leaf.shape).astype(leaf.dtype)
            for p, leaf in zip(pieces[1:], leaves, strict=True)
        ],
    )
    return CellStore(
        genotypes=updated.genotypes[:, None, :genes],
        fitness=updated.fitness[:, None],
        descriptors=updated.descriptors[:, None],
        counts=pieces[0].astype(jnp.int32),
        extra=extra,
    )


def insert_top_depth(
    store: CellStore,
    cells: jax.Array,
    candidates: Candidates,
    score: Callable[[CellStore | Candidates], jax.Array] | None = None,
) -> CellStore:
    """Elitist depth-``D`` insertion: every cell keeps its ``D`` best among old and new.

    The result is sorted best first inside each cell (slot 0 is the top layer). Ties keep the
    incumbents, then the lowest batch index, so the rule is deterministic. Invalid candidates
    (non-finite fitness or descriptor) are dropped.

    Args:
        store: The store.
        cells: int32 ``(B,)``.
        candidates: The batch and its estimates.
        score: The ordering score of a store's slots ``(C, D)`` or of candidates ``(B,)``;
            ``None`` orders by fitness. An empty slot must score ``-inf``.
    """
    score = score or (lambda slots: slots.fitness)
    num_cells, depth = store.fitness.shape
    batch = candidates.fitness.shape[0]
    valid = _valid(store, cells, candidates)
    ranking = jnp.where(valid, score(candidates), -jnp.inf)
    cells = jnp.where(valid, cells, num_cells)  # invalid candidates sort last, then drop
    index = jnp.arange(batch)
    order = jnp.lexsort((index, -ranking, cells))  # by cell, best first, then batch order
    sorted_cells, rank = _rank_in_cell(cells, order)
    keep = (sorted_cells < num_cells) & (rank < depth)
    row = jnp.where(keep, sorted_cells, num_cells)  # out of range: dropped by the scatter
    slot = jnp.where(keep, rank, 0)
    new = jax.tree_util.tree_map(
        lambda buffer, values: buffer.at[row, slot].set(values[order], mode="drop"),
        empty_like(store),
        CellStore(*candidates),
    )
    both = jax.tree_util.tree_map(lambda old, fresh: jnp.concatenate([old, fresh], 1), store, new)
    _, best = jax.lax.top_k(score(both), depth)  # ties: lower index, so incumbents first
    return jax.tree_util.tree_map(
        lambda x: jnp.take_along_axis(x, best.reshape(best.shape + (1,) * (x.ndim - 2)), 1),
        both,
    )


def insert_add_all(
    store: CellStore, key: jax.Array, cells: jax.Array, candidates: Candidates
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
        candidates: The batch and its estimates.
    """
    num_cells, depth = store.fitness.shape
    valid = _valid(store, cells, candidates)
    cells = jnp.where(valid, cells, num_cells)
    order = jnp.argsort(cells, stable=True)  # cells grouped, batch order inside a cell
    sorted_cells, occurrence = _rank_in_cell(cells, order)
    keep = (sorted_cells < num_cells) & (occurrence < depth)
    priority = jnp.where(store.occupancy, jax.random.uniform(key, store.fitness.shape), -1.0)
    slot_order = jnp.argsort(priority, axis=1)  # empty (-1) first, then a random permutation
    row = jnp.where(keep, sorted_cells, num_cells)
    slot = slot_order[jnp.minimum(row, num_cells - 1), jnp.where(keep, occurrence, 0)]
    return jax.tree_util.tree_map(
        lambda buffer, values: buffer.at[row, slot].set(values[order], mode="drop"),
        store,
        CellStore(*candidates),
    )


def insert_low_spread(
    store: CellStore,
    cells: jax.Array,
    candidates: Candidates,
    ties: Literal["fittest", "last"] = "fittest",
) -> CellStore:
    """MAP-Elites-Low-Spread insertion (Mace et al. 2023) into a single-depth store.

    See docs/methodology.md: MAP-Elites-Low-Spread.

    A candidate may replace the elite of its cell iff its mean fitness is strictly higher and
    its spread is not larger (an empty cell has spread ``+inf``). Among the candidates of one
    cell that may, ``ties="fittest"`` keeps the one with the largest mean fitness (ties: the
    lowest batch index); ``ties="last"`` keeps the last in batch order, what QDax's scatter does
    on a CPU.

    Args:
        store: A store with ``D = 1`` whose ``extra`` is ``{"spread": (C, 1)}``.
        cells: int32 ``(B,)`` the modal cell of each candidate.
        candidates: The batch; ``extra`` is ``{"spread": (B,)}``.
        ties: Which of several candidates of one cell wins.
    """
    inside = jnp.clip(cells, 0, store.num_cells - 1)
    occupied = store.occupancy[inside, 0]
    stored = jnp.where(occupied, store.extra["spread"][inside, 0], jnp.inf)
    eligible = candidates.extra["spread"] <= stored
    if ties == "fittest":
        fitness = jnp.where(eligible, candidates.fitness, -jnp.inf)
        return insert_elitist(store, cells, candidates._replace(fitness=fitness))
    elite = jnp.where(occupied, store.fitness[inside, 0], -jnp.inf)
    passing = eligible & (candidates.fitness > elite) & _valid(store, cells, candidates)
    order = jnp.where(passing, jnp.arange(cells.shape[0]), -1)
    last = jax.ops.segment_max(order, inside, num_segments=store.num_cells)
    winner = jnp.where(last >= 0, jnp.arange(store.num_cells), store.num_cells)
    source = jnp.maximum(last, 0)
    return jax.tree_util.tree_map(
        lambda buffer, values: buffer.at[winner, 0].set(values[source], mode="drop"),
        store,
        CellStore(*candidates),
    )


def delta_rule(
    fitness: jax.Array,
    reproducibility: jax.Array,
    fitness_c: jax.Array,
    reproducibility_c: jax.Array,
    delta_f: float,
    delta_r: float,
) -> jax.Array:
    """Whether ``(fitness, reproducibility)`` replaces the occupant ``(fitness_c, ...c)``.

    The Delta rule of the performance-reproducibility paper (docs/methodology.md: ME-Delta):
    any of (A) ``f > f_c + delta_f``; (B) ``f >= f_c`` and ``r >= r_c``; (C) ``f > f_c -
    delta_f`` and ``r >= r_c + delta_r``. An empty occupant (``f_c = -inf``) is always
    replaced by a valid candidate (A).
    """
    empty = fitness_c == -jnp.inf
    gain = fitness > fitness_c + delta_f
    both = (fitness >= fitness_c) & (reproducibility >= reproducibility_c)
    traded = (fitness > fitness_c - delta_f) & (reproducibility >= reproducibility_c + delta_r)
    return jnp.isfinite(fitness) & (empty | gain | both | traded)


def _at(x: jax.Array, *, cell, k: int) -> jax.Array:
    return x[cell, k]


def _set_at(x: jax.Array, value: jax.Array, *, cell, k: int) -> jax.Array:
    return x.at[cell, k].set(value)


def _choose(flag: jax.Array, first, second):
    """``first`` where ``flag``, else ``second`` (pytrees of one slot's fields)."""
    return jax.tree_util.tree_map(lambda a, b: jnp.where(flag, a, b), first, second)


def insert_delta(
    store: CellStore,
    cells: jax.Array,
    candidates: Candidates,
    delta_f: float,
    delta_r: float,
) -> CellStore:
    """The Delta rule applied one candidate at a time, in batch order.

    Each valid candidate walks its cell's slots from the top (slot 0): where it passes
    :func:`delta_rule` against the occupant it takes the slot and the evicted occupant walks on
    down; whatever is left past the last slot is dropped. With ``D = 1`` this is ME-Delta. The
    result depends on the batch order (the rule is not transitive), so the same batch in the
    same order always gives the same store. The slots' and the candidates' reproducibility is
    ``extra["reproducibility"]``.

    Args:
        store: The store.
        cells: int32 ``(B,)``.
        candidates: The batch, in the order it is inserted.
        delta_f: The fitness preference ``delta_f``.
        delta_r: The reproducibility preference ``delta_r``.
    """
    depth = store.depth
    valid = _valid(store, cells, candidates)
    cells = jnp.clip(cells, 0, store.num_cells - 1)

    def walk(store: CellStore, item):
        cell, ok, candidate = item
        carried = tuple(candidate)
        moving = ok
        for k in range(depth):
            occupant = jax.tree_util.tree_map(functools.partial(_at, cell=cell, k=k), tuple(store))
            passes = moving & delta_rule(
                carried[1],
                carried[4]["reproducibility"],
                occupant[1],
                occupant[4]["reproducibility"],
                delta_f,
                delta_r,
            )
            placed = _choose(passes, carried, occupant)
            store = CellStore(
                *jax.tree_util.tree_map(
                    functools.partial(_set_at, cell=cell, k=k), tuple(store), placed
                )
            )
            carried = _choose(passes, occupant, carried)
            moving = jnp.where(passes, occupant[1] > -jnp.inf, moving)
        return store, None

    store, _ = jax.lax.scan(walk, store, (cells, valid, tuple(candidates)))
    return store
