"""The default registry: the built-in tasks (:mod:`uqd_envs.catalog`) and the plugins' tasks.

:mod:`uqd_envs` re-exports everything here (``uqd_envs.make``, ``uqd_envs.registry``...); the
package's own modules import this module, never the package root.
"""

from __future__ import annotations

from typing import Any

from uqd_envs import plugins
from uqd_envs.catalog import register_builtin_tasks
from uqd_envs.registry import Registry, TaskFactory
from uqd_envs.spec import TaskSpec
from uqd_envs.task import Task

__all__ = ["get_spec", "list_tasks", "make", "register", "registry"]

registry: Registry = register_builtin_tasks(Registry(entry_point_group=plugins.TASKS_GROUP))
"""The default registry, filled by :mod:`uqd_envs.catalog` and the installed packages' plugins
(:mod:`uqd_envs.plugins`)."""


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
