"""Which task a registry-generated algorithm test runs an algorithm on, and at which sizes."""

import pytest

import uqd_algos

PREFERENCE_TASK = "direct-linear-trade-off-v0"
"""A noisy task with a declared preference, for the algorithms that take one."""

SMALL_RUN = dict(sampling_size=256, num_cells=64, num_reevals=8, log_every=2)
"""The sizes of the per-algorithm runs of ``test_algorithms.py`` and ``test_experiments.py``.

One set of sizes, so that the two files' runs of an algorithm on its task compile the same
programs (its generation, its initial insertion, the scoring): with :func:`per_algorithm`'s
grouping, one worker compiles them once for both. ``tests/algos/data/pre_composition_runs.npz``
holds runs at these sizes.
"""


PYRIBS_GROUP = "pyribs-cma-es"
"""The xdist group of the tests that run pyribs's CMA-ES (``test_external.py``, the pyribs
tutorial): numba compiles its update in each process, 5-10 s, without an on-disk cache; in one
worker it is compiled once."""


def needs_preference(name: str) -> bool:
    """Whether the registered algorithm ``name`` takes the task's preference (Weighted, Delta)."""
    return getattr(uqd_algos.make_config(name), "needs_task_preference", False)


def task_for(name: str) -> str:
    """The noisy Arm, or :data:`PREFERENCE_TASK` for an algorithm the Arm would refuse."""
    return PREFERENCE_TASK if needs_preference(name) else "arm-v0"


def per_algorithm() -> list:
    """Every registered algorithm as a test parameter, grouped on one xdist worker by name.

    The tests of one algorithm at :data:`SMALL_RUN`'s sizes, in whichever file, then run in one
    process, which compiles the algorithm's programs once (``--dist loadgroup``, see
    ``pyproject.toml``).
    """
    return [
        pytest.param(name, marks=pytest.mark.xdist_group(f"algorithm-{name}"))
        for name in uqd_algos.list_algorithms()
    ]
