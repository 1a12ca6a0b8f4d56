"""The state of Adaptive-sampling's state machine and the static numbers of its steps.

See docs/methodology.md: Adaptive-sampling, and :mod:`uqd_algos.algorithms.adaptive_sampling`
for the algorithm. :class:`AdaptivePlan` holds the numbers every step reads (a Python record,
static under ``jit``); :class:`AdaptiveState` is what one ``ask``/``tell`` round carries: the
archive, the generation's offspring, the stack of solutions under consideration
(:class:`Subjects`) and the undo log of the current candidate (:class:`Undo`). The steps are in
:mod:`uqd_algos.algorithms.adaptive_sampling_steps`.
"""

from __future__ import annotations

import dataclasses
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from uqd_algos import containers
from uqd_algos.containers import CellStore
from uqd_envs.archive import CellLookup

__all__ = [
    "CHECK",
    "IDLE",
    "MEMBER",
    "NEW",
    "RESUME",
    "SETTLE",
    "SUBJECT",
    "AdaptivePlan",
    "AdaptiveState",
    "Subjects",
    "Undo",
    "empty_consideration",
]

# what the next round evaluates
SETTLE, NEW, SUBJECT, MEMBER, IDLE = 0, 1, 2, 3, 4
# where a solution under consideration stands: step 1 next, or step 3 next
CHECK, RESUME = 0, 1


@dataclasses.dataclass(frozen=True, kw_only=True)
class AdaptivePlan:
    """The static numbers of Adaptive-sampling for one problem.

    Attributes:
        size: ``S``, offspring and evaluations per generation.
        depth: ``D``, solutions kept per cell.
        most: ``E``, the samples after which a solution is not evaluated again.
        capacity: Entries of the stack: the candidate and ``D max_drift_depth`` drifted members.
        logged: Cells a candidate can change (undo log rows) before a rollback,
            ``2 capacity``.
        num_cells: ``C``; as a cell index, out of range (insertion drops it).
        genotype_size: ``G``.
        descriptor_size: ``d``.
        iso_sigma: Iso+LineDD isotropic std.
        line_sigma: Iso+LineDD line std.
    """

    size: int
    depth: int
    most: int
    capacity: int
    logged: int
    num_cells: int
    genotype_size: int
    descriptor_size: int
    iso_sigma: float
    line_sigma: float

    @property
    def worst(self) -> int:
        """The worst slot of a cell, ``D - 1``."""
        return self.depth - 1

    @property
    def no_cell(self) -> int:
        """An out-of-range cell: insertion drops it."""
        return self.num_cells


class Subjects(NamedTuple):
    """The stack of solutions under consideration (the top one is worked on).

    Attributes:
        genotypes: float32 ``(K, G)``.
        fitness: float32 ``(K,)`` mean fitness.
        descriptors: float32 ``(K, d)`` mean descriptor.
        counts: int32 ``(K,)`` samples behind the means.
        cells: int32 ``(K,)`` the cell each competes for (set at step 1).
        stages: int32 ``(K,)`` ``CHECK`` or ``RESUME``.
        size: int32 entries in use.
    """

    genotypes: jax.Array
    fitness: jax.Array
    descriptors: jax.Array
    counts: jax.Array
    cells: jax.Array
    stages: jax.Array
    size: jax.Array


class Undo(NamedTuple):
    """What a rollback needs: the original rows of the cells the current candidate changed.

    Attributes:
        cells: int32 ``(U,)`` the logged cells (out of range where unused).
        rows: The logged rows, a store of ``U`` cells.
        size: int32 logged rows.
    """

    cells: jax.Array
    rows: CellStore
    size: jax.Array


class AdaptiveState(NamedTuple):
    """Archive, the generation's offspring and the consideration in progress.

    Attributes:
        store: The cell store (sorted best first in each cell).
        lookup: Centroids and bucket grid.
        generation: int32 generations done.
        evaluations: int32 evaluations used so far.
        round: int32 rounds done in the current generation.
        spent: int32 evaluations spent in the current generation.
        offspring: float32 ``(S, G)`` the current generation's offspring.
        next_offspring: int32 index of the next offspring to consider.
        pending: int32 what the next round evaluates (``NEW``, ``SUBJECT``, ``MEMBER`` or
            ``IDLE`` once the generation's budget is spent).
        subjects: The solutions under consideration.
        member: int32 the slot of the cell member evaluated next (during a cell re-evaluation).
        member_fitness: float32 ``(D,)`` the cell members' new samples.
        member_descriptors: float32 ``(D, d)``.
        undo: The rows the current candidate changed, as they were before it (for a rollback).
        rollbacks: int32 candidates rolled back (one per generation at most).
        dropped: int32 drifted members dropped because the stack was full.
    """

    store: CellStore
    lookup: CellLookup
    generation: jax.Array
    evaluations: jax.Array
    round: jax.Array
    spent: jax.Array
    offspring: jax.Array
    next_offspring: jax.Array
    pending: jax.Array
    subjects: Subjects
    member: jax.Array
    member_fitness: jax.Array
    member_descriptors: jax.Array
    undo: Undo
    rollbacks: jax.Array
    dropped: jax.Array


def empty_consideration(plan: AdaptivePlan) -> dict[str, Any]:
    """The stack, the members' samples and the undo log, empty: fields of an AdaptiveState."""
    capacity, logged, depth = plan.capacity, plan.logged, plan.depth
    g, d = plan.genotype_size, plan.descriptor_size
    return {
        "subjects": Subjects(
            genotypes=jnp.zeros((capacity, g), jnp.float32),
            fitness=jnp.zeros(capacity, jnp.float32),
            descriptors=jnp.zeros((capacity, d), jnp.float32),
            counts=jnp.zeros(capacity, jnp.int32),
            cells=jnp.full(capacity, plan.no_cell, jnp.int32),
            stages=jnp.zeros(capacity, jnp.int32),
            size=jnp.int32(0),
        ),
        "member": jnp.int32(0),
        "member_fitness": jnp.zeros(depth, jnp.float32),
        "member_descriptors": jnp.zeros((depth, d), jnp.float32),
        "undo": Undo(
            cells=jnp.full(logged, plan.no_cell, jnp.int32),
            rows=containers.empty_store(logged, depth, g, d),
            size=jnp.int32(0),
        ),
    }
