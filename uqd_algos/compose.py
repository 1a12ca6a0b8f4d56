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

One generation:

1. ``ask``: extract the re-evaluated slots; select parents from the container as it stands and
   vary them into offspring; lay out one request: each extracted solution ``r`` times, then each
   offspring ``N`` (or ``N_t``) times, then masked padding.
2. ``tell``: update the extracted solutions' estimates with their new samples, estimate the
   offspring from theirs, take the extracted solutions out of the container and insert them
   back with the offspring by the insertion rule.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, ClassVar, Literal, NamedTuple

import jax
import jax.numpy as jnp

from uqd_algos.containers import Candidates, CellStore, empty_like, empty_store, top_layer
from uqd_algos.core import (
    Algorithm,
    ArchiveState,
    Budget,
    Problem,
    Request,
    _unrunnable,
    check_int,
    check_sampling_size,
)
from uqd_algos.modules import estimates, insertion, pareto, samples, selection, variation
from uqd_algos.modules.extraction import Extraction, extract
from uqd_envs.archive import cell_index
from uqd_envs.metrics import roulette_selector
from uqd_envs.spec import check_preference

__all__ = ["FINALS", "INSERTIONS", "ORDERINGS", "Composed", "Composition", "Layout", "build"]

INSERTIONS = ("elitist", "top-k", "add-all", "low-spread", "delta", "pareto")
FINALS = ("top-layer", "roulette", "preference", "fitness", "reproducibility")
ORDERINGS = ("fitness", "reproducibility", "weighted")


@dataclasses.dataclass(frozen=True)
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
        for name in ("samples", "depth", "buffer_size"):
            check_int(name, getattr(self, name))
        check_int("max_samples", self.max_samples, optional=True)
        for name in ("iso_sigma", "line_sigma"):
            if not getattr(self, name) >= 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")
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
        if self.preference is not None:
            object.__setattr__(self, "preference", check_preference("preference", self.preference))
        if not (isinstance(self.rho, int | float) and self.rho > 0 and math.isfinite(self.rho)):
            raise ValueError(f"rho must be a finite number > 0, got {self.rho!r}")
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
        return Budget(sampling_size, batch, initial, rows, rows)


class Layout(NamedTuple):
    """Where each solution's rows are in a request (its ``info``).

    Attributes:
        samples: int32, ``N`` (``N_t`` for PAS) rows per offspring.
        offspring: int32, offspring evaluated this generation (``B``, ``B_t``).
        offset: int32, the first offspring row (the extraction block's rows before it).
        slots: int ``(X,)`` flat indices ``cell * D + k`` of the extracted slots.
        extracted: bool ``(X,)``, which of them are real extractions.
    """

    samples: jax.Array
    offspring: jax.Array
    offset: jax.Array
    slots: jax.Array
    extracted: jax.Array


def _modal_cells(cells: jax.Array) -> jax.Array:
    """``(B, N) -> (B,)``: the most frequent cell of each row (ties: the smallest index)."""
    frequency = jnp.sum(cells[:, :, None] == cells[:, None, :], axis=2)
    best = jnp.max(frequency, axis=1, keepdims=True)
    return jnp.min(jnp.where(frequency == best, cells, jnp.iinfo(jnp.int32).max), axis=1)


def _mean_pairwise_distance(descriptors: jax.Array) -> jax.Array:
    """``(B, N, d) -> (B,)``: the mean Euclidean distance over the ``N (N - 1) / 2`` pairs."""
    n = descriptors.shape[1]
    if n < 2:
        return jnp.zeros(descriptors.shape[0], jnp.float32)
    difference = descriptors[:, :, None, :] - descriptors[:, None, :, :]
    distance = jnp.sqrt(jnp.sum(difference**2, axis=-1))
    upper = jnp.triu(jnp.ones((n, n), bool), k=1)
    return jnp.sum(jnp.where(upper, distance, 0.0), axis=(1, 2)) / (n * (n - 1) / 2)


def build(config: Any, problem: Problem) -> Algorithm:
    """The pure functions of ``config.composition`` for one problem.

    Args:
        config: An algorithm config with ``name``, ``composition`` and ``budget``.
        problem: The static problem facts.
    """
    composition: Composition = config.composition
    hint = " (TaskSpec.preference); give the algorithm its own (preference=...)"
    reason = _unrunnable(
        config, problem.preference, "the task", problem.sampling_size, problem.num_cells, hint
    )
    if reason is not None:
        raise ValueError(reason)
    budget = config.budget(problem.sampling_size, problem.num_cells)
    preference = composition.preference or problem.preference
    extraction = composition.extraction
    depth = composition.depth
    num_slots = problem.num_cells * depth
    size = extraction.size(problem.sampling_size, num_slots)  # X extraction entries
    repeats = extraction.samples  # r
    n = composition.samples
    rows = budget.request_size
    full = extraction.kind == "all"
    compact = extraction.kind == "rank-weighted"  # the offspring start after the real entries
    # offspring drawn each generation: the most a request can hold
    most_offspring = problem.sampling_size // n if compact else budget.batch_size
    block = size * repeats  # rows of the extraction block; the offspring's follow (static layouts)
    offspring_rows = rows - block
    windowed = composition.estimates == "buffer"
    # a sample row per stored slot and per new solution of a generation (or of the initial
    # population), so that the new ones always find free rows
    pool_rows = num_slots + max(most_offspring, budget.init_batch_size)

    def extra_template():
        slots = (problem.num_cells, depth)
        extra = {}
        if windowed:
            extra["sample_row"] = jnp.zeros(slots, jnp.int32)
        if composition.reproducible:
            extra["reproducibility"] = jnp.zeros(slots, jnp.float32)
        if composition.insertion == "low-spread":
            extra["spread"] = jnp.zeros(slots, jnp.float32)
        return extra or None

    def score(slots):
        """The ordering score of slots or candidates (``-inf`` where empty)."""
        reproducibility = slots.extra["reproducibility"]
        filled = slots.fitness > -jnp.inf
        if composition.ordering == "reproducibility":
            return jnp.where(filled, reproducibility, -jnp.inf)
        delta_f, delta_r = preference
        weight = (delta_f + composition.rho) / (delta_r + composition.rho)
        return slots.fitness + weight * jnp.where(filled, reproducibility, 0.0)

    def top_score(slots):
        """The slots' order inside a cell ``(C, D)``: the top layer is its argmax."""
        if composition.ordering != "fitness":
            return score(slots)
        if composition.insertion == "delta":  # the walk keeps the top layer in the first slot
            return jnp.where(slots.occupancy, -jnp.arange(depth, dtype=jnp.float32), -jnp.inf)
        return slots.fitness

    def final_archive(store):
        if composition.final in pareto.PROJECTIONS:
            return top_layer(
                store, lambda s: pareto.projection_scores(s, composition.final, preference)
            )
        return top_layer(store, top_score)

    def insert(key, store, cells, candidates):
        if composition.insertion == "pareto":
            return pareto.insert_pareto(store, cells, candidates, composition.overflow)
        if composition.insertion == "delta":
            return insertion.insert_delta(store, cells, candidates, *preference)
        if composition.ordering != "fitness":  # (with D = 1, the elitist rule on the score)
            return insertion.insert_top_depth(store, cells, candidates, score)
        if composition.insertion == "elitist":
            return insertion.insert_elitist(store, cells, candidates)
        if composition.insertion == "top-k":
            return insertion.insert_top_depth(store, cells, candidates)
        if composition.insertion == "add-all":
            return insertion.insert_add_all(store, key, cells, candidates)
        return insertion.insert_low_spread(store, cells, candidates, composition.batch_ties)

    def estimate(state, pool, genotypes, sample_f, sample_d):
        """New solutions' candidates from ``k`` samples each, ``(B, k)`` and ``(B, k, d)``.

        Returns:
            ``(candidates, their cells or None, pool)``: with sample windows, each new
            solution takes a free row of the pool (one no stored slot refers to).
        """
        count, k = sample_f.shape
        counts = jnp.full(count, k, jnp.int32)
        extra, cells = {}, None
        mean_f, mean_d = sample_f.mean(axis=1), sample_d.mean(axis=1)
        if windowed:
            store = state.store
            referring = jnp.where(store.occupancy, store.extra["sample_row"], pool_rows)
            taken = jnp.zeros(pool_rows, bool).at[referring].set(True, mode="drop")
            (free,) = jnp.nonzero(~taken, size=count, fill_value=pool_rows)
            pool = estimates.fill(pool, free, sample_f, sample_d)
            extra["sample_row"] = free
        if composition.reproducible:  # minus the mean descriptor std of the k samples
            extra["reproducibility"] = -jnp.mean(jnp.std(sample_d, axis=1), axis=-1)
        if composition.insertion == "low-spread":
            sample_cells = cell_index(sample_d.reshape(-1, sample_d.shape[-1]), state.lookup)
            cells = _modal_cells(sample_cells.reshape(count, k))
            mean_d = state.lookup.centroids[cells]
            extra["spread"] = _mean_pairwise_distance(sample_d)
        return Candidates(genotypes, mean_f, mean_d, counts, extra or None), cells, pool

    def new_solutions(state, pool, request, fitness, descriptors, layout, count):
        """The offspring's candidates, their cells (or None) and the pool (see ``estimate``)."""
        if composition.adaptive_samples:
            return (*median_sampled(request, fitness, descriptors, layout, count), pool)
        if compact:
            first = layout.offset + jnp.arange(count) * n
            picks = jnp.minimum(first[:, None] + jnp.arange(n), rows - 1)
            real = jnp.arange(count) < layout.offspring
            genotypes = request.genotypes[jnp.minimum(first, rows - 1)]
            sample_f = jnp.where(real[:, None], fitness[picks], -jnp.inf)
            sample_d = descriptors[picks]
        else:
            genotypes = request.genotypes[block::n][:count]
            sample_f = fitness[block : block + count * n].reshape(count, n)
            sample_d = descriptors[block : block + count * n].reshape(count, n, -1)
        return estimate(state, pool, genotypes, sample_f, sample_d)

    def median_sampled(request, fitness, descriptors, layout, count):
        """PAS's offspring: the means of their ``N_t`` samples (masked rows left out)."""
        row = jnp.arange(offspring_rows)
        owner = jnp.minimum(row // layout.samples, count - 1)
        real = request.mask[block:]
        sums_f = jax.ops.segment_sum(
            jnp.where(real, fitness[block:], 0.0), owner, num_segments=count
        )
        sums_d = jax.ops.segment_sum(
            jnp.where(real[:, None], descriptors[block:], 0.0), owner, num_segments=count
        )
        taken = jax.ops.segment_sum(real.astype(jnp.int32), owner, num_segments=count)
        mean_f = jnp.where(taken > 0, sums_f / jnp.maximum(taken, 1), -jnp.inf)
        mean_d = sums_d / jnp.maximum(taken, 1)[:, None]
        first_rows = jnp.minimum(row * layout.samples, offspring_rows - 1)
        genotypes = request.genotypes[block:][first_rows]
        return Candidates(genotypes, mean_f, mean_d, taken), None

    def re_evaluated(store: CellStore, pool, fitness, descriptors, layout):
        """The extracted solutions with their estimates updated by their ``r`` new samples.

        Returns:
            ``(candidates, pool)``.
        """
        flat = jax.tree_util.tree_map(lambda x: x.reshape((num_slots, *x.shape[2:])), store)
        # every slot in order, or the drawn ones
        picked = flat if full else jax.tree_util.tree_map(lambda x: x[layout.slots], flat)
        valid = layout.extracted
        sample_f = fitness[:block].reshape(size, repeats)
        sample_d = descriptors[:block].reshape(size, repeats, -1)
        if windowed:
            own = picked.extra["sample_row"]
            pool = estimates.append(pool, jnp.where(valid, own, pool_rows), sample_f, sample_d)
            mean_f, mean_d, counts = estimates.means(pool, own)
            mean_f = jnp.where(valid, mean_f, -jnp.inf)
            counts = jnp.where(valid, counts, 0)
        else:
            mean_f, mean_d, counts = estimates.running_mean(
                picked.fitness, picked.descriptors, picked.counts, valid, sample_f, sample_d
            )
        extra = picked.extra
        if composition.reproducible:  # (windowed): the std of the whole window
            extra = {**extra, "reproducibility": estimates.reproducibility(pool, own)}
        return Candidates(picked.genotypes, mean_f, mean_d, counts, extra), pool

    def remainder(store: CellStore, layout) -> CellStore:
        """The container once the extracted solutions have left it."""
        if full:
            return empty_like(store)
        gone = jnp.where(layout.extracted, layout.slots, num_slots)  # not extracted: dropped
        hole = empty_like(store)

        def clear(x, empty):
            flat = x.reshape((num_slots, *x.shape[2:]))
            return flat.at[gone].set(empty.reshape(flat.shape)[0], mode="drop").reshape(x.shape)

        return jax.tree_util.tree_map(clear, store, hole)

    def settle(key, state, request, fitness, descriptors, layout, count):
        """Insert the extracted solutions (first) and the offspring into the remainder."""
        pool = state.samples
        offspring, cells, pool = new_solutions(
            state, pool, request, fitness, descriptors, layout, count
        )
        store = state.store
        if size:
            back, pool = re_evaluated(store, pool, fitness, descriptors, layout)
            candidates = jax.tree_util.tree_map(
                lambda a, b: jnp.concatenate([a, b]), back, offspring
            )
            store = remainder(store, layout)
        else:
            candidates = offspring
        if cells is None:
            cells = cell_index(candidates.descriptors, state.lookup)
        store = insert(key, store, cells, candidates)
        used = jnp.sum(request.mask, dtype=jnp.int32)
        return ArchiveState(
            store, state.lookup, state.generation, state.evaluations + used, samples=pool
        )

    def no_extraction():
        return jnp.zeros((size,), jnp.int32), jnp.zeros((size,), bool)

    init_samples = 1 if composition.adaptive_samples else n

    def init_request(genotypes):
        layout = Layout(
            jnp.int32(init_samples), jnp.int32(genotypes.shape[0]), jnp.int32(0), *no_extraction()
        )
        repeated = jnp.repeat(genotypes, init_samples, axis=0)
        return Request(repeated, jnp.ones(repeated.shape[0], bool), layout)

    def init(key, lookup, request, fitness, descriptors):
        store = empty_store(
            problem.num_cells,
            depth,
            problem.genotype_size,
            problem.descriptor_size,
            extra_template(),
        )
        pool = None
        if windowed:
            window = composition.buffer_size
            pool = estimates.empty_pool(pool_rows, window, problem.descriptor_size)
        state = ArchiveState(store, lookup, jnp.int32(0), jnp.int32(0))
        count = request.genotypes.shape[0] // init_samples
        offspring, cells, pool = estimate(
            state,
            pool,
            request.genotypes[::init_samples],
            fitness.reshape(count, init_samples),
            descriptors.reshape(count, init_samples, -1),
        )
        if cells is None:
            cells = cell_index(offspring.descriptors, lookup)
        store = insert(key, store, cells, offspring)
        used = jnp.sum(request.mask, dtype=jnp.int32)
        return state._replace(store=store, evaluations=used, samples=pool)

    def offspring(key, store, count):
        if composition.variation == "random":
            return variation.uniform_genotypes(
                key, count, problem.genotype_size, problem.genotype_bounds
            )
        select = selection.SELECTIONS[composition.selection]
        if composition.selection == "uniform-top":
            select = functools.partial(select, score=top_score)
        first_key, second_key, variation_key = jax.random.split(key, 3)
        return variation.isoline_variation(
            variation_key,
            select(first_key, store, count),
            select(second_key, store, count),
            iso_sigma=composition.iso_sigma,
            line_sigma=composition.line_sigma,
        )

    def ask(key, state):
        store = state.store
        if compact:
            extract_key, key = jax.random.split(key)
            slots, extracted = extract(extract_key, extraction, store, size)
            offset = jnp.sum(extracted, dtype=jnp.int32) * repeats
        elif full:
            slots, extracted = extract(key, extraction, store, size)
            offset = jnp.int32(block)
        else:
            slots, extracted = no_extraction()
            offset = jnp.int32(0)
        children = offspring(key, store, most_offspring)
        if composition.adaptive_samples:
            n_t, b_t = samples.median_samples(
                store.counts, store.occupancy, offspring_rows, composition.max_samples
            )
        else:
            n_t = jnp.int32(n)
            b_t = jnp.minimum((rows - offset) // n, most_offspring).astype(jnp.int32)
        row = jnp.arange(rows)
        owner = (row - offset) // n_t
        if full:  # every slot r times, in order, then the offspring rows
            every = store.genotypes.reshape(num_slots, -1)
            later = owner[block:]
            genotypes = jnp.concatenate(
                [
                    jnp.repeat(every, repeats, axis=0),
                    children[jnp.clip(later, 0, most_offspring - 1)],
                ]
            )
            mask = jnp.concatenate([jnp.repeat(extracted, repeats), later < b_t])
        elif compact:  # the real extractions r times each, then the offspring rows
            entry = jnp.minimum(row // repeats, size - 1)
            genotypes = jnp.where(
                (row < offset)[:, None],
                store.genotypes.reshape(num_slots, -1)[slots[entry]],
                children[jnp.clip(owner, 0, most_offspring - 1)],
            )
            mask = jnp.where(row < offset, extracted[entry], owner < b_t)
        elif composition.adaptive_samples:  # N_t rows per offspring, then padding
            genotypes = children[jnp.clip(owner, 0, most_offspring - 1)]
            mask = owner < b_t
        else:  # every row is an offspring's: N in a row
            genotypes = jnp.repeat(children, n, axis=0)
            mask = jnp.ones(rows, bool)
        return Request(genotypes, mask, Layout(n_t, b_t, offset, slots, extracted))

    def tell(key, state, request, fitness, descriptors):
        state = settle(key, state, request, fitness, descriptors, request.info, most_offspring)
        return state._replace(generation=state.generation + 1)

    return Algorithm(
        config.name,
        config,
        problem,
        budget,
        init_request,
        init,
        ask,
        tell,
        metric_selector=roulette_selector if composition.final == "roulette" else None,
        final_archive=final_archive,
    )


class Composed:
    """Mixin of the algorithm configs declared by a :class:`Composition`.

    A subclass is a frozen dataclass with a ``name``, ``iso_sigma`` and ``line_sigma`` fields
    and a ``composition`` property (built with :meth:`modules`); this gives it the ``budget``
    and ``build`` of the algorithm protocol (:class:`~uqd_algos.core.AlgorithmConfig`), and
    checks it when it is made: its ``positive_fields`` are positive ints, and its composition is
    one that can run.
    """

    name: str
    composition: Composition
    iso_sigma: float
    line_sigma: float
    positive_fields: ClassVar[tuple[str, ...]] = ()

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
