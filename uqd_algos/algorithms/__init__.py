"""The reference algorithms, one module each, and their registry by name.

| name | config | paper defaults |
|---|---|---|
| ``map-elites`` | :class:`MapElitesConfig` | Iso+LineDD (0.005, 0.05) |
| ``map-elites-random`` | :class:`MapElitesConfig` | ``emitter="random"`` |
| ``map-elites-sampling`` | :class:`MapElitesConfig` | ``num_samples=32`` |
| ``deep-grid`` | :class:`DeepGridConfig` | ``depth=32`` |
| ``deep-grid-sampling`` | :class:`DeepGridConfig` | ``depth=32, num_samples=8`` |
| ``archive-sampling`` | :class:`ArchiveSamplingConfig` | ``depth=2`` |
| ``parallel-adaptive-sampling`` | :class:`ParallelAdaptiveSamplingConfig` | ``depth=2`` |
| ``adaptive-sampling`` | :class:`AdaptiveSamplingConfig` | ``depth=10`` (Justesen et al. 2019) |
| ``extract-map-elites`` | :class:`ExtractMapElitesConfig` | ``depth=8, num_samples=2`` |
| ``map-elites-low-spread`` | :class:`MapElitesLowSpreadConfig` | ``num_samples=32`` |
| ``map-elites-sampling-reprod`` | :class:`MapElitesReproducibilityConfig` | ``rule="reprod"`` |
| ``map-elites-weighted`` | :class:`MapElitesReproducibilityConfig` | ``rule="weighted"`` |
| ``map-elites-delta`` | :class:`MapElitesReproducibilityConfig` | ``rule="delta"`` |
| ``archive-sampling-reprod`` | :class:`ArchiveSamplingReproducibilityConfig` | ``"reprod"`` |
| ``archive-sampling-weighted`` | :class:`ArchiveSamplingReproducibilityConfig` | ``"weighted"`` |
| ``archive-sampling-delta`` | :class:`ArchiveSamplingReproducibilityConfig` | ``"delta"`` |
| ``mome-r`` | :class:`MomeReproducibilityConfig` | ``front_size=50, num_samples=32`` |

The last seven order by reproducibility or trade it against fitness: they take the task's
preference ``(delta_f, delta_r)`` (Weighted, Delta and MOME-R's preference projection refuse a
task without one). The MAP-Elites ones and MOME-R evaluate each offspring ``num_samples=32``
times, the Archive-sampling ones ``num_samples=2`` with ``depth=2``.

Every algorithm but Adaptive-sampling (sequential) is a :class:`~uqd_algos.compose.Composition`
of modules; its config's ``composition`` property declares it.
"""

from __future__ import annotations

import dataclasses
import difflib
from typing import TYPE_CHECKING, Any

from uqd_algos.algorithms.adaptive_sampling import AdaptiveSamplingConfig
from uqd_algos.algorithms.archive_sampling import ArchiveSamplingConfig
from uqd_algos.algorithms.archive_sampling_reproducibility import (
    ArchiveSamplingReproducibilityConfig,
)
from uqd_algos.algorithms.deep_grid import DeepGridConfig
from uqd_algos.algorithms.extract_map_elites import ExtractMapElitesConfig
from uqd_algos.algorithms.map_elites import MapElitesConfig
from uqd_algos.algorithms.map_elites_low_spread import MapElitesLowSpreadConfig
from uqd_algos.algorithms.map_elites_reproducibility import MapElitesReproducibilityConfig
from uqd_algos.algorithms.mome_reproducibility import MomeReproducibilityConfig
from uqd_algos.algorithms.parallel_adaptive_sampling import ParallelAdaptiveSamplingConfig
from uqd_algos.core import AlgorithmConfig
from uqd_envs import plugins

if TYPE_CHECKING:
    from uqd_algos.external import ExternalConfig

__all__ = [
    "ALGORITHMS",
    "AdaptiveSamplingConfig",
    "ArchiveSamplingConfig",
    "ArchiveSamplingReproducibilityConfig",
    "DeepGridConfig",
    "ExtractMapElitesConfig",
    "MapElitesConfig",
    "MapElitesLowSpreadConfig",
    "MapElitesReproducibilityConfig",
    "MomeReproducibilityConfig",
    "ParallelAdaptiveSamplingConfig",
    "list_algorithms",
    "make_config",
    "register",
]

ALGORITHMS: dict[str, AlgorithmConfig] = {
    "map-elites": MapElitesConfig(),
    "map-elites-random": MapElitesConfig(emitter="random"),
    "map-elites-sampling": MapElitesConfig(num_samples=32),
    "deep-grid": DeepGridConfig(depth=32),
    "deep-grid-sampling": DeepGridConfig(depth=32, num_samples=8),
    "archive-sampling": ArchiveSamplingConfig(depth=2),
    "parallel-adaptive-sampling": ParallelAdaptiveSamplingConfig(depth=2),
    "adaptive-sampling": AdaptiveSamplingConfig(depth=10),
    "extract-map-elites": ExtractMapElitesConfig(),
    "map-elites-low-spread": MapElitesLowSpreadConfig(),
    "map-elites-sampling-reprod": MapElitesReproducibilityConfig(rule="reprod"),
    "map-elites-weighted": MapElitesReproducibilityConfig(rule="weighted"),
    "map-elites-delta": MapElitesReproducibilityConfig(rule="delta"),
    "archive-sampling-reprod": ArchiveSamplingReproducibilityConfig(rule="reprod"),
    "archive-sampling-weighted": ArchiveSamplingReproducibilityConfig(rule="weighted"),
    "archive-sampling-delta": ArchiveSamplingReproducibilityConfig(rule="delta"),
    "mome-r": MomeReproducibilityConfig(),
}
"""The registered algorithms with their published defaults (docs/methodology.md: Algorithms)."""


_plugins_loaded = False


def _load_plugins() -> None:
    """Registers the algorithms of the installed packages' entry points, once per process."""
    global _plugins_loaded
    if _plugins_loaded:
        return
    _plugins_loaded = True  # before loading: a plugin may list the registry

    def install(name: str, provided: Any) -> None:
        from uqd_algos.external import ExternalConfig

        config = provided
        if isinstance(provided, type) or (
            callable(provided) and not isinstance(provided, AlgorithmConfig | ExternalConfig)
        ):
            config = provided()  # a config class with defaults, or a function making one
        register(name, config)

    plugins.load_entry_points(
        plugins.ALGORITHMS_GROUP, install, lambda: set(ALGORITHMS), ALGORITHMS.pop
    )


def register(name: str, config: AlgorithmConfig | ExternalConfig) -> None:
    """Registers an algorithm under ``name``, for :func:`make_config`, ``uqd`` and sweep configs.

    The in-process twin of the ``uqdbench.algorithms`` entry points (:mod:`uqd_envs.plugins`),
    beside :func:`uqd_envs.register` for tasks. A sweep's workers are separate processes: an
    algorithm registered in the driver's process only is unknown there, so a package's entry
    point is the way to give a sweep an algorithm of one's own.

    Args:
        name: The registry name; ``config.name`` must be the same (results are recorded under
            it).
        config: An :class:`~uqd_algos.AlgorithmConfig` (a frozen dataclass with ``name``,
            ``budget`` and ``build``, as the built-in ones are) or a foreign algorithm's
            (:mod:`uqd_algos.external`).

    Raises:
        TypeError: If ``name`` is not a string or ``config`` is not an algorithm config.
        ValueError: If the name is empty, taken, or not the config's own name.
    """
    if not isinstance(name, str):
        raise TypeError(f"name must be a str, got {type(name).__name__}")
    if not name or name != name.strip() or "/" in name:
        raise ValueError(f"name must be a non-empty name without slashes or padding, got {name!r}")
    from uqd_algos.external import ExternalConfig

    if isinstance(config, type) or not isinstance(config, AlgorithmConfig | ExternalConfig):
        raise TypeError(
            "config must be an algorithm config (with name, budget(sampling_size, num_cells) "
            f"and build(problem)), got {type(config).__name__}"
        )
    _load_plugins()
    if name in ALGORITHMS:
        raise ValueError(f"algorithm {name!r} is already registered")
    if config.name != name:
        raise ValueError(
            f"config.name is {config.name!r}, not the name {name!r} it is registered under"
        )
    ALGORITHMS[name] = config


def list_algorithms() -> tuple[str, ...]:
    """The registered algorithm names: the built-in ones, then the registered and plugins'.

    The built-in ones come in the order of :data:`ALGORITHMS` (the paper's seven and
    Adaptive-sampling, then the newer), then those of :func:`register` and of the installed
    packages' ``uqdbench.algorithms`` entry points.
    """
    _load_plugins()
    return tuple(ALGORITHMS)


def make_config(name: str, **overrides: Any) -> AlgorithmConfig:
    """The config of a registered algorithm, with optional parameter overrides.

    Raises:
        TypeError: If ``name`` is not a string.
        ValueError: If the name is unknown (the message lists close matches) or an override is
            not a parameter of the algorithm; the config raises for a bad value.
    """
    if not isinstance(name, str):
        raise TypeError(f"algorithm must be a str, got {type(name).__name__}")
    _load_plugins()
    if name not in ALGORITHMS:
        close = difflib.get_close_matches(name, list(ALGORITHMS), n=3, cutoff=0.5)
        hint = f"; did you mean {', '.join(map(repr, close))}?" if close else ""
        raise ValueError(f"unknown algorithm {name!r}{hint} (known: {', '.join(ALGORITHMS)})")
    default = ALGORITHMS[name]
    if not overrides:
        return default
    if not dataclasses.is_dataclass(default):
        raise ValueError(f"algorithm {name!r} takes no parameters (its config is not a dataclass)")
    fields = {f.name for f in dataclasses.fields(default)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(
            f"unknown parameters {unknown} for algorithm {name!r}; accepted: {sorted(fields)}"
        )
    return dataclasses.replace(default, **overrides)
