"""Where each solution's rows are in a request, and the samples read back from those rows.

See docs/methodology.md: Composing an algorithm. A request of a composed algorithm holds each
extracted solution ``r`` times, then each offspring ``N`` (or ``N_t``) times, then masked
padding. Each layout here stands next to its inverse:

* :func:`initial_request` lays out the initial population; :func:`initial_samples` reads it.
* :func:`request_rows` lays out one generation's request (four layouts: every slot extracted,
  a rank-weighted extraction, PAS's ``N_t`` rows per offspring, ``N`` rows per offspring);
  :func:`extraction_samples`, :func:`offspring_samples` and :func:`median_sampled` read the
  extracted solutions' and the offspring's samples back from its results.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import jax
import jax.numpy as jnp

from uqd_algos.containers import Candidates, CellStore
from uqd_algos.core import Request

if TYPE_CHECKING:
    from uqd_algos.compose.plan import Plan

__all__ = [
    "Layout",
    "extraction_samples",
    "initial_request",
    "initial_samples",
    "median_sampled",
    "no_extraction",
    "offspring_samples",
    "request_rows",
]


class Layout(NamedTuple):
    """Where each solution's rows are in a request (its ``info``).

    Attributes:
        samples: int32, ``N`` (``N_t`` for PAS) rows per offspring.
        offspring: int32, offspring evaluated this generation (``B``, ``B_t``).
        offset: int32, the first offspring row (the extraction block's rows before it).
        slots: int ``(X,)`` flat indices ``cell * D + k`` of the extracted slots.
        extracted: bool ``(X,)``, which of them are real extractions.
    """

    samples: jax.Array
    offspring: jax.Array
    offset: jax.Array
    slots: jax.Array
    extracted: jax.Array


def no_extraction(plan: Plan) -> tuple[jax.Array, jax.Array]:
    """The ``(slots, extracted)`` of a generation that extracts nothing: ``X`` unused entries."""
    return jnp.zeros((plan.size,), jnp.int32), jnp.zeros((plan.size,), bool)


def initial_request(plan: Plan, genotypes: jax.Array) -> Request:
    """The initial population ``(B0, G)``, each individual's rows in a row."""
    init_samples = plan.init_samples
    layout = Layout(
        jnp.int32(init_samples), jnp.int32(genotypes.shape[0]), jnp.int32(0), *no_extraction(plan)
    )
    repeated = jnp.repeat(genotypes, init_samples, axis=0)
    return Request(repeated, jnp.ones(repeated.shape[0], bool), layout)


def initial_samples(plan: Plan, request: Request, fitness: jax.Array, descriptors: jax.Array):
    """The inverse of :func:`initial_request`: ``(genotypes, fitness (B0, k), descriptors)``."""
    init_samples = plan.init_samples
    count = request.genotypes.shape[0] // init_samples
    return (
        request.genotypes[::init_samples],
        fitness.reshape(count, init_samples),
        descriptors.reshape(count, init_samples, -1),
    )


def request_rows(
    plan: Plan, store: CellStore, children: jax.Array, layout: Layout
) -> tuple[jax.Array, jax.Array]:
    """One generation's ``(genotypes (R, G), mask (R,))``: extracted slots, then offspring."""
    rows, repeats, most = plan.rows, plan.repeats, plan.most_offspring
    offset, n_t, b_t = layout.offset, layout.samples, layout.offspring
    row = jnp.arange(rows)
    owner = (row - offset) // n_t
    if plan.full:  # every slot r times, in order, then the offspring rows
        every = store.genotypes.reshape(plan.num_slots, -1)
        later = owner[plan.block :]
        genotypes = jnp.concatenate(
            [
                jnp.repeat(every, repeats, axis=0),
                children[jnp.clip(later, 0, most - 1)],
            ]
        )
        mask = jnp.concatenate([jnp.repeat(layout.extracted, repeats), later < b_t])
    elif plan.compact:  # the real extractions r times each, then the offspring rows
        entry = jnp.minimum(row // repeats, plan.size - 1)
        genotypes = jnp.where(
            (row < offset)[:, None],
            store.genotypes.reshape(plan.num_slots, -1)[layout.slots[entry]],
            children[jnp.clip(owner, 0, most - 1)],
        )
        mask = jnp.where(row < offset, layout.extracted[entry], owner < b_t)
    elif plan.composition.adaptive_samples:  # N_t rows per offspring, then padding
        genotypes = children[jnp.clip(owner, 0, most - 1)]
        mask = owner < b_t
    else:  # every row is an offspring's: N in a row
        genotypes = jnp.repeat(children, plan.samples, axis=0)
        mask = jnp.ones(rows, bool)
    return genotypes, mask


def extraction_samples(
    plan: Plan, fitness: jax.Array, descriptors: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """The extraction block's samples: fitness ``(X, r)`` and descriptors ``(X, r, d)``."""
    block = plan.block
    sample_f = fitness[:block].reshape(plan.size, plan.repeats)
    sample_d = descriptors[:block].reshape(plan.size, plan.repeats, -1)
    return sample_f, sample_d


def offspring_samples(plan: Plan, request: Request, fitness, descriptors, count: int):
    """The ``N`` samples of each offspring: ``(genotypes (B, G), fitness (B, N), descriptors)``.

    After a rank-weighted extraction the offspring start at the layout's ``offset``; the rows
    of offspring beyond its ``offspring`` get fitness ``-inf``.
    """
    n, rows, block, layout = plan.samples, plan.rows, plan.block, request.info
    if plan.compact:
        first = layout.offset + jnp.arange(count) * n
        picks = jnp.minimum(first[:, None] + jnp.arange(n), rows - 1)
        real = jnp.arange(count) < layout.offspring
        genotypes = request.genotypes[jnp.minimum(first, rows - 1)]
        sample_f = jnp.where(real[:, None], fitness[picks], -jnp.inf)
        sample_d = descriptors[picks]
    else:
        genotypes = request.genotypes[block::n][:count]
        sample_f = fitness[block : block + count * n].reshape(count, n)
        sample_d = descriptors[block : block + count * n].reshape(count, n, -1)
    return genotypes, sample_f, sample_d


def median_sampled(plan: Plan, request: Request, fitness, descriptors, count: int) -> Candidates:
    """PAS's offspring: the means of their ``N_t`` samples (masked rows left out)."""
    block, offspring_rows, layout = plan.block, plan.offspring_rows, request.info
    row = jnp.arange(offspring_rows)
    owner = jnp.minimum(row // layout.samples, count - 1)
    real = request.mask[block:]
    sums_f = jax.ops.segment_sum(jnp.where(real, fitness[block:], 0.0), owner, num_segments=count)
    sums_d = jax.ops.segment_sum(
        jnp.where(real[:, None], descriptors[block:], 0.0), owner, num_segments=count
    )
    taken = jax.ops.segment_sum(real.astype(jnp.int32), owner, num_segments=count)
    mean_f = jnp.where(taken > 0, sums_f / jnp.maximum(taken, 1), -jnp.inf)
    mean_d = sums_d / jnp.maximum(taken, 1)[:, None]
    first_rows = jnp.minimum(row * layout.samples, offspring_rows - 1)
    genotypes = request.genotypes[block:][first_rows]
    return Candidates(genotypes, mean_f, mean_d, taken)
