"""The arrays of a run's files: log rows as columns, the final archives, a state pytree.

Typed PRNG keys are stored as their key data, so that no file needs a pickle.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from uqd_algos.records import INTEGER_FIELDS, ROW_FIELDS, LogRow

__all__ = [
    "columns_to_rows",
    "result_arrays",
    "rows_to_columns",
    "state_arrays",
    "state_from_arrays",
    "with_later_columns",
]


def rows_to_columns(rows) -> dict[str, np.ndarray]:
    """Log rows as columns: ``int64`` for the integer fields, ``float64`` for the others."""
    return {
        name: np.asarray(
            [getattr(row, name) for row in rows],
            np.int64 if name in INTEGER_FIELDS else np.float64,
        )
        for name in ROW_FIELDS
    }


def with_later_columns(columns: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The columns of rows stored before some were logged.

    Before ``wall_s``: its ``time_s`` (no compilation known). Before the best-solution series:
    NaN (unknown for Deep-Grid).
    """
    if "wall_s" not in columns and "time_s" in columns:
        columns = {**columns, "wall_s": columns["time_s"]}
    if "generation" in columns:
        missing = np.full(len(columns["generation"]), np.nan)
        for name in ("best_qd_score", "best_corrected_qd_score", "best_qd_score_loss"):
            if name not in columns:
                columns = {**columns, name: missing}
    return columns


def columns_to_rows(columns: Mapping[str, np.ndarray]) -> tuple[LogRow, ...]:
    """The inverse of :func:`rows_to_columns`."""
    count = len(columns["generation"])
    return tuple(
        LogRow(
            **{
                name: (int if name in INTEGER_FIELDS else float)(columns[name][i])
                for name in ROW_FIELDS
            }
        )
        for i in range(count)
    )


def result_arrays(result) -> dict[str, np.ndarray]:
    """The final archives of a :class:`~uqd_algos.RunResult` as named arrays.

    ``centroids``, the archive's best solution per cell (``genotypes``, ``fitness``,
    ``descriptors``), the corrected archive (``corrected_*``), the per-cell re-evaluation
    standard deviations (``fitness_std``, ``descriptor_std``, on the archive's own cells) and
    every slot of the cell store (``store_*``).
    """
    return {
        "centroids": np.asarray(result.centroids),
        "genotypes": np.asarray(result.archive.genotypes),
        "fitness": np.asarray(result.archive.fitness),
        "descriptors": np.asarray(result.archive.descriptors),
        "corrected_genotypes": np.asarray(result.corrected.genotypes),
        "corrected_fitness": np.asarray(result.corrected.fitness),
        "corrected_descriptors": np.asarray(result.corrected.descriptors),
        "fitness_std": np.asarray(result.dispersion.fitness),
        "descriptor_std": np.asarray(result.dispersion.descriptor),
        "store_genotypes": np.asarray(result.store.genotypes),
        "store_fitness": np.asarray(result.store.fitness),
        "store_descriptors": np.asarray(result.store.descriptors),
        "store_counts": np.asarray(result.store.counts),
    }


def state_arrays(state: Any) -> dict[str, np.ndarray]:
    """A state pytree's leaves as ``state/<i>``, with their count and which are PRNG keys."""
    import jax

    leaves = jax.tree_util.tree_leaves(state)
    arrays, keys = {}, []
    for i, leaf in enumerate(leaves):
        if jax.dtypes.issubdtype(leaf.dtype, jax.dtypes.prng_key):
            keys.append(i)
            leaf = jax.random.key_data(leaf)
        arrays[f"state/{i}"] = np.asarray(leaf)
    arrays["state_leaves"] = np.asarray(len(leaves))
    arrays["state_key_leaves"] = np.asarray(keys, np.int64)
    return arrays


def state_from_arrays(arrays: Mapping[str, np.ndarray], template: Any) -> Any:
    """The inverse of :func:`state_arrays`, into the structure of ``template``.

    Raises:
        ValueError: If the arrays do not fit ``template`` (another algorithm or version).
    """
    import jax
    import jax.numpy as jnp

    leaves, treedef = jax.tree_util.tree_flatten(template)
    if int(arrays["state_leaves"]) != len(leaves):
        raise ValueError(
            f"checkpoint has {int(arrays['state_leaves'])} state arrays, this run's state "
            f"{len(leaves)}: it belongs to another algorithm or version"
        )
    keys = set(arrays["state_key_leaves"].tolist())
    restored = []
    for i, like in enumerate(leaves):
        value = arrays[f"state/{i}"]
        if i in keys:
            restored.append(jax.random.wrap_key_data(jnp.asarray(value)))
            continue
        if value.shape != like.shape or value.dtype != like.dtype:
            raise ValueError(
                f"checkpoint state array {i} is {value.dtype}{list(value.shape)}, this run "
                f"expects {like.dtype}{list(like.shape)}"
            )
        restored.append(jnp.asarray(value))
    return jax.tree_util.tree_unflatten(treedef, restored)
