"""The memory-mapping guard of a long-lived process's compiled programs."""

import sys

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uqd_algos
from uqd_envs import compiled


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc, Linux only")
def test_the_counts_are_read_from_proc():
    limit, count = compiled.mapping_limit(), compiled.mapping_count()
    assert isinstance(limit, int) and limit > 0
    assert isinstance(count, int) and 0 < count < limit


def test_a_crowded_process_drops_its_compiled_programs(monkeypatch):
    traces = []

    @jax.jit
    def double(x):
        traces.append(1)  # runs once per compilation (trace)
        return 2 * x

    cleared = []
    monkeypatch.setattr(compiled, "_CACHES", list(compiled._CACHES))  # restored afterwards
    compiled.register_cache(lambda: cleared.append(1))
    double(jnp.ones(3))
    monkeypatch.setattr(compiled, "mapping_count", lambda: 100)
    monkeypatch.setattr(compiled, "mapping_limit", lambda: 1000)
    assert not compiled.release_if_crowded()  # 100 of 1000: below half
    double(jnp.ones(3))
    assert len(traces) == 1 and not cleared
    assert compiled.release_if_crowded(fraction=0.05)  # 100 > 50
    assert cleared == [1]
    double(jnp.ones(3))
    assert len(traces) == 2  # compiled again after the clear
    monkeypatch.setattr(compiled, "mapping_count", lambda: None)  # unreadable: never clears
    assert not compiled.release_if_crowded(fraction=0.05)


def test_a_run_after_a_clear_gives_the_same_result(monkeypatch):
    kwargs = dict(log_every=2, num_reevals=4, num_cells=16, progress=False)
    first = uqd_algos.run("map-elites", "arm-v0", 64, 2, jax.random.key(3), **kwargs)
    # every compilation of the second run finds the process crowded and clears first
    monkeypatch.setattr(compiled, "mapping_limit", lambda: 1)
    second = uqd_algos.run("map-elites", "arm-v0", 64, 2, jax.random.key(3), **kwargs)
    assert second.compile_s > 0  # everything was compiled again
    np.testing.assert_array_equal(first.store.fitness, second.store.fitness)
    np.testing.assert_array_equal(
        first.columns()["corrected_qd_score"], second.columns()["corrected_qd_score"]
    )


def test_bad_fractions_are_refused():
    with pytest.raises(ValueError, match=r"fraction must be in \(0, 1\], got 0"):
        compiled.release_if_crowded(0)
    with pytest.raises(TypeError, match="fraction must be a number, got str"):
        compiled.release_if_crowded("half")
    with pytest.raises(TypeError, match="clear_fn must be callable, got int"):
        compiled.register_cache(3)
