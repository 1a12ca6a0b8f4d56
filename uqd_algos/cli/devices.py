"""``--cpu-devices``: the CPU devices a single-process command shards its evaluations over."""

from __future__ import annotations

import argparse
import os

__all__ = ["usable_cpus", "use_cpu_devices"]


def usable_cpus() -> int:
    """The CPU cores this process may run on (its affinity mask, where the OS has one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def use_cpu_devices(args: argparse.Namespace, default: bool) -> None:
    """One CPU device per core (or ``--cpu-devices``) for the single-process commands.

    ``default``: apply the one-per-core default (the ``uqd`` executable); otherwise only an
    explicit ``--cpu-devices``, so that :func:`~uqd_algos.cli.main` called from Python leaves
    the process's JAX devices alone. ``uqd sweep`` keeps one device per run whatever its
    executor, so that a sweep's results do not depend on ``--workers`` (sharded re-evaluation
    statistics can differ in the last float32 bit from unsharded ones).

    Raises:
        ValueError: If ``--cpu-devices`` is below 1 or above the usable cores.
    """
    import warnings

    from uqd_envs import sharding

    count = getattr(args, "cpu_devices", None)
    if count is not None and count < 1:
        raise ValueError(f"--cpu-devices must be a positive int, got {count}")
    usable = usable_cpus()
    if count is not None and count > usable:
        # a CPU device is a share of the cores: more devices than cores shard a batch into
        # pieces that wait for a core, and a batch they do not divide is not sharded at all
        raise ValueError(
            f"--cpu-devices must be at most the {usable} CPU core(s) this process may use, "
            f"got {count}"
        )
    if count is None and not (default and hasattr(args, "cpu_devices")):
        return
    try:
        sharding.use_cpu_cores(count)
    except RuntimeError as error:  # JAX already runs in this process: keep its devices
        if count is not None:
            warnings.warn(f"--cpu-devices ignored: {error}", RuntimeWarning, stacklevel=2)
