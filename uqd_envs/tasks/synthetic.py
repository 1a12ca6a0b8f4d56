"""Synthetic tasks whose true outcome is known (docs/methodology.md: Synthetic tasks), pure JAX.

**Direct mapping** (the performance-reproducibility trade-off tasks). Three genes clipped to
``[0, 1]``: the descriptor is ``(x_0, x_1)`` and the fitness ``x_2`` (``scale * x_2`` for the
linear trade-off). What differs between the tasks is where the descriptor is noisy, declared by
the noise model: everywhere, in proportion to the fitness, above a fitness peak, or in a
deceptive band. The initial population is ``|N(0, 0.1^2)|`` per gene.

**Noisy Sphere and Rastrigin** (the Extract-QD optimisation tasks). ``n`` genes in ``[0, 1]``
map to ``x = 10 clip(g, 0, 1) - 5`` in ``[-5, 5]^n``; the descriptor is ``(x_0, x_1)`` in
``[-5, 5]^2`` (the box the genotypes really span; the authors' code declared ``[0, 1]^2``) and
the fitness is ``-sum x^2`` (Sphere) or ``-(10 n + sum (x^2 - 10 cos 2 pi x))`` (Rastrigin).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from uqd_envs import validation
from uqd_envs.noise import NoiseModel
from uqd_envs.spec import TaskSpec
from uqd_envs.task import Task

__all__ = [
    "direct_mapping",
    "make_direct_mapping",
    "make_optimisation",
    "optimisation_bounds",
    "rastrigin",
    "sphere",
]

RASTRIGIN_WORST_TERM = 30.3533
"""The largest ``x^2 - 10 cos 2 pi x`` on ``[-5, 5]`` (at ``x = +-4.523``), rounded up."""


def direct_mapping(params: jax.Array, scale: float = 1.0) -> tuple[jax.Array, jax.Array]:
    """The noiseless direct mapping: ``f = scale * x_2``, ``d = (x_0, x_1)``.

    Args:
        params: ``(..., 3)`` genes (clipped to ``[0, 1]``).
        scale: Fitness per unit of ``x_2``.

    Returns:
        ``fitness (...,)`` and ``descriptor (..., 2)``, float32.
    """
    x = jnp.clip(jnp.asarray(params, jnp.float32), 0.0, 1.0)
    return scale * x[..., 2], x[..., :2]


def _coordinates(params: jax.Array) -> jax.Array:
    return 10.0 * jnp.clip(jnp.asarray(params, jnp.float32), 0.0, 1.0) - 5.0


def sphere(params: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The noiseless Sphere: ``f = -sum x^2``, ``d = (x_0, x_1)``, ``x = 10 g - 5``.

    Args:
        params: ``(..., n)`` genes in ``[0, 1]`` (clipped), ``n >= 2``.

    Returns:
        ``fitness (...,)`` and ``descriptor (..., 2)``, float32.
    """
    x = _coordinates(params)
    return -jnp.sum(x**2, axis=-1), x[..., :2]


def rastrigin(params: jax.Array) -> tuple[jax.Array, jax.Array]:
    """The noiseless Rastrigin: ``f = -(10 n + sum (x^2 - 10 cos 2 pi x))``, ``d = (x_0, x_1)``.

    ``x = 10 g - 5`` for the ``(..., n)`` genes ``g`` in ``[0, 1]`` (clipped), ``n >= 2``; the
    fitness ``(...,)`` and descriptor ``(..., 2)`` are float32, as :func:`sphere`'s.
    """
    x = _coordinates(params)
    n = x.shape[-1]
    return -(10.0 * n + jnp.sum(x**2 - 10.0 * jnp.cos(2.0 * jnp.pi * x), axis=-1)), x[..., :2]


def optimisation_bounds(function: str, num_dims: int) -> dict[str, object]:
    """The declared ``fitness_bounds`` and ``qd_offset`` of Sphere or Rastrigin in ``n`` dims.

    The offsets are the authors' (``50 n`` and ``50 + 50 n``); the bounds are the exact range
    of the fitness on ``[-5, 5]^n`` (``25 n`` and ``(10 + 30.3533) n`` at worst).
    """
    if function == "sphere":
        return {"fitness_bounds": (-25.0 * num_dims, 0.0), "qd_offset": 50.0 * num_dims}
    if function == "rastrigin":
        worst = (10.0 + RASTRIGIN_WORST_TERM) * num_dims
        return {"fitness_bounds": (-worst, 0.0), "qd_offset": 50.0 + 50.0 * num_dims}
    raise ValueError(f"function must be 'sphere' or 'rastrigin', got {function!r}")


def _checked_noise(noise: NoiseModel | None) -> dict[str, object]:
    if noise is not None and not isinstance(noise, NoiseModel):
        raise TypeError(f"noise must be a uqd_envs.noise.NoiseModel, got {type(noise).__name__}")
    return {} if noise is None else {"noise": noise}


def make_direct_mapping(spec: TaskSpec, *, noise: NoiseModel | None = None) -> Task:
    """Builds a direct-mapping task from its declared spec.

    The fitness scale is the declared upper fitness bound (``0.2`` for the linear trade-off,
    ``1`` otherwise).

    Args:
        spec: The registered spec.
        noise: Replaces the declared noise model.

    Returns:
        The task.

    Raises:
        TypeError: If ``noise`` is not a NoiseModel.
    """
    options = _checked_noise(noise)
    scale = spec.fitness_bounds[1]

    def simulate(params, keys):
        del keys  # deterministic: all uncertainty is declared noise
        return direct_mapping(params, scale)

    return Task(dataclasses.replace(spec, **options), simulate, options=options)


def make_optimisation(
    spec: TaskSpec, *, num_dims: int | None = None, noise: NoiseModel | None = None
) -> Task:
    """Builds a noisy Sphere or Rastrigin task from its declared spec.

    Args:
        spec: The registered spec (its ``genotype_size`` is the default ``n``); its name says
            the function.
        num_dims: ``n``, the genotype size (at least 2); the fitness bounds and the QD offset
            follow it.
        noise: Replaces the declared noise model.

    Returns:
        The task.

    Raises:
        TypeError: If ``num_dims`` is not an int or ``noise`` is not a NoiseModel.
        ValueError: If ``num_dims < 2``.
    """
    options = _checked_noise(noise)
    changes: dict[str, object] = dict(options)
    function = "sphere" if spec.name.startswith("sphere") else "rastrigin"
    if num_dims is not None:
        num_dims = validation.check_int("num_dims", num_dims)
        if num_dims < 2:
            raise ValueError(f"num_dims must be at least 2 (the descriptor's), got {num_dims}")
        options["num_dims"] = changes["genotype_size"] = num_dims
        changes.update(optimisation_bounds(function, num_dims))
    evaluate = sphere if function == "sphere" else rastrigin

    def simulate(params, keys):
        del keys  # deterministic: all uncertainty is declared noise
        return evaluate(params)

    return Task(dataclasses.replace(spec, **changes), simulate, options=options)
