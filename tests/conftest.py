"""Test configuration: key-reuse checking on, one compilation cache per run, quick hypothesis.

**Compilation cache.** Compiling a physics episode takes 10-30 s on a 2-core CPU, and many tests
compile the same programs in different processes (the xdist workers, the ``uqd`` commands and
sweep workers the tests start, Ray's workers). The first process that imports this file (the
xdist controller, or the only process without xdist) makes one temporary directory and points
JAX's persistent compilation cache at it through the environment, which every worker and child
process inherits; it is removed when that process ends. JAX keys a cache entry by the program,
its version and the device, so a hit gives the same executable a compilation would: results do
not change, only the time. ``UQD_TEST_COMPILATION_CACHE=DIR`` keeps the cache in ``DIR`` instead
(kept between runs, for a faster local loop); CI uses a fresh one.
"""

import atexit
import os
import shutil
import tempfile

_CACHE_OWNER = "UQD_TEST_COMPILATION_CACHE_OWNER"
if "JAX_COMPILATION_CACHE_DIR" not in os.environ or _CACHE_OWNER not in os.environ:
    # this is the first process of the run: no worker sets the variables before importing us
    _kept = os.environ.get("UQD_TEST_COMPILATION_CACHE")
    _cache = _kept or tempfile.mkdtemp(prefix="uqd-test-compilation-cache-")
    os.environ["JAX_COMPILATION_CACHE_DIR"] = _cache
    os.environ[_CACHE_OWNER] = str(os.getpid())
    # cache the Arm's sub-second programs too: tests compile hundreds of them
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    if not _kept:
        atexit.register(shutil.rmtree, _cache, ignore_errors=True)

import jax  # noqa: E402  (JAX reads the cache settings at import)
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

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
