"""The input checks' old private home: :mod:`uqd_envs.validation` is the public one.

Kept so that existing imports (``from uqd_envs import _validation``) keep working.
"""

from uqd_envs.validation import (  # noqa: F401
    BACKENDS,
    _raw_key_width,
    _shape_and_dtype,
    as_backend,
    as_bool_mask,
    as_centroids,
    as_float_array,
    as_float_pair,
    as_genotypes,
    as_key,
    as_keys,
    as_positive_int,
    check_int,
    is_traced,
)
