"""Declared noise models: pure transforms of parameters and outcomes.

A noise model is a frozen, hashable record of its parameters plus two pure, per-individual
functions:

* :meth:`NoiseModel.perturb_params` ``(key, params (G,)) -> params (G,)``, applied before the
  simulation (parameter noise);
* :meth:`NoiseModel.perturb_outcome` ``(key, params (G,), fitness (), descriptor (d,)) ->
  (fitness (), descriptor (d,))``, applied to the noiseless outcome of the simulation. It sees the
  *unperturbed* parameters and the *noiseless* fitness.

A task vmaps them over the batch with one key per individual, so ``keys[i]`` alone fixes the
noise of individual ``i``. Because the models are declared, metrics can exploit them: when the
simulation is deterministic and the model does not perturb parameters, re-evaluating ``M`` times
may simulate once and redraw only the outcome noise (see :mod:`uqd_envs.metrics.reevaluation`).

Every parameter named ``*std*`` is a standard deviation. The UQD code calls several of these
"variance" but multiplies a standard normal by them (docs/methodology.md: Arm noise variants).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence

import jax
import jax.numpy as jnp

from uqd_envs import validation

__all__ = [
    "NoiseModel",
    "NoNoise",
    "AdditiveGaussian",
    "BimodalFitness",
    "BimodalDescriptor",
    "SelectedParameterGaussian",
    "BiVarianceDescriptor",
    "FitnessProportionalDescriptor",
    "FitnessGatedDescriptor",
    "FitnessScaledDescriptor",
]


def _check_std(name: str, value: float | Sequence[float]) -> float | tuple[float, ...]:
    values = (value,) if isinstance(value, int | float) else tuple(value)
    if not values or not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
        raise ValueError(f"{name} must be a finite number or a sequence of them, got {value!r}")
    if any(v < 0 for v in values):
        raise ValueError(f"{name} must be >= 0 (a standard deviation), got {value!r}")
    return float(value) if isinstance(value, int | float) else tuple(float(v) for v in values)


def _check_finite(name: str, value: float | Sequence[float]) -> float | tuple[float, ...]:
    values = (value,) if isinstance(value, int | float) else tuple(value)
    if not values or not all(isinstance(v, int | float) and math.isfinite(v) for v in values):
        raise ValueError(f"{name} must be a finite number or a sequence of them, got {value!r}")
    return float(value) if isinstance(value, int | float) else tuple(float(v) for v in values)


def _check_probability(name: str, value: float) -> float:
    if not isinstance(value, int | float) or not 0.0 <= value <= 1.0:
        raise ValueError(f"{name} must be a probability in [0, 1], got {value!r}")
    return float(value)


def _per_dim(value: float | tuple[float, ...], size: int) -> jax.Array:
    """A scalar or per-dimension parameter as a float32 vector of length ``size``."""
    return jnp.broadcast_to(jnp.asarray(value, dtype=jnp.float32), (size,))


@dataclasses.dataclass(frozen=True)
class NoiseModel:
    """Base class of the declared noise models (the identity: no noise).

    Subclasses override :meth:`perturb_params` and/or :meth:`perturb_outcome` and set the two
    class flags.

    Attributes:
        is_deterministic: ``True`` when the model draws nothing (the keys are ignored).
        perturbs_params: ``True`` when :meth:`perturb_params` is not the identity.
        has_true_outcome: ``True`` when :meth:`true_outcome` gives the expected outcome and
            the descriptor spread in closed form.
    """

    is_deterministic = True
    perturbs_params = False
    has_true_outcome = False

    def validate_for(self, *, genotype_size: int, descriptor_size: int) -> None:
        """Checks that the parameters fit a task's sizes.

        Raises:
            ValueError: If a per-dimension parameter has the wrong length or an index is out of
                range.
        """
        del genotype_size, descriptor_size

    def perturb_params(self, key: jax.Array, params: jax.Array) -> jax.Array:
        """Parameter noise for one individual: ``params (G,) -> params (G,)``."""
        del key
        return params

    def perturb_outcome(
        self, key: jax.Array, params: jax.Array, fitness: jax.Array, descriptor: jax.Array
    ) -> tuple[jax.Array, jax.Array]:
        """Outcome noise for one individual.

        Args:
            key: The individual's outcome key.
            params: ``(G,)`` unperturbed parameters.
            fitness: ``()`` noiseless fitness.
            descriptor: ``(d,)`` noiseless descriptor.

        Returns:
            The noisy ``(fitness (), descriptor (d,))``.
        """
        del key, params
        return fitness, descriptor

    def true_outcome(
        self, params: jax.Array, fitness: jax.Array, descriptor: jax.Array
    ) -> tuple[jax.Array, jax.Array, jax.Array]:
        """The expected outcome of one individual and the std of its descriptor noise.

        Defined when :attr:`has_true_outcome` (the noise has a known mean and spread): the
        ground truth of docs/methodology.md: Ground truth.

        Args:
            params: ``(G,)`` parameters.
            fitness: ``()`` noiseless fitness.
            descriptor: ``(d,)`` noiseless descriptor.

        Returns:
            ``(fitness (), descriptor (d,), fitness_std (), descriptor_std (d,))``: the
            expectations of the noisy fitness and descriptor, and their standard deviations.

        Raises:
            NotImplementedError: For a model without a known mean and spread.
        """
        raise NotImplementedError(
            f"{type(self).__name__} declares no expected outcome and spread "
            "(has_true_outcome is False)"
        )


def _check_dims(name: str, value: float | tuple[float, ...], size: int, what: str) -> None:
    if isinstance(value, tuple) and len(value) != size:
        raise ValueError(f"{name} must be a number or have {size} values ({what}), got {value!r}")


@dataclasses.dataclass(frozen=True)
class NoNoise(NoiseModel):
    """No noise: the deterministic variant of a task."""

    has_true_outcome = True

    def true_outcome(self, params, fitness, descriptor):  # noqa: D102
        del params
        return fitness, descriptor, jnp.zeros_like(fitness), jnp.zeros_like(descriptor)


@dataclasses.dataclass(frozen=True)
class AdditiveGaussian(NoiseModel):
    """``f += fitness_std * N(0, 1)`` and ``d_j += descriptor_std_j * N(0, 1)``.

    The Arm and Hexapod noise of the paper, and the ``gaussian_fit``/``gaussian_desc`` tasks of
    the UQD benchmark. Draws are independent of the parameters.

    Attributes:
        fitness_std: Standard deviation of the fitness noise.
        descriptor_std: Standard deviation of the descriptor noise, one number for every
            dimension or one per dimension.
    """

    fitness_std: float = 0.0
    descriptor_std: float | tuple[float, ...] = 0.0
    is_deterministic = False
    has_true_outcome = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "fitness_std", _check_std("fitness_std", self.fitness_std))
        object.__setattr__(
            self, "descriptor_std", _check_std("descriptor_std", self.descriptor_std)
        )
        if not isinstance(self.fitness_std, float):
            raise ValueError(f"fitness_std must be one number, got {self.fitness_std!r}")

    def validate_for(self, *, genotype_size: int, descriptor_size: int) -> None:  # noqa: D102
        _check_dims("descriptor_std", self.descriptor_std, descriptor_size, "descriptor_size")

    def perturb_outcome(self, key, params, fitness, descriptor):  # noqa: D102
        del params
        size = descriptor.shape[-1]
        standard = jax.random.normal(key, (1 + size,), jnp.float32)  # one draw for f and d
        fitness = fitness + self.fitness_std * standard[0]
        return fitness, descriptor + _per_dim(self.descriptor_std, size) * standard[1:]

    def true_outcome(self, params, fitness, descriptor):  # noqa: D102
        del params
        fitness_std = jnp.full_like(fitness, self.fitness_std)
        return fitness, descriptor, fitness_std, _per_dim(self.descriptor_std, descriptor.shape[-1])


@dataclasses.dataclass(frozen=True)
class BimodalFitness(NoiseModel):
    """Bimodal fitness noise (UQD benchmark ``multi_modal_fit``).

    With probability ``p_first``: ``f += std_first * N(0, 1)``; otherwise
    ``f += mean_second + std_second * N(0, 1)``.
    """

    p_first: float = 0.85
    std_first: float = 0.01
    mean_second: float = -1.0
    std_second: float = 0.01
    is_deterministic = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "p_first", _check_probability("p_first", self.p_first))
        for name in ("std_first", "std_second"):
            value = _check_std(name, getattr(self, name))
            if not isinstance(value, float):
                raise ValueError(f"{name} must be one number, got {value!r}")
            object.__setattr__(self, name, value)
        value = _check_finite("mean_second", self.mean_second)
        if not isinstance(value, float):
            raise ValueError(f"mean_second must be one number, got {value!r}")
        object.__setattr__(self, "mean_second", value)

    def perturb_outcome(self, key, params, fitness, descriptor):  # noqa: D102
        del params
        mode_key, noise_key = jax.random.split(key)
        first = jax.random.bernoulli(mode_key, self.p_first)
        standard = jax.random.normal(noise_key, (), jnp.float32)
        shift = jnp.where(first, 0.0, self.mean_second)
        std = jnp.where(first, self.std_first, self.std_second)
        return fitness + shift + std * standard, descriptor


@dataclasses.dataclass(frozen=True)
class BimodalDescriptor(NoiseModel):
    """Bimodal descriptor noise (UQD benchmark ``multi_modal_desc``).

    With probability ``p_first``: ``d += N(0, diag(std_first)^2)``; otherwise
    ``d += N(mean_second, diag(std_second)^2)``. One mode draw per evaluation, shared by the
    descriptor dimensions.
    """

    p_first: float = 0.85
    std_first: float | tuple[float, ...] = 0.01
    mean_second: float | tuple[float, ...] = 1.0
    std_second: float | tuple[float, ...] = 0.01
    is_deterministic = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "p_first", _check_probability("p_first", self.p_first))
        object.__setattr__(self, "std_first", _check_std("std_first", self.std_first))
        object.__setattr__(self, "std_second", _check_std("std_second", self.std_second))
        object.__setattr__(self, "mean_second", _check_finite("mean_second", self.mean_second))

    def validate_for(self, *, genotype_size: int, descriptor_size: int) -> None:  # noqa: D102
        for name in ("std_first", "mean_second", "std_second"):
            _check_dims(name, getattr(self, name), descriptor_size, "descriptor_size")

    def perturb_outcome(self, key, params, fitness, descriptor):  # noqa: D102
        del params
        size = descriptor.shape[-1]
        mode_key, noise_key = jax.random.split(key)
        first = jax.random.bernoulli(mode_key, self.p_first)
        standard = jax.random.normal(noise_key, descriptor.shape, jnp.float32)
        shift = jnp.where(first, 0.0, _per_dim(self.mean_second, size))
        std = jnp.where(first, _per_dim(self.std_first, size), _per_dim(self.std_second, size))
        return fitness, descriptor + shift + std * standard


@dataclasses.dataclass(frozen=True)
class SelectedParameterGaussian(NoiseModel):
    """Gaussian noise on selected genes before the simulation (``selected_gaussian_params``).

    ``params[indices] += std * N(0, 1)``; with ``zero_fitness`` the fitness is set to 0, so the
    task is a pure reproducibility problem.
    """

    indices: tuple[int, ...] = (6,)
    std: float = 0.1
    zero_fitness: bool = True
    is_deterministic = False
    perturbs_params = True

    def __post_init__(self) -> None:
        indices = tuple(self.indices)
        if not indices or not all(isinstance(i, int) and i >= 0 for i in indices):
            raise ValueError(f"indices must be non-negative ints, got {self.indices!r}")
        if len(set(indices)) != len(indices):
            raise ValueError(f"indices must be distinct, got {self.indices!r}")
        object.__setattr__(self, "indices", indices)
        value = _check_std("std", self.std)
        if not isinstance(value, float):
            raise ValueError(f"std must be one number, got {self.std!r}")
        object.__setattr__(self, "std", value)

    def validate_for(self, *, genotype_size: int, descriptor_size: int) -> None:  # noqa: D102
        if max(self.indices) >= genotype_size:
            raise ValueError(
                f"indices must be < genotype_size ({genotype_size}), got {self.indices!r}"
            )

    def perturb_params(self, key, params):  # noqa: D102
        index = jnp.asarray(self.indices)
        noise = self.std * jax.random.normal(key, (len(self.indices),), jnp.float32)
        return params.at[index].add(noise)

    def perturb_outcome(self, key, params, fitness, descriptor):  # noqa: D102
        del key, params
        return (jnp.zeros_like(fitness) if self.zero_fitness else fitness), descriptor


@dataclasses.dataclass(frozen=True)
class BiVarianceDescriptor(NoiseModel):
    """Descriptor noise whose std depends on a regime (``gaussian_desc_bi_variance``).

    ``d += N(0, diag(s)^2)`` with ``s = std_nonnegative`` where the product of the genes (as the
    evaluation passes them, clipped to the genotype bounds) minus ``centre`` is ``>= 0`` and
    ``s = std_negative`` otherwise. With ``zero_fitness`` the fitness is set to 0. The defaults
    are the UQD benchmark's config, where both stds are equal and the centre is 0; the trade-off
    paper's Two-Var Arm has stds 0.01 and 0.1 about the centre 0.5.
    """

    std_nonnegative: float | tuple[float, ...] = 0.01
    std_negative: float | tuple[float, ...] = 0.01
    centre: float = 0.0
    zero_fitness: bool = True
    is_deterministic = False
    has_true_outcome = True

    def __post_init__(self) -> None:
        for name in ("std_nonnegative", "std_negative"):
            object.__setattr__(self, name, _check_std(name, getattr(self, name)))
        centre = _check_finite("centre", self.centre)
        if not isinstance(centre, float):
            raise ValueError(f"centre must be one number, got {self.centre!r}")
        object.__setattr__(self, "centre", centre)

    def validate_for(self, *, genotype_size: int, descriptor_size: int) -> None:  # noqa: D102
        for name in ("std_nonnegative", "std_negative"):
            _check_dims(name, getattr(self, name), descriptor_size, "descriptor_size")

    def perturb_outcome(self, key, params, fitness, descriptor):  # noqa: D102
        std = self._std(params, descriptor.shape[-1])
        descriptor = descriptor + std * jax.random.normal(key, descriptor.shape, jnp.float32)
        return (jnp.zeros_like(fitness) if self.zero_fitness else fitness), descriptor

    def _std(self, params: jax.Array, size: int) -> jax.Array:
        nonnegative = jnp.prod(params - self.centre) >= 0
        return jnp.where(
            nonnegative, _per_dim(self.std_nonnegative, size), _per_dim(self.std_negative, size)
        )

    def true_outcome(self, params, fitness, descriptor):  # noqa: D102
        std = self._std(params, descriptor.shape[-1])
        expected = jnp.zeros_like(fitness) if self.zero_fitness else fitness
        return expected, descriptor, jnp.zeros_like(fitness), std


@dataclasses.dataclass(frozen=True)
class FitnessProportionalDescriptor(NoiseModel):
    """Descriptor noise that grows as the noiseless fitness falls (``..._fitprop_variance``).

    ``d += N(0, diag(s)^2)`` with ``s = factors * (1 - (clip(f, lo, hi) - lo) / (hi - lo))``
    and ``(lo, hi) = fitness_range``; for the Arm, ``(-0.5, 0)`` gives ``s = -2 * factors *
    clip(f, -0.5, 0)``. With ``zero_fitness`` the fitness is set to 0.
    """

    factors: float | tuple[float, ...] = 0.1
    fitness_range: tuple[float, float] = (-0.5, 0.0)
    zero_fitness: bool = True
    is_deterministic = False
    has_true_outcome = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "factors", _check_std("factors", self.factors))
        low, high = _check_finite("fitness_range", self.fitness_range)  # type: ignore[misc]
        if not low < high:
            raise ValueError(f"fitness_range must satisfy low < high, got {self.fitness_range!r}")
        object.__setattr__(self, "fitness_range", (low, high))

    def validate_for(self, *, genotype_size: int, descriptor_size: int) -> None:  # noqa: D102
        _check_dims("factors", self.factors, descriptor_size, "descriptor_size")

    def perturb_outcome(self, key, params, fitness, descriptor):  # noqa: D102
        del params
        std = self._std(fitness, descriptor.shape[-1])
        descriptor = descriptor + std * jax.random.normal(key, descriptor.shape, jnp.float32)
        return (jnp.zeros_like(fitness) if self.zero_fitness else fitness), descriptor

    def _std(self, fitness: jax.Array, size: int) -> jax.Array:
        low, high = self.fitness_range
        scale = 1.0 - (jnp.clip(fitness, low, high) - low) / (high - low)
        return _per_dim(self.factors, size) * scale

    def true_outcome(self, params, fitness, descriptor):  # noqa: D102
        del params
        std = self._std(fitness, descriptor.shape[-1])
        expected = jnp.zeros_like(fitness) if self.zero_fitness else fitness
        return expected, descriptor, jnp.zeros_like(fitness), std


@dataclasses.dataclass(frozen=True)
class _FitnessDependentDescriptor(NoiseModel):
    """``d += s(f) N(0, I)``, a descriptor std set by the noiseless fitness (``_std``)."""

    is_deterministic = False
    has_true_outcome = True

    def _std(self, fitness: jax.Array, size: int) -> jax.Array:
        raise NotImplementedError

    def perturb_outcome(self, key, params, fitness, descriptor):
        del params
        std = self._std(fitness, descriptor.shape[-1])
        return fitness, descriptor + std * jax.random.normal(key, descriptor.shape, jnp.float32)

    def true_outcome(self, params, fitness, descriptor):
        del params
        std = self._std(fitness, descriptor.shape[-1])
        return fitness, descriptor, jnp.zeros_like(fitness), std


@dataclasses.dataclass(frozen=True)
class FitnessGatedDescriptor(_FitnessDependentDescriptor):
    """``d += std * N(0, I)`` only where the noiseless fitness lies in ``fitness_range``.

    The peak and deceptive direct-mapping tasks of the performance-reproducibility paper
    (docs/methodology.md: Synthetic trade-off tasks): a band of fitness values is noisy, the
    rest reproducible. The range is closed; ``math.inf`` leaves a side open.

    Attributes:
        std: The noise std in the band, one number or one per descriptor dimension.
        fitness_range: ``(low, high)`` of the noisy band.
    """

    std: float | tuple[float, ...] = 0.05
    fitness_range: tuple[float, float] = (0.9, math.inf)

    def __post_init__(self) -> None:
        object.__setattr__(self, "std", _check_std("std", self.std))
        fitness_range = validation.as_float_pair("fitness_range", self.fitness_range)
        object.__setattr__(self, "fitness_range", fitness_range)

    def validate_for(self, *, genotype_size: int, descriptor_size: int) -> None:  # noqa: D102
        _check_dims("std", self.std, descriptor_size, "descriptor_size")

    def _std(self, fitness: jax.Array, size: int) -> jax.Array:
        low, high = self.fitness_range
        noisy = (fitness >= low) & (fitness <= high)
        return jnp.where(noisy, _per_dim(self.std, size), 0.0)


@dataclasses.dataclass(frozen=True)
class FitnessScaledDescriptor(_FitnessDependentDescriptor):
    """``d += factor * f * N(0, I)``: the fitter, the less reproducible (the linear trade-off).

    The noiseless fitness must be non-negative (it is a standard deviation once scaled).

    Attributes:
        factor: The std per unit of fitness.
    """

    factor: float = 1.0

    def __post_init__(self) -> None:
        factor = _check_std("factor", self.factor)
        if not isinstance(factor, float):
            raise ValueError(f"factor must be one number, got {self.factor!r}")
        object.__setattr__(self, "factor", factor)

    def _std(self, fitness: jax.Array, size: int) -> jax.Array:
        return jnp.broadcast_to(self.factor * jnp.maximum(fitness, 0.0), (size,))
