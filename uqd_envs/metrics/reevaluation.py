"""The corrected archive: re-evaluate each solution M times.

See docs/methodology.md: Corrected archive; In-cell corrected archive (Deep-Grid).

:func:`reevaluate` takes any archive as plain arrays (genotypes and which rows are filled, plus the
centroids of its cells) and a task. Each filled row is evaluated ``num_reevals`` times with fresh
keys; the median (or mean) fitness and per-dimension descriptor give the row's estimate, and the
estimates are re-inserted by their descriptor into a fresh archive over the same centroids (best
estimated fitness wins a cell). The same function returns the per-row standard deviations that
the reproducibility metrics use.

**Deep archives** (``genotypes (N, D, G)`` with slot fitness ``(N, D)``): by default the best slot
of each row is re-evaluated (the "best-solution" variant). With a ``selector`` (for example
:func:`roulette_selector`, Deep-Grid's in-cell selector) each of the ``M`` samples first draws a
slot, so the samples of a row can come from different individuals (the "in-cell" variant,
see docs/methodology.md: In-cell corrected archive (Deep-Grid)); the row's best-slot genotype is the
one placed in the corrected archive.

**Fast path.** When the task declares a deterministic simulator and noise on the outcome only
(``TaskSpec.has_outcome_only_noise``: the Arm, the Hexapod), each solution is simulated once and
only the outcome noise is redrawn ``M`` times. It uses the same per-sample keys as a full
re-evaluation and gives the same samples.

**Memory.** Rows are processed in chunks of at most ``max_evaluations_per_chunk`` evaluations
(two chunks in flight), so the genotypes materialised at once take ``max_evaluations_per_chunk *
G * 4`` bytes per chunk: 77.6 MB for the default 65,536 evaluations and the Ant's G = 296, instead
of 621 MB for 1024 cells x 512 re-evaluations at once. The task's own working memory scales the
same way; ``benchmarks/bench_arm.py`` measures the peak.

**Compilation.** For a jittable task the chunk has one shape per archive size (the power of two
at or above ``N`` rows, at most ``max_evaluations_per_chunk // M``) however many rows are
filled, so scoring an archive as it fills up compiles one program; the price is that a sparse
archive evaluates a chunk's padding (at most one chunk of work). Host-simulated tasks size the
chunk by the filled rows (a power of two), since for them padding costs simulations, not
compilation.

**Keys.** ``key`` is split into one key per row (by row index), so the samples of a row do not
depend on the chunk size or on which other rows are filled.

**The uncorrected archive of a deep archive** (the denominator of the in-cell QD-Score loss;
docs/methodology.md: In-cell corrected archive (Deep-Grid)). ``uncorrected="matched"`` (the
default) takes the same statistic of the *stored* values of the same ``M`` slots the corrected
archive drew, and inserts them the same way, so the loss measures the re-evaluation alone: on a
deterministic task it is exactly 0. ``uncorrected="authors"`` is the authors' code: the *mean* of
the stored values of ``D`` fresh in-cell draws per cell, inserted by Deep-Grid's add-all rule
into an empty depth-``D`` archive (at most ``D`` rows per cell, in row order); its loss also
counts the noise of those ``D`` draws and the change of statistic, so it is not 0 on a
deterministic task. Use it to compare with the paper's figures.

**Ground truth.** ``ground_truth=True`` takes the task's ground truth
(:meth:`uqd_envs.Task.ground_truth`) instead of ``M`` samples: each row's expected fitness and
descriptor, and their true spreads as the stds (docs/methodology.md: Ground truth). For
symmetric noise the median of infinitely many samples is the expectation, so this is the limit
of the sampled result; ``key`` then draws nothing.
"""

from __future__ import annotations

from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from uqd_envs import compiled, sharding, validation
from uqd_envs.archive import Archive
from uqd_envs.evaluation import resampling_chunk
from uqd_envs.metrics.estimates import filled_archive, first_keys, row_statistics, stored_archive
from uqd_envs.metrics.selectors import Selector, best_selector, roulette_selector
from uqd_envs.task import Task

__all__ = [
    "ReevaluationResult",
    "reevaluate",
    "Selector",
    "roulette_selector",
    "best_selector",
]

Statistic = Literal["median", "mean"]
Uncorrected = Literal["matched", "authors"]


class ReevaluationResult(NamedTuple):
    """The outcome of :func:`reevaluate` over ``N`` source rows and ``C`` centroids.

    Attributes:
        corrected: The corrected archive over the ``C`` centroids: each filled row's genotype
            placed at its estimated descriptor with its estimated fitness.
        fitness: float32 ``(N,)`` estimated fitness per row (``-inf`` for empty rows).
        descriptors: float32 ``(N, d)`` estimated descriptor per row (zeros for empty rows).
        fitness_std: float32 ``(N,)`` standard deviation of the fitness over the valid
            samples (NaN for empty rows); population std (``ddof = 0``), so its square is the
            variance.
        descriptor_std: float32 ``(N, d)`` per-dimension standard deviation of the descriptor
            over the valid samples (NaN for empty rows).
        occupancy: bool ``(N,)`` which source rows were filled.
        uncorrected: With stored ``descriptors``: the same statistic of the stored values of
            the sampled slots, re-inserted the same way (``None`` otherwise).
    """

    corrected: Archive
    fitness: jax.Array
    descriptors: jax.Array
    fitness_std: jax.Array
    descriptor_std: jax.Array
    occupancy: jax.Array
    uncorrected: Archive | None = None


class _Source(NamedTuple):
    """The archive :func:`reevaluate` was given, checked: every row with ``D >= 1`` slots.

    Attributes:
        genotypes: float32 ``(N, D, G)``.
        slot_fitness: float32 ``(N, D)``: the stored fitness (0 where not given), ``-inf`` in
            empty slots.
        centroids: float32 ``(C, d)``.
        host_fitness: ``slot_fitness`` on the host.
        stored_descriptors: float32 ``(N, D, d)`` stored descriptors, or ``None``.
    """

    genotypes: jax.Array
    slot_fitness: jax.Array
    centroids: jax.Array
    host_fitness: np.ndarray | None = None
    stored_descriptors: np.ndarray | None = None


class _Chunks(NamedTuple):
    """How one call of :func:`reevaluate` cuts the filled rows of its archive into chunks.

    Attributes:
        filled_rows: int ``(n,)`` the filled rows' indices, in row order.
        row_occupancy: bool ``(N,)`` which rows are filled.
        chunk: Rows per chunk.
        num_chunks: Chunks to evaluate.
        padding: Rows of padding in the last chunk.
    """

    filled_rows: np.ndarray
    row_occupancy: np.ndarray
    chunk: int
    num_chunks: int
    padding: int


def _chunks(task: Task, host_fitness: np.ndarray, num_reevals: int, most: int) -> _Chunks:
    """The chunks of at most ``most`` evaluations (``num_reevals`` per row) of the filled rows."""
    num_rows = host_fitness.shape[0]
    row_occupancy = np.any(host_fitness > -np.inf, axis=1)
    filled_rows = np.flatnonzero(row_occupancy)
    rows_per_chunk = max(1, most // num_reevals)
    # jittable tasks: one chunk shape per archive size, so that an archive that fills up does
    # not compile a new program at every power of two; host simulators pay for every padded
    # row instead, so their chunk follows the filled rows
    sized_by = num_rows if task.spec.jittable else len(filled_rows)
    chunk = min(rows_per_chunk, 1 << max(0, (sized_by - 1).bit_length()))
    num_chunks = -(-len(filled_rows) // chunk)
    padding = num_chunks * chunk - len(filled_rows)
    return _Chunks(filled_rows, row_occupancy, chunk, num_chunks, padding)


def _keys(key: jax.Array, num_rows: int, chunks: _Chunks) -> tuple[np.ndarray, jax.Array]:
    """The chunks' row keys (uint32 ``(num_chunks * chunk, 2)``) and the authors' draw key.

    One key per row (by row index), plus fresh keys for the padding of the last chunk.
    """
    row_root, pad_root = jax.random.split(key)
    row_keys = np.asarray(jax.random.key_data(jax.random.split(row_root, num_rows)))
    # (the last padding key draws the slots of the authors' uncorrected archive: padding rows'
    # results are discarded, so this leaves every sample as it was)
    pad_keys = first_keys(pad_root, max(chunks.padding, 1) + 1)
    draw_root = jax.random.wrap_key_data(pad_keys[-1], impl=jax.random.key_impl(key))
    chunk_keys = np.concatenate([row_keys[chunks.filled_rows], pad_keys[:-1][: chunks.padding]])
    return chunk_keys, draw_root


def _empty_estimates(num_rows: int, descriptor_size: int, num_reevals: int):
    """The estimates of empty rows: fitness, descriptors, their stds; and the slot draws."""
    estimates = (
        np.full((num_rows,), -np.inf, np.float32),
        np.zeros((num_rows, descriptor_size), np.float32),
        np.full((num_rows,), np.nan, np.float32),
        np.full((num_rows, descriptor_size), np.nan, np.float32),
    )
    return estimates, np.zeros((num_rows, num_reevals), np.int32)


def _true_estimates(task: Task, archive: _Source, chunks: _Chunks, num_reevals: int):
    """The task's ground truth of each filled row's best slot, as the estimates and stds."""
    genotypes, host_fitness = archive.genotypes, archive.host_fitness
    num_rows, descriptor_size = host_fitness.shape[0], task.spec.descriptor_size
    estimates, slot_draws = _empty_estimates(num_rows, descriptor_size, num_reevals)
    filled_rows = chunks.filled_rows
    best = np.argmax(host_fitness, axis=1)
    slot_draws[:] = best[:, None]
    if len(filled_rows):
        chosen = np.asarray(genotypes)[filled_rows, best[filled_rows]]
        truth = task.ground_truth(chosen)
        for estimate, output in zip(estimates, truth, strict=True):
            estimate[filled_rows] = np.asarray(output)
    return estimates, slot_draws


def _chunk_inputs(genotypes, host_fitness, chunks: _Chunks) -> tuple[np.ndarray, np.ndarray]:
    """The filled rows' slot genotypes ``(n + padding, S, G)`` and fitness, zero-padded."""
    _, num_slots, genes = genotypes.shape
    rows, filled = chunks.num_chunks * chunks.chunk, len(chunks.filled_rows)
    block_genotypes = np.zeros((rows, num_slots, genes), np.float32)
    block_genotypes[:filled] = np.asarray(genotypes)[chunks.filled_rows]
    block_fitness = np.zeros((rows, num_slots), np.float32)
    block_fitness[:filled] = host_fitness[chunks.filled_rows]
    return block_genotypes, block_fitness


def _sampled_estimates(task: Task, archive: _Source, chunks: _Chunks, chunk_keys, options):
    """Each filled row's statistic of ``M`` samples, chunk by chunk, and its slot draws.

    Pipelined: the next chunk is dispatched (asynchronously) before this one is reduced on the
    host, so the simulation and NumPy's statistics overlap; at most two chunks are alive.
    """
    num_reevals, statistic, selector = options
    genotypes, host_fitness = archive.genotypes, archive.host_fitness
    num_rows, descriptor_size = host_fitness.shape[0], task.spec.descriptor_size
    estimates, slot_draws = _empty_estimates(num_rows, descriptor_size, num_reevals)
    block_genotypes, block_fitness = _chunk_inputs(genotypes, host_fitness, chunks)
    run = resampling_chunk(task, num_reevals, selector, task.spec.has_outcome_only_noise)

    def store(start, samples):
        rows = chunks.filled_rows[start : start + chunks.chunk]
        fitness, descriptors = (np.asarray(x) for x in samples[:2])
        outputs = row_statistics(fitness, descriptors, statistic)
        for estimate, output in zip(estimates, outputs, strict=True):
            estimate[rows] = output[: len(rows)]
        slot_draws[rows] = np.asarray(samples[2])[: len(rows)]

    pending = None
    for start in range(0, len(chunks.filled_rows), chunks.chunk):
        block = slice(start, start + chunks.chunk)
        inputs = (block_genotypes[block], block_fitness[block], chunk_keys[block])
        if task.spec.jittable:  # each device re-evaluates its own rows
            inputs = sharding.shard_batch(*inputs, on_cpu=task.shards_on_cpu)
        samples = run(*inputs)
        if pending is not None:
            store(*pending)
        pending = (start, samples)
    if pending is not None:
        store(*pending)
    return estimates, slot_draws


def _check_inputs(task, genotypes, fitness, occupancy, centroids):
    if not isinstance(task, Task):
        raise TypeError(f"task must be a uqd_envs Task, got {type(task).__name__}")
    spec = task.spec
    genotypes = validation.as_float_array("genotypes", genotypes)
    if genotypes.ndim not in (2, 3) or genotypes.shape[-1] != spec.genotype_size:
        raise ValueError(
            f"genotypes must have shape (N, {spec.genotype_size}) or (N, depth, "
            f"{spec.genotype_size}) (genotype_size of {spec.id}), got shape {genotypes.shape}"
        )
    deep = genotypes.ndim == 3
    rows_shape = genotypes.shape[:-1]
    if fitness is not None:
        fitness = validation.as_float_array("fitness", fitness)
        if fitness.shape != rows_shape:
            raise ValueError(
                f"fitness must have shape {rows_shape} (one value per genotype), got shape "
                f"{fitness.shape}"
            )
    elif deep:
        raise ValueError(
            "fitness (N, depth) is required for a deep archive: it ranks the slots of each cell"
        )
    if occupancy is None:
        if fitness is None:
            raise ValueError("pass occupancy (N,) or fitness (N,) so that empty rows are known")
        occupancy = fitness > -jnp.inf
    else:
        occupancy = validation.as_bool_mask("occupancy", occupancy, rows_shape)
    centroids = validation.as_centroids("centroids", centroids)
    if centroids.shape[1] != spec.descriptor_size:
        raise ValueError(
            f"centroids must have shape (C, {spec.descriptor_size}) (descriptor_size of "
            f"{spec.id}), got shape {centroids.shape}"
        )
    if not deep:
        genotypes = genotypes[:, None, :]
        occupancy = occupancy[:, None]
        fitness = None if fitness is None else fitness[:, None]
    if fitness is None:
        slot_fitness = jnp.where(occupancy, 0.0, -jnp.inf)
    else:
        slot_fitness = jnp.where(occupancy, fitness, -jnp.inf)
    if not validation.is_traced(genotypes):
        filled = np.asarray(occupancy)
        if not np.isfinite(np.asarray(genotypes)[filled]).all():
            raise ValueError("genotypes must not contain NaN or inf in filled rows (occupancy)")
    return genotypes, slot_fitness.astype(jnp.float32), centroids


def _stored_descriptors(descriptors, fitness, genotypes, centroids) -> np.ndarray | None:
    """The stored descriptors as ``(N, D, d)`` float32 (``None`` when not given)."""
    if descriptors is None:
        return None
    if fitness is None:
        raise ValueError("descriptors need the stored fitness too (pass fitness)")
    stored = np.asarray(validation.as_float_array("descriptors", descriptors), np.float32)
    rows, depth = genotypes.shape[:2]
    size = centroids.shape[1]
    expected = (rows, size) if depth == 1 and stored.ndim == 2 else (rows, depth, size)
    if stored.shape != expected:
        raise ValueError(
            f"descriptors must have shape {expected} (one per genotype), got shape {stored.shape}"
        )
    return stored.reshape(rows, depth, size)


def _checked_source(task, genotypes, fitness, occupancy, centroids, descriptors) -> _Source:
    """The archive's arrays, checked, as a :class:`_Source`."""
    archive = _Source(*_check_inputs(task, genotypes, fitness, occupancy, centroids))
    return archive._replace(
        host_fitness=np.asarray(archive.slot_fitness),
        stored_descriptors=_stored_descriptors(descriptors, fitness, archive.genotypes, centroids),
    )


def _checked_counts(key, num_reevals, max_evaluations_per_chunk) -> tuple[jax.Array, int, int]:
    """The key (typed), ``M`` and the chunk bound, checked."""
    key = validation.as_key("key", key)
    num_reevals = validation.check_int("num_reevals", num_reevals)
    most = validation.check_int("max_evaluations_per_chunk", max_evaluations_per_chunk)
    return key, num_reevals, most


def _check_options(task: Task, statistic, selector, uncorrected, ground_truth) -> None:
    if statistic not in ("median", "mean"):
        raise ValueError(f"statistic must be 'median' or 'mean', got {statistic!r}")
    if selector is not None and not callable(selector):
        raise TypeError(f"selector must be callable, got {type(selector).__name__}")
    if uncorrected not in ("matched", "authors"):
        raise ValueError(f"uncorrected must be 'matched' or 'authors', got {uncorrected!r}")
    if not isinstance(ground_truth, bool):
        raise TypeError(f"ground_truth must be a bool, got {type(ground_truth).__name__}")
    if ground_truth and not task.spec.has_ground_truth:
        raise ValueError(
            f"ground_truth=True needs a task with a ground truth; {task.spec.id!r} has none "
            "(see TaskSpec.has_ground_truth)"
        )
    if ground_truth and selector is not None:
        raise ValueError("ground_truth=True takes each row's best slot: pass no selector")


def reevaluate(
    task: Task,
    genotypes: Any,
    *,
    key: Any,
    centroids: Any,
    occupancy: Any | None = None,
    fitness: Any | None = None,
    descriptors: Any | None = None,
    num_reevals: int = 512,
    statistic: Statistic = "median",
    selector: Selector | None = None,
    uncorrected: Uncorrected = "matched",
    max_evaluations_per_chunk: int = 65_536,
    ground_truth: bool = False,
) -> ReevaluationResult:
    """Re-evaluates an archive ``num_reevals`` times and builds its corrected archive.

    Args:
        task: The task the archive was built on.
        genotypes: float32 ``(N, G)`` one solution per row, or ``(N, D, G)`` with ``D`` slots.
        key: A single PRNG key for all re-evaluations.
        centroids: float32 ``(C, d)`` centroids of the corrected archive (the archive's own).
        occupancy: bool ``(N,)`` (or ``(N, D)``) filled rows/slots; by default ``fitness > -inf``.
        fitness: float32 ``(N,)`` or ``(N, D)`` stored fitness; required for deep archives (it
            ranks the slots), optional otherwise.
        descriptors: Optional float32 ``(N, d)`` or ``(N, D, d)`` stored descriptors: with
            ``fitness``, they give the result's ``uncorrected`` archive (module docstring).
        num_reevals: ``M``, evaluations per row (512 in the paper).
        statistic: ``"median"`` (the paper) or ``"mean"``.
        selector: For deep archives, draws the slot of each sample (see :data:`Selector`);
            ``None`` re-evaluates the best slot.
        uncorrected: ``"matched"`` or ``"authors"``: how the ``uncorrected`` archive is built
            from the stored values (see the module docstring).
        max_evaluations_per_chunk: Bound on the evaluations materialised at once.
        ground_truth: Use the task's ground truth instead of ``num_reevals`` samples (see the
            module docstring); needs a task with ``spec.has_ground_truth`` and no ``selector``.

    Returns:
        A :class:`ReevaluationResult`; an archive with no filled row (or ``N = 0``) re-evaluates
        nothing and gives an empty corrected archive (and, for ``N = 0``, rows of ``N = 0``).

    Raises:
        TypeError: If the task, an array dtype or the key is of the wrong kind.
        ValueError: On a shape mismatch, NaN or inf genotypes in filled rows, an unknown option, a
            non-positive count, no fitness for a deep archive, or a ``ground_truth`` refused.
    """
    archive = _checked_source(task, genotypes, fitness, occupancy, centroids, descriptors)
    key, num_reevals, most = _checked_counts(key, num_reevals, max_evaluations_per_chunk)
    _check_options(task, statistic, selector, uncorrected, ground_truth)
    chunks = _chunks(task, archive.host_fitness, num_reevals, most)
    chunk_keys, draw_root = _keys(key, archive.genotypes.shape[0], chunks)
    compiled.release_if_crowded()  # see uqd_envs.compiled
    if ground_truth:
        estimates, slot_draws = _true_estimates(task, archive, chunks, num_reevals)
    else:
        options = (num_reevals, statistic, selector)
        estimates, slot_draws = _sampled_estimates(task, archive, chunks, chunk_keys, options)
    matched_draws = slot_draws[chunks.filled_rows] if uncorrected == "matched" else None
    return _result(archive, chunks, estimates, (matched_draws, statistic, selector, draw_root))


def _result(archive: _Source, chunks: _Chunks, estimates, uncorrected) -> ReevaluationResult:
    """The corrected (and uncorrected) archive of the estimates, each row's best slot placed.

    ``uncorrected`` is ``(matched_draws, statistic, selector, draw_root)`` (see
    :func:`~uqd_envs.metrics.estimates.stored_archive`).
    """
    estimate_f, estimate_d, std_f, std_d = (jnp.asarray(e) for e in estimates)
    genotypes, centroids = archive.genotypes, archive.centroids
    best_slot = jnp.argmax(archive.slot_fitness, axis=1)
    top_genotypes = jnp.take_along_axis(genotypes, best_slot[:, None, None], axis=1)[:, 0]
    uncorrected_archive = None
    if archive.stored_descriptors is not None:
        matched_draws, statistic, selector, draw_root = uncorrected
        uncorrected_archive = stored_archive(
            archive.host_fitness,
            archive.stored_descriptors,
            chunks.filled_rows,
            matched_draws,
            centroids=centroids,
            genotypes=top_genotypes,
            statistic=statistic,
            selector=selector,
            draw_root=draw_root,
        )
    return ReevaluationResult(
        corrected=filled_archive(centroids, top_genotypes, estimate_f, estimate_d),
        fitness=estimate_f,
        descriptors=estimate_d,
        fitness_std=std_f,
        descriptor_std=std_d,
        occupancy=jnp.asarray(chunks.row_occupancy),
        uncorrected=uncorrected_archive,
    )
