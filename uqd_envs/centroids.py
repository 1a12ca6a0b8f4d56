"""The cells of an archive: seeded CVT centroids and regular-grid centres.

* :func:`cvt_centroids`: seeded CVT centroids (k-means++ then Lloyd iterations on uniform samples
  of the descriptor box), the same for the same key; computed once per run on the host.
* :func:`grid_centroids`: the centres of a regular grid over the descriptor box.

Both are re-exported by :mod:`uqd_envs.archive`, whose cell lookup and insertion use them.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import scipy.spatial
import scipy.spatial.distance

from uqd_envs import validation

__all__ = ["cvt_centroids", "grid_centroids"]


def _kmeans_plus_plus(rng: np.random.Generator, points: np.ndarray, num_cells: int) -> np.ndarray:
    """k-means++ seeding (Arthur and Vassilvitskii 2007) in O(n C): running nearest distances."""
    centres = np.empty((num_cells, points.shape[1]), points.dtype)
    centres[0] = points[rng.integers(points.shape[0])]
    squared_distances = _squared_distances_to(points)
    nearest = squared_distances(centres[0])
    for i in range(1, num_cells):
        cumulative = np.cumsum(nearest)
        index = np.searchsorted(cumulative, rng.random() * cumulative[-1], side="right")
        centres[i] = points[min(index, points.shape[0] - 1)]
        np.minimum(nearest, squared_distances(centres[i]), out=nearest)
    return centres


def _squared_distances_to(points: np.ndarray) -> Callable[[np.ndarray], np.ndarray]:
    """``centre -> np.sum((points - centre) ** 2, axis=1)``, the same float64 bits, sooner.

    NumPy sums a row of fewer than 8 numbers in order, first to last (beyond, pairwise): so
    adding the squared differences column by column, over contiguous columns, gives the same
    sums, 3-4 times sooner for 2 dimensions (a reduction over an axis of 2 is slow). Beyond 7
    dimensions, NumPy's own sum.
    """
    if points.shape[1] >= 8:
        return lambda centre: np.sum((points - centre) ** 2, axis=1)
    columns = np.ascontiguousarray(points.T)

    def squared_distances(centre: np.ndarray) -> np.ndarray:
        total = np.square(columns[0] - centre[0])
        for column, value in zip(columns[1:], centre[1:], strict=True):
            total += np.square(column - value)
        return total

    return squared_distances


_DIRECT_ASSIGNMENT_CELLS = 128
"""Up to this many centres, :func:`_nearest_centres` compares every point with every centre."""


def _nearest_centres(points: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """The index of each point's nearest centre, by squared Euclidean distance in float64.

    For a few centres, the full point-to-centre distances (SciPy's ``cdist``, in blocks of 4096
    points) are faster than a k-d tree query: 2.8 times for 16 centres and 50,000 points in two
    dimensions, 2 times for 64, 1.3 times for 128; beyond, the tree. Both compute the same sums
    of squares and give the same assignments (a point exactly equidistant from two centres,
    which uniform samples do not produce, could go either way).
    """
    if centres.shape[0] > _DIRECT_ASSIGNMENT_CELLS:
        return scipy.spatial.cKDTree(centres).query(points)[1]
    return np.concatenate([squared.argmin(1) for _, squared in _squared_blocks(points, centres)])


def _squared_blocks(points: np.ndarray, centres: np.ndarray):
    """``(first row, squared distances (rows, C))`` of the points in blocks of 4096 rows."""
    block = 4096
    for i in range(0, points.shape[0], block):
        yield i, scipy.spatial.distance.cdist(points[i : i + block], centres, "sqeuclidean")


def _distances_to(points: np.ndarray, centres: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Each point's Euclidean distance to its centre ``centres[labels]``."""
    return np.sqrt(np.sum((points - centres[labels]) ** 2, axis=1))


_BOUND_MARGIN = 1e-9
"""How far apart (in distance) :func:`_lloyd`'s bounds must prove a point's nearest centre.

The bounds are sums of float64 distances, off by far less (1e-13 after 300 iterations in the
unit box); a point whose nearest two centres are nearer each other than this is searched
afresh, as every point is by plain Lloyd.
"""


def _nearest_two(
    points: np.ndarray, centres: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each point's nearest centre, its distance, and the distance of the nearest other one.

    The nearest centre is :func:`_nearest_centres`' (the same distances, the same argmin; on the
    k-d tree path, a point whose two nearest centres are within :data:`_BOUND_MARGIN` of each
    other takes :func:`_nearest_centres`' own query).

    Returns:
        ``labels`` int64 ``(n,)``, ``own`` and ``other`` float64 ``(n,)`` Euclidean distances
        (``other`` is ``inf`` for a single centre).
    """
    n = points.shape[0]
    if centres.shape[0] == 1:
        labels = np.zeros(n, np.int64)
        other = np.full(n, np.inf)
    elif centres.shape[0] > _DIRECT_ASSIGNMENT_CELLS:
        distances, indices = scipy.spatial.cKDTree(centres).query(points, k=2)
        labels = indices[:, 0].astype(np.int64)
        near_tie = distances[:, 1] - distances[:, 0] <= _BOUND_MARGIN
        if near_tie.any():
            labels[near_tie] = _nearest_centres(points[near_tie], centres)
        other = np.where(labels == indices[:, 0], distances[:, 1], distances[:, 0])
    else:
        labels = np.empty(n, np.int64)
        other = np.empty(n)
        for i, squared in _squared_blocks(points, centres):
            nearest = squared.argmin(1)
            labels[i : i + len(nearest)] = nearest
            squared[np.arange(len(nearest)), nearest] = np.inf
            other[i : i + len(nearest)] = np.sqrt(squared.min(1))
    return labels, _distances_to(points, centres, labels), other


def _half_gaps(centres: np.ndarray) -> np.ndarray:
    """Half the distance from each centre to its nearest other centre (``inf`` for one)."""
    if centres.shape[0] == 1:
        return np.full(1, np.inf)
    return 0.5 * scipy.spatial.cKDTree(centres).query(centres, k=2)[0][:, 1]


def _lloyd(
    points: np.ndarray, centres: np.ndarray, max_iterations: int, tolerance: float
) -> np.ndarray:
    """Lloyd iterations; stops when the squared centre shift is below sklearn's threshold.

    The assignments are plain Lloyd's (every point to its nearest centre, as
    :func:`_nearest_centres`), found with Hamerly's bounds (2010, "Making k-means even
    faster"): each point keeps an upper bound on the distance to its centre and a lower bound
    on the distance to every other, moved by the centres' shifts; a point whose bounds prove its
    centre still nearest (by :data:`_BOUND_MARGIN`) skips the search. Once the centres settle,
    few points are searched: the same centroids, sooner (with the column-wise seeding, a CVT of
    1024 cells from 1.5 to 0.45 s, of 256 from 1.0 to 0.3 s).
    """
    num_cells, dims = centres.shape
    threshold = tolerance * float(np.mean(np.var(points, axis=0)))
    labels, upper, lower = _nearest_two(points, centres)
    for _ in range(max_iterations):
        counts = np.bincount(labels, minlength=num_cells)
        sums = np.stack(
            [np.bincount(labels, weights=points[:, j], minlength=num_cells) for j in range(dims)],
            axis=1,
        )
        updated = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], centres)
        moves = updated - centres
        shift = float(np.sum(moves**2))
        centres = updated
        if shift <= threshold:
            break
        # the bounds after the move, then the points they no longer settle
        moved = np.sqrt(np.sum(moves**2, axis=1))
        upper += moved[labels]
        lower -= moved.max()
        bound = np.maximum(lower, _half_gaps(centres)[labels]) - _BOUND_MARGIN
        check = np.flatnonzero(upper >= bound)
        upper[check] = _distances_to(points[check], centres, labels[check])
        search = check[upper[check] >= bound[check]]
        if search.size:
            labels[search], upper[search], lower[search] = _nearest_two(points[search], centres)
    return centres


def cvt_centroids(
    key: Any,
    num_cells: int = 1024,
    *,
    descriptor_bounds: tuple[Any, Any],
    num_samples: int = 50_000,
    max_iterations: int = 300,
    tolerance: float = 1e-4,
) -> jax.Array:
    """Seeded CVT centroids: k-means on uniform samples of the descriptor box.

    As QDax's ``compute_cvt_centroids`` (docs/methodology.md: CVT centroids): ``num_samples`` points
    drawn uniformly in ``[0, 1]^d``, k-means++ seeding, Lloyd iterations until the squared centre
    shift falls below ``tolerance`` times the mean data variance (sklearn's rule) or
    ``max_iterations``, then rescaled to the box. It runs on the host (NumPy, with SciPy's k-d tree
    for the assignments, or the direct distances for up to 128 cells, and Hamerly's bounds to
    skip the searches they settle: 0.45 s for the default 1024 cells and 50,000 samples on one
    CPU core, 0.15 s for 64 cells; ``benchmarks/bench_cvt.py``), once per process for each key,
    cell count, dimension and setting: later calls rescale the kept unit-box centroids. The same
    key gives the same centroids.

    Args:
        key: A single PRNG key.
        num_cells: Number of centroids ``C``.
        descriptor_bounds: ``(low, high)``, each of length ``d`` (``TaskSpec.descriptor_bounds``).
        num_samples: Uniform samples used by k-means (at least ``num_cells``).
        max_iterations: Maximum Lloyd iterations.
        tolerance: Relative convergence tolerance.

    Returns:
        float32 ``(C, d)`` centroids inside the box.

    Raises:
        TypeError: If ``key`` is not a PRNG key or a count is not an int.
        ValueError: If ``num_samples < num_cells`` or the bounds are malformed.
    """
    key = validation.as_key("key", key)
    num_cells = validation.check_int("num_cells", num_cells)
    num_samples = validation.check_int("num_samples", num_samples)
    max_iterations = validation.check_int("max_iterations", max_iterations)
    if num_samples < num_cells:
        raise ValueError(
            f"num_samples must be >= num_cells ({num_cells}) to seed k-means, got {num_samples}"
        )
    low, high = (np.asarray(side, np.float64) for side in descriptor_bounds)
    if low.ndim != 1 or low.shape != high.shape or not np.all(low < high):
        raise ValueError(
            "descriptor_bounds must be (low, high) vectors of equal length with low < high, got "
            f"{descriptor_bounds!r}"
        )
    if not float(tolerance) >= 0:
        raise ValueError(f"tolerance must be >= 0, got {tolerance!r}")
    seed = tuple(int(word) for word in np.asarray(jax.random.key_data(key), np.uint32).ravel())
    unit = _unit_cvt(seed, num_cells, low.shape[0], num_samples, max_iterations, float(tolerance))
    return jnp.asarray(low + unit * (high - low), jnp.float32)


@functools.lru_cache(maxsize=32)
def _unit_cvt(
    seed: tuple[int, ...],
    num_cells: int,
    dims: int,
    num_samples: int,
    max_iterations: int,
    tolerance: float,
) -> np.ndarray:
    """The CVT centroids of ``[0, 1]^dims`` for a seed: read-only, computed once per process.

    A pure function of its arguments, so the runs of one process that share a centroid seed (a
    sweep's worker, a notebook) share one computation; the box only rescales the result.
    """
    rng = np.random.default_rng(np.asarray(seed, dtype=np.uint32))
    points = rng.random((num_samples, dims))
    centres = _kmeans_plus_plus(rng, points, num_cells)
    unit = _lloyd(points, centres, max_iterations, tolerance)
    unit.flags.writeable = False
    return unit


def grid_centroids(shape: tuple[int, ...], *, descriptor_bounds: tuple[Any, Any]) -> jax.Array:
    """Centres of a regular grid over the descriptor box (the UQD benchmark's Euclidean grid).

    Args:
        shape: Cells per dimension, for example ``(100, 100)``.
        descriptor_bounds: ``(low, high)``, each of length ``len(shape)``.

    Returns:
        float32 ``(prod(shape), d)`` cell centres in row-major order.
    """
    shape = tuple(validation.check_int("shape", s) for s in shape)
    low, high = (jnp.asarray(side, jnp.float32) for side in descriptor_bounds)
    if low.shape != (len(shape),) or high.shape != (len(shape),):
        raise ValueError(
            f"descriptor_bounds must have {len(shape)} values per side, got {descriptor_bounds!r}"
        )
    axes = [
        lo + (jnp.arange(n) + 0.5) * (hi - lo) / n
        for lo, hi, n in zip(low, high, shape, strict=True)
    ]
    mesh = jnp.meshgrid(*axes, indexing="ij")
    return jnp.stack([m.reshape(-1) for m in mesh], axis=-1).astype(jnp.float32)
