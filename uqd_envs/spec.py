"""Declared task metadata: the frozen :class:`TaskSpec` record.

Every task is described by one spec, declared by hand in :mod:`uqd_envs.catalog`. Nothing in a
spec is computed by running the task: it is what metrics, algorithms and the conformance checks
rely on (genotype layout and bounds, the CVT box, the QD offset, the noise model).
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Literal

from uqd_envs import validation
from uqd_envs.noise import NoiseModel

__all__ = ["BATCH_INVARIANCE_STEPS", "TaskSpec", "check_preference"]

BATCH_INVARIANCE_STEPS = 20
"""The episode length up to which a physics task's declared batch-invariance tolerance holds."""

_ID_PATTERN = re.compile(r"[a-z0-9]+(?:-[a-z0-9]+)*-v(\d+)")  # the whole id (re.fullmatch)

InitSampler = Literal["uniform", "half-normal", "mlp-lecun-uniform"]


def check_preference(name: str, value: object) -> tuple[float, float]:
    """``value`` as a ``(delta_f, delta_r)`` pair of finite numbers ``>= 0``, not both 0.

    Raises:
        TypeError: If ``value`` is not a pair of numbers.
        ValueError: If a value is negative, not finite, or both are 0.
    """
    if isinstance(value, str | bytes) or not hasattr(value, "__len__") or len(value) != 2:
        raise TypeError(f"{name} must be a pair (delta_f, delta_r) of numbers, got {value!r}")
    if any(isinstance(v, bool) or not isinstance(v, int | float) for v in value):
        raise TypeError(f"{name} must be a pair (delta_f, delta_r) of numbers, got {value!r}")
    delta_f, delta_r = (float(v) for v in value)
    if not (math.isfinite(delta_f) and math.isfinite(delta_r)) or min(delta_f, delta_r) < 0:
        raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
    if delta_f == delta_r == 0:
        raise ValueError(f"{name} must not be (0, 0), got {value!r}")
    return delta_f, delta_r


@dataclasses.dataclass(frozen=True, kw_only=True)
class TaskSpec:
    """The declared, versioned description of one uncertain QD task.

    Attributes:
        id: Versioned task id, lower-case words joined by ``-`` and ending in ``-vN``
            (for example ``"arm-v0"``).
        genotype_size: Number of genes ``G`` of the flat float32 genotype ``(batch, G)``.
        genotype_bounds: ``(low, high)`` of every gene, used by the uniform random emitter;
            every evaluation clips the genes to them first, so that a genotype outside them
            scores as the clipped one (:mod:`uqd_envs.task`).
        init_bounds: ``(low, high)`` of the uniform initial-population sampler (for
            ``init_sampler="uniform"``), inside ``genotype_bounds``.
        init_sampler: How :meth:`Task.init_params` draws the initial population: ``"uniform"``
            in ``init_bounds``, ``"half-normal"`` (``|N(0, init_std^2)|`` per gene, clipped to
            ``init_bounds``) or ``"mlp-lecun-uniform"`` (lecun-uniform weights, zero biases).
        init_std: The std of the ``"half-normal"`` sampler.
        descriptor_size: Descriptor dimension ``d``.
        descriptor_bounds: ``(low, high)`` per descriptor dimension, each a tuple of length
            ``d``: the box in which CVT centroids are drawn. Noisy descriptors may leave it.
        fitness_bounds: ``(low, high)`` of the noiseless fitness (maximised).
        qd_offset: Added to the fitness of every filled cell in the QD-Score, so that each filled
            cell contributes a non-negative amount: at least ``-fitness_bounds[0]`` (checked
            where that bound is finite).
        noise: The declared noise model (see :mod:`uqd_envs.noise`).
        deterministic_simulation: ``True`` when the simulator itself uses no randomness, so that
            all uncertainty comes from ``noise`` (this enables the re-evaluation fast path).
        episode_length: Number of control steps of one episode, ``None`` for one-shot tasks.
        control_dt: Seconds per control step, ``None`` for one-shot tasks.
        preference: ``(delta_f, delta_r)``, the trade-off between performance and
            reproducibility the task's users asked for (docs/methodology.md: Performance and
            reproducibility): a fitness gain of ``delta_f`` is worth a reproducibility loss of
            ``delta_r``. The Weighted, Delta and MOME-R algorithms take it unless given their
            own; ``None`` when no preference was ever published for the task.
        backends: Names of the backends that implement the task; the first is the default.
        jittable: ``True`` when ``evaluate`` is a pure JAX function (jit, vmap, scan).
        description: One-line human description.
        batch_invariance_rtol: Relative tolerance of the batch invariance (see
            :mod:`uqd_envs.task`): how far an individual's sample may move when the batch
            around it changes (its batch-mates, its position, the batch size), at XLA's default
            settings. ``0`` (bit for bit) for every task but the Brax physics tasks, which
            declare it for episodes of up to :data:`BATCH_INVARIANCE_STEPS` control steps (the
            conformance checks'): XLA compiles one program per batch size, whose vectorised
            float32 arithmetic rounds the physics differently by batch size and by position,
            and the simulation amplifies those last-bit differences step by step; over a full
            episode an individual's outcome then depends on its batch as much as on its noise,
            and no tolerance bounds it (docs/methodology.md: Batch invariance).
        batch_invariance_atol: Absolute tolerance of the batch invariance, as
            ``batch_invariance_rtol``.
    """

    id: str
    genotype_size: int
    genotype_bounds: tuple[float, float]
    init_bounds: tuple[float, float]
    init_sampler: InitSampler = "uniform"
    init_std: float = 0.0
    descriptor_size: int
    descriptor_bounds: tuple[tuple[float, ...], tuple[float, ...]]
    fitness_bounds: tuple[float, float]
    qd_offset: float
    noise: NoiseModel
    deterministic_simulation: bool = True
    episode_length: int | None = None
    control_dt: float | None = None
    preference: tuple[float, float] | None = None
    backends: tuple[str, ...] = ("jax",)
    jittable: bool = True
    description: str = ""
    batch_invariance_rtol: float = 0.0
    batch_invariance_atol: float = 0.0

    def __post_init__(self) -> None:
        _check_id_sizes_and_bounds(self)
        _check_init(self)
        _check_descriptor_bounds(self)
        _check_qd_offset(self)
        _check_noise_and_rest(self)

    @property
    def name(self) -> str:
        """The id without its version suffix (``"arm-v0"`` -> ``"arm"``)."""
        return self.id.rsplit("-v", 1)[0]

    @property
    def version(self) -> int:
        """The version number of the id (``"arm-v0"`` -> ``0``)."""
        return int(self.id.rsplit("-v", 1)[1])

    @property
    def is_deterministic(self) -> bool:
        """``True`` when the same genotype always gives the same (fitness, descriptor)."""
        return self.deterministic_simulation and self.noise.is_deterministic

    @property
    def has_ground_truth(self) -> bool:
        """``True`` when the expected outcome and its spread are known without sampling.

        That holds when the simulator is deterministic, the noise model acts on the outcome
        alone and declares its mean and spread (:attr:`NoiseModel.has_true_outcome`): see
        :meth:`uqd_envs.Task.ground_truth`.
        """
        return (
            self.deterministic_simulation
            and not self.noise.perturbs_params
            and self.noise.has_true_outcome
        )

    @property
    def has_outcome_only_noise(self) -> bool:
        """``True`` when re-evaluations may simulate once and redraw only the outcome noise.

        That holds when the simulator is deterministic and the noise model acts on the
        outcome (fitness and descriptor) alone, not on the parameters.
        """
        return self.deterministic_simulation and not self.noise.perturbs_params


def _check_id_sizes_and_bounds(spec: TaskSpec) -> None:
    """The id, the sizes and the genotype, init and fitness bounds."""
    if not isinstance(spec.id, str) or not _ID_PATTERN.fullmatch(spec.id):
        raise ValueError(
            f"id must look like 'name-v0' (lower-case words, a version suffix), got {spec.id!r}"
        )
    for name in ("genotype_size", "descriptor_size"):
        value = getattr(spec, name)
        if not isinstance(value, int) or isinstance(value, bool) or value < 1:
            raise ValueError(f"{name} must be a positive int, got {value!r}")
    object.__setattr__(
        spec,
        "genotype_bounds",
        validation.as_float_pair("genotype_bounds", spec.genotype_bounds),
    )
    object.__setattr__(
        spec, "init_bounds", validation.as_float_pair("init_bounds", spec.init_bounds)
    )


def _check_init(spec: TaskSpec) -> None:
    """The init bounds inside the genotype bounds, then the fitness bounds, the init sampler."""
    (gene_low, gene_high), (init_low, init_high) = spec.genotype_bounds, spec.init_bounds
    if init_low < gene_low or init_high > gene_high:
        raise ValueError(
            f"init_bounds must lie inside genotype_bounds {spec.genotype_bounds} (every "
            f"evaluation clips genes to them), got {spec.init_bounds}"
        )
    object.__setattr__(
        spec, "fitness_bounds", validation.as_float_pair("fitness_bounds", spec.fitness_bounds)
    )
    if spec.init_sampler not in ("uniform", "half-normal", "mlp-lecun-uniform"):
        raise ValueError(
            "init_sampler must be 'uniform', 'half-normal' or 'mlp-lecun-uniform', got "
            f"{spec.init_sampler!r}"
        )
    if not (isinstance(spec.init_std, int | float) and math.isfinite(spec.init_std)) or (
        spec.init_std < 0 or (spec.init_sampler == "half-normal") != (spec.init_std > 0)
    ):
        raise ValueError(
            "init_std must be a finite number > 0 for the 'half-normal' sampler and 0 "
            f"otherwise, got {spec.init_std!r} with init_sampler={spec.init_sampler!r}"
        )
    object.__setattr__(spec, "init_std", float(spec.init_std))


def _check_descriptor_bounds(spec: TaskSpec) -> None:
    """The descriptor box: ``descriptor_size`` values a side, ``low < high``."""
    try:
        low, high = (tuple(float(v) for v in side) for side in spec.descriptor_bounds)
    except (TypeError, ValueError) as error:
        raise TypeError(
            "descriptor_bounds must be (low, high), each a sequence of descriptor_size "
            f"numbers, got {spec.descriptor_bounds!r}"
        ) from error
    if len(low) != spec.descriptor_size or len(high) != spec.descriptor_size:
        raise ValueError(
            f"descriptor_bounds must have {spec.descriptor_size} values per side "
            f"(descriptor_size), got {len(low)} and {len(high)}"
        )
    if not all(lo < hi for lo, hi in zip(low, high, strict=True)):
        raise ValueError(f"descriptor_bounds must satisfy low < high, got {(low, high)!r}")
    object.__setattr__(spec, "descriptor_bounds", (low, high))


def _check_qd_offset(spec: TaskSpec) -> None:
    """A finite offset that makes every filled cell add ``>= 0`` to the QD-Score."""
    if not math.isfinite(float(spec.qd_offset)):
        raise ValueError(f"qd_offset must be finite, got {spec.qd_offset!r}")
    object.__setattr__(spec, "qd_offset", float(spec.qd_offset))
    lowest = spec.fitness_bounds[0]
    if math.isfinite(lowest) and spec.qd_offset < -lowest:
        # (with no finite lower bound no offset could promise it)
        raise ValueError(
            f"qd_offset must be at least -fitness_bounds[0] = {-lowest:g}, so that every "
            f"filled cell adds fitness + qd_offset >= 0 to the QD-Score, got {spec.qd_offset:g}"
        )


def _check_noise_and_rest(spec: TaskSpec) -> None:
    """The noise model, the preference, the tolerances and the backends."""
    if not isinstance(spec.noise, NoiseModel):
        raise TypeError(
            f"noise must be a uqd_envs.noise.NoiseModel, got {type(spec.noise).__name__}"
        )
    if spec.preference is not None:
        object.__setattr__(spec, "preference", check_preference("preference", spec.preference))
    for name in ("batch_invariance_rtol", "batch_invariance_atol"):
        value = getattr(spec, name)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise TypeError(f"{name} must be a number, got {value!r}")
        if not (math.isfinite(value) and value >= 0):
            raise ValueError(f"{name} must be finite and >= 0, got {value!r}")
        object.__setattr__(spec, name, float(value))
    if not spec.backends or not all(isinstance(b, str) for b in spec.backends):
        raise ValueError(f"backends must be a non-empty tuple of names, got {spec.backends!r}")
    object.__setattr__(spec, "backends", tuple(spec.backends))
