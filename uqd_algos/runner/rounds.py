"""One ``ask -> evaluate -> tell`` round, which the fused and the staged loops both play."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from uqd_algos.core import Algorithm

__all__ = ["ask_stage", "play_round", "tell_stage"]


def ask_stage(algorithm: Algorithm, round_key, state):
    """The half of a round before the evaluation: ``(request, eval_key, tell_key)``."""
    ask_key, eval_key, tell_key = jax.random.split(round_key, 3)
    return algorithm.ask(ask_key, state), eval_key, tell_key


def tell_stage(algorithm: Algorithm, tell_key, state, request, fitness, descriptors):
    """The half of a round after the evaluation: ``(state, evaluations used)``."""
    state = algorithm.tell(tell_key, state, request, fitness, descriptors)
    return state, jnp.sum(request.mask, dtype=jnp.int32)


def play_round(ask: Callable, evaluate: Callable, tell: Callable, state, round_key):
    """One ``ask -> evaluate -> tell`` round: ``(state, evaluations used)``.

    Both loops play it: the fused segment with traced stages
    (:func:`uqd_algos.runner.fused.compiled_segment`), the staged loop with compiled ones
    (:func:`uqd_algos.runner.staged.round_stages` and the task's compiled evaluation).

    Args:
        ask: ``(round_key, state) -> (request, eval_key, tell_key)`` (:func:`ask_stage`).
        evaluate: ``(genotypes, mask, eval_key) -> (fitness, descriptors)``, padding ``-inf``.
        tell: ``(tell_key, state, request, fitness, descriptors) -> (state, used)``.
        state: The algorithm's state.
        round_key: This round's key (its raw key data in the staged loop: see
            :func:`uqd_algos.runner.staged.round_stages`).
    """
    request, eval_key, tell_key = ask(round_key, state)
    fitness, descriptors = evaluate(request.genotypes, request.mask, eval_key)
    return tell(tell_key, state, request, fitness, descriptors)
