"""The steps of Adaptive-sampling's state machine, over the frozen ``AdaptivePlan``.

See docs/methodology.md: Adaptive-sampling, and :mod:`uqd_algos.algorithms.adaptive_sampling`
for the algorithm, and :mod:`~uqd_algos.algorithms.adaptive_sampling_state` for its records.
Every function here is a pure step of the ``AdaptiveState`` that one ``ask``/``tell`` round
runs:

* the stack of solutions under consideration (:func:`push`, :func:`top`, :func:`pop`);
* the undo log of the rows the current candidate changed (:func:`log`, :func:`change`,
  :func:`rollback`);
* the decision steps that make no evaluation (:func:`check`: steps 1 and 2; :func:`resume`:
  steps 3 and 4; :func:`settle` runs them until the next round has an evaluation to make);
* the outcome of one evaluation (:func:`new_offspring`, :func:`subject_sample`,
  :func:`member_sample`; a cell's re-evaluation ends in :func:`put_back_and_push`).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from uqd_algos.algorithms.adaptive_sampling_state import (
    CHECK,
    IDLE,
    MEMBER,
    NEW,
    RESUME,
    SETTLE,
    SUBJECT,
    AdaptivePlan,
    AdaptiveState,
    Subjects,
    Undo,
)
from uqd_algos.containers import CellStore
from uqd_envs import archive
from uqd_envs.archive import CellLookup

__all__ = [
    "change",
    "check",
    "insert_top",
    "log",
    "member_sample",
    "new_offspring",
    "pop",
    "push",
    "put_back_and_push",
    "resume",
    "rollback",
    "settle",
    "step",
    "subject_sample",
    "top",
]


def cell_of(descriptor: jax.Array, lookup: CellLookup) -> jax.Array:
    """The cell of one descriptor ``(d,)``."""
    return archive.cell_index(descriptor[None], lookup)[0]


# -- the stack ------------------------------------------------------------------------------


def push(plan: AdaptivePlan, subjects: Subjects, genotype, fitness, descriptor, count) -> Subjects:
    """``subjects`` with a new top solution, its cell unknown and step 1 next."""
    i = subjects.size
    return Subjects(
        genotypes=subjects.genotypes.at[i].set(genotype),
        fitness=subjects.fitness.at[i].set(fitness),
        descriptors=subjects.descriptors.at[i].set(descriptor),
        counts=subjects.counts.at[i].set(count),
        cells=subjects.cells.at[i].set(plan.no_cell),
        stages=subjects.stages.at[i].set(CHECK),
        size=i + 1,
    )


def top(state: AdaptiveState):
    """``(index, genotype, fitness, descriptor, count, cell)`` of the top solution."""
    i = state.subjects.size - 1
    s = state.subjects
    return i, s.genotypes[i], s.fitness[i], s.descriptors[i], s.counts[i], s.cells[i]


def pop(state: AdaptiveState) -> AdaptiveState:
    """The state without its top solution."""
    return state._replace(subjects=state.subjects._replace(size=state.subjects.size - 1))


def set_stage(state: AdaptiveState, stage: int) -> AdaptiveState:
    """The top solution with ``stage`` next."""
    i = state.subjects.size - 1
    return state._replace(
        subjects=state.subjects._replace(stages=state.subjects.stages.at[i].set(stage))
    )


def insert_into_cell(
    plan: AdaptivePlan, store: CellStore, cell, genotype, fitness, descriptor, count
) -> CellStore:
    """Elitist depth insertion into one cell (ties keep the incumbents), ``O(D G)``."""
    _, keep = jax.lax.top_k(jnp.append(store.fitness[cell], fitness), plan.depth)

    def row(values, new):
        return values.at[cell].set(jnp.concatenate([values[cell], new[None]])[keep])

    return CellStore(
        genotypes=row(store.genotypes, genotype),
        fitness=row(store.fitness, fitness),
        descriptors=row(store.descriptors, descriptor),
        counts=row(store.counts, count),
    )


# -- the undo log -----------------------------------------------------------------------------


def empty_undo(plan: AdaptivePlan, undo: Undo) -> Undo:
    """``undo`` with nothing logged."""
    return undo._replace(cells=jnp.full(plan.logged, plan.no_cell, jnp.int32), size=jnp.int32(0))


def log(plan: AdaptivePlan, state: AdaptiveState, cell) -> AdaptiveState:
    """Records ``cell``'s row before the candidate changes it (once per cell)."""
    undo = state.undo
    i = jnp.minimum(undo.size, plan.logged - 1)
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


def change(plan: AdaptivePlan, state: AdaptiveState, cell, modify) -> AdaptiveState:
    """``modify(state)`` after logging ``cell``.

    A candidate that would change more cells than the log holds is rolled back instead (and
    the generation ends).
    """
    undo = state.undo
    fits = jnp.any(undo.cells == cell) | (undo.size < plan.logged)
    return jax.lax.cond(fits, lambda s: modify(log(plan, s, cell)), rollback, state)


def rollback(state: AdaptiveState) -> AdaptiveState:
    """The archive as it was before the candidate; the generation ends (``IDLE``)."""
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


def insert_top(plan: AdaptivePlan, state: AdaptiveState) -> AdaptiveState:
    """Inserts the top solution into its cell, and pops it."""
    _, genotype, fitness, descriptor, count, cell = top(state)

    def modify(state):
        store = insert_into_cell(plan, state.store, cell, genotype, fitness, descriptor, count)
        return pop(state._replace(store=store))

    return change(plan, state, cell, modify)


def spend_or_rollback(plan: AdaptivePlan, state: AdaptiveState, need, pending) -> AdaptiveState:
    """``pending`` if ``need`` more evaluations fit the generation, else a rollback."""
    fits = state.spent + need <= plan.size
    return jax.lax.cond(fits, lambda s: s._replace(pending=jnp.int32(pending)), rollback, state)


# -- one step of the consideration (no evaluation) ------------------------------------------


def next_candidate(plan: AdaptivePlan, state: AdaptiveState) -> AdaptiveState:
    """The next offspring is evaluated next if the budget allows (``NEW``, else ``IDLE``)."""
    fits = state.spent + 1 <= plan.size
    undo = empty_undo(plan, state.undo)
    return state._replace(pending=jnp.where(fits, NEW, IDLE).astype(jnp.int32), undo=undo)


def check(plan: AdaptivePlan, state: AdaptiveState) -> AdaptiveState:
    """Step 1 and 2 for the top solution."""
    i, _, fitness, descriptor, _, _ = top(state)
    cell = cell_of(descriptor, state.lookup)
    state = state._replace(
        subjects=state.subjects._replace(cells=state.subjects.cells.at[i].set(cell))
    )
    worst_fitness = state.store.fitness[cell, plan.worst]
    worst_count = state.store.counts[cell, plan.worst]
    failed = ~jnp.isfinite(fitness) | ~jnp.all(jnp.isfinite(descriptor))
    reevaluate = (fitness <= worst_fitness) & (worst_count < plan.most)
    members = state.store.counts[cell] < plan.most
    first_member = jnp.argmax(members).astype(jnp.int32)
    branch = jnp.select([failed, worst_count == 0, reevaluate], [0, 1, 2], 3)
    return jax.lax.switch(
        branch,
        [
            pop,
            lambda s: insert_top(plan, s),
            lambda s: spend_or_rollback(
                plan,
                set_stage(s, RESUME)._replace(member=first_member),
                jnp.sum(members, dtype=jnp.int32),
                MEMBER,
            ),
            lambda s: set_stage(s, RESUME),
        ],
        state,
    )


def resume(plan: AdaptivePlan, state: AdaptiveState) -> AdaptiveState:
    """Steps 3 and 4 for the top solution."""
    _, _, fitness, _, count, cell = top(state)
    worst_fitness = state.store.fitness[cell, plan.worst]
    worst_count = state.store.counts[cell, plan.worst]
    branch = jnp.select(
        [worst_count == 0, fitness <= worst_fitness, count < worst_count], [0, 1, 2], 0
    )
    return jax.lax.switch(
        branch,
        [
            lambda s: insert_top(plan, s),
            pop,
            lambda s: spend_or_rollback(plan, s, 1, SUBJECT),
        ],
        state,
    )


def step(plan: AdaptivePlan, state: AdaptiveState) -> AdaptiveState:
    """One decision: the next candidate, or step 1 or 3 of the top solution."""
    stage = state.subjects.stages[jnp.maximum(state.subjects.size - 1, 0)]
    branch = jnp.where(state.subjects.size == 0, 0, 1 + stage)
    return jax.lax.switch(
        branch,
        [
            lambda s: next_candidate(plan, s),
            lambda s: check(plan, s),
            lambda s: resume(plan, s),
        ],
        state,
    )


def settle(plan: AdaptivePlan, state: AdaptiveState) -> AdaptiveState:
    """Steps until the next round has an evaluation to make (or the budget is spent)."""
    return jax.lax.while_loop(lambda s: s.pending == SETTLE, lambda s: step(plan, s), state)


# -- the outcome of one evaluation ----------------------------------------------------------


def new_offspring(plan: AdaptivePlan, state: AdaptiveState, fitness, descriptor) -> AdaptiveState:
    """The next offspring, with its first sample, goes on the stack."""
    genotype = state.offspring[state.next_offspring]
    subjects = push(plan, state.subjects, genotype, fitness, descriptor, jnp.int32(1))
    return state._replace(subjects=subjects, next_offspring=state.next_offspring + 1)


def subject_sample(state: AdaptiveState, fitness, descriptor) -> AdaptiveState:
    """The top solution's running means with one more sample; step 1 next."""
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


def member_sample(plan: AdaptivePlan, state: AdaptiveState, fitness, descriptor) -> AdaptiveState:
    """A cell member's new sample; the next member is evaluated next, or the cell is done."""
    slot = state.member
    state = state._replace(
        member_fitness=state.member_fitness.at[slot].set(fitness),
        member_descriptors=state.member_descriptors.at[slot].set(descriptor),
    )
    cell = top(state)[-1]
    later = (jnp.arange(plan.depth) > slot) & (state.store.counts[cell] < plan.most)
    more = jnp.any(later)
    state = state._replace(member=jnp.argmax(later).astype(jnp.int32))
    return jax.lax.cond(
        more,
        lambda s: s._replace(pending=jnp.int32(MEMBER)),
        lambda s: reevaluated_cell(plan, s),
        state,
    )


def reevaluated_cell(plan: AdaptivePlan, state: AdaptiveState) -> AdaptiveState:
    """Step 2's end: the cell's members with their new samples, put back or pushed."""
    return change(plan, state, top(state)[-1], lambda s: put_back_and_push(plan, s))


def _members_with_samples(plan: AdaptivePlan, state: AdaptiveState, cell):
    """The members of ``cell`` with their new samples: ``(fitness, descriptors, counts)``."""
    store = state.store
    counts = store.counts[cell]
    sampled = counts < plan.most
    n = counts.astype(jnp.float32)
    old_f, old_d = store.fitness[cell], store.descriptors[cell]
    fitness = jnp.where(sampled, (n * old_f + state.member_fitness) / (n + 1), old_f)
    new_d = (n[:, None] * old_d + state.member_descriptors) / (n + 1)[:, None]
    descriptors = jnp.where(sampled[:, None], new_d, old_d)
    counts = counts + sampled.astype(jnp.int32)
    return fitness, descriptors, counts


def _put_back(plan: AdaptivePlan, store: CellStore, cell, stays, members) -> CellStore:
    """``cell`` emptied, and the members that ``stays`` put back, sorted best first."""
    depth = plan.depth
    genotypes, fitness, descriptors, counts = members
    _, order = jax.lax.top_k(jnp.where(stays, fitness, -jnp.inf), depth)
    back = stays[order]

    def row(values, new, fill):
        fill = jnp.full_like(new[order], fill)
        mask = back.reshape((depth,) + (1,) * (new.ndim - 1))
        return values.at[cell].set(jnp.where(mask, new[order], fill))

    return CellStore(
        genotypes=row(store.genotypes, genotypes, 0.0),
        fitness=row(store.fitness, fitness, -jnp.inf),
        descriptors=row(store.descriptors, descriptors, 0.0),
        counts=row(store.counts, counts, 0),
    )


def _push_drifted(plan: AdaptivePlan, s: Subjects, drifted, members):
    """The ``drifted`` members on the stack, the best slot on top: ``(subjects, pushed)``."""
    genotypes, fitness, descriptors, counts = members
    room = plan.capacity - s.size
    rank = jnp.cumsum(drifted) - 1  # among the drifted, by slot
    pushed = jnp.minimum(jnp.sum(drifted), room)
    kept = drifted & (rank < pushed)
    position = jnp.where(kept, s.size + pushed - 1 - rank, plan.capacity)

    def put(buffer, values):
        return buffer.at[position].set(values, mode="drop")

    subjects = Subjects(
        genotypes=put(s.genotypes, genotypes),
        fitness=put(s.fitness, fitness),
        descriptors=put(s.descriptors, descriptors),
        counts=put(s.counts, counts),
        cells=put(s.cells, jnp.full(plan.depth, plan.no_cell, jnp.int32)),
        stages=put(s.stages, jnp.full(plan.depth, CHECK, jnp.int32)),
        size=s.size + pushed,
    )
    return subjects, pushed


def put_back_and_push(plan: AdaptivePlan, state: AdaptiveState) -> AdaptiveState:
    """The re-evaluated cell's members that stay put back; those that drifted pushed."""
    cell = top(state)[-1]
    fitness, descriptors, counts = _members_with_samples(plan, state, cell)
    cells = archive.cell_index(descriptors, state.lookup)
    valid = jnp.isfinite(fitness) & jnp.all(jnp.isfinite(descriptors), axis=1)
    stays = valid & (cells == cell)
    drifted = valid & (cells != cell)
    members = (state.store.genotypes[cell], fitness, descriptors, counts)
    store = _put_back(plan, state.store, cell, stays, members)
    subjects, pushed = _push_drifted(plan, state.subjects, drifted, members)
    return state._replace(
        store=store,
        subjects=subjects,
        pending=jnp.int32(SETTLE),
        dropped=state.dropped + jnp.sum(drifted) - pushed,
    )
