"""Samples per new solution: a fixed ``N``, or PAS's floored median count.

See docs/methodology.md: Composing an algorithm; Parallel-Adaptive-Sampling.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

__all__ = ["median_samples"]


def median_samples(
    counts: jax.Array, occupied: jax.Array, offspring_rows: int, max_samples: int | None
) -> tuple[jax.Array, jax.Array]:
    """PAS's ``N_t = floor(median of the counts of the filled slots)`` and ``B_t``.

    ``N_t`` is 1 for an empty archive, at most ``max_samples`` and at most the offspring rows, so
    that ``B_t = offspring_rows // N_t >= 1``.

    Args:
        counts: int32 ``(C, D)`` evaluations behind each slot.
        occupied: bool ``(C, D)``.
        offspring_rows: Request rows available to offspring.
        max_samples: Optional cap on ``N_t``.

    Returns:
        ``(N_t, B_t)`` int32 scalars.
    """
    median = jnp.nanmedian(jnp.where(occupied, counts.astype(jnp.float32), jnp.nan))
    n_t = jnp.where(jnp.any(occupied), jnp.floor(median), 1.0).astype(jnp.int32)
    cap = offspring_rows if max_samples is None else min(max_samples, offspring_rows)
    n_t = jnp.clip(n_t, 1, cap)
    return n_t, offspring_rows // n_t
