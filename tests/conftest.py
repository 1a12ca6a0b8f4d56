"""Test configuration: key-reuse checking on, quick hypothesis profile."""

import jax
import pytest
from hypothesis import HealthCheck, settings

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
