"""Archive primitives shared by the metrics and the algorithms: centroids, cells, insertion.

* :func:`cvt_centroids`: seeded CVT centroids (k-means++ then Lloyd iterations on uniform samples
  of the descriptor box), the same for the same key; computed once per run on the host.
* :func:`cell_index`: index of the nearest centroid of each descriptor.
* :class:`Archive`: a single-depth archive as plain arrays; empty cells have fitness ``-inf``.
* :func:`insert_elitist`: MAP-Elites batch insertion; :func:`fill_archive` fills a fresh one.

Cell lookup and insertion are jittable (the functions check their arguments, then call jitted
kernels). An archive's cells are the rows of its
``centroids``; any library's archive can be written as these arrays.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.spatial
import scipy.spatial.distance

from uqd_envs import _validation

__all__ = [
    "Archive",
    "empty_archive",
    "cell_index",
    "CellLookup",
    "cell_lookup",
    "insert_elitist",
    "fill_archive",
    "cvt_centroids",
    "grid_centroids",
]


class Archive(NamedTuple):
    """A single-depth archive over ``C`` cells, as a pytree of arrays.

    Attributes:
        genotypes: float32 ``(C, G)``; zeros in empty cells.
        fitness: float32 ``(C,)``; ``-inf`` in empty cells.
        descriptors: float32 ``(C, d)``; zeros in empty cells.
    """

    genotypes: jax.Array
    fitness: jax.Array
    descriptors: jax.Array

    @property
    def occupancy(self) -> jax.Array:
        """Bool ``(C,)``: which cells hold a solution."""
        return self.fitness > -jnp.inf

    @property
    def num_cells(self) -> int:
        """Number of cells ``C``."""
        return self.fitness.shape[0]


def empty_archive(num_cells: int, genotype_size: int, descriptor_size: int) -> Archive:
    """An archive with every cell empty.

    Args:
        num_cells: Number of cells ``C``.
        genotype_size: Genes per genotype ``G``.
        descriptor_size: Descriptor dimension ``d``.
    """
    num_cells = _validation.as_positive_int("num_cells", num_cells)
    genotype_size = _validation.as_positive_int("genotype_size", genotype_size)
    descriptor_size = _validation.as_positive_int("descriptor_size", descriptor_size)
    return Archive(
        genotypes=jnp.zeros((num_cells, genotype_size), jnp.float32),
        fitness=jnp.full((num_cells,), -jnp.inf, jnp.float32),
        descriptors=jnp.zeros((num_cells, descriptor_size), jnp.float32),
    )


def _check_centroids(centroids: Any) -> jax.Array:
    return _validation.as_centroids("centroids", centroids)


def _check_descriptors(descriptors: Any, descriptor_size: int) -> jax.Array:
    descriptors = _validation.as_float_array("descriptors", descriptors, ndim=2)
    if descriptors.shape[1] != descriptor_size:
        raise ValueError(
            f"descriptors must have shape (batch, {descriptor_size}) to match the centroids, "
            f"got shape {descriptors.shape}"
        )
    return descriptors


@jax.jit
def _nearest(descriptors: jax.Array, centroids: jax.Array) -> jax.Array:
    distances = jnp.sum((descriptors[:, None, :] - centroids[None, :, :]) ** 2, axis=-1)
    return jnp.argmin(distances, axis=-1).astype(jnp.int32)


class CellLookup(NamedTuple):
    """Centroids plus a bucket grid that makes the nearest-centroid search O(batch * K).

    Built once on the host by :func:`cell_lookup`. The grid covers the descriptor box widened by
    a margin; each bucket lists every centroid that can be the nearest one for some point of the
    bucket (a centroid whose distance to the bucket is at most the smallest distance from the
    bucket's farthest point to any centroid). A descriptor is compared with its bucket's ``K``
    candidates only, which gives exactly the brute-force answer; a batch holding a descriptor
    outside the grid falls back to the brute-force search.

    Attributes:
        centroids: float32 ``(C, d)``.
        low: float32 ``(d,)`` lower corner of the grid.
        high: float32 ``(d,)`` upper corner of the grid.
        bucket_size: float32 ``(d,)`` bucket width per dimension.
        grid_shape: int32 ``(d,)`` buckets per dimension.
        candidates: int32 ``(buckets, K)`` candidate centroids of each bucket, in increasing
            order (row-major bucket order; ``K`` a power of two, each row padded by repeating
            its last candidate, which leaves the nearest one and its tie-break as they were).
    """

    centroids: jax.Array
    low: jax.Array
    high: jax.Array
    bucket_size: jax.Array
    grid_shape: jax.Array
    candidates: jax.Array


def cell_lookup(
    centroids: jax.Array,
    *,
    margin: float = 0.25,
    buckets_per_dim: int | None = None,
) -> CellLookup:
    """Builds the bucket grid of :class:`CellLookup` (host side, once per run).

    Args:
        centroids: float32 ``(C, d)`` with ``d <= 3``.
        margin: The grid covers the centroids' bounding box widened by this fraction of its
            width on every side.
        buckets_per_dim: Buckets per dimension; default ``2 * ceil(C ** (1 / d))``.

    Raises:
        ValueError: If ``d > 3`` (the grid would be too large: use the centroids directly).
    """
    centroids = _check_centroids(centroids)
    host = np.asarray(centroids, np.float64)
    num_cells, dims = host.shape
    if dims > 3:
        raise ValueError(f"cell_lookup supports descriptor sizes up to 3, got {dims}")
    if buckets_per_dim is None:
        buckets_per_dim = 2 * int(np.ceil(num_cells ** (1.0 / dims)))
    buckets_per_dim = _validation.as_positive_int("buckets_per_dim", buckets_per_dim)
    span = np.maximum(host.max(0) - host.min(0), 1e-6)
    low = host.min(0) - margin * span
    high = host.max(0) + margin * span
    size = (high - low) / buckets_per_dim
    corners = np.stack(
        np.meshgrid(*[np.arange(buckets_per_dim)] * dims, indexing="ij"), axis=-1
    ).reshape(-1, dims)
    bucket_low = low + corners * size  # (buckets, d)
    bucket_high = bucket_low + size
    candidates = []
    for start in range(0, len(bucket_low), 512):  # bounded memory: 512 buckets at a time
        lo, hi = bucket_low[start : start + 512, None], bucket_high[start : start + 512, None]
        gap = np.maximum(np.maximum(lo - host, host - hi), 0.0)
        min_sq = np.sum(gap**2, axis=-1)  # (b, C) distance to the bucket
        far = np.maximum(np.abs(host - lo), np.abs(host - hi))
        max_sq = np.sum(far**2, axis=-1)  # (b, C) distance to the bucket's farthest point
        radius_sq = max_sq.min(axis=1, keepdims=True)
        keep = min_sq <= radius_sq * (1 + 1e-4) + 1e-12
        candidates.extend(np.flatnonzero(row) for row in keep)
    # K rounded up to a power of two: the lookups of most seeds' centroids of one size then have
    # one shape (K is 5 to 7 for 16 cells in two dimensions, 7 to 9 for 64), and a run's
    # compiled programs, which take the lookup, serve the runs of other seeds
    width = 1 << (max(len(c) for c in candidates) - 1).bit_length()
    table = np.stack([np.pad(c, (0, width - len(c)), mode="edge") for c in candidates])
    return CellLookup(
        centroids=centroids,
        low=jnp.asarray(low, jnp.float32),
        high=jnp.asarray(high, jnp.float32),
        bucket_size=jnp.asarray(size, jnp.float32),
        grid_shape=jnp.full((dims,), buckets_per_dim, jnp.int32),
        candidates=jnp.asarray(table, jnp.int32),
    )


def _bucketed(descriptors: jax.Array, lookup: CellLookup) -> jax.Array:
    position = jnp.floor((descriptors - lookup.low) / lookup.bucket_size).astype(jnp.int32)
    position = jnp.clip(position, 0, lookup.grid_shape - 1)
    strides = jnp.cumprod(jnp.concatenate([lookup.grid_shape[1:], jnp.ones(1, jnp.int32)])[::-1])[
        ::-1
    ]
    bucket = jnp.sum(position * strides, axis=-1)
    candidates = lookup.candidates[bucket]  # (B, K)
    distances = jnp.sum((descriptors[:, None, :] - lookup.centroids[candidates]) ** 2, axis=-1)
    best = jnp.argmin(distances, axis=-1)
    return jnp.take_along_axis(candidates, best[:, None], axis=1)[:, 0]


@jax.jit
def _nearest_with_lookup(descriptors: jax.Array, lookup: CellLookup) -> jax.Array:
    inside = jnp.all((descriptors >= lookup.low) & (descriptors < lookup.high))
    return jax.lax.cond(
        inside,
        lambda: _bucketed(descriptors, lookup),
        lambda: _nearest(descriptors, lookup.centroids),
    ).astype(jnp.int32)


def cell_index(descriptors: jax.Array, centroids: jax.Array | CellLookup) -> jax.Array:
    """Index of the nearest centroid (squared Euclidean distance) of each descriptor.

    A descriptor outside the centroids' box still maps to its nearest cell. Ties go to the lowest
    index. A NaN descriptor maps to cell 0 (insertion treats it as invalid).

    Args:
        descriptors: float32 ``(B, d)``.
        centroids: float32 ``(C, d)`` (brute force, ``O(B C)``) or a :class:`CellLookup`
            (``O(B K)``, the same answer; use it in loops).

    Returns:
        int32 ``(B,)`` cell indices in ``[0, C)``.

    Raises:
        TypeError: If an input is not floating-point.
        ValueError: If the shapes do not match.
    """
    if isinstance(centroids, CellLookup):
        descriptors = _check_descriptors(descriptors, centroids.centroids.shape[1])
        return _nearest_with_lookup(descriptors, centroids)
    centroids = _check_centroids(centroids)
    descriptors = _check_descriptors(descriptors, centroids.shape[1])
    return _nearest(descriptors, centroids)


@jax.jit
def _insert(
    archive: Archive,
    cells: jax.Array,
    genotypes: jax.Array,
    fitness: jax.Array,
    descriptors: jax.Array,
) -> Archive:
    num_cells = archive.fitness.shape[0]
    batch = fitness.shape[0]
    valid = (
        jnp.isfinite(fitness)
        & jnp.all(jnp.isfinite(descriptors), axis=-1)
        & (cells >= 0)
        & (cells < num_cells)
    )
    candidate = jnp.where(valid, fitness, -jnp.inf)
    segment = jnp.where(valid, cells, num_cells)  # invalid rows go to a dropped extra segment
    best = jax.ops.segment_max(candidate, segment, num_segments=num_cells + 1)[:num_cells]
    is_best = valid & (candidate == best[jnp.minimum(segment, num_cells - 1)])
    order = jnp.arange(batch, dtype=jnp.int32)
    winner = jax.ops.segment_min(
        jnp.where(is_best, order, batch), segment, num_segments=num_cells + 1
    )[:num_cells]
    improves = (winner < batch) & (best > archive.fitness)
    source = jnp.minimum(winner, batch - 1)
    return Archive(
        genotypes=jnp.where(improves[:, None], genotypes[source], archive.genotypes),
        fitness=jnp.where(improves, best, archive.fitness),
        descriptors=jnp.where(improves[:, None], descriptors[source], archive.descriptors),
    )


def insert_elitist(
    archive: Archive,
    cells: jax.Array,
    genotypes: jax.Array,
    fitness: jax.Array,
    descriptors: jax.Array,
) -> Archive:
    """MAP-Elites insertion of a batch into an archive (pure; returns a new archive).

    For each cell, the best candidate of the batch replaces the elite if its fitness is strictly
    greater. Ties inside the batch go to the lowest batch index, ties with the elite keep the
    elite, so the result is deterministic; for distinct fitnesses it does not depend on the batch
    order. Candidates with a non-finite fitness or descriptor, or a cell outside ``[0, C)``, are
    never inserted.

    Args:
        archive: The archive to insert into.
        cells: int ``(B,)`` cell of each candidate (see :func:`cell_index`).
        genotypes: float32 ``(B, G)``.
        fitness: float32 ``(B,)``.
        descriptors: float32 ``(B, d)``.

    Returns:
        The updated archive.

    Raises:
        TypeError: If a dtype is wrong.
        ValueError: If the shapes do not match the archive or each other.
    """
    genotype_size = archive.genotypes.shape[1]
    descriptor_size = archive.descriptors.shape[1]
    genotypes = _validation.as_float_array("genotypes", genotypes, ndim=2)
    batch = genotypes.shape[0]
    if genotypes.shape[1] != genotype_size:
        raise ValueError(
            f"genotypes must have shape (batch, {genotype_size}) to match the archive, "
            f"got shape {genotypes.shape}"
        )
    fitness = _validation.as_float_array("fitness", fitness, ndim=1)
    descriptors = _check_descriptors(descriptors, descriptor_size)
    cells_shape, cells_dtype = jnp.shape(cells), jnp.result_type(cells)
    if not jnp.issubdtype(cells_dtype, jnp.integer):
        raise TypeError(f"cells must be an integer array, got dtype {cells_dtype}")
    for name, shape in (
        ("fitness", fitness.shape),
        ("descriptors", descriptors.shape[:1]),
        ("cells", tuple(cells_shape)),
    ):
        if tuple(shape) != (batch,):
            raise ValueError(
                f"{name} must have {batch} rows (genotypes.shape[0]), got shape {shape}"
            )
    return _insert(archive, jnp.asarray(cells, jnp.int32), genotypes, fitness, descriptors)


def fill_archive(
    centroids: jax.Array | CellLookup,
    genotypes: jax.Array,
    fitness: jax.Array,
    descriptors: jax.Array,
) -> Archive:
    """A fresh archive over ``centroids`` filled with a batch by :func:`insert_elitist`.

    Args:
        centroids: float32 ``(C, d)`` or a :class:`CellLookup`.
        genotypes: float32 ``(B, G)``.
        fitness: float32 ``(B,)``.
        descriptors: float32 ``(B, d)``; each candidate goes to its nearest centroid.

    Returns:
        The archive.
    """
    points = centroids.centroids if isinstance(centroids, CellLookup) else centroids
    points = _check_centroids(points)
    genotypes = _validation.as_float_array("genotypes", genotypes, ndim=2)
    archive = empty_archive(points.shape[0], genotypes.shape[1], points.shape[1])
    cells = cell_index(descriptors, centroids)
    return insert_elitist(archive, cells, genotypes, fitness, descriptors)


# -- centroids ----------------------------------------------------------------------------------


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
    key = _validation.as_key("key", key)
    num_cells = _validation.as_positive_int("num_cells", num_cells)
    num_samples = _validation.as_positive_int("num_samples", num_samples)
    max_iterations = _validation.as_positive_int("max_iterations", max_iterations)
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
    shape = tuple(_validation.as_positive_int("shape", s) for s in shape)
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
