"""Archive primitives shared by the metrics and the algorithms: centroids, cells, insertion.

* :func:`cvt_centroids`, :func:`grid_centroids` (from :mod:`uqd_envs.centroids`): seeded CVT
  centroids (k-means++ then Lloyd iterations on uniform samples of the descriptor box), the same
  for the same key, computed once per run on the host; the centres of a regular grid.
* :func:`cell_index`: index of the nearest centroid of each descriptor.
* :class:`Archive`: a single-depth archive as plain arrays; empty cells have fitness ``-inf``.
* :func:`insert_elitist`: MAP-Elites batch insertion; :func:`fill_archive` fills a fresh one.

Cell lookup and insertion are jittable (the functions check their arguments, then call jitted
kernels). An archive's cells are the rows of its
``centroids``; any library's archive can be written as these arrays.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from uqd_envs import validation
from uqd_envs.centroids import cvt_centroids, grid_centroids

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
    num_cells = validation.check_int("num_cells", num_cells)
    genotype_size = validation.check_int("genotype_size", genotype_size)
    descriptor_size = validation.check_int("descriptor_size", descriptor_size)
    return Archive(
        genotypes=jnp.zeros((num_cells, genotype_size), jnp.float32),
        fitness=jnp.full((num_cells,), -jnp.inf, jnp.float32),
        descriptors=jnp.zeros((num_cells, descriptor_size), jnp.float32),
    )


def _check_centroids(centroids: Any) -> jax.Array:
    return validation.as_centroids("centroids", centroids)


def _check_descriptors(descriptors: Any, descriptor_size: int) -> jax.Array:
    descriptors = validation.as_float_array("descriptors", descriptors, ndim=2)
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
    buckets_per_dim = validation.check_int("buckets_per_dim", buckets_per_dim)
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
    genotypes = validation.as_float_array("genotypes", genotypes, ndim=2)
    batch = genotypes.shape[0]
    if genotypes.shape[1] != genotype_size:
        raise ValueError(
            f"genotypes must have shape (batch, {genotype_size}) to match the archive, "
            f"got shape {genotypes.shape}"
        )
    fitness = validation.as_float_array("fitness", fitness, ndim=1)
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
    genotypes = validation.as_float_array("genotypes", genotypes, ndim=2)
    archive = empty_archive(points.shape[0], genotypes.shape[1], points.shape[1])
    cells = cell_index(descriptors, centroids)
    return insert_elitist(archive, cells, genotypes, fitness, descriptors)


# -- centroids ----------------------------------------------------------------------------------
