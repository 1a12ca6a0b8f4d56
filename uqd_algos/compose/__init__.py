"""Every generational UQD algorithm as one composition of modules (the Extract-QD view).

See docs/methodology.md: Composing an algorithm.

A :class:`Composition` declares an algorithm's modules: parent selection and variation
(:mod:`~uqd_algos.modules.selection`, :mod:`~uqd_algos.modules.variation`), the samples per new
solution (a fixed ``N`` or PAS's median count, :mod:`~uqd_algos.modules.samples`), the extraction
of stored solutions for re-evaluation (:mod:`~uqd_algos.modules.extraction`), the container
(``C`` cells of ``D`` slots with cumulative-mean or sample-buffer estimates,
:mod:`uqd_algos.containers`, :mod:`~uqd_algos.modules.estimates`), the insertion rule that orders
the depth (:mod:`~uqd_algos.modules.insertion`) and the final archive. :func:`build` turns it
into the pure ``init``/``ask``/``tell`` functions of :class:`~uqd_algos.core.Algorithm`, and
:meth:`Composition.budget` declares what a generation costs.

The pieces, each over the frozen :class:`~uqd_algos.compose.plan.Plan` of one composition and
one problem:

* :mod:`~uqd_algos.compose.composition`: the declaration, its checks and its budget;
* :mod:`~uqd_algos.compose.plan`: the static numbers the pieces share;
* :mod:`~uqd_algos.compose.layouts`: where each solution's rows are in a request, next to the
  reading of its samples back;
* :mod:`~uqd_algos.compose.estimation`: the estimates of new and re-evaluated solutions;
* :mod:`~uqd_algos.compose.insertion_rules`: the insertion rules by name;
* :mod:`~uqd_algos.compose.ordering`: the order of a cell's slots and the final archive;
* :mod:`~uqd_algos.compose.generation`: ``init``, ``ask`` and ``tell``.

One generation:

1. ``ask``: extract the re-evaluated slots; select parents from the container as it stands and
   vary them into offspring; lay out one request: each extracted solution ``r`` times, then each
   offspring ``N`` (or ``N_t``) times, then masked padding.
2. ``tell``: update the extracted solutions' estimates with their new samples, estimate the
   offspring from theirs, take the extracted solutions out of the container and insert them
   back with the offspring by the insertion rule.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any, ClassVar

from uqd_algos.compose import generation, layouts, ordering
from uqd_algos.compose.composition import FINALS, INSERTIONS, ORDERINGS, Composition
from uqd_algos.compose.insertion_rules import INSERTION_RULES
from uqd_algos.compose.layouts import Layout
from uqd_algos.compose.plan import Plan, make_plan
from uqd_algos.core import Algorithm, Budget, Problem, budget_or_reason, check_int
from uqd_algos.modules.variation import IsoLineSigmas

__all__ = [
    "FINALS",
    "INSERTIONS",
    "INSERTION_RULES",
    "ORDERINGS",
    "Composed",
    "Composition",
    "Layout",
    "Plan",
    "build",
    "make_plan",
]


def build(config: Any, problem: Problem) -> Algorithm:
    """The pure functions of ``config.composition`` for one problem.

    Args:
        config: An algorithm config with ``name``, ``composition`` and ``budget``.
        problem: The static problem facts.

    Raises:
        ValueError: If the combination cannot run (:func:`uqd_algos.core.runnable`): the
            algorithm is undefined at ``problem.sampling_size``, or it takes a preference that
            neither it nor the task gives.
    """
    composition: Composition = config.composition
    refusal = (
        f"{config.name} needs a preference (delta_f, delta_r): the task declares none "
        "(TaskSpec.preference); give the algorithm its own (preference=...)"
    )
    budget = budget_or_reason(
        config, problem.preference, problem.sampling_size, problem.num_cells, refusal
    )
    if isinstance(budget, str):
        raise ValueError(budget)
    plan = make_plan(composition, problem, budget)
    return Algorithm(
        name=config.name,
        config=config,
        problem=problem,
        budget=budget,
        init_request=functools.partial(layouts.initial_request, plan),
        init=functools.partial(generation.init, plan),
        ask=functools.partial(generation.ask, plan),
        tell=functools.partial(generation.tell, plan),
        metric_selector=ordering.metric_selector(composition),
        final_archive=functools.partial(ordering.final_archive, plan),
    )


class Composed(IsoLineSigmas):
    """Mixin of the algorithm configs declared by a :class:`Composition`.

    A subclass is a frozen dataclass with a ``name`` and a ``composition`` property (built with
    :meth:`modules`); it has the ``iso_sigma`` and ``line_sigma`` fields of
    :class:`~uqd_algos.modules.variation.IsoLineSigmas`. This gives it the
    ``budget`` and ``build`` of the algorithm protocol
    (:class:`~uqd_algos.core.AlgorithmConfig`), and checks it when it is made: its
    ``positive_fields`` are positive ints, and its composition is one that can run.
    """

    positive_fields: ClassVar[tuple[str, ...]] = ()
    if TYPE_CHECKING:  # a subclass's field or property, not a field of this mixin
        name: str
        composition: Composition

    def __post_init__(self) -> None:
        for name in self.positive_fields:
            check_int(name, getattr(self, name))
        self.composition  # noqa: B018 (a Composition checks itself)

    @property
    def needs_task_preference(self) -> bool:
        """Whether it takes a preference and has none of its own: a task must declare one."""
        composition = self.composition
        return composition.needs_preference and composition.preference is None

    def modules(self, **modules: Any) -> Composition:
        """The composition of ``modules`` with this config's Iso+LineDD sigmas."""
        return Composition(iso_sigma=self.iso_sigma, line_sigma=self.line_sigma, **modules)

    def budget(self, sampling_size: int, num_cells: int = 1024) -> Budget:
        """What one generation costs (see :meth:`Composition.budget`)."""
        return self.composition.budget(self.name, sampling_size, num_cells)

    def build(self, problem: Problem) -> Algorithm:
        """The pure functions for one problem."""
        return build(self, problem)
