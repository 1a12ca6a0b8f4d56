"""The task registry: declared specs, their factories, ``make`` and ``list_tasks``.

A :class:`Registry` maps versioned ids to a declared :class:`~uqd_envs.spec.TaskSpec` and a
factory ``factory(spec, **options) -> Task``. The package's default registry is filled in one
place, :mod:`uqd_envs.catalog`; tests and users may build fresh registries of their own.
"""

from __future__ import annotations

import collections
import dataclasses
import difflib
import inspect
from collections.abc import Callable, Iterable, Iterator, Mapping
from types import MappingProxyType
from typing import Any

from uqd_envs import plugins
from uqd_envs.spec import TaskSpec
from uqd_envs.task import Task

__all__ = ["Registry", "TaskEntry", "TaskFactory"]

TaskFactory = Callable[..., Task]
"""``factory(spec, **options) -> Task``: builds a task from its declared spec and options."""


@dataclasses.dataclass(frozen=True)
class TaskEntry:
    """One registered task: its declared spec, its factory and the factory's default options."""

    spec: TaskSpec
    factory: TaskFactory
    options: Mapping[str, Any]

    def _option_parameters(self) -> list[inspect.Parameter]:
        """The factory's keyword parameters after the spec: the task's options."""
        parameters = list(inspect.signature(self.factory).parameters.values())[1:]
        return [p for p in parameters if p.kind in (p.KEYWORD_ONLY, p.POSITIONAL_OR_KEYWORD)]

    @property
    def option_names(self) -> tuple[str, ...]:
        """The keyword options that :meth:`Registry.make` accepts for this task."""
        return tuple(p.name for p in self._option_parameters())

    def unknown_options(self, names: Iterable[Any]) -> list[str]:
        """The sorted ``names`` that are not options of this task (:attr:`option_names`)."""
        return sorted(map(str, set(names) - set(self.option_names)))

    @property
    def option_defaults(self) -> Mapping[str, Any]:
        """The options' values when :meth:`Registry.make` is not given them.

        The registered default options, and the factory's keyword defaults for the others.
        """
        defaults = {
            p.name: p.default for p in self._option_parameters() if p.default is not p.empty
        }
        return MappingProxyType({**defaults, **self.options})


class Registry:
    """A registry of uncertain QD tasks, keyed by versioned id.

    Attributes:
        max_shared_tasks: How many built jittable tasks :meth:`make` keeps to hand out again
            (the most recently made ones).
    """

    max_shared_tasks = 16

    def __init__(self, entry_point_group: str | None = None) -> None:
        """A registry, empty but for the plugins of ``entry_point_group``.

        Args:
            entry_point_group: Entry points that add tasks (see :mod:`uqd_envs.plugins`),
                loaded the first time the registry is consulted; ``None`` (a registry of one's
                own) loads none. The default registry loads ``"uqdbench.tasks"``.
        """
        self._registered: dict[str, TaskEntry] = {}
        self._entry_point_group = entry_point_group
        self._plugins_loaded = entry_point_group is None
        # (task id, options) -> (entry, task): the jittable tasks made, most recent last
        self._made: collections.OrderedDict[tuple, tuple[TaskEntry, Task]] = (
            collections.OrderedDict()
        )

    def register(self, spec: TaskSpec, factory: TaskFactory, **options: Any) -> None:
        """Registers a task.

        Args:
            spec: The declared spec; its ``id`` is the registry key.
            factory: ``factory(spec, **options) -> Task``.
            **options: Default options passed to the factory (overridable in :meth:`make`).

        Raises:
            TypeError: If ``spec`` is not a TaskSpec or ``factory`` is not callable.
            ValueError: If the id is already registered or an option is not a factory keyword.
        """
        if not isinstance(spec, TaskSpec):
            raise TypeError(f"spec must be a TaskSpec, got {type(spec).__name__}")
        if not callable(factory):
            raise TypeError(f"factory must be callable, got {type(factory).__name__}")
        if spec.id in self._registered:
            raise ValueError(f"task id {spec.id!r} is already registered")
        entry = TaskEntry(spec, factory, MappingProxyType(dict(options)))
        unknown = entry.unknown_options(options)
        if unknown:
            raise ValueError(
                f"options {unknown} are not keywords of {getattr(factory, '__name__', factory)}; "
                f"accepted: {list(entry.option_names)}"
            )
        self._registered[spec.id] = entry

    @property
    def _entries(self) -> dict[str, TaskEntry]:
        """The registered entries, the plugins' included (loaded on first use)."""
        if not self._plugins_loaded:
            self.load_plugins()
        return self._registered

    def load_plugins(self) -> list[str]:
        """Loads the installed packages' tasks (once), as the first lookup does.

        See :mod:`uqd_envs.plugins`. Returns the names of the entry points loaded. Each entry
        point's object is called with this registry and registers its tasks. One
        that raises is skipped with a :class:`~uqd_envs.plugins.PluginWarning`, and the tasks it
        registered before raising are removed.
        """
        if self._plugins_loaded:
            return []
        self._plugins_loaded = True  # before loading: a plugin may consult the registry

        def install(name: str, register_tasks: Any) -> None:
            if not callable(register_tasks):
                raise TypeError(
                    f"a {self._entry_point_group} entry point must name a callable "
                    f"register_tasks(registry), got {type(register_tasks).__name__}"
                )
            register_tasks(self)

        return plugins.load_entry_points(
            self._entry_point_group, install, lambda: set(self._registered), self.unregister
        )

    def unregister(self, task_id: str) -> TaskEntry:
        """Removes a task and returns its entry (``ValueError`` if it is not registered)."""
        entry = self.entry(task_id)
        del self._registered[task_id]
        for key in [key for key in self._made if key[0] == task_id]:
            del self._made[key]
        return entry

    def entry(self, task_id: str) -> TaskEntry:
        """The registered entry of ``task_id``.

        Raises:
            TypeError: If ``task_id`` is not a string.
            ValueError: If ``task_id`` is not registered (the message lists close matches).
        """
        if not isinstance(task_id, str):
            raise TypeError(f"task_id must be a str, got {type(task_id).__name__}")
        try:
            return self._entries[task_id]
        except KeyError:
            close = difflib.get_close_matches(task_id, list(self._entries), n=5, cutoff=0.5)
            hint = f"; did you mean {', '.join(map(repr, close))}?" if close else ""
            raise ValueError(
                f"unknown task_id {task_id!r}{hint} (uqd_envs.list_tasks() lists all "
                f"{len(self._entries)} tasks)"
            ) from None

    def spec(self, task_id: str) -> TaskSpec:
        """The declared spec of ``task_id`` (without building the task)."""
        return self.entry(task_id).spec

    def make(self, task_id: str, **overrides: Any) -> Task:
        """Builds a registered task.

        Args:
            task_id: A versioned id, for example ``"arm-v0"``.
            **overrides: Options that replace the registered defaults (see
                :attr:`TaskEntry.option_names`).

        Returns:
            The task. A jittable task is pure, so making it again with the same options (an
            option given its default value, :attr:`TaskEntry.option_defaults`, counts as left
            out) returns the same object, whose compiled programs (one per batch size, see
            :attr:`~uqd_envs.Task.stages_evaluation`) are then compiled once per process
            rather than once per call (the last :attr:`max_shared_tasks` are kept). A
            host-simulated task owns its simulator's state and is built anew each time.

        Raises:
            ValueError: If the id is unknown or an override is not an option of the task; the
                factory raises ``TypeError``/``ValueError`` for a bad option value.
        """
        entry = self.entry(task_id)
        unknown = entry.unknown_options(overrides)
        if unknown:
            raise ValueError(
                f"unknown overrides {unknown} for task {task_id!r}; accepted: "
                f"{list(entry.option_names)}"
            )
        options = {**entry.options, **overrides}
        try:
            # an option given its default value makes the task that leaving it out makes; the
            # type is in the key, since 1 == 1.0 == True would otherwise share one task
            shared = {**entry.option_defaults, **options}
            key = (task_id, tuple((k, type(v), v) for k, v in sorted(shared.items())))
            hash(key)
        except TypeError:  # an unhashable option value: nothing to share it under
            key = None
        made = self._made.get(key) if key is not None else None
        if made is not None and made[0] is entry:  # (a task registered again is built anew)
            self._made.move_to_end(key)
            return made[1]
        task = entry.factory(entry.spec, **options)
        if isinstance(task, Task) and task.spec.id == task_id:  # a pickle remakes it with this
            task._made_as = (task_id, dict(overrides))
        if key is not None and isinstance(task, Task) and task.spec.jittable:
            self._made[key] = (entry, task)
            while len(self._made) > self.max_shared_tasks:
                self._made.popitem(last=False)
        return task

    def catalogue_markdown(self) -> str:
        """The registered tasks as a markdown catalogue (``docs/tasks.md`` is this text).

        Everything comes from the declared specs and the factories' options; nothing runs.
        """

        def box(bounds) -> str:
            low, high = bounds
            return " x ".join(f"[{lo:g}, {hi:g}]" for lo, hi in zip(low, high, strict=True))

        lines = [
            "# Task catalogue",
            "",
            "Generated from the registry by `uqd tasks --markdown`; a test keeps it in sync.",
            "Every task is `evaluate(params, keys) -> (fitness, descriptor)` over float32 "
            "genotypes `(batch, genes)`, one key per individual. Genes outside their bounds are "
            "clipped to them before every evaluation, on every backend: such a genotype scores "
            "as the clipped one.",
            "",
            "| id | genes (bounds) | descriptor box | fitness bounds | QD offset | noise | "
            "episode | backends | options |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for task_id in self.list_tasks():
            entry = self._entries[task_id]
            spec = entry.spec
            low, high = spec.genotype_bounds
            fit_low, fit_high = spec.fitness_bounds
            episode = "-"
            if spec.episode_length is not None:
                episode = f"{spec.episode_length} x {spec.control_dt:g} s"
            simulation = "deterministic" if spec.deterministic_simulation else "stochastic"
            lines.append(
                f"| `{spec.id}` | {spec.genotype_size} ([{low:g}, {high:g}]) "
                f"| {box(spec.descriptor_bounds)} | [{fit_low:g}, {fit_high:g}] "
                f"| {spec.qd_offset:g} | {spec.noise!r}; {simulation} simulation "
                f"| {episode} | {', '.join(spec.backends)} "
                f"| {', '.join(f'`{n}`' for n in entry.option_names) or '-'} |"
            )
        lines += ["", "## Descriptions", ""]
        for task_id in self.list_tasks():
            lines.append(f"- `{task_id}`: {self._entries[task_id].spec.description}")
        return "\n".join(lines) + "\n"

    def list_tasks(self) -> tuple[str, ...]:
        """The registered ids, sorted."""
        return tuple(sorted(self._entries))

    def __contains__(self, task_id: object) -> bool:
        return task_id in self._entries

    def __iter__(self) -> Iterator[str]:
        return iter(self.list_tasks())

    def __len__(self) -> int:
        return len(self._entries)
