"""The declaration of a composed algorithm: its modules, their checks and its budget.

See docs/methodology.md: Composing an algorithm. :class:`Composition` names the modules of one
algorithm (the choices of each are :data:`INSERTIONS`, :data:`FINALS`, :data:`ORDERINGS` and the
tables of :mod:`uqd_algos.modules`), checks that they go together when it is made, and declares
what one generation costs (:meth:`Composition.budget`).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

from uqd_algos.compose.insertion_rules import INSERTIONS
from uqd_algos.compose.ordering import FINALS, ORDERINGS
from uqd_algos.core import Budget, check_int, check_sampling_size
from uqd_algos.modules import estimates, pareto, selection
from uqd_algos.modules.extraction import Extraction
from uqd_envs.spec import check_preference

__all__ = ["FINALS", "INSERTIONS", "ORDERINGS", "Composition"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class Composition:
    """The modules of one algorithm (static configuration).

    Attributes:
        selection: Parent selection, ``"uniform-top"`` (uniform filled cell, its top slot),
            ``"roulette"`` (Deep-Grid's in-cell roulette), ``"uniform-member"`` (uniform filled
            cell, uniform filled slot: MOME-R) or ``"crowding"`` (uniform filled cell, a front
            member by crowding distance: MOME-R's biased variant).
        variation: ``"isoline"`` (Iso+LineDD of two selected parents) or ``"random"`` (uniform
            genotypes in the task's bounds; no selection).
        iso_sigma: Iso+LineDD isotropic std.
        line_sigma: Iso+LineDD line std.
        samples: ``N``, evaluations of each new solution.
        adaptive_samples: PAS's rule instead of a fixed ``N``: ``N_t`` = the floored median
            count of the filled slots, recomputed every generation.
        max_samples: Optional cap on ``N_t``.
        extraction: Which stored solutions are re-evaluated each generation.
        depth: ``D``, slots per cell.
        estimates: ``"mean"`` (cumulative mean over every sample) or ``"buffer"`` (the mean of
            the last ``buffer_size`` samples).
        buffer_size: ``E``, samples a buffer holds.
        insertion: ``"elitist"`` (``D = 1``), ``"top-k"`` (elitist depth ``D`` by the
            ordering), ``"add-all"`` (Deep-Grid), ``"low-spread"`` (ME-LS, ``D = 1``) or
            ``"delta"`` (the Delta rule in batch order, docs/methodology.md: ME-Delta) or
            ``"pareto"`` (a Pareto front of at most ``D`` members per cell over fitness and
            reproducibility, docs/methodology.md: MOME-R).
        overflow: What a full Pareto front keeps: ``"first"`` (its members) or
            ``"crowding"`` (the ``D`` largest crowding distances).
        ordering: The score the elitist and top-k insertions keep the best of: ``"fitness"``,
            ``"reproducibility"`` (``r = -`` the mean descriptor std of a solution's samples)
            or ``"weighted"`` (``f + w r`` with ``w = (delta_f + rho) / (delta_r + rho)``).
        preference: ``(delta_f, delta_r)`` of the weighted ordering and the Delta rule;
            ``None`` takes the task's (:attr:`~uqd_algos.core.Problem.preference`).
        rho: ``rho`` of the weight.
        batch_ties: Which of several candidates of one cell in a batch the low-spread rule
            keeps: ``"fittest"`` or ``"last"`` (QDax's scatter on a CPU).
        final: The final archive: ``"top-layer"`` (each cell's best slot by the ordering; the
            first slot for the Delta rule), ``"roulette"`` (Deep-Grid's in-cell draw for the
            corrected metrics) or the slot of the largest ``"preference"`` score
            (``f + (delta_f / delta_r) r``, no ``rho``), ``"fitness"`` or
            ``"reproducibility"`` (MOME-R's projections of its fronts).
        initial_population: ``"batch"`` (``B`` individuals, the 2023 paper) or
            ``"sampling-size"`` (``floor(S / N)`` individuals, the Extract-QD code).
    """

    selection: Literal["uniform-top", "roulette"] = "uniform-top"
    variation: Literal["isoline", "random"] = "isoline"
    iso_sigma: float = 0.005
    line_sigma: float = 0.05
    samples: int = 1
    adaptive_samples: bool = False
    max_samples: int | None = None
    extraction: Extraction = dataclasses.field(default_factory=Extraction)
    depth: int = 1
    estimates: Literal["mean", "buffer"] = "mean"
    buffer_size: int = 500
    insertion: Literal["elitist", "top-k", "add-all", "low-spread", "delta", "pareto"] = "elitist"
    overflow: Literal["first", "crowding"] = "first"
    ordering: Literal["fitness", "reproducibility", "weighted"] = "fitness"
    preference: tuple[float, float] | None = None
    rho: float = 1e-4
    batch_ties: Literal["fittest", "last"] = "fittest"
    final: Literal["top-layer", "roulette", "preference", "fitness", "reproducibility"] = (
        "top-layer"
    )
    initial_population: Literal["batch", "sampling-size"] = "batch"

    def __post_init__(self) -> None:
        self._check_choices()
        self._check_numbers()
        self._check_samples()
        if self.preference is not None:
            object.__setattr__(self, "preference", check_preference("preference", self.preference))
        if not (isinstance(self.rho, int | float) and self.rho > 0 and math.isfinite(self.rho)):
            raise ValueError(f"rho must be a finite number > 0, got {self.rho!r}")
        self._check_orderings()
        self._check_fronts()

    def _check_choices(self) -> None:
        """Each module's name is one of its choices."""
        choices = {
            "selection": tuple(selection.SELECTIONS),
            "variation": ("isoline", "random"),
            "estimates": estimates.ESTIMATES,
            "insertion": INSERTIONS,
            "final": FINALS,
            "overflow": pareto.OVERFLOWS,
            "initial_population": ("batch", "sampling-size"),
            "batch_ties": ("fittest", "last"),
            "ordering": ORDERINGS,
        }
        for name, allowed in choices.items():
            if getattr(self, name) not in allowed:
                raise ValueError(f"{name} must be one of {allowed}, got {getattr(self, name)!r}")

    def _check_numbers(self) -> None:
        """The counts are positive ints and the sigmas ``>= 0``."""
        for name in ("samples", "depth", "buffer_size"):
            check_int(name, getattr(self, name))
        check_int("max_samples", self.max_samples, optional=True)
        for name in ("iso_sigma", "line_sigma"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")

    def _check_samples(self) -> None:
        """The single-slot insertions, PAS's samples and the batch ties go with their modules."""
        if self.insertion in ("elitist", "low-spread") and self.depth != 1:
            raise ValueError(f"insertion {self.insertion!r} needs depth 1, got {self.depth}")
        if self.adaptive_samples and (
            self.estimates == "buffer" or self.extraction.kind == "rank-weighted"
        ):
            raise ValueError(
                "adaptive_samples needs cumulative-mean estimates and no or full extraction"
            )
        if self.batch_ties != "fittest" and self.insertion != "low-spread":
            raise ValueError(f"batch_ties {self.batch_ties!r} needs the low-spread insertion")

    def _check_orderings(self) -> None:
        """The orderings and the reproducibility have the insertions and samples they need."""
        if self.ordering != "fitness" and self.insertion not in ("elitist", "top-k"):
            raise ValueError(
                f"ordering {self.ordering!r} needs the elitist or top-k insertion, got "
                f"{self.insertion!r}"
            )
        if self.reproducible and (
            self.adaptive_samples or (self.extraction.kind != "none" and self.estimates == "mean")
        ):
            raise ValueError(
                "the reproducibility of a solution comes from its descriptor samples: ordering "
                "by it and the delta insertion need a fixed number of samples, and sample "
                "buffers (estimates='buffer') when solutions are re-evaluated"
            )
        if self.estimates == "buffer" and self.buffer_size < self.samples:
            raise ValueError(
                f"buffer_size must be at least num_samples (the {self.samples} samples of a new "
                f"solution), got {self.buffer_size!r}"
            )

    def _check_fronts(self) -> None:
        """The Pareto modules go with the pareto insertion; low spread re-evaluates nothing."""
        if self.selection == "crowding" and self.insertion != "pareto":
            raise ValueError(
                f"selection 'crowding' needs the pareto insertion, got {self.insertion!r}"
            )
        if self.overflow != "first" and self.insertion != "pareto":
            raise ValueError(f"overflow {self.overflow!r} needs the pareto insertion")
        if self.insertion == "low-spread" and self.extraction.kind != "none":
            raise ValueError(
                "insertion 'low-spread' keeps no samples to re-evaluate: extraction "
                f"must be 'none', got {self.extraction.kind!r}"
            )

    @property
    def reproducible(self) -> bool:
        """Whether the slots keep a reproducibility (``extra["reproducibility"]``)."""
        return (
            self.ordering != "fitness"
            or self.insertion in ("delta", "pareto")
            or self.final in ("preference", "reproducibility")
        )

    @property
    def needs_preference(self) -> bool:
        """Whether ``(delta_f, delta_r)`` is needed (weighted ordering, Delta, preference final)."""
        return (
            self.ordering == "weighted" or self.insertion == "delta" or self.final == "preference"
        )

    def budget(self, name: str, sampling_size: int, num_cells: int) -> Budget:
        """What one generation costs.

        * no extraction: ``B = S // N``, ``N B`` evaluations;
        * full extraction: ``B = (S - C D r) // N``, ``C D r + N B`` evaluations (PAS: at most
          ``S``, ``N_t B_t <= S - C D r``);
        * rank-weighted extraction: ``S_x = min(floor(p S), cap)``, ``B_x = S_x // r`` and
          ``B = (S - S_x) // N``, at most ``S`` evaluations (the surplus of a sparse container
          goes to offspring).

        Raises:
            TypeError: If ``sampling_size`` is not an int.
            ValueError: If the algorithm is undefined for ``sampling_size``.
        """
        extraction = self.extraction
        per_offspring = 1 if self.adaptive_samples else self.samples
        sampling_size = check_int("sampling_size", sampling_size, minimum=0)
        num_slots = num_cells * self.depth
        reserved = extraction.evaluations(sampling_size, num_slots)
        if extraction.kind == "rank-weighted" and extraction.size(sampling_size, num_slots) < 1:
            raise ValueError(
                f"{name} is undefined for sampling_size={sampling_size}: the extraction "
                f"share {extraction.share} of it is below the {extraction.samples} "
                "evaluation(s) of one extracted solution"
            )
        batch = check_sampling_size(name, sampling_size, reserved, per_offspring)
        initial = batch if self.initial_population == "batch" else sampling_size // self.samples
        if extraction.kind == "rank-weighted" or self.adaptive_samples:
            rows = sampling_size
        else:
            rows = reserved + batch * self.samples
        return Budget(
            sampling_size=sampling_size,
            batch_size=batch,
            init_batch_size=initial,
            evaluations_per_generation=rows,
            request_size=rows,
        )
