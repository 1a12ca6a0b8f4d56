"""Test helpers: evaluate requests while recording every sample each genotype received."""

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
        genotypes = np.asarray(request.genotypes)  # (one transfer, not one per row)
        sample_f, sample_d = np.asarray(fitness), np.asarray(descriptors)
        for row in np.flatnonzero(np.asarray(request.mask)):
            record = samples.setdefault(genotypes[row].tobytes(), [])
            record.append((float(sample_f[row]), sample_d[row]))
        return jnp.where(request.mask, fitness, -jnp.inf), descriptors

    return evaluate


def check_sample_means(store, samples: dict[bytes, list], window: int | None = None) -> int:
    """Asserts every filled slot's estimates are the means of its recorded samples.

    Args:
        store: A :class:`~uqd_algos.containers.CellStore`.
        samples: What :func:`recording_evaluator` recorded.
        window: ``E`` for sample-buffer estimates (the last ``E`` samples); ``None`` for the
            cumulative mean of all of them.

    Returns:
        The number of slots checked.
    """
    checked = 0
    store = jax.tree_util.tree_map(np.asarray, store)  # (one transfer, not one per slot)
    for cell, slot in zip(*np.nonzero(store.fitness > -np.inf), strict=True):
        history = samples[np.asarray(store.genotypes[cell, slot]).tobytes()]
        history = history[-window:] if window else history
        assert int(store.counts[cell, slot]) == len(history)
        np.testing.assert_allclose(
            float(store.fitness[cell, slot]), np.mean([f for f, _ in history]), atol=1e-5
        )
        np.testing.assert_allclose(
            np.asarray(store.descriptors[cell, slot]),
            np.mean([d for _, d in history], axis=0),
            atol=1e-5,
        )
        checked += 1
    return checked
