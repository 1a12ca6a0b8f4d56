"""The ``init``/``ask``/``tell`` of a composed algorithm, over its :class:`~.plan.Plan`.

See docs/methodology.md: Composing an algorithm. One generation:

1. :func:`ask`: extract the re-evaluated slots; select parents from the container as it stands
   and vary them into offspring (:func:`offspring`); lay out one request
   (:func:`~uqd_algos.compose.layouts.request_rows`).
2. :func:`tell`: update the extracted solutions' estimates with their new samples, estimate the
   offspring from theirs, take the extracted solutions out of the container and insert them
   back with the offspring by the insertion rule (:func:`settle`).
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp

from uqd_algos.compose import estimation, insertion_rules, layouts, ordering
from uqd_algos.compose.layouts import Layout
from uqd_algos.containers import CellStore, empty_store
from uqd_algos.core import ArchiveState, Request
from uqd_algos.modules import estimates, samples, selection, variation
from uqd_algos.modules.extraction import extract
from uqd_envs.archive import CellLookup, cell_index

if TYPE_CHECKING:
    from uqd_algos.compose.plan import Plan

__all__ = ["ask", "init", "offspring", "settle", "tell"]


def init(
    plan: Plan, key: jax.Array, lookup: CellLookup, request: Request, fitness, descriptors
) -> ArchiveState:
    """The container with the initial population inserted."""
    problem = plan.problem
    store = empty_store(
        problem.num_cells,
        plan.depth,
        problem.genotype_size,
        problem.descriptor_size,
        estimation.extra_template(plan),
    )
    pool = None
    if plan.windowed:
        window = plan.composition.buffer_size
        pool = estimates.empty_pool(plan.pool_rows, window, problem.descriptor_size)
    state = ArchiveState(store, lookup, jnp.int32(0), jnp.int32(0))
    genotypes, sample_f, sample_d = layouts.initial_samples(plan, request, fitness, descriptors)
    candidates, cells, pool = estimation.estimate(plan, state, pool, genotypes, sample_f, sample_d)
    if cells is None:
        cells = cell_index(candidates.descriptors, lookup)
    store = insertion_rules.insert(plan, key, store, cells, candidates)
    used = jnp.sum(request.mask, dtype=jnp.int32)
    return state._replace(store=store, evaluations=used, samples=pool)


def offspring(plan: Plan, key: jax.Array, store: CellStore, count: int) -> jax.Array:
    """``count`` offspring genotypes: Iso+LineDD of selected parents, or uniform random."""
    composition, problem = plan.composition, plan.problem
    if composition.variation == "random":
        return variation.uniform_genotypes(
            key, count, problem.genotype_size, problem.genotype_bounds
        )
    select = selection.SELECTIONS[composition.selection]
    if composition.selection == "uniform-top":
        select = functools.partial(select, score=functools.partial(ordering.top_score, plan))
    first_key, second_key, variation_key = jax.random.split(key, 3)
    return variation.isoline_variation(
        variation_key,
        select(first_key, store, count),
        select(second_key, store, count),
        iso_sigma=composition.iso_sigma,
        line_sigma=composition.line_sigma,
    )


def ask(plan: Plan, key: jax.Array, state: ArchiveState) -> Request:
    """One generation's request: the extracted slots' rows, then the offspring's."""
    store, size, n = state.store, plan.size, plan.samples
    if plan.compact:
        extract_key, key = jax.random.split(key)
        slots, extracted = extract(extract_key, plan.extraction, store, size)
        offset = jnp.sum(extracted, dtype=jnp.int32) * plan.repeats
    elif plan.full:
        slots, extracted = extract(key, plan.extraction, store, size)
        offset = jnp.int32(plan.block)
    else:
        slots, extracted = layouts.no_extraction(plan)
        offset = jnp.int32(0)
    children = offspring(plan, key, store, plan.most_offspring)
    if plan.composition.adaptive_samples:
        n_t, b_t = samples.median_samples(
            store.counts, store.occupancy, plan.offspring_rows, plan.composition.max_samples
        )
    else:
        n_t = jnp.int32(n)
        b_t = jnp.minimum((plan.rows - offset) // n, plan.most_offspring).astype(jnp.int32)
    layout = Layout(n_t, b_t, offset, slots, extracted)
    genotypes, mask = layouts.request_rows(plan, store, children, layout)
    return Request(genotypes, mask, layout)


def settle(plan: Plan, key, state: ArchiveState, request: Request, fitness, descriptors):
    """Insert the extracted solutions (first) and the offspring into the remainder."""
    layout = request.info
    pool = state.samples
    candidates, cells, pool = estimation.new_solutions(
        plan, state, pool, request, fitness, descriptors
    )
    store = state.store
    if plan.size:
        back, pool = estimation.re_evaluated(plan, store, pool, fitness, descriptors, layout)
        candidates = jax.tree_util.tree_map(lambda a, b: jnp.concatenate([a, b]), back, candidates)
        store = estimation.remainder(plan, store, layout)
    if cells is None:
        cells = cell_index(candidates.descriptors, state.lookup)
    store = insertion_rules.insert(plan, key, store, cells, candidates)
    used = jnp.sum(request.mask, dtype=jnp.int32)
    return ArchiveState(
        store, state.lookup, state.generation, state.evaluations + used, samples=pool
    )


def tell(
    plan: Plan, key: jax.Array, state: ArchiveState, request: Request, fitness, descriptors
) -> ArchiveState:
    """The container after one generation's evaluations."""
    state = settle(plan, key, state, request, fitness, descriptors)
    return state._replace(generation=state.generation + 1)
