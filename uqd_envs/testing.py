"""Conformance checks for tasks: :func:`check_task`, public so that new tasks can be checked.

``check_task(task)`` raises ``AssertionError`` naming the first property that fails. Each
property is a public ``check_*`` function of its own, usable alone (as Gymnasium's
``check_env`` is composed); those after the samplers and the simulator share one
:class:`TaskProbe` (a batch, its keys and its first evaluation) that :func:`task_probe` makes:

1. :func:`check_samplers`: ``init_params``/``random_params``: shape ``(n, G)``, float32,
   inside their declared bounds, the same for the same key;
2. :func:`check_simulator_shapes`: the simulator returns exactly ``(B,)`` and ``(B, d)`` (a
   ``(B, 1)`` descriptor, which would broadcast, is caught); :func:`check_outputs`:
   ``evaluate``'s shapes ``(B,)``/``(B, d)`` and float32; typed and raw keys agree;
3. :func:`check_determinism`: the same key gives the same sample; :func:`check_clipping`: a
   genotype outside ``spec.genotype_bounds`` (genes of ``+-1e30`` and genes just beyond a
   bound) gives the same sample as the clipped genotype, bit for bit (every evaluation clips,
   see :mod:`uqd_envs.task`);
4. :func:`check_batch_invariance`: an individual's sample depends on its own genotype and key
   only: the same at another position of a batch of the same size among other batch-mates,
   and alone in a batch of one (``evaluate(p, k)[i] == evaluate(p[i:i+1], k[i:i+1])``,
   ``batch_of_one``), within the task's declared ``spec.batch_invariance_rtol``/``atol`` (bit
   for bit where they are 0, as on every task but the Brax physics tasks);
5. :func:`check_noise`: noisy tasks vary across keys; deterministic ones
   (``spec.is_deterministic``) do not;
6. :func:`check_declared_bounds`: on deterministic tasks, descriptors inside the declared box
   and fitness inside the declared fitness bounds;
7. :func:`check_single_compilation`: jittable tasks compile once per input shape;
8. :func:`check_bad_inputs`: bad input (wrong genotype size, wrong dtype, key count, NaN or
   inf) raises a clear error.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from uqd_envs.spec import BATCH_INVARIANCE_STEPS
from uqd_envs.task import Task

__all__ = [
    "TaskProbe",
    "check_bad_inputs",
    "check_batch_invariance",
    "check_clipping",
    "check_declared_bounds",
    "check_determinism",
    "check_noise",
    "check_outputs",
    "check_samplers",
    "check_simulator_shapes",
    "check_single_compilation",
    "check_task",
    "task_probe",
]


def _close(a, b, *, rtol: float, atol: float) -> bool:
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and bool(np.allclose(a, b, rtol=rtol, atol=atol, equal_nan=True))


def _same_sample(fitness_a, descriptor_a, fitness_b, descriptor_b, *, rtol, atol) -> bool:
    """Whether two samples of one individual agree: fitness and descriptor, within tolerance."""
    return _close(fitness_a, fitness_b, rtol=rtol, atol=atol) and _close(
        descriptor_a, descriptor_b, rtol=rtol, atol=atol
    )


def _expect_error(kind, call, what: str) -> None:
    try:
        call()
    except kind:
        return
    except Exception as error:
        raise AssertionError(f"{what}: expected {kind.__name__}, got {error!r}") from error
    raise AssertionError(f"{what}: expected {kind.__name__}, nothing was raised")


class _Keys(NamedTuple):
    """The keys one check draws from its seed (``split(key(seed), 7)``, in this order)."""

    init: jax.Array
    random: jax.Array
    batch: jax.Array
    other: jax.Array
    repeat: jax.Array
    mates: jax.Array
    params: jax.Array


class TaskProbe(NamedTuple):
    """A batch, its keys and its first evaluation, shared by the ``check_*`` functions.

    Attributes:
        keys: The check's keys (:class:`_Keys`), from its seed.
        params: float32 ``(B, G)``: half ``init_params``, half ``random_params``.
        typed_keys: ``(B,)`` typed keys of the batch.
        raw: uint32 ``(B, 2)``: the same keys' data.
        fitness: ``(B,)`` ``evaluate(params, typed_keys)``.
        descriptor: ``(B, d)`` its descriptors.
    """

    keys: _Keys
    params: jax.Array
    typed_keys: jax.Array
    raw: np.ndarray
    fitness: jax.Array | None
    descriptor: jax.Array | None

    @property
    def batch_size(self) -> int:
        """``B``."""
        return self.params.shape[0]


def _check_arguments(task, batch_size) -> None:
    if not isinstance(task, Task):
        raise TypeError(f"task must be a uqd_envs Task, got {type(task).__name__}")
    if batch_size < 4:
        raise ValueError(f"batch_size must be at least 4, got {batch_size}")


def _batch(task: Task, batch_size: int, seed: int) -> TaskProbe:
    """The probe's batch and keys, not yet evaluated."""
    keys = _Keys(*jax.random.split(jax.random.key(seed), 7))
    init_part_key, random_part_key = jax.random.split(keys.params)
    params = jnp.concatenate(
        [
            task.init_params(init_part_key, batch_size // 2),
            task.random_params(random_part_key, batch_size - batch_size // 2),
        ]
    )
    typed_keys = jax.random.split(keys.batch, batch_size)
    raw = np.asarray(jax.random.key_data(typed_keys))
    return TaskProbe(keys, params, typed_keys, raw, None, None)


def task_probe(task: Task, *, batch_size: int = 16, seed: int = 0) -> TaskProbe:
    """The batch, keys and first evaluation that the checks share (see :class:`TaskProbe`).

    Raises:
        TypeError: If ``task`` is not a Task.
        ValueError: If ``batch_size`` is below 4.
    """
    _check_arguments(task, batch_size)
    probe = _batch(task, batch_size, seed)
    fitness, descriptor = task.evaluate(probe.params, jax.random.clone(probe.typed_keys))
    return probe._replace(fitness=fitness, descriptor=descriptor)


def check_samplers(task: Task, *, batch_size: int = 16, seed: int = 0) -> None:
    """``init_params`` and ``random_params``: shape, dtype, bounds, the same for the same key."""
    _check_arguments(task, batch_size)
    spec, keys = task.spec, _Keys(*jax.random.split(jax.random.key(seed), 7))
    for name, sampler, bounds in (
        ("init_params", task.init_params, spec.init_bounds),
        ("random_params", task.random_params, spec.genotype_bounds),
    ):
        sample_key = keys.init if name == "init_params" else keys.random
        first = sampler(jax.random.clone(sample_key), batch_size)
        again = sampler(sample_key, batch_size)
        assert first.shape == (batch_size, spec.genotype_size), (
            f"{name} returned shape {first.shape}, expected {(batch_size, spec.genotype_size)}"
        )
        assert first.dtype == jnp.float32, f"{name} returned dtype {first.dtype}, not float32"
        assert np.array_equal(first, again), f"{name} differs for the same key"
        if spec.init_sampler == "uniform" or name == "random_params":
            low, high = bounds
            assert bool(jnp.all((first >= low) & (first <= high))), (
                f"{name} left its declared bounds {bounds}"
            )


def check_simulator_shapes(task: Task, *, batch_size: int = 16, seed: int = 0) -> None:
    """The simulator's outcomes are exactly ``(B,)`` and ``(B, d)``.

    :meth:`~uqd_envs.Task.evaluate` refuses others, but this names the simulator.
    """
    _check_arguments(task, batch_size)
    probe, dims = _batch(task, batch_size, seed), task.spec.descriptor_size
    simulated, simulation_keys, _ = task.simulation_inputs(
        probe.params, jax.random.wrap_key_data(probe.raw)
    )
    if task.stages_evaluation:  # the compiled simulation that evaluate runs next
        simulated_shapes = task.simulate_stage(simulated, simulation_keys)
    else:  # traced only: the fused evaluation compiles it
        simulated_shapes = jax.eval_shape(task.simulate_fn, simulated, simulation_keys)
    simulated_shapes = tuple(
        tuple(x.shape) if hasattr(x, "shape") else np.shape(x) for x in simulated_shapes
    )
    assert simulated_shapes == ((batch_size,), (batch_size, dims)), (
        f"the simulator returned fitness and descriptor of shapes {simulated_shapes} for "
        f"{batch_size} genotypes, expected {((batch_size,), (batch_size, dims))}"
    )


def check_outputs(task: Task, probe: TaskProbe | None = None) -> None:
    """``evaluate``'s shapes and dtypes; raw uint32 keys give the typed keys' samples."""
    probe = probe or task_probe(task)
    batch_size, dims = probe.batch_size, task.spec.descriptor_size
    fitness, descriptor = probe.fitness, probe.descriptor
    assert fitness.shape == (batch_size,), f"fitness shape {fitness.shape}, not ({batch_size},)"
    assert descriptor.shape == (batch_size, dims), (
        f"descriptor shape {descriptor.shape}, not ({batch_size}, {dims})"
    )
    assert fitness.dtype == jnp.float32, f"fitness dtype {fitness.dtype}, not float32"
    assert descriptor.dtype == jnp.float32, f"descriptor dtype {descriptor.dtype}, not float32"
    raw_fitness, raw_descriptor = task.evaluate(probe.params, probe.raw)
    assert np.array_equal(fitness, raw_fitness) and np.array_equal(descriptor, raw_descriptor), (
        "raw uint32 keys and the equivalent typed keys give different samples"
    )


def check_determinism(task: Task, probe: TaskProbe | None = None) -> None:
    """The same keys give the same samples, bit for bit."""
    probe = probe or task_probe(task)
    again_fitness, again_descriptor = task.evaluate(
        probe.params, jax.random.clone(probe.typed_keys)
    )
    assert np.array_equal(probe.fitness, again_fitness) and np.array_equal(
        probe.descriptor, again_descriptor
    ), "the same keys gave different samples"


def check_clipping(task: Task, probe: TaskProbe | None = None) -> None:
    """Genotypes outside ``spec.genotype_bounds`` evaluate as the clipped ones, bit for bit."""
    probe = probe or task_probe(task)
    low, high = task.spec.genotype_bounds
    outside = np.array(probe.params)
    outside[0::4, 0::2], outside[1::4, 1::2] = 1e30, -1e30  # far beyond the bounds
    outside[2::4, 0::2], outside[3::4, 1::2] = high + 1e-3, low - 1e-3  # just beyond them
    outside_fitness, outside_descriptor = task.evaluate(outside, probe.raw)
    clipped_fitness, clipped_descriptor = task.evaluate(np.clip(outside, low, high), probe.raw)
    assert np.array_equal(outside_fitness, clipped_fitness, equal_nan=True) and np.array_equal(
        outside_descriptor, clipped_descriptor, equal_nan=True
    ), (
        "genotypes outside genotype_bounds did not evaluate as the clipped genotypes: "
        f"fitness {np.asarray(outside_fitness)[:4].tolist()} against "
        f"{np.asarray(clipped_fitness)[:4].tolist()}"
    )


def _beyond_tolerance(spec, rtol: float, atol: float) -> str:
    """Where a declared tolerance fails on a long episode, what to say (it holds on short ones)."""
    if (rtol or atol) and (spec.episode_length or 0) > BATCH_INVARIANCE_STEPS:
        return (
            f"; the tolerance (rtol={rtol:g}, atol={atol:g}) is declared for episodes of at most "
            f"{BATCH_INVARIANCE_STEPS} steps, and this task's run {spec.episode_length}: check "
            f"it made with episode_length={BATCH_INVARIANCE_STEPS}, as the conformance checks do"
        )
    return ""


def _check_among_mates(task: Task, probe: TaskProbe, checked, tolerance, beyond) -> None:
    """Individual ``i`` at position ``B - 1 - i`` among fresh batch-mates (with fresh keys)."""
    batch_size, fitness, descriptor = probe.batch_size, probe.fitness, probe.descriptor
    mates_params_key, mates_keys_key = jax.random.split(probe.keys.mates)
    moved = [batch_size - 1 - i for i in checked]
    mixed_params = (
        task.random_params(mates_params_key, batch_size)
        .at[jnp.asarray(moved)]
        .set(probe.params[jnp.asarray(checked)])
    )
    mixed_raw = np.array(jax.random.key_data(jax.random.split(mates_keys_key, batch_size)))
    mixed_raw[moved] = probe.raw[checked]
    mixed_fitness, mixed_descriptor = task.evaluate(mixed_params, mixed_raw)
    for i, j in zip(checked, moved, strict=True):
        assert _same_sample(
            mixed_fitness[j], mixed_descriptor[j], fitness[i], descriptor[i], **tolerance
        ), (
            f"batch invariance: individual {i} at position {j} among other batch-mates gave "
            f"({mixed_fitness[j]}, {mixed_descriptor[j]}), at position {i} "
            f"({fitness[i]}, {descriptor[i]}){beyond}"
        )


def check_batch_invariance(
    task: Task,
    probe: TaskProbe | None = None,
    *,
    rtol: float | None = None,
    atol: float | None = None,
    batch_of_one: bool = True,
) -> None:
    """An individual's sample depends on its own genotype and key only (see :func:`check_task`).

    Args:
        task: The task.
        probe: The shared batch (by default :func:`task_probe` of the task).
        rtol: By default ``spec.batch_invariance_rtol``.
        atol: By default ``spec.batch_invariance_atol``.
        batch_of_one: Whether individuals are also evaluated alone, in a batch of one.
    """
    probe = probe or task_probe(task)
    spec = task.spec
    rtol = spec.batch_invariance_rtol if rtol is None else rtol
    atol = spec.batch_invariance_atol if atol is None else atol
    batch_size, params, raw = probe.batch_size, probe.params, probe.raw
    checked = sorted({0, batch_size // 2, batch_size - 1})
    tolerance = {"rtol": rtol, "atol": atol}
    beyond = _beyond_tolerance(spec, rtol, atol)
    _check_among_mates(task, probe, checked, tolerance, beyond)
    if batch_of_one:
        fitness, descriptor = probe.fitness, probe.descriptor
        for i in checked:
            one_fitness, one_descriptor = task.evaluate(params[i : i + 1], raw[i : i + 1])
            assert _same_sample(
                one_fitness[0], one_descriptor[0], fitness[i], descriptor[i], **tolerance
            ), (
                f"batch invariance: individual {i} alone gave ({one_fitness[0]}, "
                f"{one_descriptor[0]}), within the batch ({fitness[i]}, {descriptor[i]}){beyond}"
            )


def check_noise(
    task: Task, probe: TaskProbe | None = None, *, min_varying_fraction: float = 0.5
) -> None:
    """Noisy tasks vary with the keys, deterministic ones do not (see :func:`check_task`)."""
    probe = probe or task_probe(task)
    spec, params, fitness = task.spec, probe.params, probe.fitness
    other_fitness, other_descriptor = task.evaluate(
        params, jax.random.split(probe.keys.other, probe.batch_size)
    )
    changed = (np.asarray(other_fitness) != np.asarray(fitness)) | np.any(
        np.asarray(other_descriptor) != np.asarray(probe.descriptor), axis=1
    )
    if spec.is_deterministic:
        assert not changed.any(), (
            f"deterministic task {spec.id} gave different samples for different keys "
            f"(individuals {np.flatnonzero(changed).tolist()})"
        )
    elif spec.has_ground_truth and spec.episode_length is None:
        # the declared spreads say who is noisy: exactly those change with the keys (one-shot
        # tasks only: for an episodic task the ground truth would simulate every episode again)
        truth = task.ground_truth(params)
        noisy = (np.asarray(truth.fitness_std) > 0) | np.any(
            np.asarray(truth.descriptor_std) > 0, axis=1
        )
        assert not changed[~noisy].any(), (
            f"task {spec.id}: individuals {np.flatnonzero(changed & ~noisy).tolist()} changed "
            "with the keys where the declared spread is zero"
        )
        if noisy.any():
            assert changed[noisy].mean() >= min_varying_fraction, (
                f"noisy task {spec.id}: only {changed[noisy].mean():.0%} of the individuals with "
                f"a declared spread changed with the keys (expected at least "
                f"{min_varying_fraction:.0%})"
            )
    else:
        assert changed.mean() >= min_varying_fraction, (
            f"noisy task {spec.id}: only {changed.mean():.0%} of individuals changed with the "
            f"keys (expected at least {min_varying_fraction:.0%})"
        )


def check_declared_bounds(task: Task, probe: TaskProbe | None = None) -> None:
    """On a deterministic task: descriptors in the declared box, fitness in its bounds."""
    spec = task.spec
    if not spec.is_deterministic:
        return
    probe = probe or task_probe(task)
    descriptor, fitness = np.asarray(probe.descriptor), np.asarray(probe.fitness)
    low, high = (np.asarray(side, np.float32) for side in spec.descriptor_bounds)
    inside = (descriptor >= low) & (descriptor <= high)
    assert inside.all(), (
        f"descriptors left the declared box {spec.descriptor_bounds}: "
        f"{descriptor[~inside.all(axis=1)][:3].tolist()}"
    )
    f_low, f_high = spec.fitness_bounds
    finite = fitness[np.isfinite(fitness)]
    assert np.all((finite >= f_low) & (finite <= f_high)), (
        f"fitness left the declared bounds {spec.fitness_bounds}: {finite.tolist()[:5]}"
    )


def check_single_compilation(task: Task, probe: TaskProbe | None = None) -> None:
    """A jittable task traces its evaluation once per input shape."""
    if not task.spec.jittable:
        return
    probe = probe or task_probe(task)
    before = task.num_traces
    for repeat_params_key, repeat_keys_key in jax.random.split(probe.keys.repeat, (2, 2)):
        fresh_params = task.random_params(repeat_params_key, probe.batch_size)
        task.evaluate(fresh_params, jax.random.split(repeat_keys_key, probe.batch_size))
    assert task.num_traces == before, (
        f"evaluate was traced {task.num_traces - before} more times for an input shape it "
        "had already compiled"
    )


def check_bad_inputs(task: Task, probe: TaskProbe | None = None) -> None:
    """Bad input (genotype size, dtype, key count, NaN or inf) raises a clear error."""
    probe = probe or task_probe(task)
    batch_size, genes = probe.batch_size, task.spec.genotype_size
    params, raw = probe.params, probe.raw
    _expect_error(
        ValueError,
        lambda: task.evaluate(jnp.zeros((batch_size, genes + 1)), raw),
        "a genotype of the wrong size",
    )
    _expect_error(
        TypeError,
        lambda: task.evaluate(jnp.zeros((batch_size, genes), jnp.int32), raw),
        "integer params",
    )
    _expect_error(ValueError, lambda: task.evaluate(params, raw[:-1]), "one key too few")
    _expect_error(
        ValueError,
        lambda: task.evaluate(params.at[1, 0].set(jnp.nan), raw),
        "NaN params",
    )
    _expect_error(
        ValueError,
        lambda: task.evaluate(params.at[0, -1].set(jnp.inf), raw),
        "inf params",
    )


def check_task(
    task: Task,
    *,
    batch_size: int = 16,
    seed: int = 0,
    rtol: float | None = None,
    atol: float | None = None,
    min_varying_fraction: float = 0.5,
    batch_of_one: bool = True,
) -> None:
    """Checks that a task honours the protocol of :mod:`uqd_envs.task`.

    Args:
        task: The task to check (use short episodes for physics tasks).
        batch_size: Batch used by the checks (at least 4).
        seed: Seed of the parameters and keys drawn by the checks.
        rtol: Relative tolerance of the batch-invariance comparisons; by default the task's
            declared ``spec.batch_invariance_rtol`` (XLA compiles one program per batch size,
            and the physics tasks' float32 rounding differs between them).
        atol: Absolute tolerance of the batch-invariance comparisons; by default the task's
            declared ``spec.batch_invariance_atol``.
        min_varying_fraction: For noisy tasks, the fraction of individuals whose sample must
            change when the keys change (of those with a declared spread, for a task with a
            ground truth, where the others must not change at all).
        batch_of_one: Whether the batch-invariance check also evaluates individuals alone, in
            a batch of one. That is a second input shape, so a jittable task compiles its
            evaluation a second time (for a physics task, as long as the rest of the check);
            the comparison at the same batch size, among other batch-mates, always runs.

    Raises:
        AssertionError: If a property does not hold.
        TypeError: If ``task`` is not a Task or ``batch_of_one`` not a bool.
    """
    if not isinstance(task, Task):
        raise TypeError(f"task must be a uqd_envs Task, got {type(task).__name__}")
    if batch_size < 4:
        raise ValueError(f"batch_size must be at least 4, got {batch_size}")
    if not isinstance(batch_of_one, bool):
        raise TypeError(f"batch_of_one must be a bool, got {batch_of_one!r}")
    check_samplers(task, batch_size=batch_size, seed=seed)
    check_simulator_shapes(task, batch_size=batch_size, seed=seed)
    probe = task_probe(task, batch_size=batch_size, seed=seed)
    check_outputs(task, probe)
    check_determinism(task, probe)
    check_clipping(task, probe)
    check_batch_invariance(task, probe, rtol=rtol, atol=atol, batch_of_one=batch_of_one)
    check_noise(task, probe, min_varying_fraction=min_varying_fraction)
    check_declared_bounds(task, probe)
    check_single_compilation(task, probe)
    check_bad_inputs(task, probe)
