"""The algorithm protocol: a frozen config, a declared budget and pure ``init``/``ask``/``tell``.

An algorithm never evaluates anything itself. ``ask`` returns a :class:`Request`: the genotypes
to evaluate (a fixed number of rows, so nothing recompiles) and a mask of the rows that are real
evaluations; the runner evaluates the rows with one key each and hands the results to ``tell``.
The budget (docs/methodology.md: Sampling size and batch size) is declared by :class:`Budget`,
computed from the config and the sampling size before anything runs, and the runner checks every
generation against it.

Building an algorithm::

    config = uqd_algos.make_config("archive-sampling")            # paper defaults
    config.budget(4096).batch_size                                 # 2048, before building
    algorithm = config.build(Problem(sampling_size=4096, num_cells=1024, genotype_size=8,
                                     descriptor_size=2, genotype_bounds=(0.0, 1.0)))
    request = algorithm.ask(key, state)                            # evaluate, then tell
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, NamedTuple, Protocol, runtime_checkable

import jax

from uqd_algos.containers import CellStore
from uqd_envs.archive import CellLookup
from uqd_envs.metrics import Selector
from uqd_envs.validation import check_int

__all__ = [
    "Algorithm",
    "AlgorithmConfig",
    "Budget",
    "Request",
    "ArchiveState",
    "Problem",
    "check_int",
    "check_sampling_size",
    "check_sampling_size_int",
    "MAX_SAMPLING_SIZE",
    "runnable",
]

MAX_SAMPLING_SIZE = 2**31 - 1
"""The largest sampling size ``S``: the algorithms count evaluations in int32."""


@dataclasses.dataclass(frozen=True, kw_only=True)
class Budget:
    """What one generation costs (docs/methodology.md: Sampling size and batch size).

    Attributes:
        sampling_size: ``S``, evaluations allowed per generation.
        batch_size: Offspring per generation (the maximum for PAS, whose ``B_t`` varies).
        init_batch_size: Size of the initial population.
        evaluations_per_generation: The most evaluations one generation can count (``<= S``).
        request_size: Rows of one :class:`Request` (padding included).
        requests_per_generation: ``ask``/``tell`` rounds per generation (1, except for the
            sequential Adaptive-sampling).
    """

    sampling_size: int
    batch_size: int
    init_batch_size: int
    evaluations_per_generation: int
    request_size: int
    requests_per_generation: int = 1


@dataclasses.dataclass(frozen=True, kw_only=True)
class Problem:
    """The static facts an algorithm is built for.

    Attributes:
        sampling_size: ``S``.
        num_cells: ``C``, cells of the archive.
        genotype_size: ``G``.
        descriptor_size: ``d``.
        genotype_bounds: ``(low, high)`` of the random emitter.
        preference: The task's ``(delta_f, delta_r)`` (:attr:`uqd_envs.TaskSpec.preference`),
            which the Weighted, Delta and MOME-R algorithms take unless given their own.
    """

    sampling_size: int
    num_cells: int
    genotype_size: int
    descriptor_size: int
    genotype_bounds: tuple[float, float]
    preference: tuple[float, float] | None = None


class Request(NamedTuple):
    """Genotypes to evaluate, one key each.

    Attributes:
        genotypes: float32 ``(R, G)``.
        mask: bool ``(R,)``: rows that are real evaluations and count toward the budget; the
            others are padding whose results ``tell`` ignores.
        info: Algorithm-specific pytree carried from ``ask`` to ``tell``.
    """

    genotypes: jax.Array
    mask: jax.Array
    info: Any = None


class ArchiveState(NamedTuple):
    """State shared by the archive-based algorithms.

    Attributes:
        store: The cell store.
        lookup: Centroids and their bucket grid.
        generation: int32 generations done (0 after ``init``).
        evaluations: int32 evaluations used so far, the initial population included.
        samples: ``None``, or the sample windows of the slots
            (:class:`~uqd_algos.modules.estimates.SamplePool`) for window estimates.
    """

    store: CellStore
    lookup: CellLookup
    generation: jax.Array
    evaluations: jax.Array
    samples: Any = None


@dataclasses.dataclass(frozen=True, kw_only=True)
class Algorithm:
    """A built algorithm: its config, budget and pure functions.

    Attributes:
        name: Registry name.
        config: The frozen config it was built from.
        problem: The static problem facts.
        budget: The declared budget.
        init_request: ``(genotypes (B0, G)) -> Request`` for the initial population.
        init: ``(key, lookup, request, fitness, descriptors) -> state``.
        ask: ``(key, state) -> Request``.
        tell: ``(key, state, request, fitness (R,), descriptors (R, d)) -> state``.
        metric_selector: In-cell selector for the corrected metrics of deep archives
            (Deep-Grid), or ``None`` to re-evaluate each cell's best solution.
        final_archive: ``(store) -> Archive``, the final archive of one solution per cell
            (the top layer, or MOME-R's projection); ``None``: each cell's fittest slot.
    """

    name: str
    config: AlgorithmConfig
    problem: Problem
    budget: Budget
    init_request: Callable[[jax.Array], Request]
    init: Callable[..., Any]
    ask: Callable[[jax.Array, Any], Request]
    tell: Callable[..., Any]
    metric_selector: Selector | None = None
    final_archive: Callable[[Any], Any] | None = None


@runtime_checkable
class AlgorithmConfig(Protocol):
    """What the runner needs of an algorithm's static configuration.

    A frozen (hashable) dataclass, as every config of :mod:`uqd_algos.algorithms` is, with its
    registry ``name``, its declared ``budget`` and a ``build`` of its pure functions. A config
    declared by modules gets both methods from :class:`uqd_algos.compose.Composed`.
    """

    name: str

    def budget(self, sampling_size: int, num_cells: int = 1024) -> Budget:
        """What one generation costs at this sampling size and number of cells."""
        ...

    def build(self, problem: Problem) -> Algorithm:
        """The pure functions for one problem."""
        ...


def runnable(config: Any, spec: Any, sampling_size: int, num_cells: int = 1024) -> str | None:
    """``None`` if ``config`` can run on the task of ``spec`` at ``S`` and ``C``, else the reason.

    The one check of a combination before anything is built: the demo, a sweep's expansion and
    :func:`uqd_algos.compose.build` ask it. A combination cannot run when the config takes the
    task's preference (``needs_task_preference``) and the task declares none, or when its budget
    is undefined at this sampling size (docs/methodology.md: Sampling size and batch size).

    Args:
        config: An algorithm config (:class:`AlgorithmConfig`).
        spec: The task's :class:`~uqd_envs.TaskSpec` (its ``id`` and ``preference``).
        sampling_size: ``S``.
        num_cells: ``C``.

    Returns:
        ``None``, or a sentence whose subject is the config's name: ``"NAME needs a preference,
        which TASK does not declare"``, or the message of the ``ValueError`` of
        ``config.budget(S, C)``.

    Raises:
        TypeError: If ``sampling_size`` or ``num_cells`` is not an int (from the budget).
    """
    refusal = f"{config.name} needs a preference, which {spec.id} does not declare"
    outcome = budget_or_reason(config, spec.preference, sampling_size, num_cells, refusal)
    return outcome if isinstance(outcome, str) else None


def budget_or_reason(
    config: Any,
    preference: tuple[float, float] | None,
    sampling_size: int,
    num_cells: int,
    refusal: str,
) -> Budget | str:
    """The config's :class:`Budget` at ``S`` and ``C``, or why it cannot run (see :func:`runnable`).

    The preference is checked first, then the budget (once: a builder takes the budget it
    returns instead of asking the config again).
    """
    if preference is None and getattr(config, "needs_task_preference", False):
        return refusal
    try:
        return config.budget(sampling_size, num_cells)
    except ValueError as error:
        return str(error)


def check_sampling_size_int(sampling_size: Any, minimum: int = 0) -> int:
    """``sampling_size`` as an int in ``[minimum, MAX_SAMPLING_SIZE]``, or an error naming it.

    Raises:
        TypeError: If ``sampling_size`` is not an int.
        ValueError: If it is out of range; the message gives the largest accepted value.
    """
    sampling_size = check_int("sampling_size", sampling_size, minimum=minimum)
    if sampling_size > MAX_SAMPLING_SIZE:
        raise ValueError(
            f"sampling_size must be at most {MAX_SAMPLING_SIZE} (2**31 - 1: evaluations are "
            f"counted in int32), got {sampling_size}"
        )
    return sampling_size


def check_sampling_size(name: str, sampling_size: int, reserved: int, per_offspring: int) -> int:
    """The batch ``B = (S - reserved) // per_offspring``, or a clear error if ``B < 1``.

    Raises:
        TypeError: If ``sampling_size`` is not an int.
        ValueError: If the algorithm is undefined for ``sampling_size``; the message gives the
            smallest valid size.
    """
    sampling_size = check_sampling_size_int(sampling_size)
    batch = (sampling_size - reserved) // per_offspring
    if batch < 1:
        smallest = reserved + per_offspring
        detail = f"{reserved} archive re-evaluations + " if reserved else ""
        raise ValueError(
            f"{name} is undefined for sampling_size={sampling_size}: one generation needs "
            f"{detail}{per_offspring} evaluation(s) per offspring; the smallest valid "
            f"sampling_size is {smallest}"
        )
    return batch
