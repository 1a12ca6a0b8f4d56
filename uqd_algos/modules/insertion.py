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
  candidates whose descriptor spread is not larger than the elite's;
* :func:`insert_delta`: the Delta rule of the performance-reproducibility paper, one candidate
  at a time in batch order, walking the depth.

:func:`in_batch_order` runs a rule that takes one candidate at a time (Delta, MOME-R's Pareto
fronts) on every cell side by side: the candidates of different cells commute, so round ``k``
inserts the ``k``-th candidate of each cell, and the result is the sequential loop's.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable
from typing import Literal, NamedTuple

import jax
import jax.numpy as jnp

from uqd_algos.containers import Candidates, CellStore, empty_like
from uqd_envs import archive

__all__ = [
    "SlotKeys",
    "delta_rule",
    "in_batch_order",
    "insert_add_all",
    "insert_delta",
    "insert_elitist",
    "insert_low_spread",
    "insert_top_depth",
    "valid_candidates",
]


def valid_candidates(store: CellStore, cells, candidates: Candidates) -> jax.Array:
    """The candidates a rule may insert: finite fitness and descriptor, a cell of the store."""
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
    valid = valid_candidates(store, cells, candidates)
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
    valid = valid_candidates(store, cells, candidates)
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
    passing = eligible & (candidates.fitness > elite) & valid_candidates(store, cells, candidates)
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


class SlotKeys(NamedTuple):
    """What the sequential rules compare, for every slot of every cell (a pytree).

    Attributes:
        ids: int32 ``(C, D)`` where each slot's solution comes from: ``c * D + k`` for the
            slot ``(c, k)`` of the store before the batch, ``C * D + i`` for candidate ``i``,
            ``-1`` when empty.
        fitness: float32 ``(C, D)``; ``-inf`` when empty.
        reproducibility: float32 ``(C, D)``.
    """

    ids: jax.Array
    fitness: jax.Array
    reproducibility: jax.Array


def in_batch_order(
    store: CellStore,
    cells: jax.Array,
    valid: jax.Array,
    candidates: Candidates,
    cell_step: Callable[[SlotKeys, SlotKeys], SlotKeys],
) -> CellStore:
    """Inserts candidates one at a time in batch order by a rule that looks at one cell.

    A candidate changes only its own cell, so the candidates of different cells commute: round
    ``k`` applies ``cell_step`` to the ``k``-th valid candidate of every cell at once, and the
    rounds run up to the most candidates one cell receives. The result is that of the
    sequential loop over the batch. The rule moves slot keys (:class:`SlotKeys`); the slots'
    genotypes and other fields are gathered once at the end.

    Args:
        store: The store, with ``extra["reproducibility"]``.
        cells: int32 ``(B,)``.
        valid: bool ``(B,)`` the candidates inserted (the others are skipped).
        candidates: The batch, with ``extra["reproducibility"]``.
        cell_step: ``(cell (D,), candidate ()) -> cell (D,)``, the rule for one cell and one
            candidate (``candidate.ids >= 0``).
    """
    num_cells, depth = store.fitness.shape
    batch = cells.shape[0]
    key = jnp.where(valid, cells, num_cells)
    order = jnp.argsort(key, stable=True)  # cells grouped, batch order inside a cell
    _, rank = _rank_in_cell(key, order)
    rank = jnp.zeros(batch, jnp.int32).at[order].set(rank.astype(jnp.int32))
    rounds = jnp.max(jnp.where(valid, rank + 1, 0), initial=0)
    flat_ids = jnp.arange(num_cells * depth, dtype=jnp.int32).reshape(num_cells, depth)
    slots = SlotKeys(
        jnp.where(store.occupancy, flat_ids, -1),
        store.fitness,
        store.extra["reproducibility"],
    )
    step = jax.vmap(cell_step)

    def one_round(k, slots):
        picked = valid & (rank == k)
        who = jnp.full(num_cells, batch, jnp.int32)
        who = who.at[jnp.where(picked, cells, num_cells)].set(jnp.arange(batch), mode="drop")
        active = who < batch
        source = jnp.minimum(who, batch - 1)
        candidate = SlotKeys(
            jnp.where(active, num_cells * depth + who, -1),
            jnp.where(active, candidates.fitness[source], -jnp.inf),
            candidates.extra["reproducibility"][source],
        )
        return step(slots, candidate)

    slots = jax.lax.fori_loop(0, rounds, one_round, slots)
    return _gather(store, candidates, slots.ids)


def _gather(store: CellStore, candidates: Candidates, ids: jax.Array) -> CellStore:
    """Every field of every slot from where its solution came from (:attr:`SlotKeys.ids`)."""
    num_cells, depth = store.fitness.shape
    batch = candidates.fitness.shape[0]
    # the old slots, the candidates and one row of empties last
    empty = empty_like(jax.tree_util.tree_map(lambda x: x[:1, :1], store))
    sources = jax.tree_util.tree_map(
        lambda old, new, none: jnp.concatenate(
            [old.reshape((num_cells * depth, *old.shape[2:])), new, none.reshape(none.shape[1:])]
        ),
        store,
        CellStore(*candidates),
        empty,
    )
    index = jnp.where(ids < 0, num_cells * depth + batch, ids)
    return jax.tree_util.tree_map(lambda x: x[index], sources)


def _choose(flag: jax.Array, first: SlotKeys, second: SlotKeys) -> SlotKeys:
    """``first`` where ``flag``, else ``second``."""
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
    ``extra["reproducibility"]``. The cells are processed side by side
    (:func:`in_batch_order`).

    Args:
        store: The store.
        cells: int32 ``(B,)``.
        candidates: The batch, in the order it is inserted.
        delta_f: The fitness preference ``delta_f``.
        delta_r: The reproducibility preference ``delta_r``.
    """
    depth = store.depth

    def walk(cell: SlotKeys, candidate: SlotKeys) -> SlotKeys:
        carried, moving = candidate, candidate.ids >= 0
        for k in range(depth):
            occupant = jax.tree_util.tree_map(lambda x, k=k: x[k], cell)
            passes = moving & delta_rule(
                carried.fitness,
                carried.reproducibility,
                occupant.fitness,
                occupant.reproducibility,
                delta_f,
                delta_r,
            )
            placed = _choose(passes, carried, occupant)
            cell = jax.tree_util.tree_map(lambda x, v, k=k: x.at[k].set(v), cell, placed)
            carried = _choose(passes, occupant, carried)
            moving = jnp.where(passes, occupant.ids >= 0, moving)
        return cell

    return in_batch_order(
        store, cells, valid_candidates(store, cells, candidates), candidates, walk
    )
