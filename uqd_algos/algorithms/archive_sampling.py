"""Archive-sampling and the machinery it shares with Parallel-Adaptive-Sampling.

See docs/methodology.md: Archive-sampling.

Every generation, one call evaluates all ``C * D`` archive slots once more *and* the offspring
(generated from the archive before this re-evaluation, as the authors' code does; App. E of the
paper). Each archive member's fitness and descriptor are exact count-weighted running means over
every evaluation it received since it entered the archive; the archive is emptied and every
member and offspring re-inserted by the elitist depth-``D`` rule, so members can drift to other
cells and unlucky ones survive in the depth. The initial population is evaluated and inserted
once; archive re-evaluation starts at the first generation. ``B = S - C * D``.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from uqd_algos import containers, operators
from uqd_algos.core import (
    Algorithm,
    ArchiveState,
    Budget,
    Problem,
    Request,
    check_positive_int,
    check_sampling_size,
)
from uqd_envs import archive

__all__ = ["ArchiveSamplingConfig", "build_resampling", "insert_initial_population"]


@dataclasses.dataclass(frozen=True)
class ArchiveSamplingConfig:
    """Archive-sampling.

    Attributes:
        depth: Slots per cell ``D``.
        iso_sigma: Iso+LineDD isotropic std.
        line_sigma: Iso+LineDD line std.
    """

    depth: int = 2
    iso_sigma: float = 0.005
    line_sigma: float = 0.05

    name = "archive-sampling"

    def __post_init__(self) -> None:
        check_positive_int("depth", self.depth)

    def budget(self, sampling_size: int, num_cells: int = 1024) -> Budget:
        """``B = S - C * D`` offspring plus ``C * D`` re-evaluations: ``S`` per generation."""
        reserved = num_cells * self.depth
        batch = check_sampling_size(self.name, sampling_size, reserved, 1)
        return Budget(sampling_size, batch, batch, reserved + batch, reserved + batch)

    def build(self, problem: Problem) -> Algorithm:
        """The pure functions for one problem."""
        return build_resampling(self, problem, adaptive=False)


def insert_initial_population(problem: Problem, depth: int, lookup, request, fitness, descriptors):
    """A fresh depth-``D`` store holding the initial population (one evaluation each).

    Returns:
        ``(store, evaluations used)``.
    """
    store = containers.empty_store(
        problem.num_cells, depth, problem.genotype_size, problem.descriptor_size
    )
    cells = archive.cell_index(descriptors, lookup)
    counts = jnp.ones(fitness.shape, jnp.int32)
    store = containers.insert_top_depth(
        store, cells, request.genotypes, fitness, descriptors, counts
    )
    return store, jnp.sum(request.mask, dtype=jnp.int32)


def samples_per_offspring(
    counts: jax.Array, occupied: jax.Array, offspring_rows: int, max_samples: int | None
) -> tuple[jax.Array, jax.Array]:
    """PAS's ``N_t = floor(median of the counts of the filled slots)`` and ``B_t``.

    ``N_t`` is 1 for an empty archive, at most ``max_samples`` and at most the offspring rows, so
    that ``B_t = offspring_rows // N_t >= 1``.
    """
    median = jnp.nanmedian(jnp.where(occupied, counts.astype(jnp.float32), jnp.nan))
    n_t = jnp.where(jnp.any(occupied), jnp.floor(median), 1.0).astype(jnp.int32)
    cap = offspring_rows if max_samples is None else min(max_samples, offspring_rows)
    n_t = jnp.clip(n_t, 1, cap)
    return n_t, offspring_rows // n_t


def build_resampling(config, problem: Problem, *, adaptive: bool) -> Algorithm:
    """Archive-sampling (``adaptive=False``: one sample per offspring) or PAS (``N_t`` samples)."""
    budget = config.budget(problem.sampling_size, problem.num_cells)
    depth = config.depth
    slots = problem.num_cells * depth
    offspring_rows = budget.request_size - slots  # B for AS; S - C * D for PAS
    max_samples = getattr(config, "max_samples", None)

    def initial_request(genotypes):
        return Request(genotypes, jnp.ones(genotypes.shape[0], bool), (jnp.int32(1),))

    def init(key, lookup, request, fitness, descriptors):
        del key
        store, used = insert_initial_population(
            problem, depth, lookup, request, fitness, descriptors
        )
        return ArchiveState(store, lookup, jnp.int32(0), used)

    def ask(key, state):
        store = state.store
        if adaptive:
            n_t, b_t = samples_per_offspring(
                store.counts, store.occupancy, offspring_rows, max_samples
            )
        else:
            n_t, b_t = jnp.int32(1), jnp.int32(offspring_rows)
        first_key, second_key, variation_key = jax.random.split(key, 3)
        offspring = operators.isoline_variation(
            variation_key,
            containers.select_best(first_key, store, offspring_rows),
            containers.select_best(second_key, store, offspring_rows),
            iso_sigma=config.iso_sigma,
            line_sigma=config.line_sigma,
        )
        row = jnp.arange(offspring_rows)
        owner = jnp.minimum(row // n_t, offspring_rows - 1)  # offspring of each row
        genotypes = jnp.concatenate([store.genotypes.reshape(slots, -1), offspring[owner]], axis=0)
        mask = jnp.concatenate([store.occupancy.reshape(slots), row < b_t * n_t])
        return Request(genotypes, mask, (n_t,))

    def tell(key, state, request, fitness, descriptors):
        del key
        store = state.store
        (n_t,) = request.info
        # archive: exact running means over every evaluation received
        old_n = store.counts.reshape(slots).astype(jnp.float32)
        old_f = store.fitness.reshape(slots)
        old_d = store.descriptors.reshape(slots, -1)
        filled = request.mask[:slots]
        new_f = (old_n * jnp.where(filled, old_f, 0.0) + fitness[:slots]) / (old_n + 1)
        new_d = (old_n[:, None] * old_d + descriptors[:slots]) / (old_n + 1)[:, None]
        archive_f = jnp.where(filled, new_f, -jnp.inf)
        archive_n = jnp.where(filled, store.counts.reshape(slots) + 1, 0)
        # offspring: the mean of their own N_t samples
        row = jnp.arange(offspring_rows)
        owner = jnp.minimum(row // n_t, offspring_rows - 1)
        real = request.mask[slots:]
        sums_f = jax.ops.segment_sum(
            jnp.where(real, fitness[slots:], 0.0), owner, num_segments=offspring_rows
        )
        sums_d = jax.ops.segment_sum(
            jnp.where(real[:, None], descriptors[slots:], 0.0), owner, num_segments=offspring_rows
        )
        taken = jax.ops.segment_sum(real.astype(jnp.int32), owner, num_segments=offspring_rows)
        offspring_f = jnp.where(taken > 0, sums_f / jnp.maximum(taken, 1), -jnp.inf)
        offspring_d = sums_d / jnp.maximum(taken, 1)[:, None]
        # the genotype of offspring b is at its first row b * N_t
        first_rows = jnp.minimum(row * n_t, offspring_rows - 1)
        offspring_g = request.genotypes[slots:][first_rows]
        candidates_g = jnp.concatenate([store.genotypes.reshape(slots, -1), offspring_g])
        candidates_f = jnp.concatenate([archive_f, offspring_f])
        candidates_d = jnp.concatenate([new_d, offspring_d])
        candidates_n = jnp.concatenate([archive_n, taken])
        cells = archive.cell_index(candidates_d, state.lookup)
        empty = containers.empty_store(
            problem.num_cells, depth, problem.genotype_size, problem.descriptor_size
        )
        store = containers.insert_top_depth(
            empty, cells, candidates_g, candidates_f, candidates_d, candidates_n
        )
        used = jnp.sum(request.mask, dtype=jnp.int32)
        return ArchiveState(store, state.lookup, state.generation + 1, state.evaluations + used)

    return Algorithm(config.name, config, problem, budget, initial_request, init, ask, tell)
