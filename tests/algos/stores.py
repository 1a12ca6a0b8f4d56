"""A test helper: hand-built cell stores whose slots say where they are."""

import jax.numpy as jnp

from uqd_algos import containers


def numbered_store(fitness, genes=1) -> containers.CellStore:
    """A store whose slot (c, k) holds genotype 10 c + k (-1 when empty) and the given fitness.

    Args:
        fitness: ``(C, D)`` fitnesses, ``-inf`` for empty slots.
        genes: ``G``, each gene holding the slot's number.
    """
    fitness = jnp.asarray(fitness, jnp.float32)
    cells, depth = fitness.shape
    ids = 10 * jnp.arange(cells)[:, None] + jnp.arange(depth)[None]
    filled = fitness > -jnp.inf
    return containers.CellStore(
        genotypes=jnp.where(filled, ids, -1)[..., None].astype(jnp.float32)
        * jnp.ones((1, 1, genes)),
        fitness=fitness,
        descriptors=jnp.zeros((cells, depth, 2)),
        counts=jnp.where(filled, 1, 0).astype(jnp.int32),
    )
