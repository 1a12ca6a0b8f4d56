"""Which task a registry-generated algorithm test runs an algorithm on."""

import uqd_algos

PREFERENCE_TASK = "direct-linear-trade-off-v0"
"""A noisy task with a declared preference, for the algorithms that take one."""


def needs_preference(name: str) -> bool:
    """Whether the registered algorithm ``name`` takes the task's preference (Weighted, Delta)."""
    return getattr(uqd_algos.make_config(name), "needs_task_preference", False)


def task_for(name: str) -> str:
    """The noisy Arm, or :data:`PREFERENCE_TASK` for an algorithm the Arm would refuse."""
    return PREFERENCE_TASK if needs_preference(name) else "arm-v0"
