"""Adaptive-sampling (Justesen, Risi and Mouret 2019), sequential, with a per-generation budget.

The authors of the UQD paper describe it (their section IV-B) but never implemented it. Each cell
keeps ``D`` solutions with running means of fitness and descriptor and an evaluation count,
sorted best first (slot 0 is the elite). Offspring are processed **one at a time**, one
evaluation per ``ask``/``tell`` round, ``S`` rounds per generation (so a generation spends
exactly ``S`` evaluations, and an offspring still under evaluation carries over to the next
generation):

1. A new offspring (Iso+LineDD from the elites) is evaluated once. Its cell ``c`` is the cell of
   its mean descriptor. If ``c`` is empty, it is inserted and the round ends.
2. Otherwise the elite ``e`` of ``c`` is challenged: it is re-evaluated once more (its means and
   count updated). If its mean descriptor now maps to another cell it moves there (elitist
   depth insertion); if it has been evaluated "too many times outside its cell" (more than
   ``max_outside_fraction`` of its evaluations, once it has at least ``min_evaluations``), it is
   discarded. Either way the next solution of ``c``'s depth becomes the elite.
3. The offspring is then re-evaluated until it has as many evaluations as the elite of its
   (current) cell, or ``max_samples``; it is discarded as soon as its mean fitness falls below
   the elite's ("not promising"). If it gets there, it is inserted by the elitist depth rule
   and becomes the elite; the old elite stays in the depth.

The thresholds of the original paper are not given in the UQD paper (docs/methodology.md:
Adaptive-sampling); ours are the config fields below. The initial population (``S`` individuals, one
evaluation each) is inserted by the elitist depth rule.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from uqd_algos import containers, operators
from uqd_algos.algorithms.archive_sampling import insert_initial_population
from uqd_algos.containers import CellStore
from uqd_algos.core import (
    Algorithm,
    Budget,
    Problem,
    Request,
    check_positive_int,
    check_sampling_size,
)
from uqd_envs import archive
from uqd_envs.archive import CellLookup

__all__ = ["AdaptiveSamplingConfig", "AdaptiveState"]

NEW, CHALLENGE, RESAMPLE = 0, 1, 2


class AdaptiveState(NamedTuple):
    """Archive plus the offspring under evaluation.

    Attributes:
        store: The cell store (sorted best first in each cell).
        outside: int32 ``(C, D)`` evaluations of each solution whose descriptor fell outside
            the solution's cell.
        lookup: Centroids and bucket grid.
        generation: int32.
        evaluations: int32 evaluations used so far.
        phase: int32, ``NEW`` (0), ``CHALLENGE`` (1) or ``RESAMPLE`` (2).
        offspring: float32 ``(G,)`` the offspring under evaluation.
        offspring_fitness_sum: float32 sum of its fitness samples.
        offspring_descriptor_sum: float32 ``(d,)`` sum of its descriptor samples.
        offspring_count: int32 its evaluations.
        target: int32 the cell it competes for.
    """

    store: CellStore
    outside: jax.Array
    lookup: CellLookup
    generation: jax.Array
    evaluations: jax.Array
    phase: jax.Array
    offspring: jax.Array
    offspring_fitness_sum: jax.Array
    offspring_descriptor_sum: jax.Array
    offspring_count: jax.Array
    target: jax.Array


@dataclasses.dataclass(frozen=True)
class AdaptiveSamplingConfig:
    """Adaptive-sampling.

    Attributes:
        depth: Solutions kept per cell ``D``.
        max_samples: Optional cap on the evaluations an offspring needs to match an elite.
        max_outside_fraction: A solution is discarded once more than this fraction of its
            evaluations fell outside its cell...
        min_evaluations: ...and it has at least this many evaluations.
        iso_sigma: Iso+LineDD isotropic std.
        line_sigma: Iso+LineDD line std.
    """

    depth: int = 2
    max_samples: int | None = None
    max_outside_fraction: float = 0.5
    min_evaluations: int = 4
    iso_sigma: float = 0.005
    line_sigma: float = 0.05

    name = "adaptive-sampling"

    def __post_init__(self) -> None:
        check_positive_int("depth", self.depth)
        check_positive_int("min_evaluations", self.min_evaluations)
        if self.max_samples is not None and (
            not isinstance(self.max_samples, int) or self.max_samples < 1
        ):
            raise ValueError(
                f"max_samples must be None or a positive int, got {self.max_samples!r}"
            )
        if not 0.0 <= self.max_outside_fraction <= 1.0:
            raise ValueError(
                f"max_outside_fraction must be in [0, 1], got {self.max_outside_fraction!r}"
            )

    def budget(self, sampling_size: int, num_cells: int = 1024) -> Budget:
        """``S`` rounds of one evaluation per generation; up to ``S`` offspring."""
        del num_cells
        check_sampling_size(self.name, sampling_size, 0, 1)
        return Budget(sampling_size, sampling_size, sampling_size, sampling_size, 1, sampling_size)

    def build(self, problem: Problem) -> Algorithm:
        """The pure functions for one problem."""
        budget = self.budget(problem.sampling_size, problem.num_cells)
        depth = self.depth
        cap = jnp.iinfo(jnp.int32).max if self.max_samples is None else self.max_samples

        def insert_into_cell(state, cell, genotype, fitness, descriptor, count, outside):
            """Elitist depth insertion of one solution into one cell, keeping it sorted."""
            store = state.store
            row_f = jnp.concatenate([store.fitness[cell], fitness[None]])
            keep = jnp.argsort(-row_f, stable=True)[:depth]  # ties: incumbents first

            def row(values, new):
                return jnp.concatenate([values[cell], new[None]])[keep]

            store = CellStore(
                genotypes=store.genotypes.at[cell].set(row(store.genotypes, genotype)),
                fitness=store.fitness.at[cell].set(row_f[keep]),
                descriptors=store.descriptors.at[cell].set(row(store.descriptors, descriptor)),
                counts=store.counts.at[cell].set(row(store.counts, count)),
            )
            outside_row = row(state.outside, outside)
            return state._replace(store=store, outside=state.outside.at[cell].set(outside_row))

        def remove_elite(state, cell):
            """Empties slot 0 of ``cell`` and shifts its depth up."""
            store = state.store

            def shift(x, fill):
                return x.at[cell].set(
                    jnp.concatenate([x[cell, 1:], jnp.full_like(x[cell, :1], fill)])
                )

            store = CellStore(
                genotypes=shift(store.genotypes, 0.0),
                fitness=shift(store.fitness, -jnp.inf),
                descriptors=shift(store.descriptors, 0.0),
                counts=shift(store.counts, 0),
            )
            return state._replace(store=store, outside=shift(state.outside, 0))

        def offspring_means(state):
            count = jnp.maximum(state.offspring_count, 1)
            return state.offspring_fitness_sum / count, state.offspring_descriptor_sum / count

        def decide(state):
            """After an offspring sample: insert it, discard it, or keep resampling it."""
            fitness, descriptor = offspring_means(state)
            cell = archive.cell_index(descriptor[None], state.lookup)[0]
            elite_f = state.store.fitness[cell, 0]
            elite_n = state.store.counts[cell, 0]
            failed = ~jnp.isfinite(fitness)
            empty = elite_f == -jnp.inf
            done = empty | (state.offspring_count >= jnp.minimum(elite_n, cap))
            discard = failed | (~empty & (fitness < elite_f))
            insert = ~discard & done
            inserted = insert_into_cell(
                state,
                cell,
                state.offspring,
                fitness,
                descriptor,
                state.offspring_count,
                jnp.int32(0),
            )
            state = jax.tree_util.tree_map(lambda a, b: jnp.where(insert, a, b), inserted, state)
            phase = jnp.where(discard | insert, NEW, RESAMPLE)
            return state._replace(phase=phase.astype(jnp.int32), target=cell)

        def start(state, genotype, fitness, descriptor):
            state = state._replace(
                offspring=genotype,
                offspring_fitness_sum=fitness,
                offspring_descriptor_sum=descriptor,
                offspring_count=jnp.int32(1),
            )
            cell = archive.cell_index(descriptor[None], state.lookup)[0]
            occupied = state.store.fitness[cell, 0] > -jnp.inf
            challenged = state._replace(phase=jnp.int32(CHALLENGE), target=cell)
            # an empty cell (or a failed first evaluation) is decided at once
            decided = decide(state)
            return jax.tree_util.tree_map(
                lambda a, b: jnp.where(occupied & jnp.isfinite(fitness), a, b), challenged, decided
            )

        def challenge(state, fitness, descriptor):
            cell = state.target
            store = state.store
            n = store.counts[cell, 0]
            mean_f = (n * store.fitness[cell, 0] + fitness) / (n + 1)
            mean_d = (n * store.descriptors[cell, 0] + descriptor) / (n + 1)
            sample_cell = archive.cell_index(descriptor[None], state.lookup)[0]
            outside = state.outside[cell, 0] + (sample_cell != cell).astype(jnp.int32)
            genotype = store.genotypes[cell, 0]
            state = remove_elite(state, cell)
            new_cell = archive.cell_index(mean_d[None], state.lookup)[0]
            drifted_out = (n + 1 >= self.min_evaluations) & (
                outside > self.max_outside_fraction * (n + 1)
            )
            keep = jnp.isfinite(mean_f) & ~drifted_out
            kept = insert_into_cell(state, new_cell, genotype, mean_f, mean_d, n + 1, outside)
            state = jax.tree_util.tree_map(lambda a, b: jnp.where(keep, a, b), kept, state)
            return decide(state)

        def resample(state, fitness, descriptor):
            state = state._replace(
                offspring_fitness_sum=state.offspring_fitness_sum + fitness,
                offspring_descriptor_sum=state.offspring_descriptor_sum + descriptor,
                offspring_count=state.offspring_count + 1,
            )
            return decide(state)

        def initial_request(genotypes):
            return Request(genotypes, jnp.ones(genotypes.shape[0], bool), None)

        def init(key, lookup, request, fitness, descriptors):
            del key
            store, used = insert_initial_population(
                problem, depth, lookup, request, fitness, descriptors
            )
            return AdaptiveState(
                store=store,
                outside=jnp.zeros(store.counts.shape, jnp.int32),
                lookup=lookup,
                generation=jnp.int32(0),
                evaluations=used,
                phase=jnp.int32(NEW),
                offspring=jnp.zeros(problem.genotype_size, jnp.float32),
                offspring_fitness_sum=jnp.float32(0.0),
                offspring_descriptor_sum=jnp.zeros(problem.descriptor_size, jnp.float32),
                offspring_count=jnp.int32(0),
                target=jnp.int32(0),
            )

        def ask(key, state):
            first_key, second_key, variation_key = jax.random.split(key, 3)
            new = operators.isoline_variation(
                variation_key,
                containers.select_best(first_key, state.store, 1),
                containers.select_best(second_key, state.store, 1),
                iso_sigma=self.iso_sigma,
                line_sigma=self.line_sigma,
            )[0]
            genotype = jnp.select(
                [state.phase == NEW, state.phase == CHALLENGE],
                [new, state.store.genotypes[state.target, 0]],
                state.offspring,
            )
            return Request(genotype[None], jnp.ones(1, bool), new)

        def tell(key, state, request, fitness, descriptors):
            del key
            fitness, descriptor = fitness[0], descriptors[0]
            state = jax.lax.switch(
                state.phase,
                [
                    lambda s: start(s, request.info, fitness, descriptor),
                    lambda s: challenge(s, fitness, descriptor),
                    lambda s: resample(s, fitness, descriptor),
                ],
                state,
            )
            return state._replace(evaluations=state.evaluations + 1)

        return Algorithm(self.name, self, problem, budget, initial_request, init, ask, tell)
