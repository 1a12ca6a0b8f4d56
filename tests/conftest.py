"""Test configuration: key-reuse checking on, quick hypothesis profile, fast compilation."""

import os

# The suite is compile-bound: most tests compile a physics or algorithm program and run it
# briefly. XLA's backend optimisation level 0 compiles a Brax episode in half the time (a
# third less wall time for the physics tests), at the price of slower programs, which these
# short runs do not feel. Set before JAX starts its backend, and inherited by the processes
# the tests start. Tests compare results with stated tolerances or with another computation of
# the same optimisation level, never with figures from another one. A developer's own
# XLA_FLAGS (for example the device count of tests/envs/test_sharding.py's child) win.
os.environ.setdefault("XLA_FLAGS", "--xla_backend_optimization_level=0")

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
