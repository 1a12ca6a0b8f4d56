"""Records the archives of every algorithm before the modular re-expression (issue 15).

Run at commit 987c685 (the last commit with one hand-written module per algorithm), under the
test suite's settings (XLA optimisation level 0, key-reuse checking on)::

    export XLA_FLAGS=--xla_backend_optimization_level=0
    python tests/algos/data/record_pre_composition_runs.py

It writes ``pre_composition_runs.npz`` beside itself: for each algorithm, the final store and the
evaluation counts of the small run on the noisy Arm that
``tests/algos/test_algorithms.py::test_every_algorithm_runs_within_budget_and_is_deterministic``
repeats on the composed algorithms (``uqd_algos.compose``) and compares.
"""

import pathlib

import jax
import numpy as np

import uqd_algos

# the settings of the test that compares
SETTINGS = dict(task="arm-v0", sampling_size=256, generations=3, num_cells=64)
ALGORITHMS = (
    "map-elites",
    "map-elites-random",
    "map-elites-sampling",
    "deep-grid",
    "deep-grid-sampling",
    "archive-sampling",
    "parallel-adaptive-sampling",
    "adaptive-sampling",
)


def recorded_run(name: str):
    """The final store of one small run: ``{field: array}``."""
    result = uqd_algos.run(
        name,
        SETTINGS["task"],
        SETTINGS["sampling_size"],
        SETTINGS["generations"],
        jax.random.key(0),
        log_every=2,
        num_reevals=8,
        num_cells=SETTINGS["num_cells"],
        progress=False,
    )
    store = result.store
    return {
        "genotypes": np.asarray(store.genotypes),
        "fitness": np.asarray(store.fitness),
        "descriptors": np.asarray(store.descriptors),
        "counts": np.asarray(store.counts),
        "evaluations": np.asarray(result.columns()["evaluations"]),
    }


if __name__ == "__main__":
    jax.config.update("jax_debug_key_reuse", True)
    arrays = {}
    for name in ALGORITHMS:
        for field, value in recorded_run(name).items():
            arrays[f"{name}/{field}"] = value
    np.savez_compressed(pathlib.Path(__file__).with_name("pre_composition_runs.npz"), **arrays)
