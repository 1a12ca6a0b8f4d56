"""The plan of a composed algorithm: the static numbers its pieces share.

See docs/methodology.md: Composing an algorithm. :func:`make_plan` fixes, for one composition
and one problem, everything the generation's pieces (:mod:`~uqd_algos.compose.layouts`,
:mod:`~uqd_algos.compose.estimation`, :mod:`~uqd_algos.compose.insertion_rules`,
:mod:`~uqd_algos.compose.ordering`, :mod:`~uqd_algos.compose.generation`) read: the request's
rows and where the extraction block and the offspring lie in them, the offspring drawn, the
sample windows' rows. Every field is a Python value, so a plan is static under ``jit``.
"""

from __future__ import annotations

import dataclasses

from uqd_algos.compose.composition import Composition
from uqd_algos.core import Budget, Problem
from uqd_algos.modules.extraction import Extraction

__all__ = ["Plan", "make_plan"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Plan:
    """The static numbers of one composed algorithm for one problem.

    Attributes:
        composition: The modules.
        problem: The static problem facts.
        preference: ``(delta_f, delta_r)``, the composition's own or the task's (or ``None``).
        size: ``X``, extraction entries per generation.
        repeats: ``r``, evaluations of each extracted solution.
        samples: ``N``, evaluations of each new solution.
        rows: Rows of one request (the budget's ``request_size``).
        full: Every slot is extracted (``"all"``), in order.
        compact: A rank-weighted extraction: the offspring start after the real entries.
        most_offspring: Offspring drawn each generation, the most a request can hold.
        block: ``X r``, rows of the extraction block; the offspring's follow (static layouts).
        windowed: The slots keep sample windows (``estimates="buffer"``).
        pool_rows: Rows of the sample pool: one per stored slot and per new solution of a
            generation (or of the initial population), so the new ones always find free rows.
        init_samples: Evaluations of each initial individual (1 for PAS's median rule).
    """

    composition: Composition
    problem: Problem
    preference: tuple[float, float] | None
    size: int
    repeats: int
    samples: int
    rows: int
    full: bool
    compact: bool
    most_offspring: int
    block: int
    windowed: bool
    pool_rows: int
    init_samples: int

    @property
    def extraction(self) -> Extraction:
        """The extraction module."""
        return self.composition.extraction

    @property
    def depth(self) -> int:
        """``D``, slots per cell."""
        return self.composition.depth

    @property
    def num_slots(self) -> int:
        """``C D``, slots of the container."""
        return self.problem.num_cells * self.composition.depth

    @property
    def offspring_rows(self) -> int:
        """Rows after the extraction block."""
        return self.rows - self.block


def make_plan(composition: Composition, problem: Problem, budget: Budget) -> Plan:
    """The plan of ``composition`` for ``problem`` under its declared ``budget``."""
    extraction = composition.extraction
    num_slots = problem.num_cells * composition.depth
    size = extraction.size(problem.sampling_size, num_slots)
    n = composition.samples
    compact = extraction.kind == "rank-weighted"
    most_offspring = problem.sampling_size // n if compact else budget.batch_size
    return Plan(
        composition=composition,
        problem=problem,
        preference=composition.preference or problem.preference,
        size=size,
        repeats=extraction.samples,
        samples=n,
        rows=budget.request_size,
        full=extraction.kind == "all",
        compact=compact,
        most_offspring=most_offspring,
        block=size * extraction.samples,
        windowed=composition.estimates == "buffer",
        pool_rows=num_slots + max(most_offspring, budget.init_batch_size),
        init_samples=1 if composition.adaptive_samples else n,
    )
