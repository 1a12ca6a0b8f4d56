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
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from typing import Any, Literal, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from uqd_envs import _validation, compiled, sharding
from uqd_envs.archive import Archive, cell_index, empty_archive, fill_archive
from uqd_envs.task import OUTCOME_STREAM, Task, subkeys

__all__ = [
    "ReevaluationResult",
    "reevaluate",
    "Selector",
    "roulette_selector",
    "best_selector",
]

Statistic = Literal["median", "mean"]
Uncorrected = Literal["matched", "authors"]

Selector = Callable[[jax.Array, jax.Array, int], jax.Array]
"""``selector(key, slot_fitness (D,), num_samples) -> (num_samples,) int32`` slot indices.

Empty slots have fitness ``-inf`` and must never be drawn when a slot is filled.
"""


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


def best_selector(key: jax.Array, slot_fitness: jax.Array, num_samples: int) -> jax.Array:
    """Always the best slot (the "best-solution" variant); ``key`` is unused."""
    del key
    return jnp.full((num_samples,), jnp.argmax(slot_fitness), jnp.int32)


def roulette_selector(key: jax.Array, slot_fitness: jax.Array, num_samples: int) -> jax.Array:
    """Deep-Grid's in-cell selector: min-max normalised fitness roulette.

    See docs/methodology.md: Deep-Grid.

    Slot ``k`` is drawn with probability ``w_k / sum(w)``, ``w_k = (F_k - min F) / (max F -
    min F)`` over the filled slots (0 for empty ones), so the worst of two or more distinct
    fitnesses is never drawn. When the weights are undefined (one occupant, or all equal) the draw
    is uniform over the filled slots.
    """
    filled = slot_fitness > -jnp.inf
    low = jnp.min(jnp.where(filled, slot_fitness, jnp.inf))
    high = jnp.max(jnp.where(filled, slot_fitness, -jnp.inf))
    spread = high - low
    weights = jnp.where(filled, (slot_fitness - low) / jnp.where(spread > 0, spread, 1.0), 0.0)
    weights = jnp.where(spread > 0, weights, filled.astype(weights.dtype))
    # inverse-CDF sampling: O(num_samples log D), the same law as a categorical draw
    cumulative = jnp.cumsum(weights)
    draws = jax.random.uniform(key, (num_samples,)) * cumulative[-1]
    slots = jnp.searchsorted(cumulative, draws, side="right")
    last = weights.shape[0] - 1 - jnp.argmax(weights[::-1] > 0)  # rounding guard: never past it
    return jnp.minimum(slots, last).astype(jnp.int32)


def _statistics(fitness: np.ndarray, descriptors: np.ndarray, statistic: Statistic):
    """Per-row estimates and stds of ``fitness (n, M)`` and ``descriptors (n, d, M)``.

    Computed with NumPy on the host: its selection-based median is an order of magnitude faster
    than a sort under XLA on a CPU. Failed samples (fitness ``-inf``) count in the fitness
    estimate (a mostly failing solution gets ``-inf``) but not in the descriptor estimate nor the
    standard deviations.
    """
    valid = np.isfinite(fitness)
    reduce = np.median if statistic == "median" else np.mean
    with np.errstate(invalid="ignore"):
        fitness_estimate = reduce(fitness, axis=-1)
    if valid.all():
        descriptor_estimate = reduce(descriptors, axis=-1)
        fitness_std = np.std(fitness, axis=-1)
        descriptor_std = np.std(descriptors, axis=-1)
    else:
        nan_reduce = np.nanmedian if statistic == "median" else np.nanmean
        masked_f = np.where(valid, fitness, np.nan)
        masked_d = np.where(valid[:, None, :], descriptors, np.nan)
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-failed rows give NaN
            descriptor_estimate = np.nan_to_num(nan_reduce(masked_d, axis=-1), nan=0.0)
            fitness_std = np.nanstd(masked_f, axis=-1)
            descriptor_std = np.nanstd(masked_d, axis=-1)
    fitness_estimate = np.where(np.isnan(fitness_estimate), -np.inf, fitness_estimate)
    return tuple(
        np.asarray(x, np.float32)
        for x in (fitness_estimate, descriptor_estimate, fitness_std, descriptor_std)
    )


def _samples_last(fitness: jax.Array, descriptors: jax.Array, n: int):
    """``(n*M,)``, ``(n*M, d)`` samples as ``(n, M)`` and ``(n, d, M)``: samples contiguous."""
    fitness = fitness.reshape(n, -1)
    descriptors = jnp.swapaxes(descriptors.reshape(n, fitness.shape[1], -1), 1, 2)
    return fitness, descriptors


def _sample_keys(row_keys: jax.Array, num_reevals: int) -> tuple[jax.Array, jax.Array]:
    select_keys, eval_keys = jax.vmap(lambda key: tuple(jax.random.split(key)))(row_keys)
    sample_keys = jax.vmap(lambda k: jax.random.split(k, num_reevals))(eval_keys)
    return select_keys, sample_keys


def _slots(select_keys, slot_fitness, selector, num_reevals):
    if selector is None:
        return jax.vmap(lambda f: best_selector(None, f, num_reevals))(slot_fitness)
    return jax.vmap(lambda k, f: selector(k, f, num_reevals))(select_keys, slot_fitness)


@functools.lru_cache(maxsize=64)
def _chunk_fn(task: Task, num_reevals: int, statistic: Statistic, selector, fast: bool):
    """The per-chunk computation, compiled once per (task, M, statistic, selector, path).

    Three stages: ``prepare`` (keys, slot draws, per-sample genotypes), ``simulate`` (the task:
    a full evaluation of every sample, or on the fast path one noiseless simulation per slot,
    or per sample where a row has more slots than samples) and ``finish`` (fast path: redraw
    the outcome noise per sample). A task that stages its evaluation (the physics tasks and
    every host-simulated one, see :attr:`~uqd_envs.Task.stages_evaluation`) runs the three as
    separate programs around its own simulation program, which its other callers of the same
    batch size share; any other task fuses them into one compiled function.
    """

    def prepare(slot_genotypes, slot_fitness, row_key_data):
        # slot_genotypes (n, S, G), slot_fitness (n, S), row_key_data (n, 2) raw uint32
        n, _, genes = slot_genotypes.shape
        row_keys = jax.random.wrap_key_data(row_key_data)
        select_keys, sample_keys = _sample_keys(row_keys, num_reevals)
        slot_index = _slots(select_keys, slot_fitness, selector, num_reevals)  # (n, M)
        params = jnp.take_along_axis(slot_genotypes, slot_index[..., None], axis=1)
        params = task.clip_params(params)  # as every evaluation does (uqd_envs.task)
        return slot_index, params.reshape(n * num_reevals, genes), sample_keys.reshape(-1)

    def noisy(outcomes, flat_params, flat_keys):
        fitness, descriptors = outcomes  # (n * M,), (n * M, d): one per sample, noiseless
        outcome_keys = None
        if not task.spec.noise.is_deterministic:
            outcome_keys = subkeys(flat_keys, OUTCOME_STREAM)
        return task.apply_outcome_noise(
            outcome_keys, flat_params, fitness, descriptors.reshape(flat_params.shape[0], -1)
        )

    def finish(slot_outcomes, slot_index, flat_params, flat_keys):
        fitness, descriptors = slot_outcomes  # (n * S,), (n * S, d): one per slot
        n = slot_index.shape[0]
        fitness = jnp.take_along_axis(fitness.reshape(n, -1), slot_index, axis=1)
        descriptors = jnp.take_along_axis(
            descriptors.reshape(n, -1, descriptors.shape[-1]), slot_index[..., None], axis=1
        )
        return noisy((fitness.reshape(-1), descriptors), flat_params, flat_keys)

    def staged(slot_genotypes, slot_fitness, row_key_data, *, stages, simulate, evaluate):
        prepare_stage, finish_stage, noisy_stage, layout_stage = stages
        n, num_slots, genes = slot_genotypes.shape
        slot_index, flat_params, flat_keys = prepare_stage(
            slot_genotypes, slot_fitness, row_key_data
        )
        if fast and num_reevals < num_slots:  # fewer samples than slots: simulate the samples
            outcome = noisy_stage(simulate(flat_params, None), flat_params, flat_keys)
        elif fast:
            slot_params = task.clip_params(slot_genotypes.reshape(n * num_slots, genes))
            slot_outcomes = simulate(slot_params, None)
            outcome = finish_stage(slot_outcomes, slot_index, flat_params, flat_keys)
        else:
            outcome = evaluate(flat_params, flat_keys)
        return (*layout_stage(*outcome, n), slot_index)

    if not task.stages_evaluation:  # one compiled function
        run = jax.jit(
            functools.partial(
                staged,
                stages=(prepare, finish, noisy, _samples_last),
                simulate=task.simulate_fn,
                evaluate=task.evaluate_fn,
            )
        )
    else:  # the task's simulation program between compiled stages

        def host_simulate(params, keys):
            return task.simulate_fn(np.asarray(params), keys)

        run = functools.partial(
            staged,
            stages=(
                jax.jit(prepare),
                jax.jit(finish),
                jax.jit(noisy),
                jax.jit(_samples_last, static_argnums=2),
            ),
            simulate=task.simulate_stage if task.spec.jittable else host_simulate,
            evaluate=task._evaluate_checked,  # the archive's genotypes were checked on entry
        )

    def reduce(samples):
        fitness, descriptors = (np.asarray(x) for x in samples[:2])
        return _statistics(fitness, descriptors, statistic)

    return run, reduce


def _check_inputs(task, genotypes, fitness, occupancy, centroids):
    if not isinstance(task, Task):
        raise TypeError(f"task must be a uqd_envs Task, got {type(task).__name__}")
    spec = task.spec
    genotypes = _validation.as_float_array("genotypes", genotypes)
    if genotypes.ndim not in (2, 3) or genotypes.shape[-1] != spec.genotype_size:
        raise ValueError(
            f"genotypes must have shape (N, {spec.genotype_size}) or (N, depth, "
            f"{spec.genotype_size}) (genotype_size of {spec.id}), got shape {genotypes.shape}"
        )
    deep = genotypes.ndim == 3
    rows_shape = genotypes.shape[:-1]
    if fitness is not None:
        fitness = _validation.as_float_array("fitness", fitness)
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
        occupancy = _validation.as_bool_mask("occupancy", occupancy, rows_shape)
    centroids = _validation.as_centroids("centroids", centroids)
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
    if not _validation.is_traced(genotypes):
        filled = np.asarray(occupancy)
        if not np.isfinite(np.asarray(genotypes)[filled]).all():
            raise ValueError("genotypes must not contain NaN or inf in filled rows (occupancy)")
    return genotypes, slot_fitness.astype(jnp.float32), centroids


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
        genotypes: float32 ``(N, G)`` one solution per row (for example per cell), or
            ``(N, D, G)`` for a deep archive with ``D`` slots per row.
        key: A single PRNG key for all re-evaluations.
        centroids: float32 ``(C, d)`` centroids of the corrected archive (the archive's own).
        occupancy: bool ``(N,)`` (or ``(N, D)``) filled rows/slots; by default
            ``fitness > -inf``.
        fitness: float32 ``(N,)`` or ``(N, D)`` stored fitness; required for deep archives (it
            ranks the slots), optional otherwise.
        descriptors: Optional float32 ``(N, d)`` or ``(N, D, d)`` stored descriptors. With
            ``fitness``, the result's ``uncorrected`` archive applies the same statistic to the
            *stored* values of the same sampled slots (the like-for-like denominator of the
            in-cell QD-Score loss; for a single-depth archive it is the archive itself).
        num_reevals: ``M``, evaluations per row (512 in the paper).
        statistic: ``"median"`` (the paper) or ``"mean"``.
        selector: For deep archives, draws the slot of each sample (see :data:`Selector`);
            ``None`` re-evaluates the best slot.
        uncorrected: How the ``uncorrected`` archive is built from the stored values:
            ``"matched"`` (the same ``M`` draws and statistic as the corrected archive) or
            ``"authors"`` (the mean of ``D`` fresh draws, add-all insertion); see the module
            docstring.
        max_evaluations_per_chunk: Bound on the evaluations materialised at once.
        ground_truth: Use the task's ground truth (:meth:`uqd_envs.Task.ground_truth`)
            instead of ``num_reevals`` samples: each row's expected fitness and descriptor,
            and their true spreads as the stds (docs/methodology.md: Ground truth). For
            symmetric noise the median of infinitely many samples is the expectation, so this
            is the limit of the sampled result; ``key`` then draws nothing. Needs a task with
            ``spec.has_ground_truth`` and no ``selector``.

    Returns:
        A :class:`ReevaluationResult`. An archive with no filled row (or no row at all,
        ``N = 0``) re-evaluates nothing and gives an empty corrected archive (every fitness
        ``-inf``) and, for ``N = 0``, per-row results of ``N = 0`` rows.

    Raises:
        TypeError: If the task, an array dtype or the key is of the wrong kind.
        ValueError: On a shape mismatch, NaN or inf genotypes in filled rows, an unknown statistic,
            a missing fitness for a deep archive, a non-positive count, or ``ground_truth``
            for a task without one or with a selector.
    """
    genotypes, slot_fitness, centroids = _check_inputs(
        task, genotypes, fitness, occupancy, centroids
    )
    stored_descriptors = None
    if descriptors is not None:
        if fitness is None:
            raise ValueError("descriptors need the stored fitness too (pass fitness)")
        stored_descriptors = np.asarray(
            _validation.as_float_array("descriptors", descriptors), np.float32
        )
        rows, depth = genotypes.shape[:2]
        expected = (
            (rows, centroids.shape[1])
            if depth == 1 and stored_descriptors.ndim == 2
            else (
                rows,
                depth,
                centroids.shape[1],
            )
        )
        if stored_descriptors.shape != expected:
            raise ValueError(
                f"descriptors must have shape {expected} (one per genotype), got shape "
                f"{stored_descriptors.shape}"
            )
        stored_descriptors = stored_descriptors.reshape(rows, depth, centroids.shape[1])
    key = _validation.as_key("key", key)
    num_reevals = _validation.as_positive_int("num_reevals", num_reevals)
    max_evaluations_per_chunk = _validation.as_positive_int(
        "max_evaluations_per_chunk", max_evaluations_per_chunk
    )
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

    num_rows, num_slots, genes = genotypes.shape
    host_fitness = np.asarray(slot_fitness)
    row_occupancy = np.any(host_fitness > -np.inf, axis=1)
    filled_rows = np.flatnonzero(row_occupancy)
    num_filled = len(filled_rows)
    descriptor_size = centroids.shape[1]

    # one key per row (by row index), plus fresh keys for the padding of the last chunk
    rows_per_chunk = max(1, max_evaluations_per_chunk // num_reevals)
    # jittable tasks: one chunk shape per archive size, so that an archive that fills up does
    # not compile a new program at every power of two; host simulators pay for every padded
    # row instead, so their chunk follows the filled rows
    sized_by = num_rows if task.spec.jittable else num_filled
    chunk = min(rows_per_chunk, 1 << max(0, (sized_by - 1).bit_length()))
    num_chunks = -(-num_filled // chunk)
    padding = num_chunks * chunk - num_filled
    row_root, pad_root = jax.random.split(key)
    row_keys = np.asarray(jax.random.key_data(jax.random.split(row_root, num_rows)))
    # (the last padding key draws the slots of the authors' uncorrected archive: padding rows'
    # results are discarded, so this leaves every sample as it was)
    pad_keys = _first_keys(pad_root, max(padding, 1) + 1)
    draw_root = jax.random.wrap_key_data(pad_keys[-1], impl=jax.random.key_impl(key))
    pad_keys = pad_keys[:-1]

    compiled.release_if_crowded()  # see uqd_envs.compiled
    estimates = (
        np.full((num_rows,), -np.inf, np.float32),
        np.zeros((num_rows, descriptor_size), np.float32),
        np.full((num_rows,), np.nan, np.float32),
        np.full((num_rows, descriptor_size), np.nan, np.float32),
    )

    slot_draws = np.zeros((num_rows, num_reevals), np.int32)

    def store(start, samples):
        rows = filled_rows[start : start + chunk]
        for estimate, output in zip(estimates, reduce(samples), strict=True):
            estimate[rows] = output[: len(rows)]
        slot_draws[rows] = np.asarray(samples[2])[: len(rows)]

    if ground_truth:
        best = np.argmax(host_fitness, axis=1)
        slot_draws[:] = best[:, None]
        if num_filled:
            chosen = np.asarray(genotypes)[filled_rows, best[filled_rows]]
            truth = task.ground_truth(chosen)
            for estimate, output in zip(estimates, truth, strict=True):
                estimate[filled_rows] = np.asarray(output)
    else:
        keys = np.concatenate([row_keys[filled_rows], pad_keys[:padding]])
        block_genotypes = np.zeros((num_chunks * chunk, num_slots, genes), np.float32)
        block_genotypes[:num_filled] = np.asarray(genotypes)[filled_rows]
        block_fitness = np.zeros((num_chunks * chunk, num_slots), np.float32)
        block_fitness[:num_filled] = host_fitness[filled_rows]
        run, reduce = _chunk_fn(
            task, num_reevals, statistic, selector, task.spec.has_outcome_only_noise
        )
        # pipelined: the next chunk is dispatched (asynchronously) before this one is reduced
        # on the host, so the simulation and NumPy's statistics overlap; at most two chunks
        # are alive
        pending = None
        for start in range(0, num_filled, chunk):
            block = slice(start, start + chunk)
            inputs = (block_genotypes[block], block_fitness[block], keys[block])
            if task.spec.jittable:  # each device re-evaluates its own rows
                inputs = sharding.shard_batch(*inputs, on_cpu=task.shards_on_cpu)
            samples = run(*inputs)
            if pending is not None:
                store(*pending)
            pending = (start, samples)
        if pending is not None:
            store(*pending)
    estimate_f, estimate_d, std_f, std_d = (jnp.asarray(e) for e in estimates)

    best_slot = jnp.argmax(slot_fitness, axis=1)
    top_genotypes = jnp.take_along_axis(genotypes, best_slot[:, None, None], axis=1)[:, 0]
    corrected = _filled_archive(centroids, top_genotypes, estimate_f, estimate_d)
    uncorrected_archive = None
    if stored_descriptors is not None:
        if uncorrected == "matched":
            draws = slot_draws[filled_rows]
        else:
            draw = selector if selector is not None else best_selector
            # every row draws (the filled ones first, each with its own key, whatever the
            # others): a batch of the archive's size, whose programs the next call reuses
            row_draws = jax.random.split(draw_root, num_rows)
            order = np.concatenate([filled_rows, np.flatnonzero(~row_occupancy)])
            draws = np.asarray(
                jax.vmap(lambda k, f: draw(k, f, num_slots))(
                    row_draws, jnp.asarray(host_fitness[order])
                )
            )[:num_filled]
        stored_f = np.take_along_axis(host_fitness[filled_rows], draws, axis=1)
        stored_d = np.take_along_axis(stored_descriptors[filled_rows], draws[..., None], axis=1)
        stored_statistic = statistic if uncorrected == "matched" else "mean"
        f, d, _, _ = _statistics(stored_f, np.swapaxes(stored_d, 1, 2), stored_statistic)
        stored_estimate_f = np.full((num_rows,), -np.inf, np.float32)
        stored_estimate_d = np.zeros((num_rows, descriptor_size), np.float32)
        stored_estimate_f[filled_rows], stored_estimate_d[filled_rows] = f, d
        if uncorrected == "authors":
            stored_estimate_f = _add_all_cap(
                stored_estimate_f, stored_estimate_d, centroids, num_slots
            )
        uncorrected_archive = _filled_archive(
            centroids, top_genotypes, stored_estimate_f, stored_estimate_d
        )
    return ReevaluationResult(
        corrected=corrected,
        fitness=estimate_f,
        descriptors=estimate_d,
        fitness_std=std_f,
        descriptor_std=std_d,
        occupancy=jnp.asarray(row_occupancy),
        uncorrected=uncorrected_archive,
    )


def _filled_archive(centroids, genotypes, fitness, descriptors) -> Archive:
    """:func:`~uqd_envs.archive.fill_archive`, or the empty archive for no rows at all."""
    if genotypes.shape[0] == 0:
        return empty_archive(centroids.shape[0], genotypes.shape[1], centroids.shape[1])
    return fill_archive(centroids, genotypes, fitness, descriptors)


def _first_keys(key: jax.Array, count: int) -> np.ndarray:
    """``key_data(split(key, count))`` as uint32 ``(count, 2)``, with one program per power of two.

    JAX's partitionable Threefry draws ``split(key, n)[i]`` from ``i`` alone, so the first
    ``count`` keys of a split into the next power of two are those of ``split(key, count)``: an
    archive whose number of filled cells changes from one log point to the next then compiles no
    new split (and no slice: the keys are cut on the host).
    """
    data = jax.random.key_data(jax.random.split(key, 1 << (count - 1).bit_length()))
    return np.asarray(data)[:count]


def _add_all_cap(fitness: np.ndarray, descriptors: np.ndarray, centroids, depth: int) -> np.ndarray:
    """Drops (fitness ``-inf``) the rows after the ``depth``-th, in row order, of each cell.

    Into an empty archive, Deep-Grid's add-all rule keeps the first ``depth`` newcomers of a
    cell; the cell's best is then the best of those, which an elitist fill of the kept rows gives.
    """
    filled = np.flatnonzero(fitness > -np.inf)
    cells = np.asarray(cell_index(jnp.asarray(descriptors[filled]), centroids))
    order = np.argsort(cells, kind="stable")
    sorted_cells = cells[order]
    rank = np.arange(len(order)) - np.searchsorted(sorted_cells, sorted_cells, side="left")
    fitness = fitness.copy()
    fitness[filled[order[rank >= depth]]] = -np.inf
    return fitness
