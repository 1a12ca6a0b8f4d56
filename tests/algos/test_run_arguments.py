"""Arguments of :func:`uqd_algos.run` refused before anything runs, naming the argument."""

import jax
import pytest

import uqd_algos

MAX_SAMPLING_SIZE = 2**31 - 1  # evaluations are counted in int32

SMALL = dict(log_every=1, num_reevals=2, num_cells=16, progress=False)


@pytest.mark.parametrize("algorithm", ["map-elites", "archive-sampling"])
def test_a_sampling_size_beyond_int32_is_refused_with_the_largest_accepted(algorithm):
    with pytest.raises(ValueError, match=rf"sampling_size must be at most {MAX_SAMPLING_SIZE} "):
        uqd_algos.run(algorithm, "arm-v0", 10**12, 1, jax.random.key(0), **SMALL)
    with pytest.raises(ValueError, match=rf"at most {MAX_SAMPLING_SIZE} .*got 1000000000000"):
        uqd_algos.make_config(algorithm).budget(10**12)
    assert uqd_algos.core.MAX_SAMPLING_SIZE == MAX_SAMPLING_SIZE


def _must_not_run(checkpoint):
    raise AssertionError(f"the run started (generation {checkpoint.generation} logged)")


def test_more_evaluations_than_the_int32_counter_holds_are_refused():
    with pytest.raises(
        ValueError, match=r"map-elites: 600000 generations at sampling_size=4096 count up to"
    ):
        uqd_algos.run(
            "map-elites", "arm-v0", 4096, 600_000, jax.random.key(0), on_log=_must_not_run, **SMALL
        )


@pytest.mark.parametrize("on_log", [5, "print"])
def test_an_on_log_that_is_not_callable_is_refused_before_the_run(on_log):
    with pytest.raises(TypeError, match=r"on_log must be a callable taking a Checkpoint"):
        uqd_algos.run("map-elites", "arm-v0", 8, 1, jax.random.key(0), on_log=on_log, **SMALL)
