"""Input checks shared by the public entry points of both packages.

:func:`check_int` is the one integer checker (counts, sizes): ``uqd_algos``' configs and runner
check their counts with it (``uqd_algos.check_int`` is this function). :func:`as_positive_int`,
its ``minimum=1`` case, is kept for code that imported it from the old private module.

Every check raises ``TypeError`` (wrong kind or dtype) or ``ValueError`` (wrong shape, count or
value) with a message that names the argument, what was expected and what was given. Value
checks (NaN) are skipped for traced arrays, whose values are unknown at trace time; shape and
dtype checks always run.
"""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

__all__ = [
    "BACKENDS",
    "as_backend",
    "as_centroids",
    "check_int",
    "as_genotypes",
    "as_keys",
    "as_key",
    "as_positive_int",
    "as_bool_mask",
    "as_float_array",
    "as_float_pair",
    "is_traced",
]


def as_float_pair(name: str, value: Any) -> tuple[float, float]:
    """``value`` as a ``(low, high)`` pair of floats with ``low <= high`` (either may be inf)."""
    try:
        low, high = (float(v) for v in value)
    except (TypeError, ValueError) as error:
        raise TypeError(f"{name} must be a pair (low, high) of numbers, got {value!r}") from error
    if math.isnan(low) or math.isnan(high) or not low <= high:
        raise ValueError(f"{name} must satisfy low <= high, got {value!r}")
    return low, high


def is_traced(x: Any) -> bool:
    """``True`` for a JAX tracer (inside ``jit``, ``vmap``, ``scan``...)."""
    return isinstance(x, jax.core.Tracer)


def _shape_and_dtype(name: str, x: Any) -> tuple[tuple[int, ...], np.dtype]:
    if isinstance(x, jax.Array | np.ndarray):
        return tuple(x.shape), x.dtype
    if isinstance(x, list | tuple | int | float):
        array = np.asarray(x)
        return tuple(array.shape), array.dtype
    raise TypeError(f"{name} must be an array, got {type(x).__name__}")


def as_float_array(name: str, x: Any, *, ndim: int | None = None) -> jax.Array:
    """A real floating array as float32, with an optional rank check."""
    shape, dtype = _shape_and_dtype(name, x)
    if not jnp.issubdtype(dtype, jnp.floating):
        raise TypeError(f"{name} must be a floating-point array (float32), got dtype {dtype}")
    if ndim is not None and len(shape) != ndim:
        raise ValueError(f"{name} must be {ndim}-D, got shape {shape}")
    return jnp.asarray(x, dtype=jnp.float32)


def as_centroids(name: str, x: Any, descriptor_size: int | None = None) -> jax.Array:
    """Checks CVT centroids ``(C, d)``, ``C >= 1``, all finite, and returns them as float32.

    Raises:
        TypeError: If ``x`` is not a floating-point array.
        ValueError: For another shape, no cell, or a concrete NaN or infinite coordinate.
    """
    centroids = as_float_array(name, x, ndim=2)
    if centroids.shape[0] < 1:
        raise ValueError(f"{name} must hold at least one cell, got shape {centroids.shape}")
    if descriptor_size is not None and centroids.shape[1] != descriptor_size:
        raise ValueError(
            f"{name} must have shape (C, {descriptor_size}), got shape {centroids.shape}"
        )
    if not is_traced(centroids):
        bad = np.flatnonzero(~np.all(np.isfinite(np.asarray(centroids)), axis=1))
        if bad.size:
            raise ValueError(
                f"{name} must be finite, but rows {bad[:10].tolist()} hold NaN or infinity"
            )
    return centroids


def as_genotypes(name: str, x: Any, genotype_size: int) -> jax.Array:
    """Checks a batch of flat genotypes ``(batch, genotype_size)`` and returns it as float32.

    Raises:
        TypeError: If ``x`` is not a floating-point array.
        ValueError: If the shape is not ``(batch, genotype_size)`` with ``batch >= 1``, or if a
            concrete ``x`` contains NaN or inf, after the cast to float32.
    """
    shape, dtype = _shape_and_dtype(name, x)
    if not jnp.issubdtype(dtype, jnp.floating):
        raise TypeError(
            f"{name} must be a floating-point array of genotypes (float32), got dtype {dtype}"
        )
    if len(shape) != 2 or shape[1] != genotype_size:
        raise ValueError(
            f"{name} must have shape (batch, {genotype_size}) (genotype_size={genotype_size}), "
            f"got shape {shape}"
        )
    if shape[0] < 1:
        raise ValueError(f"{name} must hold at least one genotype, got shape {shape}")
    with np.errstate(over="ignore"):  # an overflow in the cast is reported below, as inf
        array = jnp.asarray(x, dtype=jnp.float32)
    if not is_traced(array) and not bool(jnp.isfinite(array).all()):
        # one scalar leaves the device unless there is a NaN or inf to report
        bad = np.asarray(~jnp.isfinite(array))
        rows = np.flatnonzero(bad.any(axis=1))
        cast = ""
        if np.dtype(dtype).itemsize > 4 and np.isfinite(np.asarray(x)[bad]).any():
            cast = f" (a {dtype} gene beyond float32's range is inf)"
        raise ValueError(
            f"{name} must not contain NaN or inf{cast}; rows {rows[:10].tolist()} do "
            f"({rows.size} of {shape[0]})"
        )
    return array


def _raw_key_width() -> int:
    return int(jax.eval_shape(lambda: jax.random.key_data(jax.random.key(0))).shape[-1])


def as_keys(name: str, keys: Any, count: int, *, count_name: str = "batch") -> jax.Array:
    """Checks one PRNG key per individual and returns typed keys of shape ``(count,)``.

    Accepts typed keys ``(count,)`` (``jax.random.key``) or raw ``uint32`` key data
    ``(count, 2)`` (``jax.random.PRNGKey``).

    Raises:
        TypeError: If ``keys`` is neither typed keys nor uint32 key data.
        ValueError: If the number of keys is not ``count``.
    """
    if isinstance(keys, jax.Array) and jax.dtypes.issubdtype(keys.dtype, jax.dtypes.prng_key):
        if keys.ndim != 1:
            raise ValueError(
                f"{name} must be a 1-D array of typed keys with one key per individual, "
                f"shape ({count},), got shape {tuple(keys.shape)}"
            )
        typed = keys
    else:
        shape, dtype = _shape_and_dtype(name, keys)
        width = _raw_key_width()
        if dtype != np.uint32 or len(shape) != 2 or shape[1] != width:
            raise TypeError(
                f"{name} must be typed PRNG keys of shape ({count},) (jax.random.key) or raw "
                f"uint32 key data of shape ({count}, {width}), got dtype {dtype} and shape {shape}"
            )
        typed = jax.random.wrap_key_data(jnp.asarray(keys, dtype=jnp.uint32))
    if typed.shape[0] != count:
        raise ValueError(
            f"{name} must hold one key per individual: expected {count} keys ({count_name}), "
            f"got {typed.shape[0]}"
        )
    return typed


def as_key(name: str, key: Any) -> jax.Array:
    """Checks a single PRNG key (typed ``()`` or raw uint32 ``(2,)``) and returns it typed."""
    if isinstance(key, jax.Array) and jax.dtypes.issubdtype(key.dtype, jax.dtypes.prng_key):
        if key.ndim != 0:
            raise ValueError(f"{name} must be a single key (shape ()), got shape {key.shape}")
        return key
    shape, dtype = _shape_and_dtype(name, key)
    width = _raw_key_width()
    if dtype != np.uint32 or shape != (width,):
        raise TypeError(
            f"{name} must be a typed PRNG key (jax.random.key) or raw uint32 key data of shape "
            f"({width},), got dtype {dtype} and shape {shape}"
        )
    return jax.random.wrap_key_data(jnp.asarray(key, dtype=jnp.uint32))


def check_int(
    name: str,
    value: Any,
    *,
    minimum: int = 1,
    optional: bool = False,
    type_error: type[Exception] = TypeError,
) -> int | None:
    """``value`` as an int ``>= minimum``, or an error naming it: the check of every count.

    Python and NumPy integers are accepted and bools refused. A config file's fields pass
    ``type_error=ValueError``, so that every bad field is one ``ValueError`` there.

    Args:
        name: The argument's name, for the message.
        value: The value given.
        minimum: The smallest valid value.
        optional: ``None`` is valid (and returned).
        type_error: What a value that is not an integer raises.

    Returns:
        ``int(value)``, or ``None``.

    Raises:
        TypeError: If ``value`` is not an integer (or ``type_error``).
        ValueError: If it is below ``minimum``.
    """
    if optional and value is None:
        return None
    need = "a positive int" if minimum == 1 else f"an int >= {minimum}"
    need += " or None" if optional else ""
    if isinstance(value, bool | np.bool_) or not isinstance(value, int | np.integer):
        raise type_error(f"{name} must be {need}, got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be {need}, got {value!r}")
    return int(value)


def as_positive_int(name: str, value: Any) -> int:
    """Checks a positive Python or NumPy integer (not a bool): ``check_int(name, value)``."""
    return check_int(name, value)


def as_bool_mask(name: str, x: Any, shape: tuple[int, ...]) -> jax.Array:
    """Checks a boolean mask of an exact shape."""
    actual_shape, dtype = _shape_and_dtype(name, x)
    if dtype != np.bool_:
        raise TypeError(f"{name} must be a boolean array, got dtype {dtype}")
    if actual_shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got shape {actual_shape}")
    return jnp.asarray(x)


BACKENDS = ("brax", "mujoco")


def as_backend(backend: Any, pipeline: str, threads: Any) -> str:
    """Checks the ``backend`` option of a physics task and the options that go with it.

    Raises:
        ValueError: For an unknown backend, a Brax ``pipeline`` with the MuJoCo backend, or
            ``threads`` with the Brax backend, or ``threads`` that is not a positive int.
    """
    if backend not in BACKENDS:
        raise ValueError(f"backend must be one of {BACKENDS}, got {backend!r}")
    if backend == "mujoco" and pipeline != "spring":
        raise ValueError(
            f"pipeline is a Brax option; the mujoco backend takes none, got {pipeline!r}"
        )
    if threads is not None:
        if backend != "mujoco":
            raise ValueError(f"threads is a mujoco-backend option, got it with backend={backend!r}")
        check_int("threads", threads)
    return backend
