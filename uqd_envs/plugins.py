"""Tasks and algorithms from installed packages: the ``uqdbench.*`` entry points.

A package adds tasks and algorithms to the registries by declaring entry points in its
``pyproject.toml``::

    [project.entry-points."uqdbench.tasks"]
    my-tasks = "my_package.tasks:register_tasks"        # register_tasks(registry) -> None

    [project.entry-points."uqdbench.algorithms"]
    my-algorithm = "my_package.algorithms:MY_CONFIG"     # a config, or a callable returning one

The entry points of a group are loaded once per process, when its registry is first consulted
(:func:`uqd_envs.list_tasks`, :func:`uqd_envs.make`, :func:`uqd_algos.list_algorithms`,
:func:`uqd_algos.make_config`...), so that ``uqd tasks``, ``uqd algorithms``, sweep configs and
the workers of a sweep see them. A plugin that fails to load, or registers something invalid,
is skipped with a :class:`PluginWarning` naming it and its package (a plugin that calls
``sys.exit()`` too: only a ``KeyboardInterrupt`` goes through); whatever it registered before
failing is taken out again, so the registry stays as it was. See ``docs/plugins.md``.
"""

from __future__ import annotations

import importlib.metadata
import warnings
from collections.abc import Callable
from typing import Any

__all__ = ["ALGORITHMS_GROUP", "TASKS_GROUP", "PluginWarning", "load_entry_points"]

TASKS_GROUP = "uqdbench.tasks"
"""Entry points whose object is a callable ``register_tasks(registry)``."""

ALGORITHMS_GROUP = "uqdbench.algorithms"
"""Entry points named after an algorithm, whose object is its config (or makes it)."""


class PluginWarning(UserWarning):
    """A plugin (an entry point of an installed package) failed to load and was skipped."""


def _package(entry_point: importlib.metadata.EntryPoint) -> str:
    dist = getattr(entry_point, "dist", None)
    return dist.name if dist is not None else "an unknown package"


def load_entry_points(
    group: str,
    install: Callable[[str, Any], None],
    registered: Callable[[], set[str]],
    remove: Callable[[str], None],
) -> list[str]:
    """Loads every entry point of ``group`` and installs it, skipping the broken ones.

    Args:
        group: The entry-point group, :data:`TASKS_GROUP` or :data:`ALGORITHMS_GROUP`.
        install: ``install(name, loaded_object)``: registers what the entry point provides;
            raises if it is invalid.
        registered: The names registered now.
        remove: Takes one name out again (for what a failed plugin registered).

    Returns:
        The names of the entry points installed.
    """
    installed = []
    for entry_point in importlib.metadata.entry_points(group=group):
        before = registered()
        try:
            install(entry_point.name, entry_point.load())
        except KeyboardInterrupt:  # the user's, not the plugin's
            raise
        except BaseException as error:  # a plugin's fault (sys.exit too) must never break us
            for name in registered() - before:
                remove(name)
            if isinstance(error, SystemExit):
                reason = f"it called sys.exit({error.code!r})"
            else:
                reason = f"{type(error).__name__}: {error}"
            warnings.warn(
                f"uqdbench plugin {entry_point.name!r} ({group} = {entry_point.value!r}) of "
                f"package {_package(entry_point)!r} failed to load and is skipped: {reason}",
                PluginWarning,
                stacklevel=2,
            )
        else:
            installed.append(entry_point.name)
    return installed
