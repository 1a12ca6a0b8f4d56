"""MAP-Elites, MAP-Elites-Random and MAP-Elites-sampling.

See docs/methodology.md: MAP-Elites; MAP-Elites-Random; MAP-Elites-sampling.

One elite per cell, elitist insertion. ``num_samples = N > 1`` evaluates every offspring (and
the initial population) ``N`` times and keeps the means (MAP-Elites-sampling, ``B = S / N``);
``emitter = "random"`` replaces the Iso+LineDD offspring by uniform random genotypes
(MAP-Elites-Random).
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import jax
import jax.numpy as jnp

from uqd_algos import containers, operators
from uqd_algos.core import (
    Algorithm,
    ArchiveState,
    Budget,
    Problem,
    sampled_budget,
    sampled_candidates,
    sampled_request,
)

__all__ = ["MapElitesConfig"]


@dataclasses.dataclass(frozen=True)
class MapElitesConfig:
    """MAP-Elites and its single-depth variants.

    Attributes:
        num_samples: Evaluations per offspring ``N`` (1 for MAP-Elites, 32 for ME-sampling).
        emitter: ``"isoline"`` (Iso+LineDD from the archive) or ``"random"`` (uniform in the
            genotype bounds).
        iso_sigma: Iso+LineDD isotropic std.
        line_sigma: Iso+LineDD line std.
    """

    num_samples: int = 1
    emitter: Literal["isoline", "random"] = "isoline"
    iso_sigma: float = 0.005
    line_sigma: float = 0.05

    def __post_init__(self) -> None:
        if isinstance(self.num_samples, bool) or not isinstance(self.num_samples, int):
            raise TypeError(f"num_samples must be an int, got {self.num_samples!r}")
        if self.num_samples < 1:
            raise ValueError(f"num_samples must be >= 1, got {self.num_samples}")
        if self.emitter not in ("isoline", "random"):
            raise ValueError(f"emitter must be 'isoline' or 'random', got {self.emitter!r}")
        for name in ("iso_sigma", "line_sigma"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")

    @property
    def name(self) -> str:
        """The registry name of this variant."""
        if self.emitter == "random":
            return "map-elites-random"
        return "map-elites-sampling" if self.num_samples > 1 else "map-elites"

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

        def insert(state, request, fitness, descriptors):
            *candidates, used = sampled_candidates(state, request, fitness, descriptors, n)
            offspring, cells, fitness, descriptors, counts = candidates
            store = containers.insert_elitist(
                state.store, cells, offspring, fitness, descriptors, counts
            )
            return ArchiveState(store, state.lookup, state.generation, state.evaluations + used)

        def init(key, lookup, request_, fitness, descriptors):
            del key
            store = containers.empty_store(
                problem.num_cells, 1, problem.genotype_size, problem.descriptor_size
            )
            state = ArchiveState(store, lookup, jnp.int32(0), jnp.int32(0))
            return insert(state, request_, fitness, descriptors)

        def ask(key, state):
            if self.emitter == "random":
                offspring = operators.uniform_genotypes(
                    key, budget.batch_size, problem.genotype_size, problem.genotype_bounds
                )
            else:
                first_key, second_key, variation_key = jax.random.split(key, 3)
                offspring = operators.isoline_variation(
                    variation_key,
                    containers.select_best(first_key, state.store, budget.batch_size),
                    containers.select_best(second_key, state.store, budget.batch_size),
                    iso_sigma=self.iso_sigma,
                    line_sigma=self.line_sigma,
                )
            return request(offspring)

        def tell(key, state, request_, fitness, descriptors):
            del key
            state = insert(state, request_, fitness, descriptors)
            return state._replace(generation=state.generation + 1)

        return Algorithm(self.name, self, problem, budget, request, init, ask, tell)
