"""The memory-mapping guard of a long-lived process's compiled programs.

A clear drops every compiled program of its process. In a test worker that holds hundreds of
them it takes seconds (8-9 s measured), and the worker's later tests compile theirs again, so
the tests that clear run in a fresh child process of their own (:func:`_in_a_fresh_process`).
"""

import subprocess
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uqd_algos
from uqd_envs import compiled

ROOT = Path(__file__).resolve().parents[2]


def _in_a_fresh_process(scenario) -> None:
    """Runs ``scenario``, a function of this module, in a child process; fails with its output.

    The child inherits the test session's environment (XLA flags, compilation cache) and checks
    key reuse as the tests do.
    """
    code = (
        "import jax; jax.config.update('jax_debug_key_reuse', True)\n"
        f"from tests.envs import test_compiled; test_compiled.{scenario.__name__}()"
    )
    done = subprocess.run(
        [sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, f"{scenario.__name__} failed in its process:\n{done.stderr}"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc, Linux only")
def test_the_counts_are_read_from_proc():
    limit, count = compiled.mapping_limit(), compiled.mapping_count()
    assert isinstance(limit, int) and limit > 0
    assert isinstance(count, int) and 0 < count < limit


def crowded_process_drops_its_compiled_programs():
    """Run by the test below in a process of its own (it patches ``compiled`` for good)."""
    traces = []

    @jax.jit
    def double(x):
        traces.append(1)  # runs once per compilation (trace)
        return 2 * x

    cleared = []
    compiled.register_cache(lambda: cleared.append(1))
    double(jnp.ones(3))
    compiled.mapping_count = lambda: 100
    compiled.mapping_limit = lambda: 1000
    assert not compiled.release_if_crowded()  # 100 of 1000: below half
    double(jnp.ones(3))
    assert len(traces) == 1 and not cleared
    assert compiled.release_if_crowded(fraction=0.05)  # 100 > 50
    assert cleared == [1]
    double(jnp.ones(3))
    assert len(traces) == 2  # compiled again after the clear
    compiled.mapping_count = lambda: None  # unreadable: never clears
    assert not compiled.release_if_crowded(fraction=0.05)


def test_a_crowded_process_drops_its_compiled_programs():
    _in_a_fresh_process(crowded_process_drops_its_compiled_programs)


def run_after_a_clear_gives_the_same_result():
    """Run by the test below in a process of its own (it patches ``compiled`` for good)."""
    kwargs = dict(log_every=2, num_reevals=4, num_cells=16, progress=False)
    first = uqd_algos.run("map-elites", "arm-v0", 64, 2, jax.random.key(3), **kwargs)
    # every compilation of the second run finds the process crowded and clears first
    compiled.mapping_limit = lambda: 1
    second = uqd_algos.run("map-elites", "arm-v0", 64, 2, jax.random.key(3), **kwargs)
    assert second.compile_s > 0  # everything was compiled again
    np.testing.assert_array_equal(first.store.fitness, second.store.fitness)
    np.testing.assert_array_equal(
        first.columns()["corrected_qd_score"], second.columns()["corrected_qd_score"]
    )


def test_a_run_after_a_clear_gives_the_same_result():
    _in_a_fresh_process(run_after_a_clear_gives_the_same_result)


def test_bad_fractions_are_refused():
    with pytest.raises(ValueError, match=r"fraction must be in \(0, 1\], got 0"):
        compiled.release_if_crowded(0)
    with pytest.raises(TypeError, match="fraction must be a number, got str"):
        compiled.release_if_crowded("half")
    with pytest.raises(TypeError, match="clear_fn must be callable, got int"):
        compiled.register_cache(3)
