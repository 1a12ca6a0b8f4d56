"""Test configuration: key-reuse checking on, quick hypothesis profile, fast compilation."""

import atexit
import os
import shutil
import tempfile

# The suite is compile-bound: most tests compile a physics or algorithm program and run it
# briefly. Three XLA settings cut the compile time at the price of slower programs, which these
# short runs do not feel: backend optimisation level 0 (a Brax episode compiles in half the
# time); the CPU backend's elemental emitters instead of its newer MLIR fusion emitters (half
# again for an algorithm's generation on the Arm, a third to a half for an episode); and one
# LLVM module per program instead of pieces compiled on a thread pool, since the xdist workers
# already keep every core busy (5-8% less time for a compile-bound sample of the suite: the
# conformance of two physics tasks, three algorithms' runs and the metrics tests, 77.6-77.9 s
# -> 71.8-74.5 s on 2 cores). Set before JAX starts its backend, and inherited by the
# processes the tests start. Tests compare results with stated tolerances or with another
# computation of the same settings, never with figures from other ones. Users get the default
# settings, whose programs round otherwise: tests/envs/test_conformance.py also checks every
# registered task there, in child processes without these flags. A developer's own XLA_FLAGS
# (for example the device count of tests/envs/test_sharding.py's child) win.
os.environ.setdefault(
    "XLA_FLAGS",
    "--xla_backend_optimization_level=0 --xla_cpu_use_fusion_emitters=false"
    " --xla_cpu_parallel_codegen_split_count=1",
)


def _share_compiled_programs_within_this_run() -> None:
    """Give the whole run one JAX persistent compilation cache, in a fresh temporary directory.

    Many tests compile the same programs (an episode of a task, an algorithm's generation at the
    suite's small sizes, JAX's own eager operations) in separate workers and in the processes
    they start (``uqd`` commands, sweep workers, Ray): each program is now compiled once per run.
    The first process to get here (the xdist controller, or a plain ``pytest``) makes the
    directory and removes it at exit; the workers and every child inherit it through the
    environment. Every program is cached, however quickly it compiled (most take well under
    JAX's default threshold of one second). The cache starts empty in every run, so no test sees
    a program compiled by another version of the code. A developer's own cache directory wins.
    JAX writes an entry in place, not atomically: a process that reads one while another still
    writes it warns (``Error reading persistent compilation cache entry ... truncated stream``,
    seen once in a fresh run with three workers) and compiles the program itself; nothing else
    changes.
    """
    if "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return
    directory = tempfile.mkdtemp(prefix="uqd-test-jax-cache-")
    atexit.register(shutil.rmtree, directory, ignore_errors=True)
    os.environ["JAX_COMPILATION_CACHE_DIR"] = directory
    os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"
    os.environ["JAX_PERSISTENT_CACHE_MIN_ENTRY_SIZE_BYTES"] = "0"


_share_compiled_programs_within_this_run()

# imported after the environment above, which JAX reads when it starts
import jax  # noqa: E402
import pytest  # noqa: E402
from hypothesis import HealthCheck, settings  # noqa: E402

from uqd_envs import compiled  # noqa: E402

jax.config.update("jax_debug_key_reuse", True)
# start JAX now, with its default single CPU device, so that no test's order decides the device
# count (tests/envs/test_sharding.py runs the several-device side in a child process)
jax.devices()


def pytest_xdist_auto_num_workers(config):
    """``-n auto``: one xdist worker more than the CPUs this process may use.

    Many tests spend much of their time waiting on the processes they start (``uqd`` commands,
    sweep workers, Ray's daemons and workers), and their worker's core idles meanwhile: a worker
    more keeps every core busy. On 2 cores the whole suite took 913 s with 2 workers and 829 s
    with 3 (one machine, one tree, back to back), at 1.7 GB more peak memory (13.3 GB in use at
    the peak, subprocesses included). ``--maxprocesses`` still caps the count, and
    ``PYTEST_XDIST_AUTO_NUM_WORKERS`` (xdist's own setting) wins.
    """
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
        return None
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return (usable or 1) + 1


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
