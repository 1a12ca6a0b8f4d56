"""Run specs: one run of the protocol as a pure, picklable, hashable record.

A :class:`RunSpec` holds everything a run depends on (task and its options, algorithm and its
parameters, sampling size, generations, seed, log period, M, cells) and nothing else, so that
it can be shipped to a worker process or a Ray task, stored as JSON next to the results, and
named by a stable :attr:`RunSpec.run_id`.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
from collections.abc import Mapping
from typing import Any

from uqd_algos.core import check_int

__all__ = ["RunSpec", "run_key"]

_SCALARS = (bool, int, float, str)


def _frozen_items(name: str, mapping: Any) -> tuple[tuple[str, Any], ...]:
    if mapping is None:
        return ()
    is_pairs = isinstance(mapping, tuple) and all(
        isinstance(item, tuple) and len(item) == 2 for item in mapping
    )
    if is_pairs:  # the frozen form itself
        mapping = dict(mapping)
    if not isinstance(mapping, Mapping):
        raise TypeError(f"{name} must be a mapping, got {type(mapping).__name__}")
    items = []
    for key, value in sorted(mapping.items()):
        if not isinstance(key, str):
            raise TypeError(f"{name}: keys must be str, got {key!r}")
        if isinstance(value, list):
            value = tuple(value)
        if not isinstance(value, _SCALARS) and not (
            isinstance(value, tuple) and all(isinstance(v, _SCALARS) for v in value)
        ):
            raise TypeError(
                f"{name}[{key!r}] must be a bool, int, float, str or a list of them, got "
                f"{type(value).__name__}"
            )
        items.append((key, value))
    return tuple(items)


def _path_safe(text: str) -> str:
    """``text`` with every character but letters, digits, ``-_.`` replaced, no leading dot."""
    safe = "".join(c if c.isascii() and (c.isalnum() or c in "-_.") else "_" for c in text)
    return "_" + safe[1:] if safe.startswith(".") else safe


def _positive(name: str, value: Any, minimum: int = 1) -> None:
    check_int(name, value, minimum=minimum, type_error=ValueError)


@dataclasses.dataclass(frozen=True, kw_only=True)
class RunSpec:
    """One run: a task, an algorithm, a sampling size and a seed.

    Attributes:
        task: A registered task id, for example ``"arm-v0"``.
        algorithm: A registered algorithm name, for example ``"archive-sampling"``.
        sampling_size: ``S``, evaluations per generation.
        generations: Generations after the initial population.
        seed: The run's seed; its key is :func:`run_key` of the seed, task, label and
            sampling size.
        task_options: Overrides of the task's options (``episode_length``, ``pipeline``,
            ``backend``...), as sorted ``(name, value)`` pairs; give a dict, it is frozen.
        params: Overrides of the algorithm's paper defaults (``num_samples``, ``depth``...),
            frozen the same way.
        label: The name the analysis shows (default: the algorithm name, with its overrides).
        log_every: Generations between log points (and checkpoints).
        num_reevals: ``M`` of the corrected metrics.
        num_cells: CVT cells of the archive.
        centroid_seed: Seed of the CVT centroids. Every run of a sweep shares it by default, so
            all runs of a task share one archive geometry: the per-cell ``V_max`` of the
            Reproducibility-Score and the archive plots compare like cells.
    """

    task: str
    algorithm: str
    sampling_size: int
    generations: int
    seed: int = 0
    task_options: tuple[tuple[str, Any], ...] = ()
    params: tuple[tuple[str, Any], ...] = ()
    label: str = ""
    log_every: int = 50
    num_reevals: int = 512
    num_cells: int = 1024
    centroid_seed: int = 0

    def __post_init__(self) -> None:
        for name in ("task", "algorithm", "label"):
            if not isinstance(getattr(self, name), str):
                raise TypeError(f"{name} must be a str, got {type(getattr(self, name)).__name__}")
        _positive("sampling_size", self.sampling_size)
        _positive("generations", self.generations, minimum=0)
        _positive("seed", self.seed, minimum=0)
        _positive("log_every", self.log_every)
        _positive("num_reevals", self.num_reevals)
        _positive("num_cells", self.num_cells)
        _positive("centroid_seed", self.centroid_seed, minimum=0)
        object.__setattr__(self, "task_options", _frozen_items("task_options", self.task_options))
        object.__setattr__(self, "params", _frozen_items("params", self.params))
        if not self.label:
            suffix = ",".join(f"{k}={v}" for k, v in self.params)
            object.__setattr__(
                self, "label", f"{self.algorithm}[{suffix}]" if suffix else self.algorithm
            )

    @property
    def run_id(self) -> str:
        """A stable, readable directory name: task, label, S, seed and a hash of the rest.

        Every field is reduced to letters, digits, ``-``, ``_`` and ``.`` and may not start with
        a dot, so the id is one plain path component inside the store whatever the task id or
        label says (``../../x`` becomes ``_._.._x``).
        """
        digest = hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()
        task, label = _path_safe(self.task), _path_safe(self.label)
        return f"{task}__{label}__S{self.sampling_size}__seed{self.seed}__{digest[:8]}"

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready dict (options and parameters as dicts)."""
        record = dataclasses.asdict(self)
        record["task_options"] = {
            k: list(v) if isinstance(v, tuple) else v for k, v in self.task_options
        }
        record["params"] = {k: list(v) if isinstance(v, tuple) else v for k, v in self.params}
        return record

    @classmethod
    def from_dict(cls, record: Mapping[str, Any]) -> RunSpec:
        """The inverse of :meth:`to_dict`.

        Raises:
            ValueError: If ``record`` has fields a run spec does not.
        """
        fields = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(record) - fields)
        if unknown:
            raise ValueError(f"unknown run-spec fields {unknown}; accepted: {sorted(fields)}")
        return cls(**record)

    def make_task(self):
        """The task with its option overrides (one object per spec and process, cached)."""
        return _make_task(self.task, self.task_options)

    def make_config(self):
        """The algorithm's config with its parameter overrides."""
        import uqd_algos

        return uqd_algos.make_config(self.algorithm, **dict(self.params))

    def key(self):
        """The run's PRNG key (see :func:`run_key`)."""
        return run_key(self.seed, self.task, self.label, self.sampling_size)


def run_key(seed: int, task: str, label: str, sampling_size: int):
    """The PRNG key of a run: ``seed``'s key folded with a stable hash of its other identifiers.

    ``fold_in(jax.random.key(seed), h)``, ``h`` the first 31 bits of the SHA-256 of
    ``[task, label, sampling_size]`` as JSON. The runs of two algorithms (or two sampling sizes,
    or two tasks) at one seed thus draw independent initial populations, variations and metric
    samples, as the unpaired rank-sum tests of the report assume; the same run always draws the
    same keys. The archive geometry is not drawn from it: a sweep's runs share their CVT
    centroids through ``centroid_seed`` (the per-cell ``V_max`` of the Reproducibility-Score
    compares like cells).

    Args:
        seed: The replication's seed, ``>= 0``.
        task: The task id.
        label: The algorithm's label (its name, with its parameter overrides).
        sampling_size: ``S``.
    """
    import jax

    text = json.dumps([task, label, sampling_size])
    stream = int.from_bytes(hashlib.sha256(text.encode()).digest()[:4], "little") & 0x7FFFFFFF
    return jax.random.fold_in(jax.random.key(seed), stream)


def _make_task(task_id: str, options: tuple[tuple[str, Any], ...]):
    import uqd_envs

    cache_key = (task_id, options)
    if cache_key not in _TASKS:
        _TASKS[cache_key] = uqd_envs.make(task_id, **dict(options))
    return _TASKS[cache_key]


_TASKS: dict[tuple, Any] = {}
