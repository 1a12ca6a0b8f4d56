"""A test helper: evaluate requests while recording every sample each genotype received."""

import jax
import jax.numpy as jnp
import numpy as np


def recording_evaluator(task, keys, samples: dict[bytes, list]):
    """``evaluate(request) -> (fitness, descriptors)``, one key from ``keys`` per request.

    Each real row's ``(fitness, descriptor)`` is appended to ``samples[genotype bytes]``; padding
    rows get fitness ``-inf``, as the runner gives them.
    """

    def evaluate(request):
        fitness, descriptors = task.evaluate(
            request.genotypes, jax.random.split(next(keys), request.genotypes.shape[0])
        )
        for row in np.flatnonzero(np.asarray(request.mask)):
            record = samples.setdefault(np.asarray(request.genotypes[row]).tobytes(), [])
            record.append((float(fitness[row]), np.asarray(descriptors[row])))
        return jnp.where(request.mask, fitness, -jnp.inf), descriptors

    return evaluate
