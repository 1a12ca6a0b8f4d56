"""The slot draws of a deep archive's re-evaluation: which slot each of a row's samples takes.

See docs/methodology.md: Corrected archive; In-cell corrected archive (Deep-Grid).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

__all__ = ["Selector", "best_selector", "roulette_selector"]

Selector = Callable[[jax.Array, jax.Array, int], jax.Array]
"""``selector(key, slot_fitness (D,), num_samples) -> (num_samples,) int32`` slot indices.

Empty slots have fitness ``-inf`` and must never be drawn when a slot is filled.
"""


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
