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


def numbered_candidates(fitness, **extra) -> containers.Candidates:
    """Candidates ``100, 101, ...`` (one gene), 32 evaluations each, with one extra field.

    Args:
        fitness: ``(B,)`` fitnesses.
        **extra: The extra field, ``name=(B,) values``.
    """
    n = len(fitness)
    return containers.Candidates(
        (100 + jnp.arange(n, dtype=jnp.float32))[:, None],
        jnp.asarray(fitness, jnp.float32),
        jnp.zeros((n, 2)),
        jnp.full(n, 32, jnp.int32),
        {name: jnp.asarray(values, jnp.float32) for name, values in extra.items()},
    )


def one_slot_store(fitness, **extra) -> containers.CellStore:
    """Cells of one slot holding genotype ``c`` (-1 when empty), 32 evaluations, one extra field.

    Args:
        fitness: ``(C,)`` fitnesses, ``-inf`` for empty cells.
        **extra: The extra field, ``name=(C,) values``.
    """
    fitness = jnp.asarray(fitness, jnp.float32)[:, None]
    cells = fitness.shape[0]
    filled = fitness > -jnp.inf
    store = containers.empty_store(cells, 1, 1, 2)
    return store._replace(
        genotypes=jnp.where(filled, jnp.arange(cells)[:, None], -1.0)[..., None],
        fitness=fitness,
        counts=jnp.where(filled, 32, 0).astype(jnp.int32),
        extra={name: jnp.asarray(values, jnp.float32)[:, None] for name, values in extra.items()},
    )
