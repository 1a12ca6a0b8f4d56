"""Deep-Grid and Deep-Grid-sampling (docs/methodology.md: Deep-Grid; Deep-Grid-sampling).

Each cell keeps ``D = 32`` solutions. Parents are drawn from a uniformly chosen filled cell by
the in-cell roulette (min-max normalised fitness, uniform fallback), and every valid offspring is
added (:func:`~uqd_algos.containers.insert_add_all`): at most ``D`` newcomers per cell per
generation, into empty slots first, then over random occupants. ``num_samples = N > 1`` is
Deep-Grid-sampling (``B = S / N``, means over the ``N`` samples). The initial population is
inserted once. The corrected metrics use the in-cell selector (docs/methodology.md: In-cell
corrected archive (Deep-Grid)).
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
    check_positive_int,
    sampled_budget,
    sampled_candidates,
    sampled_request,
)
from uqd_envs.metrics import roulette_selector

__all__ = ["DeepGridConfig"]


@dataclasses.dataclass(frozen=True)
class DeepGridConfig:
    """Deep-Grid (``num_samples = 1``) and Deep-Grid-sampling.

    Attributes:
        depth: Slots per cell ``D``.
        num_samples: Evaluations per offspring ``N``.
        iso_sigma: Iso+LineDD isotropic std.
        line_sigma: Iso+LineDD line std.
    """

    depth: int = 32
    num_samples: int = 1
    iso_sigma: float = 0.005
    line_sigma: float = 0.05

    def __post_init__(self) -> None:
        check_positive_int("depth", self.depth)
        check_positive_int("num_samples", self.num_samples)

    @property
    def name(self) -> str:
        """The registry name of this variant."""
        return "deep-grid-sampling" if self.num_samples > 1 else "deep-grid"

    def budget(self, sampling_size: int, num_cells: int = 1024) -> Budget:
        """``B = S // N``, ``N * B`` evaluations per generation."""
        del num_cells
        return sampled_budget(self.name, sampling_size, self.num_samples)

    def build(self, problem: Problem) -> Algorithm:
        """The pure functions for one problem."""
        budget = self.budget(problem.sampling_size, problem.num_cells)
        n = self.num_samples

        def request(genotypes):
            return sampled_request(genotypes, n)

        def insert(key, state, request_, fitness, descriptors):
            *candidates, used = sampled_candidates(state, request_, fitness, descriptors, n)
            offspring, cells, fitness, descriptors, counts = candidates
            store = containers.insert_add_all(
                state.store, key, cells, offspring, fitness, descriptors, counts
            )
            return ArchiveState(store, state.lookup, state.generation, state.evaluations + used)

        def init(key, lookup, request_, fitness, descriptors):
            store = containers.empty_store(
                problem.num_cells, self.depth, problem.genotype_size, problem.descriptor_size
            )
            state = ArchiveState(store, lookup, jnp.int32(0), jnp.int32(0))
            return insert(key, state, request_, fitness, descriptors)

        def ask(key, state):
            first_key, second_key, variation_key = jax.random.split(key, 3)
            offspring = operators.isoline_variation(
                variation_key,
                containers.select_roulette(first_key, state.store, budget.batch_size),
                containers.select_roulette(second_key, state.store, budget.batch_size),
                iso_sigma=self.iso_sigma,
                line_sigma=self.line_sigma,
            )
            return request(offspring)

        def tell(key, state, request_, fitness, descriptors):
            state = insert(key, state, request_, fitness, descriptors)
            return state._replace(generation=state.generation + 1)

        return Algorithm(
            self.name,
            self,
            problem,
            budget,
            request,
            init,
            ask,
            tell,
            metric_selector=roulette_selector,
        )
