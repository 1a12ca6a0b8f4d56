"""Pareto fronts per cell over (mean fitness, reproducibility): MOME-R's container.

See docs/methodology.md: MOME-R.

A cell holds a front of at most ``P`` members (the store's ``D = P`` slots, in no order), none
of which dominates another on ``(f, r)``, both maximised, ``r`` the store's
``extra["reproducibility"]``. ``a`` dominates ``b`` iff ``f_a >= f_b`` and ``r_a >= r_b`` with
one of them strict; equal points do not dominate each other, so both stay.

* :func:`insert_pareto`: one candidate at a time in batch order (the cells side by side), the
  front becomes the non-dominated members of the front and the candidate. A full front keeps
  its members (``overflow="first"``, the authors' rule: old members win) or the ``P`` of the
  largest crowding distance (``overflow="crowding"``, the biased variant).
* :func:`crowding_distances`: NSGA-II's crowding distance, range-normalised per objective,
  ``+inf`` at the two ends of the front.
* :func:`~uqd_algos.modules.selection.select_crowding` draws MOME-R's parents by these
  distances.
* :func:`projection_scores`: the scores by which one member per cell forms the final archive.
"""

from __future__ import annotations

from typing import Literal

import jax
import jax.numpy as jnp

from uqd_algos.containers import Candidates, CellStore
from uqd_algos.modules.insertion import SlotKeys, in_batch_order, valid_candidates

__all__ = [
    "OVERFLOWS",
    "PROJECTIONS",
    "crowding_distances",
    "dominates",
    "insert_pareto",
    "projection_scores",
]

OVERFLOWS = ("first", "crowding")
PROJECTIONS = ("preference", "fitness", "reproducibility")


def dominates(f_a, r_a, f_b, r_b) -> jax.Array:
    """Whether ``(f_a, r_a)`` dominates ``(f_b, r_b)`` (both maximised; broadcasts)."""
    return (f_a >= f_b) & (r_a >= r_b) & ((f_a > f_b) | (r_a > r_b))


def crowding_distances(objectives: jax.Array, members: jax.Array) -> jax.Array:
    """NSGA-II crowding distances of a front's members, float32 ``(K,)``.

    For each objective, a member gets the gap between its two neighbours along that objective
    divided by the objective's range over the members; the two ends get ``+inf``. The sum over
    the objectives is the distance. Ties in a value keep the index order. A range of zero adds
    nothing to the interior members.

    Args:
        objectives: float32 ``(K, m)``.
        members: bool ``(K,)`` which rows are members; the others get ``-inf``.
    """
    count = jnp.sum(members)
    total = jnp.zeros(objectives.shape[0], jnp.float32)
    for column in range(objectives.shape[1]):
        values = jnp.where(members, objectives[:, column], jnp.inf)
        order = jnp.argsort(values, stable=True)  # members first, ascending
        ranked = values[order]
        position = jnp.arange(values.shape[0])
        low = ranked[0]
        high = ranked[jnp.maximum(count - 1, 0)]
        span = high - low
        previous = ranked[jnp.maximum(position - 1, 0)]
        following = ranked[jnp.minimum(position + 1, values.shape[0] - 1)]
        gap = jnp.where(span > 0, (following - previous) / jnp.where(span > 0, span, 1.0), 0.0)
        end = (position == 0) | (position == count - 1)
        in_order = jnp.where(end, jnp.inf, gap)
        total = total + jnp.zeros_like(total).at[order].set(in_order)
    return jnp.where(members, total, -jnp.inf)


def insert_pareto(
    store: CellStore,
    cells: jax.Array,
    candidates: Candidates,
    overflow: Literal["first", "crowding"] = "first",
) -> CellStore:
    """Each candidate joins its cell's front in batch order if no member dominates it.

    The members it dominates leave, and it takes the lowest free slot. When the front is full
    (``P`` non-dominated members and the candidate): ``overflow="first"`` drops the candidate;
    ``overflow="crowding"`` drops the one of the ``P + 1`` with the smallest crowding distance
    (ties: the candidate, then the highest slot). A candidate with a non-finite fitness,
    reproducibility or descriptor, or outside the cells, is dropped. The cells are processed
    side by side (:func:`~uqd_algos.modules.insertion.in_batch_order`).

    Args:
        store: The store (``D = P``), with ``extra["reproducibility"]``.
        cells: int32 ``(B,)``.
        candidates: The batch, each with ``extra["reproducibility"]``.
        overflow: ``"first"`` or ``"crowding"``.
    """
    if overflow not in OVERFLOWS:
        raise ValueError(f"overflow must be one of {OVERFLOWS}, got {overflow!r}")
    size = store.depth
    valid = valid_candidates(store, cells, candidates) & jnp.isfinite(
        candidates.extra["reproducibility"]
    )
    slot_index = jnp.arange(size)

    def step(front: SlotKeys, candidate: SlotKeys) -> SlotKeys:
        filled = front.ids >= 0
        f, r = candidate.fitness, candidate.reproducibility
        beaten = jnp.any(filled & dominates(front.fitness, front.reproducibility, f, r))
        enters = (candidate.ids >= 0) & ~beaten
        leaving = enters & filled & dominates(f, r, front.fitness, front.reproducibility)
        kept = filled & ~leaving
        room = jnp.any(~kept)
        target = jnp.argmin(kept)  # the lowest free slot
        if overflow == "crowding":
            objectives = jnp.stack(
                [jnp.append(front.fitness, f), jnp.append(front.reproducibility, r)], axis=-1
            )
            distance = crowding_distances(objectives, jnp.append(kept, True))
            # the smallest distance leaves; ties: the candidate (last), then the highest slot
            loser = size - jnp.argmin(distance[::-1])
            target = jnp.where(room, target, jnp.minimum(loser, size - 1))
            enters = enters & (room | (loser < size))
        else:
            enters = enters & room
        empty = SlotKeys(jnp.int32(-1), jnp.float32(-jnp.inf), jnp.float32(jnp.nan))
        cleared = jax.tree_util.tree_map(lambda x, e: jnp.where(leaving, e, x), front, empty)
        placed = enters & (slot_index == target)
        return jax.tree_util.tree_map(lambda x, c: jnp.where(placed, c, x), cleared, candidate)

    return in_batch_order(store, cells, valid, candidates, step)


def projection_scores(
    store: CellStore,
    projection: Literal["preference", "fitness", "reproducibility"],
    preference: tuple[float, float] | None = None,
) -> jax.Array:
    """The score ``(C, P)`` whose argmax per cell forms the final archive (``-inf`` where empty).

    * ``"preference"``: ``f + (delta_f / delta_r) r``, computed as ``delta_r f + delta_f r``
      (the same argmax; ``delta_r = 0`` orders by ``r``);
    * ``"fitness"``: ``f`` (MOME-R-fit);
    * ``"reproducibility"``: ``r`` (MOME-R-reprod).
    """
    if projection not in PROJECTIONS:
        raise ValueError(f"projection must be one of {PROJECTIONS}, got {projection!r}")
    if projection == "preference" and preference is None:
        raise ValueError("the 'preference' projection needs a preference (delta_f, delta_r)")
    if projection == "fitness":  # (a store without reproducibility has this one only)
        return store.fitness
    filled = store.fitness > -jnp.inf
    r = jnp.where(filled, store.extra["reproducibility"], 0.0)
    if projection == "reproducibility":
        value = r
    else:
        delta_f, delta_r = preference
        value = delta_r * store.fitness + delta_f * r
    return jnp.where(filled, value, -jnp.inf)
