"""Adaptive-sampling (Justesen, Risi and Mouret 2019) as the UQD authors implemented it.

See docs/methodology.md: Adaptive-sampling. The UQD paper describes the algorithm (its section
IV-B) without running it; its authors implemented it later, in their Extract-QD code base
(``core/containers/adaptive_sampling_repertoire.py``). This module follows that implementation,
with its refill bug fixed, as a state machine of one evaluation per ``ask``/``tell`` round.

Each cell keeps ``D`` solutions (``depth``, 10 by default) sorted best first, each with the
running mean of its fitness and descriptor samples and their count. A generation draws ``S``
offspring (Iso+LineDD from uniform filled cells' best slots) and considers them **one at a
time**, spending at most ``S`` evaluations. Considering a solution ``x`` (an offspring after its
first evaluation, or an archive member that drifted out of its cell):

1. ``c`` is the cell of ``x``'s mean descriptor and ``L`` the **worst** slot of ``c`` (slot
   ``D - 1``), with ``n_L`` samples. If ``n_L = 0`` the cell has room: ``x`` is inserted.
2. If ``x``'s mean fitness is not above ``L``'s and ``L`` holds fewer than ``E`` samples, every
   member of ``c`` is evaluated once more; the cell is emptied, the members whose new mean
   descriptor still falls in ``c`` are put back (sorted), and each member that drifted to
   another cell is considered there in turn, by this same procedure (steps 1-4), before ``x``
   goes on.
3. With ``c``'s worst slot read again: ``x`` is inserted if the cell now has room, and
   discarded if its mean fitness is not above the worst's.
4. While ``x`` has fewer samples than the worst slot, it is evaluated once more (its cell
   recomputed) and goes back to step 1; when it has as many, it is inserted by the elitist depth
   rule (it beats the worst slot, so it stays).

A candidate whose next evaluation would exceed the generation's ``S`` is **rolled back**: the
archive returns to its state before the candidate (the members' re-evaluations it caused are
undone with it, as in the authors' code) and the generation ends. The evaluations it spent are
counted.

Where we differ from the authors' code, and why:

* **Emptied slots are empty.** Their code refills an emptied cell with ``-inf`` sample buffers,
  which count as 500 samples, so every later newcomer of that cell is re-evaluated up to 500
  times; here an emptied slot has count 0 (the fix the authors' own data structure intended, a
  NaN buffer).
* **At most ``E`` samples per solution** (``max_samples_per_solution``, 500 as in their code).
  Their solutions keep a sliding window of the last ``E`` samples; ours keep exact running means
  over all their samples (as the paper's Archive-sampling), so instead a member that already
  holds ``E`` samples is not evaluated again when its cell is re-evaluated (its row is padding
  and costs nothing). Until a solution reaches ``E`` samples the two are the same.
* **Drifted members wait on a stack** of ``D * max_drift_depth`` entries (their code recurses
  without bound). A member that drifts when the stack is full is dropped and counted in
  ``AdaptiveState.dropped``.
* **Rollbacks use an undo log** of the rows a candidate changed, ``2 (1 + D max_drift_depth)``
  cells (their code keeps the whole archive). A candidate that would change more cells is rolled
  back as if its budget had run out. Both limits are far above what a candidate does on the
  paper's tasks; ``dropped`` and ``rollbacks`` count what happened.
* A failed sample (non-finite fitness or descriptor) ends the solution: it is discarded (their
  code turns a NaN fitness into ``-inf`` and lets the insertion drop it).

The initial population (``S`` individuals, one evaluation each) is inserted by the elitist
depth rule.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from uqd_algos import containers
from uqd_algos.containers import Candidates, CellStore
from uqd_algos.core import (
    Algorithm,
    Budget,
    Problem,
    Request,
    check_int,
    check_sampling_size,
)
from uqd_algos.modules import insertion, selection, variation
from uqd_envs import archive
from uqd_envs.archive import CellLookup

__all__ = ["AdaptiveSamplingConfig", "AdaptiveState"]

# what the next round evaluates
SETTLE, NEW, SUBJECT, MEMBER, IDLE = 0, 1, 2, 3, 4
# where a solution under consideration stands: step 1 next, or step 3 next
CHECK, RESUME = 0, 1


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


@dataclasses.dataclass(frozen=True)
class AdaptiveSamplingConfig:
    """Adaptive-sampling.

    Attributes:
        depth: Solutions kept per cell ``D`` (10, as the authors ran it).
        max_samples_per_solution: ``E``: a solution holding this many samples is not evaluated
            again (500, the authors' sample-buffer length).
        max_drift_depth: The stack of drifted members holds ``depth * max_drift_depth``
            entries.
        iso_sigma: Iso+LineDD isotropic std.
        line_sigma: Iso+LineDD line std.
    """

    depth: int = 10
    max_samples_per_solution: int = 500
    max_drift_depth: int = 4
    iso_sigma: float = 0.005
    line_sigma: float = 0.05

    name = "adaptive-sampling"

    def __post_init__(self) -> None:
        check_int("depth", self.depth)
        check_int("max_samples_per_solution", self.max_samples_per_solution)
        check_int("max_drift_depth", self.max_drift_depth)

    def budget(self, sampling_size: int, num_cells: int = 1024) -> Budget:
        """``S`` rounds of at most one evaluation per generation; ``S`` offspring."""
        del num_cells
        check_sampling_size(self.name, sampling_size, 0, 1)
        return Budget(sampling_size, sampling_size, sampling_size, sampling_size, 1, sampling_size)

    def build(self, problem: Problem) -> Algorithm:
        """The pure functions for one problem."""
        budget = self.budget(problem.sampling_size, problem.num_cells)
        size = problem.sampling_size
        depth = self.depth
        most = self.max_samples_per_solution
        capacity = 1 + depth * self.max_drift_depth
        logged = 2 * capacity  # cells a candidate can change (undo log rows) before a rollback
        worst = depth - 1
        no_cell = problem.num_cells  # an out-of-range cell: insertion drops it

        def emit(key, store):
            first_key, second_key, variation_key = jax.random.split(key, 3)
            return variation.isoline_variation(
                variation_key,
                selection.select_best(first_key, store, size),
                selection.select_best(second_key, store, size),
                iso_sigma=self.iso_sigma,
                line_sigma=self.line_sigma,
            )

        def cell_of(descriptor, lookup):
            return archive.cell_index(descriptor[None], lookup)[0]

        # -- the stack ------------------------------------------------------------------------

        def push(subjects, genotype, fitness, descriptor, count):
            i = subjects.size
            return Subjects(
                genotypes=subjects.genotypes.at[i].set(genotype),
                fitness=subjects.fitness.at[i].set(fitness),
                descriptors=subjects.descriptors.at[i].set(descriptor),
                counts=subjects.counts.at[i].set(count),
                cells=subjects.cells.at[i].set(no_cell),
                stages=subjects.stages.at[i].set(CHECK),
                size=i + 1,
            )

        def top(state):
            i = state.subjects.size - 1
            s = state.subjects
            return i, s.genotypes[i], s.fitness[i], s.descriptors[i], s.counts[i], s.cells[i]

        def pop(state):
            return state._replace(subjects=state.subjects._replace(size=state.subjects.size - 1))

        def insert_into_cell(store, cell, genotype, fitness, descriptor, count):
            """Elitist depth insertion into one cell (ties keep the incumbents), ``O(D G)``."""
            _, keep = jax.lax.top_k(jnp.append(store.fitness[cell], fitness), depth)

            def row(values, new):
                return values.at[cell].set(jnp.concatenate([values[cell], new[None]])[keep])

            return CellStore(
                genotypes=row(store.genotypes, genotype),
                fitness=row(store.fitness, fitness),
                descriptors=row(store.descriptors, descriptor),
                counts=row(store.counts, count),
            )

        # -- the undo log -----------------------------------------------------------------------

        def log(state, cell):
            """Records ``cell``'s row before the candidate changes it (once per cell)."""
            undo = state.undo
            i = jnp.minimum(undo.size, logged - 1)
            new = ~jnp.any(undo.cells == cell)
            rows = jax.tree_util.tree_map(
                lambda r, x: r.at[i].set(jnp.where(new, x[cell], r[i])), undo.rows, state.store
            )
            return state._replace(
                undo=Undo(
                    cells=undo.cells.at[i].set(jnp.where(new, cell, undo.cells[i])),
                    rows=rows,
                    size=undo.size + new.astype(jnp.int32),
                )
            )

        def change(state, cell, modify):
            """``modify(state)`` after logging ``cell``.

            A candidate that would change more cells than the log holds is rolled back instead
            (and the generation ends).
            """
            undo = state.undo
            fits = jnp.any(undo.cells == cell) | (undo.size < logged)
            return jax.lax.cond(fits, lambda s: modify(log(s, cell)), rollback, state)

        def insert_top(state):
            """Inserts the top solution into its cell, and pops it."""
            _, genotype, fitness, descriptor, count, cell = top(state)

            def modify(state):
                store = insert_into_cell(state.store, cell, genotype, fitness, descriptor, count)
                return pop(state._replace(store=store))

            return change(state, cell, modify)

        def set_stage(state, stage):
            i = state.subjects.size - 1
            return state._replace(
                subjects=state.subjects._replace(stages=state.subjects.stages.at[i].set(stage))
            )

        def rollback(state):
            undo = state.undo
            # unused log entries have an out-of-range cell: the scatter drops them
            store = jax.tree_util.tree_map(
                lambda x, rows: x.at[undo.cells].set(rows, mode="drop"), state.store, undo.rows
            )
            empty = state.subjects._replace(size=jnp.int32(0))
            return state._replace(
                store=store,
                subjects=empty,
                pending=jnp.int32(IDLE),
                rollbacks=state.rollbacks + 1,
            )

        def spend_or_rollback(state, need, pending):
            """``pending`` if ``need`` more evaluations fit the generation, else a rollback."""
            fits = state.spent + need <= size
            return jax.lax.cond(
                fits, lambda s: s._replace(pending=jnp.int32(pending)), rollback, state
            )

        # -- one step of the consideration (no evaluation) --------------------------------------

        def next_candidate(state):
            fits = state.spent + 1 <= size
            undo = state.undo._replace(
                cells=jnp.full(logged, no_cell, jnp.int32), size=jnp.int32(0)
            )
            return state._replace(pending=jnp.where(fits, NEW, IDLE).astype(jnp.int32), undo=undo)

        def check(state):
            """Step 1 and 2 for the top solution."""
            i, _, fitness, descriptor, _, _ = top(state)
            cell = cell_of(descriptor, state.lookup)
            state = state._replace(
                subjects=state.subjects._replace(cells=state.subjects.cells.at[i].set(cell))
            )
            worst_fitness = state.store.fitness[cell, worst]
            worst_count = state.store.counts[cell, worst]
            failed = ~jnp.isfinite(fitness) | ~jnp.all(jnp.isfinite(descriptor))
            reevaluate = (fitness <= worst_fitness) & (worst_count < most)
            members = state.store.counts[cell] < most
            first_member = jnp.argmax(members).astype(jnp.int32)
            branch = jnp.select([failed, worst_count == 0, reevaluate], [0, 1, 2], 3)
            return jax.lax.switch(
                branch,
                [
                    pop,
                    insert_top,
                    lambda s: spend_or_rollback(
                        set_stage(s, RESUME)._replace(member=first_member),
                        jnp.sum(members, dtype=jnp.int32),
                        MEMBER,
                    ),
                    lambda s: set_stage(s, RESUME),
                ],
                state,
            )

        def resume(state):
            """Steps 3 and 4 for the top solution."""
            _, _, fitness, _, count, cell = top(state)
            worst_fitness = state.store.fitness[cell, worst]
            worst_count = state.store.counts[cell, worst]
            branch = jnp.select(
                [worst_count == 0, fitness <= worst_fitness, count < worst_count], [0, 1, 2], 0
            )
            return jax.lax.switch(
                branch,
                [insert_top, pop, lambda s: spend_or_rollback(s, 1, SUBJECT)],
                state,
            )

        def step(state):
            stage = state.subjects.stages[jnp.maximum(state.subjects.size - 1, 0)]
            branch = jnp.where(state.subjects.size == 0, 0, 1 + stage)
            return jax.lax.switch(branch, [next_candidate, check, resume], state)

        def settle(state):
            """Steps until the next round has an evaluation to make (or the budget is spent)."""
            return jax.lax.while_loop(lambda s: s.pending == SETTLE, step, state)

        # -- the outcome of one evaluation ------------------------------------------------------

        def new_offspring(state, fitness, descriptor):
            genotype = state.offspring[state.next_offspring]
            subjects = push(state.subjects, genotype, fitness, descriptor, jnp.int32(1))
            return state._replace(subjects=subjects, next_offspring=state.next_offspring + 1)

        def subject_sample(state, fitness, descriptor):
            i, _, mean_f, mean_d, count, _ = top(state)
            total = count + 1
            s = state.subjects
            subjects = s._replace(
                fitness=s.fitness.at[i].set((count * mean_f + fitness) / total),
                descriptors=s.descriptors.at[i].set((count * mean_d + descriptor) / total),
                counts=s.counts.at[i].set(total),
                stages=s.stages.at[i].set(CHECK),
            )
            return state._replace(subjects=subjects)

        def member_sample(state, fitness, descriptor):
            slot = state.member
            state = state._replace(
                member_fitness=state.member_fitness.at[slot].set(fitness),
                member_descriptors=state.member_descriptors.at[slot].set(descriptor),
            )
            cell = top(state)[-1]
            later = (jnp.arange(depth) > slot) & (state.store.counts[cell] < most)
            more = jnp.any(later)
            state = state._replace(member=jnp.argmax(later).astype(jnp.int32))
            return jax.lax.cond(
                more, lambda s: s._replace(pending=jnp.int32(MEMBER)), reevaluated_cell, state
            )

        def reevaluated_cell(state):
            """Step 2's end: the cell's members with their new samples, put back or pushed."""
            return change(state, top(state)[-1], put_back_and_push)

        def put_back_and_push(state):
            cell = top(state)[-1]
            store = state.store
            counts = store.counts[cell]
            sampled = counts < most
            n = counts.astype(jnp.float32)
            old_f, old_d = store.fitness[cell], store.descriptors[cell]
            fitness = jnp.where(sampled, (n * old_f + state.member_fitness) / (n + 1), old_f)
            new_d = (n[:, None] * old_d + state.member_descriptors) / (n + 1)[:, None]
            descriptors = jnp.where(sampled[:, None], new_d, old_d)
            counts = counts + sampled.astype(jnp.int32)
            cells = archive.cell_index(descriptors, state.lookup)
            valid = jnp.isfinite(fitness) & jnp.all(jnp.isfinite(descriptors), axis=1)
            stays = valid & (cells == cell)
            drifted = valid & (cells != cell)
            # the cell emptied, and the members still in it put back, sorted best first
            _, order = jax.lax.top_k(jnp.where(stays, fitness, -jnp.inf), depth)
            back = stays[order]

            def row(values, new, fill):
                fill = jnp.full_like(new[order], fill)
                mask = back.reshape((depth,) + (1,) * (new.ndim - 1))
                return values.at[cell].set(jnp.where(mask, new[order], fill))

            genotypes = store.genotypes[cell]
            store = CellStore(
                genotypes=row(store.genotypes, genotypes, 0.0),
                fitness=row(store.fitness, fitness, -jnp.inf),
                descriptors=row(store.descriptors, descriptors, 0.0),
                counts=row(store.counts, counts, 0),
            )
            # the drifted members go on the stack, the best slot on top (considered first)
            room = capacity - state.subjects.size
            rank = jnp.cumsum(drifted) - 1  # among the drifted, by slot
            pushed = jnp.minimum(jnp.sum(drifted), room)
            kept = drifted & (rank < pushed)
            position = jnp.where(kept, state.subjects.size + pushed - 1 - rank, capacity)
            s = state.subjects

            def put(buffer, values):
                return buffer.at[position].set(values, mode="drop")

            subjects = Subjects(
                genotypes=put(s.genotypes, genotypes),
                fitness=put(s.fitness, fitness),
                descriptors=put(s.descriptors, descriptors),
                counts=put(s.counts, counts),
                cells=put(s.cells, jnp.full(depth, no_cell, jnp.int32)),
                stages=put(s.stages, jnp.full(depth, CHECK, jnp.int32)),
                size=s.size + pushed,
            )
            return state._replace(
                store=store,
                subjects=subjects,
                pending=jnp.int32(SETTLE),
                dropped=state.dropped + jnp.sum(drifted) - pushed,
            )

        # -- the protocol -----------------------------------------------------------------------

        def initial_request(genotypes):
            return Request(genotypes, jnp.ones(genotypes.shape[0], bool), None)

        def init(key, lookup, request, fitness, descriptors):
            store = insertion.insert_top_depth(
                containers.empty_store(
                    problem.num_cells, depth, problem.genotype_size, problem.descriptor_size
                ),
                archive.cell_index(descriptors, lookup),
                Candidates(
                    request.genotypes, fitness, descriptors, jnp.ones(fitness.shape, jnp.int32)
                ),
            )
            used = jnp.sum(request.mask, dtype=jnp.int32)
            g, d = problem.genotype_size, problem.descriptor_size
            state = AdaptiveState(
                store=store,
                lookup=lookup,
                generation=jnp.int32(0),
                evaluations=used,
                round=jnp.int32(0),
                spent=jnp.int32(0),
                offspring=emit(key, store),
                next_offspring=jnp.int32(0),
                pending=jnp.int32(SETTLE),
                subjects=Subjects(
                    genotypes=jnp.zeros((capacity, g), jnp.float32),
                    fitness=jnp.zeros(capacity, jnp.float32),
                    descriptors=jnp.zeros((capacity, d), jnp.float32),
                    counts=jnp.zeros(capacity, jnp.int32),
                    cells=jnp.full(capacity, no_cell, jnp.int32),
                    stages=jnp.zeros(capacity, jnp.int32),
                    size=jnp.int32(0),
                ),
                member=jnp.int32(0),
                member_fitness=jnp.zeros(depth, jnp.float32),
                member_descriptors=jnp.zeros((depth, d), jnp.float32),
                undo=Undo(
                    cells=jnp.full(logged, no_cell, jnp.int32),
                    rows=containers.empty_store(logged, depth, g, d),
                    size=jnp.int32(0),
                ),
                rollbacks=jnp.int32(0),
                dropped=jnp.int32(0),
            )
            return settle(state)

        def ask(key, state):
            del key
            i = jnp.maximum(state.subjects.size - 1, 0)
            cell = jnp.minimum(state.subjects.cells[i], problem.num_cells - 1)
            genotype = jnp.select(
                [state.pending == NEW, state.pending == SUBJECT, state.pending == MEMBER],
                [
                    state.offspring[jnp.minimum(state.next_offspring, size - 1)],
                    state.subjects.genotypes[i],
                    state.store.genotypes[cell, state.member],
                ],
                jnp.zeros(problem.genotype_size, jnp.float32),
            )
            mask = state.pending != IDLE
            return Request(genotype[None], mask[None], None)

        def tell(key, state, request, fitness, descriptors):
            fitness, descriptor = fitness[0], descriptors[0]
            used = jnp.sum(request.mask, dtype=jnp.int32)
            pending = state.pending
            state = state._replace(pending=jnp.int32(SETTLE), spent=state.spent + used)
            state = jax.lax.switch(
                jnp.clip(pending - NEW, 0, 3),
                [
                    lambda s: new_offspring(s, fitness, descriptor),
                    lambda s: subject_sample(s, fitness, descriptor),
                    lambda s: member_sample(s, fitness, descriptor),
                    lambda s: s._replace(pending=jnp.int32(IDLE)),
                ],
                state,
            )
            state = settle(state)
            state = state._replace(evaluations=state.evaluations + used, round=state.round + 1)

            def next_generation(s):
                # every round before the budget is spent spends one evaluation, so after ``S``
                # rounds the generation is over (IDLE): nothing is left half considered
                s = s._replace(
                    generation=s.generation + 1,
                    round=jnp.int32(0),
                    spent=jnp.int32(0),
                    offspring=emit(key, s.store),
                    next_offspring=jnp.int32(0),
                    pending=jnp.int32(SETTLE),
                )
                return settle(s)

            return jax.lax.cond(state.round == size, next_generation, lambda s: s, state)

        return Algorithm(self.name, self, problem, budget, initial_request, init, ask, tell)
