"""The estimates of a re-evaluation: per-row statistics of samples, and the archives they fill.

The host-side steps of :func:`uqd_envs.metrics.reevaluate` (docs/methodology.md: Corrected
archive; In-cell corrected archive (Deep-Grid)): the statistic of each row's samples, the
uncorrected archive of a deep archive's stored values, and the archive filled with estimates.
"""

from __future__ import annotations

import warnings
from typing import Literal

import jax
import jax.numpy as jnp
import numpy as np

from uqd_envs.archive import Archive, cell_index, empty_archive, fill_archive
from uqd_envs.metrics.selectors import Selector, best_selector

__all__ = ["add_all_cap", "filled_archive", "first_keys", "row_statistics", "stored_archive"]

Statistic = Literal["median", "mean"]


def row_statistics(fitness: np.ndarray, descriptors: np.ndarray, statistic: Statistic):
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


def _authors_draws(host_fitness, filled_rows, selector, draw_root) -> np.ndarray:
    """The authors' ``D`` fresh in-cell draws of each filled row's slots (``(n, D)``)."""
    num_rows, num_slots = host_fitness.shape
    draw = selector if selector is not None else best_selector
    # every row draws (the filled ones first, each with its own key, whatever the others): a
    # batch of the archive's size, whose programs the next call reuses
    row_draws = jax.random.split(draw_root, num_rows)
    empty_rows = np.flatnonzero(~np.any(host_fitness > -np.inf, axis=1))
    order = np.concatenate([filled_rows, empty_rows])
    draws = jax.vmap(lambda k, f: draw(k, f, num_slots))(
        row_draws, jnp.asarray(host_fitness[order])
    )
    return np.asarray(draws)[: len(filled_rows)]


def stored_archive(
    host_fitness: np.ndarray,
    stored_descriptors: np.ndarray,
    filled_rows: np.ndarray,
    draws: np.ndarray | None,
    *,
    centroids,
    genotypes,
    statistic: Statistic,
    selector: Selector | None,
    draw_root,
) -> Archive:
    """The uncorrected archive of a re-evaluation: the statistic of the stored values.

    Args:
        host_fitness: ``(N, D)`` stored slot fitness (``-inf`` where empty).
        stored_descriptors: ``(N, D, d)`` stored slot descriptors.
        filled_rows: The filled rows' indices.
        draws: ``"matched"``: the ``(n, M)`` slots the corrected archive drew for the filled
            rows; ``None``: the authors' archive (the mean of ``D`` fresh draws, add-all
            insertion; see :mod:`uqd_envs.metrics.reevaluation`).
        centroids: ``(C, d)`` the archive's centroids.
        genotypes: ``(N, G)`` each row's best-slot genotype, placed in the archive.
        statistic: The corrected archive's statistic (the matched archive's too).
        selector: The slot draw (the authors' archive's).
        draw_root: The key of the authors' draws.
    """
    num_rows, num_slots = host_fitness.shape
    matched = draws is not None
    if not matched:
        draws = _authors_draws(host_fitness, filled_rows, selector, draw_root)
    stored_f = np.take_along_axis(host_fitness[filled_rows], draws, axis=1)
    stored_d = np.take_along_axis(stored_descriptors[filled_rows], draws[..., None], axis=1)
    stored_statistic = statistic if matched else "mean"
    f, d, _, _ = row_statistics(stored_f, np.swapaxes(stored_d, 1, 2), stored_statistic)
    estimate_f = np.full((num_rows,), -np.inf, np.float32)
    estimate_d = np.zeros((num_rows, centroids.shape[1]), np.float32)
    estimate_f[filled_rows], estimate_d[filled_rows] = f, d
    if not matched:
        estimate_f = add_all_cap(estimate_f, estimate_d, centroids, num_slots)
    return filled_archive(centroids, genotypes, estimate_f, estimate_d)


def filled_archive(centroids, genotypes, fitness, descriptors) -> Archive:
    """:func:`~uqd_envs.archive.fill_archive`, or the empty archive for no rows at all."""
    if genotypes.shape[0] == 0:
        return empty_archive(centroids.shape[0], genotypes.shape[1], centroids.shape[1])
    return fill_archive(centroids, genotypes, fitness, descriptors)


def first_keys(key: jax.Array, count: int) -> np.ndarray:
    """``key_data(split(key, count))`` as uint32 ``(count, 2)``, with one program per power of two.

    JAX's partitionable Threefry draws ``split(key, n)[i]`` from ``i`` alone, so the first
    ``count`` keys of a split into the next power of two are those of ``split(key, count)``: an
    archive whose number of filled cells changes from one log point to the next then compiles no
    new split (and no slice: the keys are cut on the host).
    """
    data = jax.random.key_data(jax.random.split(key, 1 << (count - 1).bit_length()))
    return np.asarray(data)[:count]


def add_all_cap(fitness: np.ndarray, descriptors: np.ndarray, centroids, depth: int) -> np.ndarray:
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
