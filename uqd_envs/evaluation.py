"""The task's compiled evaluation of a request: masked rows, one key, a fixed row count.

:func:`compiled_evaluation` (also :meth:`uqd_envs.Task.compiled_evaluation`) gives
``evaluate(genotypes (R, G), mask (R,), key) -> (fitness (R,), descriptors (R, d))`` for
requests of ``R`` rows, compiled ahead of time through :func:`uqd_envs.compiled.compiled` (so
it costs no compilation inside a timed loop, and the compile seconds are reported apart:
docs/methodology.md: Run loop and log points). ``key`` is split into one key per row
(``split(key, R)[i]`` evaluates row ``i``); padding rows (``mask`` false) get fitness ``-inf``.

A task that stages its evaluation (:attr:`~uqd_envs.Task.stages_evaluation`: the physics tasks,
and every host-simulated task) runs as three stages: the key derivation and the simulation's
inputs, the task's own simulation program (which the task's other callers of the same batch
size share: re-evaluation, other algorithms and runs), and the outcome noise with the mask. The
shapes of a host simulation's outcomes come from the declared spec, never from tracing it. Any
other task is one fused program. Everything JAX computes is sharded over the local devices when
there are several (see :mod:`uqd_envs.sharding`), and the outcomes return to the default device.

:func:`traced_evaluation` is the same evaluation inside a traced program (an algorithm's fused
generation loop).
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import jax
import jax.numpy as jnp

from uqd_envs import sharding
from uqd_envs.compiled import compiled

if TYPE_CHECKING:
    from uqd_envs.task import Task

__all__ = ["compiled_evaluation", "masked_evaluation", "outcome_shapes", "traced_evaluation"]


def masked_evaluation(task: Task, genotypes, mask, keys):
    """The rows' outcomes, one key each, with fitness ``-inf`` where ``mask`` is false.

    Pure and traceable (no input checks): ``genotypes (R, G)``, ``mask (R,)``, ``keys (R,)``.
    """
    fitness, descriptors = task.evaluate_fn(genotypes, keys)
    return jnp.where(mask, fitness, -jnp.inf), descriptors


def traced_evaluation(task: Task, genotypes, mask, key):
    """A request's masked evaluation inside a traced program (one key per row from ``key``)."""
    return masked_evaluation(task, genotypes, mask, jax.random.split(key, genotypes.shape[0]))


@functools.lru_cache(maxsize=64)
def _request_evaluation(task: Task) -> Callable:
    """The jitted ``(genotypes (R, G), mask (R,), keys (R,)) -> (fitness, descriptors)``.

    One function per (unstaged) task, so every algorithm and run of a process that evaluates
    requests of the same size shares one compiled program. Padding rows get fitness ``-inf``.
    """
    return jax.jit(functools.partial(masked_evaluation, task))


def _split_rows(key, rows: int):
    return jax.random.split(key, rows)


@functools.lru_cache(maxsize=256)
def _row_splitter(rows: int) -> Callable:
    """The jitted ``key -> (rows,) keys`` (one function per row count, compiled once)."""
    return jax.jit(functools.partial(_split_rows, rows=rows))


def outcome_shapes(task: Task, rows: int) -> tuple[jax.ShapeDtypeStruct, jax.ShapeDtypeStruct]:
    """The fitness ``(R,)`` and descriptors ``(R, d)`` of a request, from the declared spec.

    Never from tracing the task: a host-simulated task cannot be traced.
    """
    return (
        jax.ShapeDtypeStruct((rows,), jnp.float32),
        jax.ShapeDtypeStruct((rows, task.spec.descriptor_size), jnp.float32),
    )


@functools.lru_cache(maxsize=64)
def _staged_halves(task: Task) -> tuple[Callable, Callable]:
    """The jitted JAX halves around a staged simulation: its inputs, and its masked outcomes."""

    def inputs(genotypes, key):
        keys = jax.random.split(key, genotypes.shape[0])
        return task.simulation_inputs(genotypes, keys)

    def outcomes(outcome_keys, genotypes, mask, fitness, descriptors):
        fitness, descriptors = task.apply_outcome_noise(
            outcome_keys, genotypes, fitness, descriptors
        )
        return jnp.where(mask, fitness, -jnp.inf), descriptors

    return jax.jit(inputs), jax.jit(outcomes)


def _shaped(*arrays, sharding=None):
    """``jax.ShapeDtypeStruct`` of each array (``None`` stays ``None``)."""
    return tuple(
        None if x is None else jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding)
        for x in arrays
    )


def _request_shapes(task: Task, rows: int, key: Any):
    """The float32 genotypes ``(R, G)``, bool mask ``(R,)`` and key of a request, as shapes."""
    return (
        jax.ShapeDtypeStruct((rows, task.spec.genotype_size), jnp.float32),
        jax.ShapeDtypeStruct((rows,), jnp.bool_),
        jax.ShapeDtypeStruct(key.shape, key.dtype),
    )


def _staged_evaluation(task: Task, rows: int, key: Any, placement) -> tuple[Callable, float]:
    """:func:`compiled_evaluation` of a staged task: inputs, simulation, outcomes."""
    genotype_shape, mask_shape, key = _request_shapes(task, rows, key)
    inputs, outcomes = _staged_halves(task)
    prepare, prepare_s = compiled(inputs, genotype_shape, key)
    *simulation_inputs, outcome_keys = jax.eval_shape(inputs, genotype_shape, key)
    simulate, simulate_s = task.simulate_stage, 0.0
    if task.spec.jittable:
        simulate, simulate_s = compiled(simulate, *_shaped(*simulation_inputs, sharding=placement))
    finish, finish_s = compiled(
        outcomes, outcome_keys, genotype_shape, mask_shape, *outcome_shapes(task, rows)
    )

    def staged(genotypes, mask, key):
        simulated, simulation_keys, outcome_keys = prepare(genotypes, key)
        if placement is not None:
            simulated, simulation_keys = sharding.shard_batch(
                simulated, simulation_keys, on_cpu=task.shards_on_cpu
            )
        fitness, descriptors = simulate(simulated, simulation_keys)
        if placement is not None:
            fitness, descriptors = sharding.gather(fitness, descriptors)
        return finish(outcome_keys, genotypes, mask, fitness, descriptors)

    return staged, prepare_s + simulate_s + finish_s


def _fused_evaluation(task: Task, rows: int, key: Any, placement) -> tuple[Callable, float]:
    """:func:`compiled_evaluation` of an unstaged task: the key split, then one program."""
    genotype_shape, mask_shape, key = _request_shapes(task, rows, key)
    split, split_s = compiled(_row_splitter(rows), key)
    row_keys = jax.ShapeDtypeStruct((rows,), key.dtype)
    inputs = _shaped(genotype_shape, mask_shape, row_keys, sharding=placement)
    program, seconds = compiled(_request_evaluation(task), *inputs)

    def evaluate(genotypes, mask, key):
        inputs = (genotypes, mask, split(key))
        outcome = program(*sharding.shard_batch(*inputs, on_cpu=task.shards_on_cpu))
        return outcome if placement is None else sharding.gather(*outcome)

    return evaluate, split_s + seconds


def compiled_evaluation(task: Task, rows: int, key: Any) -> tuple[Callable, float]:
    """``evaluate(genotypes, mask, key) -> (fitness, descriptors)`` for requests of ``rows`` rows.

    Args:
        task: The task.
        rows: ``R``, the request's row count.
        key: A key of the kind ``evaluate`` will be given (an array or a
            ``jax.ShapeDtypeStruct``: only its shape and dtype are read), split there into one
            key per row.

    Returns:
        ``evaluate`` of float32 ``genotypes (R, G)``, bool ``mask (R,)`` and the key, giving
        float32 ``fitness (R,)`` (``-inf`` on padding rows) and ``descriptors (R, d)``; and the
        seconds compiling it took (0 for programs this process compiled before).
    """
    placement = None
    if task.spec.jittable:
        placement = sharding.batch_sharding(rows, on_cpu=task.shards_on_cpu)
    if task.stages_evaluation:
        return _staged_evaluation(task, rows, key, placement)
    return _fused_evaluation(task, rows, key, placement)
