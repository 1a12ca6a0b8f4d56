"""The container: ``C`` cells of ``D`` slots, and its final archive.

See docs/methodology.md: Elitist depth container; Composing an algorithm.

A :class:`CellStore` holds ``D`` slots per cell (``D = 1`` for MAP-Elites) with each slot's
estimates: fitness, descriptor and the number of evaluations behind them. A container that keeps
more per slot (the sample buffer of :mod:`uqd_algos.modules.estimates`, ME-LS's spread) carries
it in :attr:`CellStore.extra`, a pytree of ``(C, D, ...)`` arrays that every insertion rule of
:mod:`uqd_algos.modules.insertion` moves with its slot.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp

from uqd_envs import archive

__all__ = ["Candidates", "CellStore", "empty_like", "empty_store", "take_slots", "top_layer"]


class CellStore(NamedTuple):
    """``C`` cells of ``D`` slots each (a pytree).

    Attributes:
        genotypes: float32 ``(C, D, G)``.
        fitness: float32 ``(C, D)``; ``-inf`` in empty slots. The slot's fitness estimate: the
            mean of the samples it received (all of them, or the last ``E`` with a sample
            buffer).
        descriptors: float32 ``(C, D, d)``; the descriptor estimate likewise.
        counts: int32 ``(C, D)`` evaluations behind each slot's estimate; 0 when empty.
        extra: ``None`` or a pytree of per-slot arrays ``(C, D, ...)`` that follow their slot
            (float leaves are NaN in empty slots, integer leaves 0).
    """

    genotypes: jax.Array
    fitness: jax.Array
    descriptors: jax.Array
    counts: jax.Array
    extra: Any = None

    @property
    def occupancy(self) -> jax.Array:
        """Filled slots, bool ``(C, D)``."""
        return self.fitness > -jnp.inf

    @property
    def num_cells(self) -> int:
        """Number of cells ``C``."""
        return self.fitness.shape[0]

    @property
    def depth(self) -> int:
        """Slots per cell ``D``."""
        return self.fitness.shape[1]


class Candidates(NamedTuple):
    """A batch of solutions to insert, with their estimates (the fields of a slot).

    Attributes:
        genotypes: float32 ``(B, G)``.
        fitness: float32 ``(B,)``; a non-finite fitness is never inserted.
        descriptors: float32 ``(B, d)``.
        counts: int32 ``(B,)`` evaluations behind each estimate.
        extra: ``None`` or the store's extra pytree with leading dimension ``B``.
    """

    genotypes: jax.Array
    fitness: jax.Array
    descriptors: jax.Array
    counts: jax.Array
    extra: Any = None


def _empty_leaf(x: jax.Array) -> jax.Array:
    if jnp.issubdtype(x.dtype, jnp.floating):
        return jnp.full_like(x, jnp.nan)
    return jnp.zeros_like(x)


def empty_store(
    num_cells: int, depth: int, genotype_size: int, descriptor_size: int, extra: Any = None
) -> CellStore:
    """A store with every slot empty.

    Args:
        num_cells: ``C``.
        depth: ``D``.
        genotype_size: ``G``.
        descriptor_size: ``d``.
        extra: ``None`` or a pytree of per-slot arrays ``(C, D, ...)`` giving the shapes and
            dtypes of the extra fields (their values are replaced by the empty ones).
    """
    return CellStore(
        genotypes=jnp.zeros((num_cells, depth, genotype_size), jnp.float32),
        fitness=jnp.full((num_cells, depth), -jnp.inf, jnp.float32),
        descriptors=jnp.zeros((num_cells, depth, descriptor_size), jnp.float32),
        counts=jnp.zeros((num_cells, depth), jnp.int32),
        extra=jax.tree_util.tree_map(_empty_leaf, extra),
    )


def empty_like(store: CellStore) -> CellStore:
    """An empty store of the same shapes as ``store``."""
    return CellStore(
        genotypes=jnp.zeros_like(store.genotypes),
        fitness=jnp.full_like(store.fitness, -jnp.inf),
        descriptors=jnp.zeros_like(store.descriptors),
        counts=jnp.zeros_like(store.counts),
        extra=jax.tree_util.tree_map(_empty_leaf, store.extra),
    )


def take_slots(store: CellStore, slots: jax.Array) -> archive.Archive:
    """Slot ``slots[c]`` of every cell ``c``, as a single-depth :class:`~uqd_envs.archive.Archive`.

    Args:
        store: The store.
        slots: int ``(C,)`` the slot taken from each cell.
    """

    def take(x):
        return jnp.take_along_axis(x, slots.reshape((-1, 1) + (1,) * (x.ndim - 2)), axis=1)[:, 0]

    return archive.Archive(
        genotypes=take(store.genotypes),
        fitness=take(store.fitness),
        descriptors=take(store.descriptors),
    )


def top_layer(
    store: CellStore, score: Callable[[CellStore], jax.Array] | None = None
) -> archive.Archive:
    """The best slot of every cell, as a single-depth :class:`~uqd_envs.archive.Archive`.

    The final archive of every algorithm but Deep-Grid (whose corrected metrics draw the in-cell
    roulette instead) and MOME-R (a projection of each cell's front).

    Args:
        store: The store.
        score: The slots' ordering score ``(C, D)`` (``-inf`` where empty); ``None`` takes the
            fitness. Ties go to the lowest slot.
    """
    values = store.fitness if score is None else score(store)
    return take_slots(store, jnp.argmax(values, axis=1))
