"""The random streams of one evaluation: each individual's key split by purpose.

``keys[i]`` alone fixes every random draw of individual ``i``: the parameter-noise, simulation
and outcome-noise keys are ``fold_in(keys[i], PARAMS_STREAM)``, ``fold_in(keys[i],
SIMULATION_STREAM)`` and ``fold_in(keys[i], OUTCOME_STREAM)`` (see :mod:`uqd_envs.task`).
"""

from __future__ import annotations

import jax

__all__ = ["OUTCOME_STREAM", "PARAMS_STREAM", "SIMULATION_STREAM", "subkeys"]

PARAMS_STREAM = 0
SIMULATION_STREAM = 1
OUTCOME_STREAM = 2


def subkeys(keys: jax.Array, stream: int) -> jax.Array:
    """The per-individual keys of one random stream: ``fold_in(keys[i], stream)``.

    Args:
        keys: ``(B,)`` typed keys, one per individual.
        stream: ``PARAMS_STREAM``, ``SIMULATION_STREAM`` or ``OUTCOME_STREAM``.
    """
    return jax.vmap(lambda key: jax.random.fold_in(key, stream))(keys)
