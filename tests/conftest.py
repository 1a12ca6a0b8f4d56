"""Test configuration: key-reuse checking on, quick hypothesis profile."""

import jax
import pytest
from hypothesis import HealthCheck, settings

from uqd_envs import compiled

jax.config.update("jax_debug_key_reuse", True)
# start JAX now, with its default single CPU device, so that no test's order decides the device
# count (tests/envs/test_sharding.py runs the several-device side in a child process)
jax.devices()

settings.register_profile(
    "uqd",
    max_examples=40,
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow],
    derandomize=True,
)
settings.load_profile("uqd")


@pytest.fixture(autouse=True)
def _key_reuse_is_checked():
    assert jax.config.jax_debug_key_reuse, "tests must run with jax_debug_key_reuse on"
    yield


@pytest.fixture(autouse=True)
def _compiled_programs_stay_within_the_mapping_limit():
    """A worker runs hundreds of tests' compilations: keep it below ``vm.max_map_count``.

    Without it a worker crashed inside XLA's compiler (see :mod:`uqd_envs.compiled`).
    """
    yield
    compiled.release_if_crowded()
