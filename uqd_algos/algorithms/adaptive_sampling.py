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
import functools

import jax
import jax.numpy as jnp

from uqd_algos import containers
from uqd_algos.algorithms import adaptive_sampling_state as machine
from uqd_algos.algorithms import adaptive_sampling_steps as steps
from uqd_algos.algorithms.adaptive_sampling_state import AdaptivePlan, AdaptiveState
from uqd_algos.containers import Candidates, CellStore
from uqd_algos.core import Algorithm, Budget, Problem, Request, check_int, check_sampling_size
from uqd_algos.modules import insertion, selection, variation
from uqd_algos.modules.variation import IsoLineSigmas
from uqd_envs import archive
from uqd_envs.archive import CellLookup

__all__ = ["AdaptiveSamplingConfig", "AdaptiveState"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class AdaptiveSamplingConfig(IsoLineSigmas):
    """Adaptive-sampling.

    Attributes:
        depth: Solutions kept per cell ``D`` (10, as the authors ran it).
        max_samples_per_solution: ``E``: a solution holding this many samples is not evaluated
            again (500, the authors' sample-buffer length).
        max_drift_depth: The stack of drifted members holds ``depth * max_drift_depth``
            entries.
    """

    depth: int = 10
    max_samples_per_solution: int = 500
    max_drift_depth: int = 4

    name = "adaptive-sampling"

    def __post_init__(self) -> None:
        check_int("depth", self.depth)
        check_int("max_samples_per_solution", self.max_samples_per_solution)
        check_int("max_drift_depth", self.max_drift_depth)

    def budget(self, sampling_size: int, num_cells: int = 1024) -> Budget:
        """``S`` rounds of at most one evaluation per generation; ``S`` offspring."""
        del num_cells
        check_sampling_size(self.name, sampling_size, 0, 1)
        return Budget(
            sampling_size=sampling_size,
            batch_size=sampling_size,
            init_batch_size=sampling_size,
            evaluations_per_generation=sampling_size,
            request_size=1,
            requests_per_generation=sampling_size,
        )

    def build(self, problem: Problem) -> Algorithm:
        """The pure functions for one problem."""
        budget = self.budget(problem.sampling_size, problem.num_cells)
        capacity = 1 + self.depth * self.max_drift_depth
        plan = AdaptivePlan(
            size=problem.sampling_size,
            depth=self.depth,
            most=self.max_samples_per_solution,
            capacity=capacity,
            logged=2 * capacity,
            num_cells=problem.num_cells,
            genotype_size=problem.genotype_size,
            descriptor_size=problem.descriptor_size,
            iso_sigma=self.iso_sigma,
            line_sigma=self.line_sigma,
        )
        return Algorithm(
            name=self.name,
            config=self,
            problem=problem,
            budget=budget,
            init_request=initial_request,
            init=functools.partial(init, plan),
            ask=functools.partial(ask, plan),
            tell=functools.partial(tell, plan),
        )


def emit(plan: AdaptivePlan, key: jax.Array, store: CellStore) -> jax.Array:
    """A generation's ``S`` offspring: Iso+LineDD of uniform filled cells' best slots."""
    first_key, second_key, variation_key = jax.random.split(key, 3)
    return variation.isoline_variation(
        variation_key,
        selection.select_best(first_key, store, plan.size),
        selection.select_best(second_key, store, plan.size),
        iso_sigma=plan.iso_sigma,
        line_sigma=plan.line_sigma,
    )


def initial_request(genotypes: jax.Array) -> Request:
    """The initial population, one evaluation each."""
    return Request(genotypes, jnp.ones(genotypes.shape[0], bool), None)


def init(
    plan: AdaptivePlan, key: jax.Array, lookup: CellLookup, request: Request, fitness, descriptors
) -> AdaptiveState:
    """The initial population inserted by the elitist depth rule, and the first offspring."""
    store = insertion.insert_top_depth(
        containers.empty_store(
            plan.num_cells, plan.depth, plan.genotype_size, plan.descriptor_size
        ),
        archive.cell_index(descriptors, lookup),
        Candidates(request.genotypes, fitness, descriptors, jnp.ones(fitness.shape, jnp.int32)),
    )
    used = jnp.sum(request.mask, dtype=jnp.int32)
    offspring = emit(plan, key, store)
    empty = machine.empty_consideration(plan)
    state = AdaptiveState(
        store=store,
        lookup=lookup,
        generation=jnp.int32(0),
        evaluations=used,
        round=jnp.int32(0),
        spent=jnp.int32(0),
        offspring=offspring,
        next_offspring=jnp.int32(0),
        pending=jnp.int32(machine.SETTLE),
        rollbacks=jnp.int32(0),
        dropped=jnp.int32(0),
        **empty,
    )
    return steps.settle(plan, state)


def ask(plan: AdaptivePlan, key: jax.Array, state: AdaptiveState) -> Request:
    """One row: the next offspring, the top solution or the cell member evaluated next."""
    del key
    i = jnp.maximum(state.subjects.size - 1, 0)
    cell = jnp.minimum(state.subjects.cells[i], plan.num_cells - 1)
    genotype = jnp.select(
        [
            state.pending == machine.NEW,
            state.pending == machine.SUBJECT,
            state.pending == machine.MEMBER,
        ],
        [
            state.offspring[jnp.minimum(state.next_offspring, plan.size - 1)],
            state.subjects.genotypes[i],
            state.store.genotypes[cell, state.member],
        ],
        jnp.zeros(plan.genotype_size, jnp.float32),
    )
    mask = state.pending != machine.IDLE
    return Request(genotype[None], mask[None], None)


def _next_generation(plan: AdaptivePlan, key: jax.Array, state: AdaptiveState) -> AdaptiveState:
    """A new generation's offspring and budget.

    Every round before the budget is spent spends one evaluation, so after ``S`` rounds the
    generation is over (``IDLE``): nothing is left half considered.
    """
    state = state._replace(
        generation=state.generation + 1,
        round=jnp.int32(0),
        spent=jnp.int32(0),
        offspring=emit(plan, key, state.store),
        next_offspring=jnp.int32(0),
        pending=jnp.int32(machine.SETTLE),
    )
    return steps.settle(plan, state)


def tell(
    plan: AdaptivePlan, key: jax.Array, state: AdaptiveState, request: Request, fitness, descriptors
) -> AdaptiveState:
    """The outcome of the round's evaluation, then the decisions up to the next one."""
    fitness, descriptor = fitness[0], descriptors[0]
    used = jnp.sum(request.mask, dtype=jnp.int32)
    pending = state.pending
    state = state._replace(pending=jnp.int32(machine.SETTLE), spent=state.spent + used)
    state = jax.lax.switch(
        jnp.clip(pending - machine.NEW, 0, 3),
        [
            lambda s: steps.new_offspring(plan, s, fitness, descriptor),
            lambda s: steps.subject_sample(s, fitness, descriptor),
            lambda s: steps.member_sample(plan, s, fitness, descriptor),
            lambda s: s._replace(pending=jnp.int32(machine.IDLE)),
        ],
        state,
    )
    state = steps.settle(plan, state)
    state = state._replace(evaluations=state.evaluations + used, round=state.round + 1)
    return jax.lax.cond(
        state.round == plan.size,
        lambda s: _next_generation(plan, key, s),
        lambda s: s,
        state,
    )
