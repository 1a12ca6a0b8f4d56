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
generation loop). :func:`resampling_chunk` is the compiled re-evaluation of a chunk of archive
rows that :func:`uqd_envs.metrics.reevaluate` runs: ``M`` samples of each row, one key per
sample, with a fast path for tasks whose noise is on the outcome only.
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from uqd_envs import sharding
from uqd_envs.compiled import compiled
from uqd_envs.streams import OUTCOME_STREAM, subkeys

if TYPE_CHECKING:
    from uqd_envs.task import Task

__all__ = [
    "compiled_evaluation",
    "masked_evaluation",
    "outcome_shapes",
    "resampling_chunk",
    "traced_evaluation",
]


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


# -- the re-evaluation of a chunk of archive rows (uqd_envs.metrics.reevaluate) ------------------


class _Resampling(NamedTuple):
    """What a re-evaluation chunk's programs share: the task, ``M``, the slot draw, the path."""

    task: Task
    num_reevals: int
    selector: Callable | None
    fast: bool


def _sample_keys(row_keys: jax.Array, num_reevals: int) -> tuple[jax.Array, jax.Array]:
    select_keys, eval_keys = jax.vmap(lambda key: tuple(jax.random.split(key)))(row_keys)
    sample_keys = jax.vmap(lambda k: jax.random.split(k, num_reevals))(eval_keys)
    return select_keys, sample_keys


def _slots(select_keys, slot_fitness, selector, num_reevals):
    """``(n, M)`` slot draws; without a selector every sample takes the row's best slot."""
    if selector is None:  # (uqd_envs.metrics.best_selector, which draws no key)
        return jax.vmap(lambda f: jnp.full((num_reevals,), jnp.argmax(f), jnp.int32))(slot_fitness)
    return jax.vmap(lambda k, f: selector(k, f, num_reevals))(select_keys, slot_fitness)


def _resampling_inputs(plan: _Resampling, slot_genotypes, slot_fitness, row_key_data):
    """Keys, slot draws and per-sample genotypes of ``(n, S, G)`` slots, ``(n, S)`` fitness."""
    n, _, genes = slot_genotypes.shape
    row_keys = jax.random.wrap_key_data(row_key_data)  # (n, 2) raw uint32
    select_keys, sample_keys = _sample_keys(row_keys, plan.num_reevals)
    slot_index = _slots(select_keys, slot_fitness, plan.selector, plan.num_reevals)  # (n, M)
    params = jnp.take_along_axis(slot_genotypes, slot_index[..., None], axis=1)
    params = plan.task.clip_params(params)  # as every evaluation does (uqd_envs.task)
    return slot_index, params.reshape(n * plan.num_reevals, genes), sample_keys.reshape(-1)


def _noisy_samples(plan: _Resampling, outcomes, flat_params, flat_keys):
    """The outcome noise of each sample, on its noiseless ``(n * M,)``, ``(n * M, d)`` outcome."""
    task = plan.task
    fitness, descriptors = outcomes
    outcome_keys = None
    if not task.spec.noise.is_deterministic:
        outcome_keys = subkeys(flat_keys, OUTCOME_STREAM)
    return task.apply_outcome_noise(
        outcome_keys, flat_params, fitness, descriptors.reshape(flat_params.shape[0], -1)
    )


def _noisy_slot_samples(plan: _Resampling, slot_outcomes, slot_index, flat_params, flat_keys):
    """The samples of one noiseless simulation per slot (``(n * S,)``, ``(n * S, d)``)."""
    fitness, descriptors = slot_outcomes
    n = slot_index.shape[0]
    fitness = jnp.take_along_axis(fitness.reshape(n, -1), slot_index, axis=1)
    descriptors = jnp.take_along_axis(
        descriptors.reshape(n, -1, descriptors.shape[-1]), slot_index[..., None], axis=1
    )
    return _noisy_samples(plan, (fitness.reshape(-1), descriptors), flat_params, flat_keys)


def _samples_last(fitness: jax.Array, descriptors: jax.Array, n: int):
    """``(n*M,)``, ``(n*M, d)`` samples as ``(n, M)`` and ``(n, d, M)``: samples contiguous."""
    fitness = fitness.reshape(n, -1)
    descriptors = jnp.swapaxes(descriptors.reshape(n, fitness.shape[1], -1), 1, 2)
    return fitness, descriptors


def _resample(plan, slot_genotypes, slot_fitness, row_key_data, *, stages, simulate, evaluate):
    """The chunk's samples: ``fitness (n, M)``, ``descriptors (n, d, M)``, ``slot_index (n, M)``.

    The fast path simulates once per slot (or per sample where a row has more slots than
    samples) and redraws the outcome noise per sample; the other path evaluates every sample.
    """
    inputs, slot_samples, samples, layout = stages
    n, num_slots, genes = slot_genotypes.shape
    slot_index, flat_params, flat_keys = inputs(slot_genotypes, slot_fitness, row_key_data)
    if plan.fast and plan.num_reevals < num_slots:  # fewer samples than slots: simulate those
        outcome = samples(simulate(flat_params, None), flat_params, flat_keys)
    elif plan.fast:
        slot_params = plan.task.clip_params(slot_genotypes.reshape(n * num_slots, genes))
        outcome = slot_samples(simulate(slot_params, None), slot_index, flat_params, flat_keys)
    else:
        outcome = evaluate(flat_params, flat_keys)
    return (*layout(*outcome, n), slot_index)


@functools.lru_cache(maxsize=64)
def resampling_chunk(task: Task, num_reevals: int, selector: Callable | None, fast: bool):
    """The re-evaluation of a chunk of archive rows, compiled once per (task, M, selector, path).

    ``run(slot_genotypes (n, S, G), slot_fitness (n, S), row_key_data (n, 2)) -> (fitness
    (n, M), descriptors (n, d, M), slot_index (n, M))``: each row's ``M`` samples, the keys of
    sample ``j`` of row ``i`` drawn from ``row_key_data[i]`` alone (see
    :func:`uqd_envs.metrics.reevaluate`). ``fast`` (``TaskSpec.has_outcome_only_noise``)
    simulates once per slot and redraws only the outcome noise, with the same keys and samples.

    Three stages: the keys, slot draws and per-sample genotypes; the task's simulation (the
    full evaluation of every sample, or on the fast path one noiseless simulation per slot);
    the outcome noise. A task that stages its evaluation runs them as separate programs around
    its own simulation program, which its other callers of the same batch size share; any other
    task fuses them into one compiled function.
    """
    plan = _Resampling(task, num_reevals, selector, fast)
    stages = (
        functools.partial(_resampling_inputs, plan),
        functools.partial(_noisy_slot_samples, plan),
        functools.partial(_noisy_samples, plan),
        _samples_last,
    )
    if not task.stages_evaluation:  # one compiled function
        return jax.jit(
            functools.partial(
                _resample, plan, stages=stages, simulate=task.simulate_fn, evaluate=task.evaluate_fn
            )
        )

    def host_simulate(params, keys):
        return task.simulate_fn(np.asarray(params), keys)

    inputs, slot_samples, samples, layout = stages
    stages = (
        jax.jit(inputs),
        jax.jit(slot_samples),
        jax.jit(samples),
        jax.jit(layout, static_argnums=2),
    )
    return functools.partial(
        _resample,
        plan,
        stages=stages,
        simulate=task.simulate_stage if task.spec.jittable else host_simulate,
        evaluate=task._evaluate_checked,  # the archive's genotypes were checked on entry
    )
