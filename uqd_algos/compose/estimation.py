"""The estimates of new and re-evaluated solutions, from the samples of a request.

See docs/methodology.md: Composing an algorithm. New solutions are estimated from their ``k``
samples (:func:`estimate`; ME-LS's modal cell and spread; the reproducibility ``r = -`` the
mean descriptor std of the samples); extracted solutions update their estimates with their ``r``
new samples (:func:`re_evaluated`: cumulative means, or sample windows) and leave the container
(:func:`remainder`) before they are inserted back.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from uqd_algos.compose import layouts
from uqd_algos.containers import Candidates, CellStore, empty_like
from uqd_algos.core import ArchiveState, Request
from uqd_algos.modules import estimates
from uqd_envs.archive import cell_index

if TYPE_CHECKING:
    from uqd_algos.compose.layouts import Layout
    from uqd_algos.compose.plan import Plan

__all__ = [
    "estimate",
    "extra_template",
    "mean_pairwise_distance",
    "modal_cells",
    "new_solutions",
    "re_evaluated",
    "remainder",
]


def modal_cells(cells: jax.Array) -> jax.Array:
    """``(B, N) -> (B,)``: the most frequent cell of each row (ties: the smallest index)."""
    frequency = jnp.sum(cells[:, :, None] == cells[:, None, :], axis=2)
    best = jnp.max(frequency, axis=1, keepdims=True)
    return jnp.min(jnp.where(frequency == best, cells, jnp.iinfo(jnp.int32).max), axis=1)


def mean_pairwise_distance(descriptors: jax.Array) -> jax.Array:
    """``(B, N, d) -> (B,)``: the mean Euclidean distance over the ``N (N - 1) / 2`` pairs."""
    n = descriptors.shape[1]
    if n < 2:
        return jnp.zeros(descriptors.shape[0], jnp.float32)
    difference = descriptors[:, :, None, :] - descriptors[:, None, :, :]
    distance = jnp.sqrt(jnp.sum(difference**2, axis=-1))
    upper = jnp.triu(jnp.ones((n, n), bool), k=1)
    return jnp.sum(jnp.where(upper, distance, 0.0), axis=(1, 2)) / (n * (n - 1) / 2)


def extra_template(plan: Plan) -> dict[str, jax.Array] | None:
    """The per-slot ``extra`` of the store ``(C, D)``: sample rows, reproducibility, spread."""
    composition = plan.composition
    slots = (plan.problem.num_cells, plan.depth)
    extra = {}
    if plan.windowed:
        extra["sample_row"] = jnp.zeros(slots, jnp.int32)
    if composition.reproducible:
        extra["reproducibility"] = jnp.zeros(slots, jnp.float32)
    if composition.insertion == "low-spread":
        extra["spread"] = jnp.zeros(slots, jnp.float32)
    return extra or None


def estimate(plan: Plan, state: ArchiveState, pool, genotypes, sample_f, sample_d):
    """New solutions' candidates from ``k`` samples each, ``(B, k)`` and ``(B, k, d)``.

    Returns:
        ``(candidates, their cells or None, pool)``: with sample windows, each new
        solution takes a free row of the pool (one no stored slot refers to).
    """
    pool_rows = plan.pool_rows
    count, k = sample_f.shape
    counts = jnp.full(count, k, jnp.int32)
    extra, cells = {}, None
    mean_f, mean_d = sample_f.mean(axis=1), sample_d.mean(axis=1)
    if plan.windowed:
        store = state.store
        referring = jnp.where(store.occupancy, store.extra["sample_row"], pool_rows)
        taken = jnp.zeros(pool_rows, bool).at[referring].set(True, mode="drop")
        (free,) = jnp.nonzero(~taken, size=count, fill_value=pool_rows)
        pool = estimates.fill(pool, free, sample_f, sample_d)
        extra["sample_row"] = free
    if plan.composition.reproducible:  # minus the mean descriptor std of the k samples
        extra["reproducibility"] = -jnp.mean(jnp.std(sample_d, axis=1), axis=-1)
    if plan.composition.insertion == "low-spread":
        sample_cells = cell_index(sample_d.reshape(-1, sample_d.shape[-1]), state.lookup)
        cells = modal_cells(sample_cells.reshape(count, k))
        mean_d = state.lookup.centroids[cells]
        extra["spread"] = mean_pairwise_distance(sample_d)
    return Candidates(genotypes, mean_f, mean_d, counts, extra or None), cells, pool


def new_solutions(plan: Plan, state: ArchiveState, pool, request: Request, fitness, descriptors):
    """The offspring's candidates, their cells (or None) and the pool (see :func:`estimate`)."""
    count = plan.most_offspring
    if plan.composition.adaptive_samples:
        candidates = layouts.median_sampled(plan, request, fitness, descriptors, count)
        return candidates, None, pool
    genotypes, sample_f, sample_d = layouts.offspring_samples(
        plan, request, fitness, descriptors, count
    )
    return estimate(plan, state, pool, genotypes, sample_f, sample_d)


def re_evaluated(plan: Plan, store: CellStore, pool, fitness, descriptors, layout: Layout):
    """The extracted solutions with their estimates updated by their ``r`` new samples.

    Returns:
        ``(candidates, pool)``.
    """
    num_slots, pool_rows = plan.num_slots, plan.pool_rows
    flat = jax.tree_util.tree_map(lambda x: x.reshape((num_slots, *x.shape[2:])), store)
    # every slot in order, or the drawn ones
    picked = flat if plan.full else jax.tree_util.tree_map(lambda x: x[layout.slots], flat)
    valid = layout.extracted
    sample_f, sample_d = layouts.extraction_samples(plan, fitness, descriptors)
    if plan.windowed:
        own = picked.extra["sample_row"]
        pool = estimates.append(pool, jnp.where(valid, own, pool_rows), sample_f, sample_d)
        mean_f, mean_d, counts = estimates.means(pool, own)
        mean_f = jnp.where(valid, mean_f, -jnp.inf)
        counts = jnp.where(valid, counts, 0)
    else:
        mean_f, mean_d, counts = estimates.running_mean(
            picked.fitness, picked.descriptors, picked.counts, valid, sample_f, sample_d
        )
    extra = picked.extra
    if plan.composition.reproducible:  # (windowed): the std of the whole window
        extra = {**extra, "reproducibility": estimates.reproducibility(pool, own)}
    return Candidates(picked.genotypes, mean_f, mean_d, counts, extra), pool


def remainder(plan: Plan, store: CellStore, layout: Layout) -> CellStore:
    """The container once the extracted solutions have left it."""
    num_slots = plan.num_slots
    if plan.full:
        return empty_like(store)
    gone = jnp.where(layout.extracted, layout.slots, num_slots)  # not extracted: dropped
    hole = empty_like(store)

    def clear(x, empty):
        flat = x.reshape((num_slots, *x.shape[2:]))
        return flat.at[gone].set(empty.reshape(flat.shape)[0], mode="drop").reshape(x.shape)

    return jax.tree_util.tree_map(clear, store, hole)
