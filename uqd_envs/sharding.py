"""Spreading a batch of evaluations over the local devices.

XLA runs a program on one device, and on a CPU one device is about one core: a batch of Brax
episodes on a 2-core machine runs about 2.3x faster split over two CPU devices than on one
(``benchmarks/bench_physics.py --cpu-devices``). With several local devices (GPUs, or CPU devices
made by :func:`use_cpu_cores`), :meth:`Task.evaluate <uqd_envs.Task.evaluate>`, the runner's
evaluations and :func:`uqd_envs.metrics.reevaluate` shard the batch (the leading axis) across
them: each device simulates its own rows. With one device nothing changes.

A batch whose size the device count does not divide runs on the default device, unsharded. Every
individual's computation is independent of the others, so sharding changes which device computes
a row, not its result (``tests/envs/test_sharding.py`` checks this in a 2-device process), except
on the Brax physics tasks: each device runs a smaller batch, which XLA compiles to other float32
rounding, so a row may differ within the task's declared batch-invariance tolerance
(``spec.batch_invariance_rtol``/``atol``, docs/methodology.md: Batch invariance), and a run on
another device count may differ by that much, and more as the simulation integrates it.

A task made with ``Task(..., shards_on_cpu=False)`` is not sharded over CPU devices (GPUs still
shard it): the Brax ``generalized`` and ``mjx`` pipelines. Their physics calls batched LAPACK
kernels (Cholesky, triangular solves), and with jax/jaxlib 0.10.2 two CPU devices running those
at the same time stall once a device's batch reaches a few hundred rows: the devices wait on each
other's work with the thread pool idle, at ~5% CPU, for minutes. A standalone reproduction is
``jnp.linalg.cholesky`` of a ``(2048, 9, 9)`` batch sharded over 2 CPU devices, called a few
hundred times (1 device: 3.5 s for 2000 calls; 2 devices: stalled past 25 s).

JAX makes one CPU device unless told otherwise, before its first computation::

    import uqd_envs
    uqd_envs.sharding.use_cpu_cores()    # first thing: one CPU device per core

The ``uqd`` command line does this for its single-process commands; sweep workers keep one
device each, since the workers already occupy the cores.
"""

from __future__ import annotations

import functools
import os
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from uqd_envs import validation

__all__ = ["batch_sharding", "device_names", "gather", "shard_batch", "use_cpu_cores"]

_AXIS = "batch"


def use_cpu_cores(count: int | None = None) -> int:
    """Makes JAX's CPU backend ``count`` devices (default: one per CPU core).

    It must run before JAX's first computation in the process (JAX fixes its devices then). It
    affects the CPU backend only; on a GPU machine the GPUs are the devices.

    Args:
        count: CPU devices; ``None`` is ``os.cpu_count()``.

    Returns:
        The number of CPU devices JAX will use.

    Raises:
        ValueError: If ``count`` is not a positive int.
        RuntimeError: If JAX has already started with a different number of CPU devices.
    """
    if count is None:
        count = os.cpu_count() or 1
    count = validation.check_int("count", count)
    if jax.config.jax_num_cpu_devices == count:
        return count
    try:
        jax.config.update("jax_num_cpu_devices", count)
    except RuntimeError as error:  # JAX has started: fine if it has the devices asked for
        if len(jax.devices("cpu")) == count:
            return count
        raise RuntimeError(
            f"use_cpu_cores({count}) must run before JAX's first computation in this process; "
            f"JAX has already started with {len(jax.devices('cpu'))} CPU device(s)"
        ) from error
    return count


@functools.lru_cache(maxsize=8)
def _mesh(devices: tuple) -> Mesh:
    return Mesh(np.asarray(devices, dtype=object), (_AXIS,))


def batch_sharding(batch_size: int, *, on_cpu: bool = True) -> NamedSharding | None:
    """The sharding of a ``(batch_size, ...)`` array over the local devices, or ``None``.

    ``None`` when there is one local device, when the device count does not divide
    ``batch_size``, or when the devices are CPUs and ``on_cpu`` is false (a task's
    ``shards_on_cpu``: see the module docstring).
    """
    devices = jax.local_devices()
    if len(devices) < 2 or batch_size % len(devices):
        return None
    if not on_cpu and devices[0].platform == "cpu":
        return None
    return NamedSharding(_mesh(tuple(devices)), PartitionSpec(_AXIS))


def shard_batch(*arrays: Any, on_cpu: bool = True) -> tuple[Any, ...]:
    """The arrays (all of one leading size) placed along their leading axis over the devices.

    Unchanged where :func:`batch_sharding` gives ``None``.
    """
    sharding = batch_sharding(arrays[0].shape[0], on_cpu=on_cpu)
    if sharding is None:
        return arrays
    return tuple(jax.device_put(array, sharding) for array in arrays)


def gather(*arrays: Any) -> tuple[Any, ...]:
    """The arrays on the default device (for stages compiled for one device)."""
    device = jax.local_devices()[0]
    return tuple(jax.device_put(array, device) for array in arrays)


def device_names() -> list[str]:
    """The local devices, as ``"platform:id"`` (for a run's provenance)."""
    return [f"{device.platform}:{device.id}" for device in jax.local_devices()]
