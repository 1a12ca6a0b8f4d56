"""Archives of other QD libraries as the plain arrays our metrics take.

pyribs and QDax users get corrected metrics for their archives in two lines::

    arrays = uqd_envs.adapters.from_pyribs(archive)        # or from_qdax(repertoire)
    scores = uqd_envs.adapters.score_archive(task, arrays, key=jax.random.key(0))
    scores.corrected_qd_score, scores.qd_score_loss

:class:`ArchiveArrays` has one row per cell of the source archive (empty cells: fitness
``-inf``, zero genotype, NaN descriptor) and the archive's centroids, so the corrected archive
re-inserts the re-evaluated solutions into the same cells:

* pyribs (``ribs.archives``): a ``CVTArchive`` gives its own centroids; a ``GridArchive`` gives
  the centres of its grid cells, in its cell-index order (nearest-centre insertion on a regular
  grid is the grid's own insertion). Objectives are maximised, as ours are.
* QDax: a ``MapElitesRepertoire`` (its ``fitnesses``, ``descriptors`` and ``centroids``; empty
  cells hold ``-inf``). Genotypes that are one ``(C, G)`` array are taken as they are; the
  parameter pytree of QDax's ``MLP`` (flax ``Dense_0``, ``Dense_1``...) is converted to our MLP
  layout by :func:`flatten_dense_params`, for the Walker and the Ant.

The adapters only read attributes: they import neither package.
"""

from __future__ import annotations

import re
from collections.abc import Mapping
from typing import Any, NamedTuple

import jax
import numpy as np

from uqd_envs.policies import MLPPolicy

__all__ = [
    "ArchiveArrays",
    "ArchiveScores",
    "flatten_dense_params",
    "from_pyribs",
    "from_qdax",
    "load_archive",
    "score_archive",
]


class ArchiveArrays(NamedTuple):
    """A single-depth archive as arrays, one row per cell.

    Attributes:
        genotypes: float32 ``(C, G)``; zero in empty cells.
        fitness: float32 ``(C,)``; ``-inf`` in empty cells.
        descriptors: float32 ``(C, d)``; NaN in empty cells.
        occupancy: bool ``(C,)``.
        centroids: float32 ``(C, d)``.
    """

    genotypes: np.ndarray
    fitness: np.ndarray
    descriptors: np.ndarray
    occupancy: np.ndarray
    centroids: np.ndarray


def _cells(
    num_cells, indices, genotypes, fitness, descriptors, centroids, genotype_size
) -> ArchiveArrays:
    # the sizes are the archive's own, not read off the filled rows, which may be none
    centroids = np.asarray(centroids, np.float32)
    indices = np.asarray(indices, np.int64).reshape(-1)
    genotypes = np.asarray(genotypes, np.float32).reshape(len(indices), genotype_size)
    descriptors = np.asarray(descriptors, np.float32).reshape(len(indices), centroids.shape[1])
    full_genotypes = np.zeros((num_cells, genotype_size), np.float32)
    full_fitness = np.full(num_cells, -np.inf, np.float32)
    full_descriptors = np.full((num_cells, descriptors.shape[1]), np.nan, np.float32)
    full_genotypes[indices] = genotypes
    full_fitness[indices] = np.asarray(fitness, np.float32).reshape(-1)
    full_descriptors[indices] = descriptors
    occupancy = np.zeros(num_cells, bool)
    occupancy[indices] = True
    return ArchiveArrays(
        full_genotypes,
        full_fitness,
        full_descriptors,
        occupancy,
        centroids,
    )


def from_pyribs(archive: Any) -> ArchiveArrays:
    """A pyribs ``CVTArchive`` or ``GridArchive`` (or any archive with ``centroids``).

    Raises:
        TypeError: If ``archive`` is not a pyribs archive with centroids or grid boundaries.
        ValueError: If its solutions are not flat vectors.
    """
    if not hasattr(archive, "data") or not hasattr(archive, "cells"):
        raise TypeError(f"archive must be a pyribs archive, got {type(archive).__name__}")
    if hasattr(archive, "centroids"):
        centroids = np.asarray(archive.centroids)
    elif hasattr(archive, "boundaries") and hasattr(archive, "int_to_grid_index"):
        grid = np.asarray(archive.int_to_grid_index(np.arange(archive.cells)))
        centres = [(b[1:] + b[:-1]) / 2.0 for b in map(np.asarray, archive.boundaries)]
        centroids = np.stack([centres[i][grid[:, i]] for i in range(len(centres))], axis=1)
    else:
        raise TypeError(
            f"{type(archive).__name__} has neither centroids nor grid boundaries; give a "
            "CVTArchive or a GridArchive"
        )
    data = archive.data()
    solutions = np.asarray(data["solution"])
    if solutions.ndim != 2:
        raise ValueError(
            f"archive solutions must be flat vectors (n, G), got shape {solutions.shape}"
        )
    return _cells(
        int(archive.cells),
        data["index"],
        solutions,
        data["objective"],
        data["measures"],
        centroids,
        solutions.shape[1],
    )


def _dense_layer_index(name: str) -> int:
    match = re.fullmatch(r"Dense_(\d+)", name)
    if match is None:
        raise ValueError(f"expected flax Dense_<i> layers, got {name!r}")
    return int(match.group(1))


def flatten_dense_params(params: Mapping[str, Any], policy: MLPPolicy) -> np.ndarray:
    """Batched flax ``Dense`` parameters as flat genotypes in :class:`MLPPolicy`'s layout.

    Args:
        params: ``{"params": {"Dense_0": {"kernel": (C, n0, n1), "bias": (C, n1)}, ...}}`` (the
            outer ``"params"`` level is optional), as QDax's ``MLP`` stores a population.
        policy: The layout to write (for example the Walker's ``(17, 8, 6)``).

    Returns:
        float32 ``(C, policy.num_params)``: per layer, the kernel flattened row-major, then the
        bias.

    Raises:
        ValueError: If the layers' shapes do not match ``policy``.
    """
    layers = params.get("params", params)
    names = sorted(layers, key=_dense_layer_index)
    if len(names) != len(policy.shapes):
        raise ValueError(
            f"params has {len(names)} Dense layers, the policy {policy.layer_sizes} needs "
            f"{len(policy.shapes)}"
        )
    pieces = []
    for name, (kernel_shape, bias_shape) in zip(names, policy.shapes, strict=True):
        kernel = np.asarray(layers[name]["kernel"], np.float32)
        bias = np.asarray(layers[name]["bias"], np.float32)
        if kernel.shape[1:] != kernel_shape or bias.shape[1:] != bias_shape:
            raise ValueError(
                f"{name}: kernel {kernel.shape[1:]} and bias {bias.shape[1:]}, the policy "
                f"expects {kernel_shape} and {bias_shape}"
            )
        pieces += [kernel.reshape(len(kernel), -1), bias]
    return np.concatenate(pieces, axis=1)


def from_qdax(repertoire: Any, *, policy: MLPPolicy | None = None) -> ArchiveArrays:
    """A QDax ``MapElitesRepertoire``.

    Args:
        repertoire: The repertoire (``genotypes``, ``fitnesses``, ``descriptors``,
            ``centroids``).
        policy: For genotypes that are flax ``Dense`` parameter pytrees: the MLP layout to
            flatten them to (see :func:`flatten_dense_params`).

    Raises:
        TypeError: If ``repertoire`` lacks the repertoire fields.
        ValueError: If its genotypes are a pytree and no ``policy`` is given.
    """
    fields = ("genotypes", "fitnesses", "descriptors", "centroids")
    if not all(hasattr(repertoire, f) for f in fields):
        raise TypeError(
            f"repertoire must be a QDax MapElitesRepertoire, got {type(repertoire).__name__}"
        )
    centroids = np.asarray(repertoire.centroids)
    fitness = np.asarray(repertoire.fitnesses, np.float32).reshape(len(centroids))
    genotypes = repertoire.genotypes
    if isinstance(genotypes, Mapping):
        if policy is None:
            raise ValueError(
                "the repertoire's genotypes are a parameter pytree: give policy= (for example "
                "uqd_envs.tasks.walker.WALKER_POLICY) to flatten them to our layout"
            )
        genotypes = flatten_dense_params(genotypes, policy)
    elif len(jax.tree_util.tree_leaves(genotypes)) != 1:
        raise ValueError("the repertoire's genotypes must be one (C, G) array or Dense params")
    genotypes = np.asarray(jax.tree_util.tree_leaves(genotypes)[0], np.float32)
    genotypes = genotypes.reshape(len(centroids), -1)
    return _full_size("the repertoire", genotypes, fitness, repertoire.descriptors, centroids)


class ArchiveScores(NamedTuple):
    """The plain and corrected metrics of an archive (docs/methodology.md: Metrics).

    Attributes:
        qd_score: QD-Score of the stored fitness, with the task's offset.
        coverage: Fraction of filled cells.
        max_fitness: Best stored fitness.
        corrected_qd_score: QD-Score of the corrected archive.
        corrected_coverage: Its coverage.
        corrected_max_fitness: Its max fitness.
        qd_score_loss: ``(QD - corrected QD) / QD``.
        reevaluation: The full :class:`~uqd_envs.metrics.ReevaluationResult` (corrected
            archive, per-cell standard deviations).
    """

    qd_score: float
    coverage: float
    max_fitness: float
    corrected_qd_score: float
    corrected_coverage: float
    corrected_max_fitness: float
    qd_score_loss: float
    reevaluation: Any


_QDAX_FILES = ("genotypes.npy", "fitnesses.npy", "descriptors.npy", "centroids.npy")


def _numbered(columns, prefix: str) -> list[str]:
    """The columns ``prefix_0, prefix_1, ...`` in index order."""
    found = [c for c in columns if re.fullmatch(rf"{prefix}_\d+", str(c))]
    return sorted(found, key=lambda c: int(str(c).rsplit("_", 1)[1]))


_OUR_ARCHIVE_FILES = ("archives.npz", "result.npz")
"""The archives a run of ours leaves in its directory: ``uqd run``'s, a store run's."""


def _our_archive_in(path: Any):
    """The archive file of ours in the run directory ``path``, or ``None``.

    ``None`` also for a file, a missing path, and a directory with QDax's files (a QDax
    repertoire, whatever else it holds).
    """
    from pathlib import Path

    path = Path(path)
    if not path.is_dir() or all((path / name).is_file() for name in _QDAX_FILES):
        return None
    return next((path / n for n in _OUR_ARCHIVE_FILES if (path / n).is_file()), None)


def load_archive(path: Any, *, centroids: Any = None) -> ArchiveArrays:
    """An archive saved by another library (or by us), as :class:`ArchiveArrays`.

    The formats, told apart by the path:

    * ``.csv`` or ``.parquet``: pyribs' ``archive.data(return_type="pandas")`` saved with
      ``to_csv``/``to_parquet`` (columns ``solution_*``, ``objective``, ``measures_*``,
      ``index``). Its cells' centroids are not in the file: give them as ``centroids``.
    * a directory (or a path prefix) with ``genotypes.npy``, ``fitnesses.npy``,
      ``descriptors.npy`` and ``centroids.npy``: a QDax repertoire, in the layout of QDax's
      ``MapElitesRepertoire.save`` (QDax 0.5 has no ``save``: ``np.save`` each of the four
      arrays, genotypes flattened to ``(C, G)``, under those names). Empty cells hold ``-inf``.
    * ``.npz``: our own archives (``archives.npz`` of ``uqd run --out``, a store's
      ``result.npz``): ``centroids``, ``genotypes``, ``fitness``, ``descriptors``. The
      directory of such a run, without QDax's files, stands for the file in it.

    Args:
        path: The file, directory or prefix.
        centroids: ``(C, d)`` centroids of a pyribs archive's cells (ignored for the formats
            that hold their own).

    Raises:
        FileNotFoundError: If nothing is saved at ``path``.
        ValueError: For a file that is not one of the formats, or a pyribs file without
            ``centroids`` or with cell indices beyond them.
    """
    from pathlib import Path

    path = _our_archive_in(path) or Path(path)
    suffix = path.suffix.lower()
    if suffix in (".csv", ".parquet"):
        return _load_pyribs(path, suffix, centroids)
    if suffix == ".npz":
        return _load_ours(path)
    return _load_qdax(path)


def _load_pyribs(path, suffix: str, centroids: Any) -> ArchiveArrays:
    """A pyribs archive's data saved as ``.csv`` or ``.parquet``, on the cells of ``centroids``."""
    import pandas as pd

    if not path.is_file():
        raise FileNotFoundError(f"no archive at {str(path)!r}")
    frame = pd.read_csv(path) if suffix == ".csv" else pd.read_parquet(path)
    solution, measures = (
        _numbered(frame.columns, "solution"),
        _numbered(frame.columns, "measures"),
    )
    missing = [c for c in ("objective", "index") if c not in frame.columns]
    if missing or not solution or not measures:
        raise ValueError(
            f"{path}: not a pyribs archive's data (columns solution_*, objective, "
            f"measures_*, index); missing {missing or 'solution_* or measures_*'}"
        )
    if centroids is None:
        raise ValueError(
            f"{path}: a pyribs archive's data holds no centroids: give those of its cells "
            "(np.save of archive.centroids, or the CVT it was built on)"
        )
    centroids = np.asarray(centroids, np.float32)
    if centroids.ndim != 2 or centroids.shape[1] != len(measures):
        raise ValueError(
            f"centroids must be (C, {len(measures)}) for {path}'s {len(measures)} measures, "
            f"got shape {centroids.shape}"
        )
    index = frame["index"].to_numpy(np.int64)
    if index.size and (index.min() < 0 or index.max() >= len(centroids)):
        raise ValueError(
            f"{path}: cell indices reach {int(index.max())}, beyond the {len(centroids)} "
            "centroids given: are they the archive's?"
        )
    return _cells(
        len(centroids),
        index,
        frame[solution].to_numpy(np.float32),
        frame["objective"].to_numpy(np.float32),
        frame[measures].to_numpy(np.float32),
        centroids,
        len(solution),
    )


def _load_ours(path) -> ArchiveArrays:
    """One of our ``.npz`` archives (``archives.npz`` of ``uqd run --out``, ``result.npz``)."""
    if not path.is_file():
        raise FileNotFoundError(f"no archive at {str(path)!r}")
    with np.load(path) as saved:
        missing = [
            k for k in ("centroids", "genotypes", "fitness", "descriptors") if k not in saved
        ]
        if missing:
            raise ValueError(f"{path}: not one of our archives (no {missing})")
        genotypes, fitness = saved["genotypes"], saved["fitness"]
        descriptors, own = saved["descriptors"], saved["centroids"]
    return _full_size(path, genotypes, fitness, descriptors, own)


def _load_qdax(path) -> ArchiveArrays:
    """A QDax repertoire's four ``.npy`` files in the directory (or with the prefix) ``path``."""
    from pathlib import Path

    prefix = f"{path}{'/' if path.is_dir() else ''}"
    files = [Path(prefix + name) for name in _QDAX_FILES]
    if not all(f.is_file() for f in files):
        if not path.exists() and not any(f.exists() for f in files):
            raise FileNotFoundError(f"no archive at {str(path)!r}")
        raise ValueError(
            f"{path}: not a pyribs .csv/.parquet, one of our .npz archives, or a QDax "
            f"repertoire ({', '.join(_QDAX_FILES)}); found {[f.name for f in files if f.is_file()]}"
        )
    genotypes, fitness, descriptors, own = (np.load(f) for f in files)
    return _full_size(path, genotypes.reshape(len(genotypes), -1), fitness, descriptors, own)


def _full_size(source, genotypes, fitness, descriptors, centroids) -> ArchiveArrays:
    """An archive given one row per cell (``-inf`` fitness where empty), such as QDax's."""
    fitness = np.asarray(fitness, np.float32).reshape(-1)
    cells = fitness.shape[0]
    genotypes = np.asarray(genotypes, np.float32)
    if genotypes.ndim != 2 or genotypes.shape[0] != cells or len(centroids) != cells:
        raise ValueError(
            f"{source}: genotypes {genotypes.shape}, fitness {fitness.shape} and centroids "
            f"{np.shape(centroids)} must have one row per cell"
        )
    filled = np.flatnonzero(fitness > -np.inf)
    return _cells(
        cells,
        filled,
        genotypes[filled],
        fitness[filled],
        np.asarray(descriptors, np.float32).reshape(cells, -1)[filled],
        centroids,
        genotypes.shape[1],
    )


def score_archive(
    task,
    archive: ArchiveArrays,
    *,
    key: Any,
    num_reevals: int = 512,
    statistic: str = "median",
) -> ArchiveScores:
    """The corrected metrics of an archive from :func:`from_pyribs` or :func:`from_qdax`.

    Args:
        task: The :class:`~uqd_envs.Task` the archive was built on.
        archive: Its arrays.
        key: One PRNG key for the ``num_reevals`` re-evaluations of every solution.
        num_reevals: ``M`` (512 in the paper).
        statistic: ``"median"`` (the paper) or ``"mean"``.

    An empty archive scores zeros (and ``-inf`` max fitness) on both sides.

    Raises:
        TypeError: If ``archive`` is not :class:`ArchiveArrays`.
        ValueError: If the archive's centroids lie outside the task's descriptor box (an
            archive of another descriptor space, or of other descriptor bounds), or other
            shapes do not fit the task.
    """
    from uqd_envs import metrics, validation

    if not isinstance(archive, ArchiveArrays):
        raise TypeError(f"archive must be ArchiveArrays, got {type(archive).__name__}")
    spec = task.spec
    centroids = np.asarray(
        validation.as_centroids("archive.centroids", archive.centroids, spec.descriptor_size)
    )
    low, high = (np.asarray(side, np.float32) for side in spec.descriptor_bounds)
    slack = 1e-6 * np.maximum(1.0, high - low)
    outside = np.flatnonzero(np.any((centroids < low - slack) | (centroids > high + slack), 1))
    if outside.size:
        raise ValueError(
            f"archive.centroids must lie in {spec.id}'s descriptor box {spec.descriptor_bounds}; "
            f"cells {outside[:10].tolist()} do not (e.g. {centroids[outside[0]].tolist()}): "
            "was the archive built on this task, with its descriptor bounds?"
        )
    result = metrics.reevaluate(
        task,
        archive.genotypes,
        key=key,
        centroids=archive.centroids,
        occupancy=archive.occupancy,
        num_reevals=num_reevals,
        statistic=statistic,
    )
    scores = metrics.corrected_scores(
        archive.fitness, result, qd_offset=task.spec.qd_offset, occupancy=archive.occupancy
    )
    return ArchiveScores(*scores.as_floats(), reevaluation=result)
