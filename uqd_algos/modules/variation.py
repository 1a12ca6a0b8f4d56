"""Variation: Iso+LineDD offspring of selected parents, or uniform random genotypes.

See docs/methodology.md: Iso+LineDD variation.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

__all__ = ["IsoLineSigmas", "isoline_variation", "uniform_genotypes"]


@dataclasses.dataclass(frozen=True, kw_only=True)
class IsoLineSigmas:
    """The two stds of Iso+LineDD, fields of every algorithm config that varies by it.

    Attributes:
        iso_sigma: Iso+LineDD isotropic std.
        line_sigma: Iso+LineDD line std.
    """

    iso_sigma: float = 0.005
    line_sigma: float = 0.05


def isoline_variation(
    key: jax.Array,
    first: jax.Array,
    second: jax.Array,
    *,
    iso_sigma: float = 0.005,
    line_sigma: float = 0.05,
) -> jax.Array:
    """Iso+LineDD (Vassiliades and Mouret 2018), without clipping.

    ``child = x1 + iso_sigma * eps + line_sigma * eta * (x2 - x1)`` with ``eps ~ N(0, I)`` per gene
    and one ``eta ~ N(0, 1)`` per child.

    Args:
        key: PRNG key.
        first: float32 ``(B, G)`` first parents.
        second: float32 ``(B, G)`` second parents (drawn independently).
        iso_sigma: Isotropic Gaussian std.
        line_sigma: Std along the line between the parents.

    Returns:
        float32 ``(B, G)`` offspring.
    """
    iso_key, line_key = jax.random.split(key)
    iso = jax.random.normal(iso_key, first.shape, jnp.float32)
    line = jax.random.normal(line_key, (first.shape[0], 1), jnp.float32)
    return first + iso_sigma * iso + line_sigma * line * (second - first)


def uniform_genotypes(
    key: jax.Array, num: int, genotype_size: int, bounds: tuple[float, float]
) -> jax.Array:
    """``(num, genotype_size)`` genotypes uniform in ``bounds`` (the random emitter)."""
    low, high = bounds
    return jax.random.uniform(key, (num, genotype_size), jnp.float32, minval=low, maxval=high)
