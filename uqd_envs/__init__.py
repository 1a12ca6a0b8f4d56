"""uqd_envs: uncertain Quality-Diversity tasks and the metrics that score any QD archive.

Quick use::

    import jax, uqd_envs

    task = uqd_envs.make("arm-v0")
    params = task.init_params(jax.random.key(0), 128)          # (128, 8) float32
    keys = jax.random.split(jax.random.key(1), 128)            # one key per individual
    fitness, descriptor = task.evaluate(params, keys)          # (128,), (128, 2)

Public surface: :func:`make`, :func:`list_tasks`, :func:`register`, :func:`get_spec`,
:class:`Task`, :class:`TaskSpec`, :class:`Registry`, and the submodules :mod:`archive`,
:mod:`compiled` (a long-lived process's compiled programs), :mod:`metrics`, :mod:`noise`,
:mod:`policies`, :mod:`sharding` (every core of a CPU) and :mod:`testing`.
"""

import os
import sys
from typing import Any

if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
    # headless rgb_array rendering of the Gymnasium environments (read when mujoco is imported)
    os.environ.setdefault("MUJOCO_GL", "egl")

from uqd_envs import archive, compiled, metrics, noise, plugins, policies, sharding
from uqd_envs.catalog import register_builtin_tasks
from uqd_envs.registry import Registry, TaskFactory
from uqd_envs.rollout import genotype_policy, rollout
from uqd_envs.spec import TaskSpec
from uqd_envs.task import GroundTruth, Task

__all__ = [
    "Registry",
    "GroundTruth",
    "Task",
    "TaskFactory",
    "TaskSpec",
    "archive",
    "compiled",
    "genotype_policy",
    "get_spec",
    "list_tasks",
    "make",
    "metrics",
    "noise",
    "plugins",
    "policies",
    "register",
    "registry",
    "rollout",
    "sharding",
]

__version__ = "0.1.0"

registry: Registry = register_builtin_tasks(Registry(entry_point_group=plugins.TASKS_GROUP))
"""The default registry, filled by :mod:`uqd_envs.catalog` and the installed packages' plugins
(:mod:`uqd_envs.plugins`)."""

from uqd_envs.gymnasium_envs import register_gymnasium_envs  # noqa: E402

register_gymnasium_envs()


def make(task_id: str, **overrides: Any) -> Task:
    """Builds a registered task, for example ``make("arm-v0")`` (see :meth:`Registry.make`)."""
    return registry.make(task_id, **overrides)


def list_tasks() -> tuple[str, ...]:
    """The ids of the registered tasks, sorted."""
    return registry.list_tasks()


def get_spec(task_id: str) -> TaskSpec:
    """The declared spec of a registered task, without building it."""
    return registry.spec(task_id)


def register(spec: TaskSpec, factory: TaskFactory, **options: Any) -> None:
    """Registers a task in the default registry (see :meth:`Registry.register`)."""
    registry.register(spec, factory, **options)
