"""The algorithms: budgets, the registry, exact running means, determinism, a small replication."""

import dataclasses
import pathlib

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uqd_algos
import uqd_envs
from tests.algos.recording import check_sample_means, recording_evaluator
from tests.algos.registry import SMALL_RUN, needs_preference, per_algorithm, task_for
from uqd_algos.core import Problem
from uqd_envs import archive

# -- budgets (docs/methodology.md: Sampling size and batch size) --------------------------------

SIZES = (256, 1024, 4096, 16384)
# the table of docs/methodology.md, Sampling size and batch size; None where the algorithm is
# undefined
PAPER_BATCH = {
    "map-elites": (256, 1024, 4096, 16384),
    "map-elites-random": (256, 1024, 4096, 16384),
    "map-elites-sampling": (8, 32, 128, 512),
    "deep-grid": (256, 1024, 4096, 16384),
    "deep-grid-sampling": (32, 128, 512, 2048),
    "archive-sampling": (None, None, 2048, 14336),
    "parallel-adaptive-sampling": (None, None, 2048, 14336),
}
PAPER_EVALS = {  # evaluations per generation: N * B, or C * D + B for the archive re-evaluators
    "map-elites-sampling": (256, 1024, 4096, 16384),
    "deep-grid-sampling": (256, 1024, 4096, 16384),
    "archive-sampling": (None, None, 4096, 16384),
}


@pytest.mark.parametrize("name", list(PAPER_BATCH))
def test_budget_table_of_the_paper(name):
    config = uqd_algos.make_config(name)
    for size, batch in zip(SIZES, PAPER_BATCH[name], strict=True):
        if batch is None:
            with pytest.raises(ValueError, match="smallest valid sampling_size is 2049"):
                config.budget(size, 1024)
            continue
        budget = config.budget(size, 1024)
        assert budget.batch_size == batch
        assert budget.init_batch_size == batch
        assert budget.evaluations_per_generation <= size
        expected = PAPER_EVALS.get(name, SIZES)[SIZES.index(size)]
        assert budget.evaluations_per_generation == expected


def test_adaptive_sampling_budget_is_one_evaluation_per_round():
    budget = uqd_algos.make_config("adaptive-sampling").budget(1024)
    assert (budget.request_size, budget.requests_per_generation) == (1, 1024)
    assert budget.evaluations_per_generation == 1024


def test_undefined_sampling_sizes_say_the_smallest_valid_one():
    with pytest.raises(ValueError, match="smallest valid sampling_size is 32"):
        uqd_algos.make_config("map-elites-sampling").budget(31)
    with pytest.raises(ValueError, match="smallest valid sampling_size is 129"):
        uqd_algos.make_config("archive-sampling").budget(128, num_cells=64)
    assert uqd_algos.make_config("archive-sampling").budget(2049).batch_size == 1
    with pytest.raises(TypeError, match="sampling_size must be an int"):
        uqd_algos.make_config("map-elites").budget(100.0)


def test_registry_names_and_errors():
    assert uqd_algos.list_algorithms() == (
        "map-elites",
        "map-elites-random",
        "map-elites-sampling",
        "deep-grid",
        "deep-grid-sampling",
        "archive-sampling",
        "parallel-adaptive-sampling",
        "adaptive-sampling",
        "extract-map-elites",
        "map-elites-low-spread",
        "map-elites-sampling-reprod",
        "map-elites-weighted",
        "map-elites-delta",
        "archive-sampling-reprod",
        "archive-sampling-weighted",
        "archive-sampling-delta",
        "mome-r",
    )
    assert uqd_algos.make_config("deep-grid", depth=8).depth == 8
    with pytest.raises(ValueError, match=r"unknown algorithm 'map-elite'.*'map-elites'"):
        uqd_algos.make_config("map-elite")
    with pytest.raises(ValueError, match=r"unknown parameters \['dept'\].*depth"):
        uqd_algos.make_config("deep-grid", dept=8)
    with pytest.raises(ValueError, match="depth must be a positive int"):
        uqd_algos.make_config("archive-sampling", depth=0)
    with pytest.raises(ValueError, match="num_samples must be a positive int, got 0"):
        uqd_algos.make_config("map-elites", num_samples=0)
    with pytest.raises(TypeError, match="algorithm must be a str"):
        uqd_algos.make_config(None)
    for name in uqd_algos.list_algorithms():
        hash(uqd_algos.make_config(name))  # frozen: usable as static configuration


# -- exact running means and aligned counts ----------------------------------------------------


def _drive(name, generations, *, num_cells=16, sampling_size=96, seed=0):
    """Runs an algorithm by hand, recording every sample each genotype received."""
    task = uqd_envs.make("arm-v0")
    config = uqd_algos.make_config(name)
    problem = Problem(
        sampling_size=sampling_size,
        num_cells=num_cells,
        genotype_size=8,
        descriptor_size=2,
        genotype_bounds=(0.0, 1.0),
    )
    algorithm = config.build(problem)
    centroids = archive.cvt_centroids(
        jax.random.key(0), num_cells, descriptor_bounds=((0, 0), (1, 1)), num_samples=2000
    )
    lookup = archive.cell_lookup(centroids)
    keys = iter(jax.random.split(jax.random.key(seed), 4 * generations + 4))
    samples: dict[bytes, list] = {}

    evaluate = recording_evaluator(task, keys, samples)
    request = algorithm.init_request(task.init_params(next(keys), algorithm.budget.init_batch_size))
    state = jax.jit(algorithm.init)(next(keys), lookup, request, *evaluate(request))
    infos, traces = [], []

    def counted(fn):
        def traced(*args):
            traces.append(fn)
            return fn(*args)

        return jax.jit(traced)

    ask, tell = counted(algorithm.ask), counted(algorithm.tell)
    for _ in range(generations):
        request = ask(next(keys), state)
        infos.append(request.info)
        assert int(request.mask.sum()) <= sampling_size
        state = tell(next(keys), state, request, *evaluate(request))
    assert len(traces) == 2  # ask and tell compiled once each, whatever changed in the state
    return state, samples, infos


def _check_running_means(state, samples):
    return check_sample_means(state.store, samples)


def test_archive_sampling_keeps_exact_running_means():
    state, samples, _ = _drive("archive-sampling", 12)
    assert _check_running_means(state, samples) >= 16
    assert int(state.store.counts.max()) > 2  # members did accumulate re-evaluations


def test_parallel_adaptive_sampling_counts_are_aligned():
    state, samples, infos = _drive("parallel-adaptive-sampling", 12, sampling_size=40)
    n_t = [int(info[0]) for info in infos]
    assert n_t[0] == 1 and max(n_t) > 1  # N_t grew with the median count, without recompiling
    assert _check_running_means(state, samples) >= 8


def test_samples_per_offspring_is_the_floored_median():
    from uqd_algos.modules.samples import median_samples as samples_per_offspring

    counts = jnp.asarray([[3, 4], [6, 0], [0, 0]])
    occupied = counts > 0
    n_t, b_t = samples_per_offspring(counts, occupied, 100, None)
    assert (int(n_t), int(b_t)) == (4, 25)  # median(3, 4, 6) = 4
    n_t, b_t = samples_per_offspring(jnp.asarray([[2, 3]]), jnp.asarray([[True, True]]), 9, None)
    assert (int(n_t), int(b_t)) == (2, 4)  # floor(2.5)
    n_t, _ = samples_per_offspring(counts, jnp.zeros_like(occupied), 100, None)
    assert int(n_t) == 1  # empty archive
    n_t, b_t = samples_per_offspring(counts, occupied, 100, 2)
    assert (int(n_t), int(b_t)) == (2, 50)  # max_samples


def test_sampling_variants_store_the_mean_of_n_samples():
    state, samples, _ = _drive("map-elites-sampling", 4, sampling_size=256)
    assert _check_running_means(state, samples) >= 4
    assert set(np.asarray(state.store.counts)[np.asarray(state.store.occupancy)]) == {32}


# -- every registered algorithm through the runner ----------------------------------------------


# the runs of the eight algorithms written one module each, before their re-expression as
# compositions of modules (tests/algos/data/record_pre_composition_runs.py, commit 987c685)
PRE_COMPOSITION = np.load(pathlib.Path(__file__).parent / "data" / "pre_composition_runs.npz")


@pytest.mark.parametrize("name", per_algorithm())
def test_every_algorithm_runs_within_budget_and_is_deterministic(name):
    kwargs = dict(SMALL_RUN, progress=False)
    size = kwargs.pop("sampling_size")
    task = task_for(name)
    first = uqd_algos.run(name, task, size, 3, jax.random.key(0), **kwargs)
    if f"{name}/fitness" in PRE_COMPOSITION:
        # the same run as before: bit-equal on the machine that recorded it (the arithmetic is
        # unchanged); 1e-6 relative leaves room for another CPU's instruction set
        np.testing.assert_array_equal(
            first.columns()["evaluations"], PRE_COMPOSITION[f"{name}/evaluations"]
        )
        np.testing.assert_array_equal(first.store.counts, PRE_COMPOSITION[f"{name}/counts"])
        for field in ("genotypes", "fitness", "descriptors"):
            np.testing.assert_allclose(
                getattr(first.store, field), PRE_COMPOSITION[f"{name}/{field}"], rtol=1e-6
            )
    again = uqd_algos.run(name, task, size, 3, jax.random.key(0), **kwargs)
    other = uqd_algos.run(name, task, size, 3, jax.random.key(1), **kwargs)
    assert [row.generation for row in first.rows] == [0, 2, 3]
    evaluations = first.columns()["evaluations"]
    assert 0 < evaluations[0] <= size  # the initial population fits one generation's budget
    assert np.all(np.diff(evaluations) > 0)
    assert evaluations[-1] <= evaluations[0] + 3 * size
    for a, b in ((first.columns(), again.columns()),):
        for column in a:
            if column not in ("time_s", "wall_s"):
                np.testing.assert_array_equal(a[column], b[column])
    np.testing.assert_array_equal(first.store.genotypes, again.store.genotypes)
    assert not np.array_equal(first.store.genotypes, other.store.genotypes)
    cells = (SMALL_RUN["num_cells"],)
    assert first.archive.fitness.shape == cells and first.corrected.fitness.shape == cells
    assert first.dispersion.fitness.shape == cells and first.dispersion.dispersion == "std"


def test_deep_grid_logs_the_best_solution_series_beside_the_in_cell_one():
    kwargs = dict(log_every=2, num_reevals=8, num_cells=64, progress=False)
    exact = uqd_algos.run("deep-grid", "arm-deterministic-v0", 256, 2, jax.random.key(0), **kwargs)
    columns = exact.columns()
    # deterministic: re-evaluating each cell's best solution gives back its stored fitness
    np.testing.assert_allclose(columns["best_corrected_qd_score"], columns["best_qd_score"])
    np.testing.assert_allclose(columns["best_qd_score_loss"], 0.0, atol=1e-6)
    noisy = uqd_algos.run("deep-grid", "arm-v0", 256, 2, jax.random.key(0), **kwargs).columns()
    assert np.all(noisy["best_qd_score"] != noisy["qd_score"])  # in-cell: other draws
    assert np.all(noisy["best_qd_score_loss"] > 0)  # lucky single evaluations are corrected
    plain = uqd_algos.run("map-elites", "arm-v0", 256, 2, jax.random.key(0), **kwargs).columns()
    for name in ("qd_score", "corrected_qd_score", "qd_score_loss"):
        np.testing.assert_array_equal(plain[f"best_{name}"], plain[name])


# -- a small qualitative replication of the paper (noisy and deterministic Arm) -----------------

REPLICATION = dict(log_every=30, num_reevals=64, num_cells=256, progress=False)


@pytest.fixture(scope="module")
def replication():
    # The staged loop gives the fused scan's runs (test_staged_and_host_loops_match_the_fused_
    # scan) and compiles only an ask and a tell: 1.5 s less per algorithm. Adaptive sampling's
    # staged loop has one round per evaluation, 30 x 1024 here, and its fused scan is 19 s sooner.
    return {
        name: uqd_algos.run(
            name,
            "arm-v0",
            1024,
            30,
            jax.random.key(0),
            fused=name == "adaptive-sampling",
            **REPLICATION,
        ).final
        for name in uqd_algos.list_algorithms()
        # the algorithms that rank by QD-Score's fitness: not the trade-off family, which picks
        # elites for their reproducibility (tests/algos/test_reproducibility.py, test_mome_r.py)
        if not _trades_off(name)
    }


def _trades_off(name: str) -> bool:
    composition = getattr(uqd_algos.make_config(name), "composition", None)
    return composition is not None and composition.reproducible


def test_map_elites_has_the_largest_qd_score_loss_on_the_noisy_arm(replication):
    losses = {name: final.qd_score_loss for name, final in replication.items()}
    assert max(losses, key=losses.get) == "map-elites", losses
    # and every uncertainty-aware algorithm loses less than it
    for name, loss in losses.items():
        assert loss > 0, (name, loss)


@pytest.mark.parametrize("name", uqd_algos.list_algorithms())
def test_no_algorithm_loses_qd_score_on_the_deterministic_arm(name):
    # every re-evaluation of every stored solution gives back its stored fitness and cell, at
    # any scale: the small one of the determinism test above
    kwargs = dict(log_every=2, num_reevals=8, num_cells=64, progress=False)
    # (an algorithm that takes a preference is given its own: the Arm declares none). The
    # staged loop, which gives the fused scan's runs (test_staged_and_host_loops_match_the_fused_
    # scan) and compiles less: its ask and tell, not a whole segment per algorithm and task
    config = uqd_algos.make_config(
        name, **({"preference": (0.02, 0.02)} if needs_preference(name) else {})
    )
    result = uqd_algos.run(
        config, "arm-deterministic-v0", 256, 3, jax.random.key(0), fused=False, **kwargs
    )
    for row in result.rows:
        assert abs(row.qd_score_loss) < 1e-6, (name, row)
        assert row.qd_score > 0


def test_run_rejects_bad_arguments():
    key = jax.random.key(0)
    with pytest.raises(ValueError, match="unknown task_id"):
        uqd_algos.run("map-elites", "arm-v7", 64, 1, key)
    with pytest.raises(ValueError, match="unknown algorithm"):
        uqd_algos.run("map-elitez", "arm-v0", 64, 1, key)
    with pytest.raises(ValueError, match="smallest valid sampling_size is 2049"):
        uqd_algos.run("archive-sampling", "arm-v0", 1024, 1, key)
    with pytest.raises(ValueError, match="generations must be an int >= 0"):
        uqd_algos.run("map-elites", "arm-v0", 64, -1, key)
    with pytest.raises(ValueError, match="log_every must be a positive int"):
        uqd_algos.run("map-elites", "arm-v0", 64, 1, key, log_every=0)
    with pytest.raises(TypeError, match="key must be a typed PRNG key"):
        uqd_algos.run("map-elites", "arm-v0", 64, 1, 0)
    with pytest.raises(TypeError, match="algorithm must be a registered name or"):
        uqd_algos.run(3.5, "arm-v0", 64, 1, key)
    with pytest.raises(TypeError, match="task must be a task id"):
        uqd_algos.run("map-elites", 3, 64, 1, key)


def test_run_accepts_configs_and_tasks_and_zero_generations():
    task = uqd_envs.make("arm-deterministic-v0")
    config = dataclasses.replace(uqd_algos.make_config("deep-grid"), depth=4)
    result = uqd_algos.run(
        config, task, 64, 0, jax.random.key(0), num_cells=32, progress=False, num_reevals=4
    )
    assert len(result.rows) == 1 and result.rows[0].generation == 0
    assert result.store.depth == 4


@pytest.mark.parametrize("name", ["map-elites", "parallel-adaptive-sampling"])
def test_staged_and_host_loops_match_the_fused_scan(name):
    jitted = uqd_envs.make("arm-v0")
    host = uqd_envs.Task(dataclasses.replace(jitted.spec, jittable=False), jitted.simulate_fn)
    # the Arm declared with an episode: a jittable task that stages its evaluation
    staged = _arm_with_an_episode()
    kwargs = dict(log_every=2, num_reevals=8, num_cells=32, progress=False)
    size = 128 if name == "map-elites" else 96
    fused = uqd_algos.run(name, jitted, size, 3, jax.random.key(0), **kwargs)
    assert fused.compile_s > 0  # the fused segment is compiled (the Arm's default)
    for other in (
        uqd_algos.run(name, jitted, size, 3, jax.random.key(0), fused=False, **kwargs),
        uqd_algos.run(name, staged, size, 3, jax.random.key(0), **kwargs),
        uqd_algos.run(name, host, size, 3, jax.random.key(0), **kwargs),
    ):
        np.testing.assert_array_equal(
            fused.columns()["evaluations"], other.columns()["evaluations"]
        )
        np.testing.assert_allclose(fused.store.fitness, other.store.fitness, atol=1e-5)
        np.testing.assert_allclose(
            fused.columns()["corrected_qd_score"], other.columns()["corrected_qd_score"], rtol=1e-5
        )
    with pytest.raises(ValueError, match="fused=True needs a jittable task"):
        uqd_algos.run(name, host, size, 1, jax.random.key(0), fused=True, **kwargs)
    with pytest.raises(TypeError, match="fused must be a bool or None"):
        uqd_algos.run(name, jitted, size, 1, jax.random.key(0), fused="yes", **kwargs)


def test_the_staged_loop_draws_a_segments_round_keys_as_one_array():
    # Adaptive-sampling plays sampling_size rounds a generation: a staged segment of the
    # paper's 16384 over 30 generations has 491,520 round keys. They come out of the key
    # program as one array of key data (a program with one output per round took 15 s to
    # compile for 4096 rounds and ran out of memory for 30 * 1024), the fused scan's keys
    from uqd_algos.runner.staged import round_keys

    keys = round_keys(30, 16384)
    assert jax.eval_shape(keys, jax.random.key(0)).shape == (30 * 16384, 2)
    small = np.asarray(round_keys(3, 5)(jax.random.key(0)))
    expected = [jax.random.split(k, 5) for k in jax.random.split(jax.random.key(0), 3)]
    np.testing.assert_array_equal(small, np.concatenate([jax.random.key_data(k) for k in expected]))


def _arm_with_an_episode() -> uqd_envs.Task:
    arm = uqd_envs.make("arm-v0")
    return uqd_envs.Task(dataclasses.replace(arm.spec, episode_length=1), arm.simulate_fn)


def test_a_staged_task_compiles_its_simulation_once_for_every_caller():
    # requests, initial population, single-depth and in-cell re-evaluations of 16 rows each
    # (16 cells, M = 1): one simulation program serves them all, and evaluate() too
    task = _arm_with_an_episode()
    assert task.stages_evaluation and task.num_traces == 0
    kwargs = dict(log_every=1, num_reevals=1, num_cells=16, progress=False)
    for name in ("map-elites", "deep-grid"):
        result = uqd_algos.run(name, task, 16, 2, jax.random.key(0), **kwargs)
        assert result.final.coverage > 0
    task.evaluate(task.init_params(jax.random.key(1), 16), jax.random.split(jax.random.key(2), 16))
    assert task.num_traces == 1
    task.evaluate(task.init_params(jax.random.key(1), 8), jax.random.split(jax.random.key(2), 8))
    assert task.num_traces == 2  # a new batch size is a new program


@pytest.mark.parametrize("path", ["fused", "staged", "host"])
def test_times_do_not_depend_on_what_the_process_compiled_before(path):
    # the first run compiles everything (a sampling size no other test uses), the second finds
    # it compiled: with compilation outside the clock their times agree within a small factor
    # (before, the first run's key derivation compiled under the clock: ~0.25 s against ~1 ms)
    task = "arm-v0"
    if path == "host":
        task = uqd_envs.make("walker-v0", backend="mujoco", episode_length=3)
    kwargs = dict(log_every=2, num_reevals=4, num_cells=16, progress=False)
    if path != "host":
        kwargs["fused"] = path == "fused"
    first = uqd_algos.run("map-elites", task, 200, 4, jax.random.key(0), **kwargs)
    second = uqd_algos.run("map-elites", task, 200, 4, jax.random.key(1), **kwargs)
    assert first.compile_s > 0 and second.compile_s == 0
    for a, b in zip(first.rows, second.rows, strict=True):
        # a factor of 10 and 50 ms of slack for a busy machine; compilation costs far more
        assert a.time_s <= 10 * b.time_s + 0.05, (a.generation, a.time_s, b.time_s)
    # the paper's clock counts the compilation: all of the first run's, none for the second
    assert all(row.wall_s >= row.time_s for row in first.rows)
    np.testing.assert_allclose(first.final.wall_s, first.final.time_s + first.compile_s)
    assert [row.wall_s for row in second.rows] == [row.time_s for row in second.rows]


def test_a_resumed_run_carries_its_compilation_seconds_on_the_paper_clock():
    # a sampling size no other test uses: the first run compiles its programs
    args = ("map-elites", "arm-v0", 88, 4)
    kwargs = dict(log_every=2, num_reevals=4, num_cells=16, progress=False)
    checkpoints = []
    first = uqd_algos.run(*args, jax.random.key(0), on_log=checkpoints.append, **kwargs)
    middle = checkpoints[1]
    assert middle.generation == 2 and middle.wall_s == first.rows[1].wall_s
    resumed = uqd_algos.run(*args, jax.random.key(0), resume=middle, **kwargs)
    assert resumed.compile_s == 0  # this process had compiled it all
    carried = middle.wall_s - middle.time_s
    assert carried > 0
    np.testing.assert_allclose(resumed.final.wall_s - resumed.final.time_s, carried)


def test_run_refuses_bool_counts_and_takes_numpy_integers():
    key = jax.random.key(0)
    kwargs = dict(num_cells=8, num_reevals=2, progress=False)
    with pytest.raises(TypeError, match="sampling_size must be an int >= 0, got bool True"):
        uqd_algos.run("map-elites", "arm-v0", True, 1, key, **kwargs)
    with pytest.raises(TypeError, match="generations must be an int >= 0, got bool True"):
        uqd_algos.run("map-elites", "arm-v0", 64, True, key, **kwargs)
    result = uqd_algos.run("map-elites", "arm-v0", np.int64(64), np.int32(1), key, **kwargs)
    assert (result.sampling_size, result.generations) == (64, 1)
    assert type(result.sampling_size) is int and type(result.generations) is int


def test_check_int_is_the_one_count_check():
    assert uqd_algos.check_int("n", np.int64(3)) == 3 and type(uqd_algos.check_int("n", 3)) is int
    assert uqd_algos.check_int("n", None, optional=True) is None
    assert uqd_algos.check_int("seed", 0, minimum=0) == 0
    with pytest.raises(TypeError, match="n must be a positive int, got bool True"):
        uqd_algos.check_int("n", True)
    with pytest.raises(TypeError, match=r"n must be a positive int or None, got float 2\.0"):
        uqd_algos.check_int("n", 2.0, optional=True)
    with pytest.raises(ValueError, match="seed must be an int >= 0, got -1"):
        uqd_algos.check_int("seed", -1, minimum=0)
    with pytest.raises(ValueError, match="n must be a positive int, got str '3'"):
        uqd_algos.check_int("n", "3", type_error=ValueError)  # a config file's field
    # the configs use it: a numpy count is taken, a bool refused by name
    assert uqd_algos.make_config("deep-grid", depth=np.int32(4)).budget(64).batch_size == 64
    with pytest.raises(TypeError, match="depth must be a positive int, got bool True"):
        uqd_algos.make_config("extract-map-elites", depth=True)
