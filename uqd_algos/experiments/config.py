"""Sweep configs: a YAML or TOML grid of tasks, algorithms, sampling sizes and seeds.

A config names the grid; :func:`expand` turns it into :class:`~uqd_algos.experiments.RunSpec`
records, skipping (and reporting) the combinations an algorithm is undefined for, such as
Archive-sampling at ``S <= C * D``::

    name: smoke
    replications: 2                  # seeds 0 and 1 (or give `seeds: [...]`)
    sampling_sizes: [256, 4096]
    log_every: 5
    num_reevals: 16
    num_cells: 64
    tasks:
      arm-v0: {generations: 20}
      walker-v0: {generations: 4, options: {episode_length: 20}, sampling_sizes: [256]}
    algorithms:
      - map-elites
      - {name: deep-grid, params: {depth: 8}}
      - {name: map-elites-sampling, grid: {num_samples: [8, 32]}}   # one variant per value

A task entry may override ``generations`` (required somewhere), ``sampling_sizes``,
``log_every``, ``num_reevals``, ``num_cells`` and ``centroid_seed`` (default 0: every run of a
task shares one set of CVT centroids), and give task ``options``. An algorithm entry
is a registered name, or a mapping with ``name``, fixed ``params``, a ``grid`` of parameter
lists (their product gives the variants) and an optional ``label``.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import tomllib
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from uqd_algos.core import check_int
from uqd_algos.experiments.spec import RunSpec, _positive

__all__ = ["Sweep", "expand", "load_config"]

_TOP_LEVEL = {
    "name",
    "description",
    "replications",
    "seeds",
    "sampling_sizes",
    "generations",
    "log_every",
    "num_reevals",
    "num_cells",
    "centroid_seed",
    "tasks",
    "algorithms",
}
_PER_TASK = {
    "generations",
    "sampling_sizes",
    "log_every",
    "num_reevals",
    "num_cells",
    "centroid_seed",
    "options",
}
_PER_ALGORITHM = {"name", "params", "grid", "label"}


@dataclasses.dataclass(frozen=True, kw_only=True)
class Sweep:
    """An expanded config.

    Attributes:
        name: The config's name.
        runs: The runs, in config order (task, algorithm, sampling size, seed).
        skipped: ``(task, label, sampling size, reason)`` of the undefined combinations.
        config: The config as loaded.
    """

    name: str
    runs: tuple[RunSpec, ...]
    skipped: tuple[tuple[str, str, int, str], ...]
    config: Mapping[str, Any]


def load_config(path: str | os.PathLike) -> dict[str, Any]:
    """Reads a ``.yaml``/``.yml`` or ``.toml`` config.

    Raises:
        ValueError: For another suffix or a file that is not a mapping.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        import yaml

        try:  # safe_load: a tag such as !!python/object is an error, never code
            config = yaml.safe_load(path.read_text())
        except yaml.YAMLError as error:
            raise ValueError(
                f"config {str(path)!r} is not valid YAML: {_one_line(error)}"
            ) from None
    elif suffix == ".toml":
        try:
            config = tomllib.loads(path.read_text())
        except tomllib.TOMLDecodeError as error:
            raise ValueError(
                f"config {str(path)!r} is not valid TOML: {_one_line(error)}"
            ) from None
    else:
        raise ValueError(f"config must be a .yaml, .yml or .toml file, got {str(path)!r}")
    if not isinstance(config, dict):
        raise ValueError(f"config {str(path)!r} must be a mapping, got {type(config).__name__}")
    config.setdefault("name", path.stem)
    return config


def _one_line(error: BaseException) -> str:
    return " ".join(str(error).split())


def _int_list(where: str, value: Any, minimum: int) -> list[int]:
    """A non-empty list of ints ``>= minimum`` (not bools), or a one-line error naming it."""
    if not isinstance(value, list) or not value:
        raise ValueError(f"{where} must be a non-empty list of ints >= {minimum}, got {value!r}")
    for item in value:
        check_int(f"{where} items", item, minimum=minimum, type_error=ValueError)
    return value


def _unknown(where: str, given: Mapping, allowed: set[str]) -> None:
    unknown = sorted(set(given) - allowed)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; accepted: {sorted(allowed)}")


def _variants(entry: Any) -> list[tuple[str, dict[str, Any], str]]:
    """``(name, params, label)`` of every variant of one algorithm entry."""
    if isinstance(entry, str):
        return [(entry, {}, "")]
    if not isinstance(entry, Mapping) or "name" not in entry:
        raise ValueError(
            f"algorithms: each entry is a name or a mapping with 'name', got {entry!r}"
        )
    _unknown(f"algorithm {entry['name']!r}", entry, _PER_ALGORITHM)
    params = dict(entry.get("params") or {})
    grid = dict(entry.get("grid") or {})
    for name, values in grid.items():
        if not isinstance(values, list) or not values:
            raise ValueError(
                f"algorithm {entry['name']!r}: grid[{name!r}] must be a non-empty list, got "
                f"{values!r}"
            )
    if "label" in entry and grid:
        raise ValueError(f"algorithm {entry['name']!r}: a label names one variant, not a grid")
    combos = itertools.product(*grid.values()) if grid else [()]
    return [
        (entry["name"], {**params, **dict(zip(grid, combo, strict=True))}, entry.get("label", ""))
        for combo in combos
    ]


def _check_option_names(task_id: str, options: Any) -> None:
    """Refuses an option the task does not take before any run, as each run would fail on it.

    Only the names: the values are checked by the task's factory when a run makes it (building
    a physics task here would cost seconds per task).
    """
    import uqd_envs

    if not options:
        return
    if not isinstance(options, Mapping):
        raise ValueError(f"task {task_id!r}: 'options' must map option names to values")
    entry = uqd_envs.registry.entry(task_id)
    unknown = entry.unknown_options(options)
    if unknown:
        raise ValueError(
            f"task {task_id!r}: unknown options {unknown}; accepted: {sorted(entry.option_names)}"
        )


def expand(config: Mapping[str, Any]) -> Sweep:
    """The runs of a config (see the module docstring).

    Raises:
        ValueError: For an unknown key, task or algorithm, a missing ``generations`` or an
            empty grid; the message names the entry.
    """
    _unknown("config", config, _TOP_LEVEL)
    seeds = _seeds(config)
    if "sampling_sizes" in config:
        _int_list("config: 'sampling_sizes'", config["sampling_sizes"], 1)
    tasks = config.get("tasks")
    if not isinstance(tasks, Mapping) or not tasks:
        raise ValueError("config: 'tasks' must map task ids to their settings")
    algorithms = config.get("algorithms")
    if not isinstance(algorithms, list) or not algorithms:
        raise ValueError("config: 'algorithms' must be a non-empty list")
    variants = [variant for entry in algorithms for variant in _variants(entry)]
    runs, skipped = [], []
    for task_id, settings in tasks.items():
        task_runs, task_skipped = _task_runs(task_id, settings, config, variants, seeds)
        runs += task_runs
        skipped += task_skipped
    ids = [run.run_id for run in runs]
    if len(set(ids)) != len(ids):
        duplicated = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"config: the same run appears twice: {duplicated[:3]}")
    return Sweep(
        name=str(config.get("name", "sweep")),
        runs=tuple(runs),
        skipped=tuple(skipped),
        config=dict(config),
    )


def _seeds(config: Mapping[str, Any]) -> list[int]:
    """The config's seeds: its ``seeds``, or ``range(replications)`` (default 1)."""
    if "seeds" in config and "replications" in config:
        raise ValueError("config: give either 'seeds' or 'replications', not both")
    seeds = config.get("seeds")
    if seeds is None:
        replications = config.get("replications", 1)
        _positive("config: 'replications'", replications)
        seeds = list(range(replications))
    return _int_list("config: 'seeds'", seeds, 0)


@dataclasses.dataclass(frozen=True, kw_only=True)
class _TaskEntry:
    """One task entry of a config, over the config's top-level settings.

    Attributes:
        generations: Its runs' generations.
        sampling_sizes: Its sampling sizes (default ``[4096]``).
        options: Its task options.
        extra: The other run-spec fields it sets (``log_every``, ``num_reevals``, ``num_cells``,
            ``centroid_seed``), where set.
    """

    generations: int
    sampling_sizes: list[int]
    options: Mapping[str, Any]
    extra: dict[str, int]


def _task_entry(task_id: str, settings: Any, config: Mapping[str, Any]) -> _TaskEntry:
    """The task entry ``settings`` of ``task_id`` over ``config``'s, checked."""
    import uqd_envs

    settings = dict(settings or {})
    _unknown(f"task {task_id!r}", settings, _PER_TASK)
    uqd_envs.get_spec(task_id)  # raises for an unknown id
    _check_option_names(task_id, settings.get("options"))
    merged = {k: settings.get(k, config.get(k)) for k in _PER_TASK - {"options"}}
    if merged["generations"] is None:
        raise ValueError(f"task {task_id!r}: 'generations' is set neither here nor on top")
    sizes = merged["sampling_sizes"]
    sizes = [4096] if sizes is None else _int_list(f"task {task_id!r}: 'sampling_sizes'", sizes, 1)
    _positive(f"task {task_id!r}: 'generations'", merged["generations"], minimum=0)
    extra = {
        k: merged[k]
        for k in ("log_every", "num_reevals", "num_cells", "centroid_seed")
        if merged[k] is not None
    }
    return _TaskEntry(
        generations=merged["generations"],
        sampling_sizes=sizes,
        options=settings.get("options") or {},
        extra=extra,
    )


def _task_runs(
    task_id: str,
    settings: Any,
    config: Mapping[str, Any],
    variants: Sequence[tuple[str, dict[str, Any], str]],
    seeds: Sequence[int],
) -> tuple[list[RunSpec], list[tuple[str, str, int, str]]]:
    """The runs of one task entry, and ``(task, label, S, reason)`` of those that cannot run.

    Whether a combination can run is :func:`uqd_algos.core.runnable`'s answer.
    """
    import uqd_algos
    import uqd_envs
    from uqd_algos.core import runnable

    entry = _task_entry(task_id, settings, config)
    num_cells = entry.extra.get("num_cells", 1024)
    task_spec = uqd_envs.get_spec(task_id)
    runs, skipped = [], []
    for name, params, label in variants:
        config_object = uqd_algos.make_config(name, **params)  # raises for a bad name
        for size in entry.sampling_sizes:
            spec = RunSpec(
                task=task_id,
                algorithm=name,
                sampling_size=size,
                generations=entry.generations,
                task_options=entry.options,
                params=params,
                label=label,
                **entry.extra,
            )
            reason = runnable(config_object, task_spec, size, num_cells)
            if reason is not None:
                skipped.append((task_id, spec.label, size, reason))
                continue
            runs.extend(dataclasses.replace(spec, seed=seed) for seed in seeds)
    return runs, skipped
