"""Metrics: closed forms, the corrected archive, reproducibility scores, convergence time."""

import dataclasses
import logging

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uqd_envs
from uqd_envs import archive, metrics
from uqd_envs.task import Task

# -- QD-Score, coverage, max fitness, loss --------------------------------------------------------


def test_qd_metrics_closed_form():
    fitness = jnp.asarray([-0.1, -jnp.inf, -0.3, -jnp.inf])
    result = metrics.qd_metrics(fitness, qd_offset=1.0)
    assert float(result.qd_score) == pytest.approx(0.9 + 0.7)
    assert float(result.coverage) == 0.5
    assert float(result.max_fitness) == pytest.approx(-0.1)
    assert float(metrics.qd_score(fitness, qd_offset=0.0)) == pytest.approx(-0.4)
    assert float(metrics.qd_score(fitness, qd_offset=900)) == pytest.approx(1800 - 0.4, rel=1e-6)


def test_qd_metrics_with_an_explicit_occupancy_and_an_empty_archive():
    fitness = jnp.asarray([2.0, 5.0, 1.0])
    occupancy = jnp.asarray([True, False, True])
    assert float(metrics.qd_score(fitness, qd_offset=1, occupancy=occupancy)) == 5.0
    assert float(metrics.max_fitness(fitness, occupancy=occupancy)) == 2.0
    assert float(metrics.coverage(fitness, occupancy=occupancy)) == pytest.approx(2 / 3)
    empty = jnp.full((4,), -jnp.inf)
    result = metrics.qd_metrics(empty, qd_offset=1.0)
    assert float(result.qd_score) == 0.0 and float(result.coverage) == 0.0
    assert float(result.max_fitness) == -np.inf


def test_qd_metrics_are_jittable():
    fitness = jnp.asarray([-0.1, -jnp.inf, -0.3])
    jitted = jax.jit(lambda f: metrics.qd_metrics(f, qd_offset=1.0))(fitness)
    assert float(jitted.qd_score) == pytest.approx(1.6)


def test_qd_metrics_bad_input():
    with pytest.raises(ValueError, match=r"finite in every filled cell.*\[1\]"):
        metrics.qd_score(jnp.asarray([0.0, jnp.nan]), qd_offset=1, occupancy=jnp.ones(2, bool))
    with pytest.raises(ValueError, match="occupancy must have shape"):
        metrics.qd_score(jnp.zeros(3), qd_offset=1, occupancy=jnp.ones(2, bool))
    with pytest.raises(TypeError, match="occupancy must be a boolean array"):
        metrics.coverage(jnp.zeros(3), occupancy=jnp.ones(3))
    with pytest.raises(ValueError, match=r"fitness must be 1-D, got shape \(3, 1\)"):
        metrics.qd_score(jnp.zeros((3, 1)), qd_offset=1)
    with pytest.raises(TypeError, match="fitness must be a floating-point array"):
        metrics.max_fitness(jnp.zeros(3, jnp.int32))
    with pytest.raises(ValueError, match="qd_offset must be finite"):
        metrics.qd_score(jnp.zeros(3), qd_offset=float("nan"))
    with pytest.raises(TypeError, match="qd_offset must be a number"):
        metrics.qd_score(jnp.zeros(3), qd_offset="1")


def test_qd_score_loss_closed_form():
    assert float(metrics.qd_score_loss(200.0, 150.0)) == pytest.approx(0.25)
    assert float(metrics.qd_score_loss(100.0, 120.0)) == pytest.approx(-0.2)
    assert float(metrics.qd_score_loss(0.0, 0.0)) == 0.0
    assert float(metrics.qd_score_loss(0.0, 3.0)) == 1.0
    np.testing.assert_allclose(metrics.qd_score_loss([10.0, 0.0], [5.0, 0.0]), [0.5, 0.0])
    with pytest.raises(ValueError, match="same shape"):
        metrics.qd_score_loss([1.0, 2.0], 1.0)
    assert float(metrics.qd_score_loss(2, np.float32(1.0))) == 0.5  # any real numbers
    # a string gave JAX's conversion error, naming no argument
    with pytest.raises(TypeError, match="qd must be a real number or an array of them, got str"):
        metrics.qd_score_loss("a", 1.0)
    with pytest.raises(TypeError, match=r"corrected_qd must be a real number .* got dtype bool"):
        metrics.qd_score_loss(1.0, True)


# -- the corrected archive ------------------------------------------------------------------------

CELLS = 64


@pytest.fixture(scope="module")
def centroids():
    return archive.cvt_centroids(
        jax.random.key(0), CELLS, descriptor_bounds=((0.0, 0.0), (1.0, 1.0)), num_samples=5000
    )


def _single_evaluation_archive(task, centroids, n=4000, seed=1):
    params_key, keys_key = jax.random.split(jax.random.key(seed))
    params = task.random_params(params_key, n)
    fitness, descriptors = task.evaluate(params, jax.random.split(keys_key, n))
    return archive.fill_archive(centroids, params, fitness, descriptors)


def _reevaluate(task, original, centroids, *, seed, **kwargs):
    return metrics.reevaluate(
        task,
        original.genotypes,
        key=jax.random.key(seed),
        centroids=centroids,
        occupancy=original.occupancy,
        **kwargs,
    )


def test_corrected_archive_of_a_deterministic_task_is_the_archive(centroids):
    task = uqd_envs.make("arm-deterministic-v0")
    original = _single_evaluation_archive(task, centroids)
    result = _reevaluate(task, original, centroids, seed=2, num_reevals=32)
    np.testing.assert_array_equal(result.corrected.occupancy, original.occupancy)
    np.testing.assert_allclose(result.corrected.fitness, original.fitness, atol=1e-6)
    np.testing.assert_allclose(result.corrected.descriptors, original.descriptors, atol=1e-6)
    np.testing.assert_array_equal(result.corrected.genotypes, original.genotypes)
    filled = np.asarray(original.occupancy)
    np.testing.assert_array_equal(np.asarray(result.fitness_std)[filled], 0.0)
    assert np.all(np.isnan(np.asarray(result.fitness_std)[~filled]))
    loss = metrics.qd_score_loss(
        metrics.qd_score(original.fitness, qd_offset=1.0),
        metrics.qd_score(result.corrected.fitness, qd_offset=1.0),
    )
    assert abs(float(loss)) < 1e-6


def test_noisy_single_evaluations_lose_qd_score_when_corrected(centroids):
    task = uqd_envs.make("arm-v0")
    original = _single_evaluation_archive(task, centroids)
    result = _reevaluate(task, original, centroids, seed=2, num_reevals=128)
    qd = float(metrics.qd_score(original.fitness, qd_offset=1.0))
    corrected = float(metrics.qd_score(result.corrected.fitness, qd_offset=1.0))
    # lucky evaluations are kept by the elitist archive: corrected fitness falls on average by
    # about the expected max of the noise within a cell, and cells are lost to descriptor moves
    assert corrected < qd
    assert float(metrics.qd_score_loss(qd, corrected)) > 0.01
    assert float(metrics.coverage(result.corrected.fitness)) <= float(
        metrics.coverage(original.fitness)
    )
    filled = np.asarray(original.occupancy)
    drops = np.asarray(original.fitness)[filled] - np.asarray(result.fitness)[filled]
    # the stored fitness is optimistic: one-sided t-statistic of the mean drop above 3
    assert drops.mean() / (drops.std(ddof=1) / np.sqrt(drops.size)) > 3


def test_median_error_shrinks_as_m_grows(centroids):
    task = uqd_envs.make("arm-v0")
    original = _single_evaluation_archive(task, centroids)
    clean_f, clean_d = uqd_envs.tasks.arm.arm_kinematics(original.genotypes)
    filled = np.asarray(original.occupancy)
    errors = {}
    for m in (4, 64, 1024):
        result = metrics.reevaluate(
            task,
            original.genotypes,
            key=jax.random.key(m),
            centroids=centroids,
            occupancy=original.occupancy,
            num_reevals=m,
        )
        error_f = np.abs(np.asarray(result.fitness) - np.asarray(clean_f))[filled]
        error_d = np.linalg.norm(np.asarray(result.descriptors) - np.asarray(clean_d), axis=1)
        errors[m] = (np.median(error_f), np.median(error_d[filled]))
    # the median's error falls as 1/sqrt(M): 16x more samples, 4x less error (tolerance 2x)
    for low, high in ((4, 64), (64, 1024)):
        assert errors[high][0] < errors[low][0] / 2
        assert errors[high][1] < errors[low][1] / 2
    assert errors[1024][0] < 0.01 * 1.2533 * 0.6745 / np.sqrt(1024) * 2


def test_mean_statistic_and_standard_deviations(centroids):
    task = uqd_envs.make("arm-v0")
    original = _single_evaluation_archive(task, centroids)
    result = _reevaluate(task, original, centroids, seed=3, num_reevals=512, statistic="mean")
    filled = np.asarray(original.occupancy)
    clean_f, _ = uqd_envs.tasks.arm.arm_kinematics(original.genotypes)
    # mean of 512 samples: sd 0.01 / sqrt(512) = 4.4e-4; 5 sd
    np.testing.assert_allclose(
        np.asarray(result.fitness)[filled], np.asarray(clean_f)[filled], atol=2.2e-3
    )
    # std of 512 samples of N(0, 1e-4): relative sd 1/sqrt(2 * 512) = 3.1%, averaged over cells
    np.testing.assert_allclose(np.mean(np.asarray(result.fitness_std)[filled]), 0.01, rtol=0.03)
    np.testing.assert_allclose(
        np.mean(np.asarray(result.descriptor_std)[filled], axis=0), [0.01, 0.01], rtol=0.03
    )


def test_fast_path_gives_the_samples_of_a_full_reevaluation(centroids):
    fast = uqd_envs.make("arm-v0")
    assert fast.spec.has_outcome_only_noise
    # the same task declared with a stochastic simulator takes the full path
    slow = Task(dataclasses.replace(fast.spec, deterministic_simulation=False), fast.simulate_fn)
    assert not slow.spec.has_outcome_only_noise
    original = _single_evaluation_archive(fast, centroids)
    kwargs = dict(centroids=centroids, occupancy=original.occupancy, num_reevals=64)
    a = metrics.reevaluate(fast, original.genotypes, key=jax.random.key(4), **kwargs)
    b = metrics.reevaluate(slow, original.genotypes, key=jax.random.key(4), **kwargs)
    for x, y in zip(a[1:5], b[1:5], strict=True):
        np.testing.assert_allclose(x, y, atol=1e-6)
    np.testing.assert_array_equal(a.corrected.occupancy, b.corrected.occupancy)


def test_fast_path_of_a_deep_archive_gives_the_samples_of_a_full_reevaluation(centroids):
    # with fewer samples (M=3) than slots (depth 5) the fast path simulates the drawn samples
    # rather than every slot; with more (M=8) it simulates every slot once
    fast = uqd_envs.make("arm-v0")
    slow = Task(dataclasses.replace(fast.spec, deterministic_simulation=False), fast.simulate_fn)
    genotypes = fast.random_params(jax.random.key(6), 4 * 5).reshape(4, 5, -1)
    slot_fitness = jax.random.uniform(jax.random.key(7), (4, 5)).at[1, 2:].set(-jnp.inf)
    for num_reevals in (3, 8):
        kwargs = dict(
            centroids=centroids,
            fitness=slot_fitness,
            num_reevals=num_reevals,
            selector=metrics.roulette_selector,
        )
        a = metrics.reevaluate(fast, genotypes, key=jax.random.key(8), **kwargs)
        b = metrics.reevaluate(slow, genotypes, key=jax.random.key(8), **kwargs)
        for x, y in zip(a[1:5], b[1:5], strict=True):
            np.testing.assert_allclose(x, y, atol=1e-6)
        assert np.all(np.asarray(a.fitness_std) > 0)  # noisy samples of drawn slots


def test_results_do_not_depend_on_the_chunk_size_or_on_other_rows(centroids):
    task = uqd_envs.make("arm-v0")
    original = _single_evaluation_archive(task, centroids)
    kwargs = dict(centroids=centroids, num_reevals=32)
    whole = metrics.reevaluate(
        task, original.genotypes, key=jax.random.key(5), occupancy=original.occupancy, **kwargs
    )
    chunked = metrics.reevaluate(
        task,
        original.genotypes,
        key=jax.random.key(5),
        occupancy=original.occupancy,
        max_evaluations_per_chunk=96,
        **kwargs,
    )
    for x, y in zip(whole[1:5], chunked[1:5], strict=True):
        np.testing.assert_allclose(x, y, atol=1e-6)
    # emptying other rows leaves a row's samples unchanged
    keep = np.zeros(CELLS, bool)
    keep[np.flatnonzero(np.asarray(original.occupancy))[:3]] = True
    partial = metrics.reevaluate(
        task, original.genotypes, key=jax.random.key(5), occupancy=jnp.asarray(keep), **kwargs
    )
    np.testing.assert_allclose(np.asarray(partial.fitness)[keep], np.asarray(whole.fitness)[keep])
    assert np.all(np.asarray(partial.fitness)[~keep] == -np.inf)


def test_an_archive_that_fills_up_is_scored_by_one_compiled_program(centroids):
    from uqd_envs.evaluation import resampling_chunk

    # a task object of its own, with its own compiled programs (uqd_envs.make hands out the
    # registry's shared one, which other tests of the worker may have scored other shapes with)
    entry = uqd_envs.registry.entry("arm-v0")
    task = entry.factory(entry.spec, **entry.options)
    assert task is not uqd_envs.make("arm-v0")
    original = _single_evaluation_archive(task, centroids)
    filled = np.flatnonzero(np.asarray(original.occupancy))
    assert len(filled) > 40
    for count in (1, 3, 17, len(filled)):
        keep = np.zeros(CELLS, bool)
        keep[filled[:count]] = True
        result = metrics.reevaluate(
            task,
            original.genotypes,
            key=jax.random.key(8),
            centroids=centroids,
            occupancy=jnp.asarray(keep),
            num_reevals=16,
        )
        assert np.sum(np.asarray(result.fitness) > -np.inf) == count
    run = resampling_chunk(task, 16, None, task.spec.has_outcome_only_noise)
    assert run._cache_size() == 1


def test_rescoring_an_archive_whose_filling_changed_compiles_nothing_new(centroids, caplog):
    # the keys of the last chunk's padding rows are split in powers of two and cut on the host:
    # a run's log points, each with its own number of filled cells, then reuse every program
    # (before, each new count compiled a split and two slices of keys)
    task = uqd_envs.make("arm-v0")
    original = _single_evaluation_archive(task, centroids)
    filled = np.flatnonzero(np.asarray(original.occupancy))

    def score(count):
        keep = np.zeros(CELLS, bool)
        keep[filled[:count]] = True
        result = metrics.reevaluate(
            task,
            original.genotypes,
            key=jax.random.key(count),
            centroids=centroids,
            occupancy=jnp.asarray(keep),
            num_reevals=16,
        )
        assert np.sum(np.asarray(result.fitness) > -np.inf) == count

    score(3)  # compiles the programs of an archive of this size
    # 5 to 13 filled of 64 rows: 52 to 60 padding rows, one power of two of padding keys
    with caplog.at_level(logging.WARNING), jax.log_compiles(True):
        for count in (5, 9, 13):
            score(count)
    compiled = [r.getMessage()[:120] for r in caplog.records if "Compiling" in r.getMessage()]
    assert compiled == []


def test_the_padding_keys_are_the_first_keys_of_a_split_of_their_count():
    from uqd_envs.metrics.estimates import first_keys as _first_keys

    for count in (1, 2, 3, 31, 32, 33):
        key = jax.random.key(count)
        expected = np.asarray(jax.random.key_data(jax.random.split(jax.random.clone(key), count)))
        np.testing.assert_array_equal(_first_keys(key, count), expected)


def test_same_key_same_result_different_key_different(centroids):
    task = uqd_envs.make("arm-v0")
    original = _single_evaluation_archive(task, centroids)
    kwargs = dict(centroids=centroids, occupancy=original.occupancy, num_reevals=16)
    a = metrics.reevaluate(task, original.genotypes, key=jax.random.key(6), **kwargs)
    b = metrics.reevaluate(task, original.genotypes, key=jax.random.key(6), **kwargs)
    c = metrics.reevaluate(task, original.genotypes, key=jax.random.key(7), **kwargs)
    np.testing.assert_array_equal(a.fitness, b.fitness)
    assert not np.array_equal(a.fitness, c.fitness)


def test_reevaluation_of_failing_solutions():
    spec = uqd_envs.get_spec("arm-v0")

    def fails_on_first_gene(params, keys):
        fitness, descriptor = uqd_envs.tasks.arm.arm_kinematics(params)
        return jnp.where(params[:, 0] > 0.5, jnp.nan, fitness), descriptor

    task = Task(spec, fails_on_first_gene)
    genotypes = jnp.asarray([[0.9] + [0.5] * 7, [0.1] + [0.5] * 7])
    centroids = jnp.asarray([[0.5, 0.5], [0.9, 0.5]])
    result = metrics.reevaluate(
        task,
        genotypes,
        key=jax.random.key(0),
        centroids=centroids,
        occupancy=jnp.asarray([True, True]),
        num_reevals=16,
    )
    assert float(result.fitness[0]) == -np.inf  # always fails: dead in the corrected archive
    assert np.isnan(float(result.fitness_std[0]))
    assert np.isfinite(float(result.fitness[1]))
    assert int(result.corrected.occupancy.sum()) == 1


def test_deep_archive_best_and_in_cell_variants():
    task = uqd_envs.make("arm-deterministic-v0")
    # two cells, three slots each; cell 1 has one empty slot
    genotypes = jnp.stack(
        [
            jnp.stack([jnp.full(8, 0.5), jnp.asarray([0.0, 1.0] * 4), jnp.full(8, 0.45)]),
            jnp.stack([jnp.full(8, 0.55), jnp.asarray([0.25, 0.75] * 4), jnp.zeros(8)]),
        ]
    )
    clean_f, _ = uqd_envs.tasks.arm.arm_kinematics(genotypes)
    slot_fitness = jnp.where(jnp.asarray([[True] * 3, [True, True, False]]), clean_f, -jnp.inf)
    centroids = jnp.asarray([[1.0, 0.5], [0.5, 0.5]])
    best = metrics.reevaluate(
        task,
        genotypes,
        key=jax.random.key(0),
        centroids=centroids,
        fitness=slot_fitness,
        num_reevals=64,
    )
    np.testing.assert_allclose(best.fitness, [clean_f[0, 0], clean_f[1, 0]], atol=1e-6)
    in_cell = metrics.reevaluate(
        task,
        genotypes,
        key=jax.random.key(0),
        centroids=centroids,
        fitness=slot_fitness,
        num_reevals=256,
        selector=metrics.roulette_selector,
    )
    # the worst slot is never drawn: samples mix the two best slots, whose median is between them
    for row in (0, 1):
        values = sorted(np.asarray(slot_fitness[row])[np.isfinite(slot_fitness[row])])[-2:]
        assert values[0] - 1e-6 <= float(in_cell.fitness[row]) <= values[1] + 1e-6
    assert float(in_cell.fitness_std[0]) > 0  # two different individuals were sampled
    # the corrected archive holds each row's best-slot genotype
    np.testing.assert_array_equal(
        np.sort(np.asarray(in_cell.corrected.genotypes[:, 0])), np.float32([0.5, 0.55])
    )


def _deep_archive_with_stored_values(stored_fitness, cells_of_rows, grid):
    """Rows of identical valid genotypes whose *stored* values the test chooses."""
    rows, depth = stored_fitness.shape
    centroids = jnp.asarray(
        [[(i + 0.5) / grid, (j + 0.5) / grid] for i in range(grid) for j in range(grid)]
    )
    descriptors = jnp.repeat(centroids[jnp.asarray(cells_of_rows)][:, None], depth, axis=1)
    genotypes = jnp.full((rows, depth, 8), 0.5)
    return genotypes, jnp.asarray(stored_fitness, jnp.float32), descriptors, centroids


def test_the_authors_uncorrected_deep_archive_averages_d_in_cell_draws():
    task = uqd_envs.make("arm-deterministic-v0")
    rows = 64
    # every row: stored fitness (0, 0.5, 1); the roulette draws slot 2 w.p. 2/3, slot 1 w.p. 1/3
    genotypes, fitness, descriptors, centroids = _deep_archive_with_stored_values(
        np.tile([0.0, 0.5, 1.0], (rows, 1)), np.arange(rows), 8
    )
    common = dict(
        centroids=centroids,
        fitness=fitness,
        descriptors=descriptors,
        num_reevals=64,
        selector=metrics.roulette_selector,
    )
    authors = metrics.reevaluate(
        task, genotypes, key=jax.random.key(3), uncorrected="authors", **common
    )
    means = np.asarray(authors.uncorrected.fitness)
    # each cell's value is the mean of D = 3 draws of {0.5, 1}
    np.testing.assert_allclose(
        np.min(np.abs(means[:, None] - np.asarray([0.5, 2 / 3, 5 / 6, 1.0])), axis=1), 0, atol=1e-6
    )
    # E = 1/3 * 0.5 + 2/3 * 1 = 5/6; the mean of 64 cells has std 0.017 (bound: 4 std)
    assert abs(means.mean() - 5 / 6) < 0.07
    matched = metrics.reevaluate(task, genotypes, key=jax.random.key(3), **common)
    # the default takes the median of the M = 64 draws: 1 unless half the draws hit 0.5
    assert np.mean(np.asarray(matched.uncorrected.fitness) == 1.0) > 0.9
    np.testing.assert_array_equal(matched.corrected.fitness, authors.corrected.fitness)
    with pytest.raises(ValueError, match="uncorrected must be 'matched' or 'authors', got 'paper'"):
        metrics.reevaluate(task, genotypes, key=jax.random.key(3), uncorrected="paper", **common)


def test_the_authors_uncorrected_archive_keeps_the_first_d_rows_of_a_cell():
    task = uqd_envs.make("arm-deterministic-v0")
    # five rows in cell 0, row r with stored fitness r in each of its 3 slots; depth D = 3
    genotypes, fitness, descriptors, centroids = _deep_archive_with_stored_values(
        np.repeat(np.arange(5.0)[:, None], 3, axis=1), [0] * 5, 2
    )
    common = dict(
        centroids=centroids,
        fitness=fitness,
        descriptors=descriptors,
        num_reevals=16,
        selector=metrics.roulette_selector,
    )
    authors = metrics.reevaluate(
        task, genotypes, key=jax.random.key(3), uncorrected="authors", **common
    )
    matched = metrics.reevaluate(task, genotypes, key=jax.random.key(3), **common)
    # add-all into an empty depth-3 archive keeps rows 0, 1 and 2: the cell's best is 2
    assert float(authors.uncorrected.fitness[0]) == 2.0
    assert float(matched.uncorrected.fitness[0]) == 4.0  # elitist: the best row


def test_roulette_selector_never_picks_the_worst_and_falls_back_to_uniform():
    key_a, key_b, key_c = jax.random.split(jax.random.key(0), 3)
    picks = metrics.roulette_selector(key_a, jnp.asarray([1.0, 3.0, -jnp.inf, 2.0]), 20_000)
    counts = np.bincount(np.asarray(picks), minlength=4)
    assert counts[0] == 0 and counts[2] == 0
    # weights 1 (slot 1) and 0.5 (slot 3): 2/3 and 1/3, binomial sd 0.0033
    assert abs(counts[1] / 20_000 - 2 / 3) < 0.015
    equal = metrics.roulette_selector(key_b, jnp.asarray([0.5, -jnp.inf, 0.5, 0.5]), 30_000)
    counts = np.bincount(np.asarray(equal), minlength=4)
    assert counts[1] == 0
    np.testing.assert_allclose(counts[[0, 2, 3]] / 30_000, [1 / 3] * 3, atol=0.015)
    single = metrics.roulette_selector(key_c, jnp.asarray([-jnp.inf, 4.0]), 100)
    assert np.all(np.asarray(single) == 1)
    assert np.all(np.asarray(metrics.best_selector(None, jnp.asarray([1.0, 3.0]), 5)) == 1)


def test_reevaluate_bad_input(centroids):
    task = uqd_envs.make("arm-v0")
    genotypes = jnp.zeros((CELLS, 8))
    occupancy = jnp.ones(CELLS, bool)
    ok = dict(key=jax.random.key(0), centroids=centroids, occupancy=occupancy)
    cases = [
        (dict(task="arm-v0"), TypeError, "task must be a uqd_envs Task"),
        (dict(genotypes=jnp.zeros((CELLS, 7))), ValueError, r"genotypes must have shape \(N, 8\)"),
        (dict(genotypes=jnp.zeros((CELLS, 8), jnp.int32)), TypeError, "floating-point"),
        (dict(genotypes=genotypes.at[3, 0].set(jnp.nan)), ValueError, "must not contain NaN"),
        (dict(genotypes=genotypes.at[3, 0].set(-jnp.inf)), ValueError, "NaN or inf in filled"),
        (dict(occupancy=jnp.ones(CELLS - 1, bool)), ValueError, "occupancy must have shape"),
        (dict(occupancy=None), ValueError, "pass occupancy"),
        (dict(fitness=jnp.zeros(3)), ValueError, "fitness must have shape"),
        (dict(centroids=jnp.zeros((10, 3))), ValueError, r"centroids must have shape \(C, 2\)"),
        (dict(num_reevals=0), ValueError, "num_reevals must be a positive int"),
        (dict(statistic="mode"), ValueError, "statistic must be 'median' or 'mean'"),
        (dict(selector="roulette"), TypeError, "selector must be callable"),
        (dict(key=3), TypeError, "key must be a typed PRNG key"),
        (dict(genotypes=jnp.zeros((4, 2, 8))), ValueError, "fitness .* is required for a deep"),
        (dict(max_evaluations_per_chunk=-1), ValueError, "max_evaluations_per_chunk"),
    ]
    for changes, error, match in cases:
        arguments = {"task": task, "genotypes": genotypes, **ok, **changes}
        if "occupancy" in changes and changes["occupancy"] is None:
            arguments.pop("occupancy")
        if "genotypes" in changes and changes["genotypes"].ndim == 3:
            arguments.pop("occupancy")
        with pytest.raises(error, match=match):
            metrics.reevaluate(arguments.pop("task"), arguments.pop("genotypes"), **arguments)


# -- reproducibility ----------------------------------------------------------------------------


def test_reproducibility_score_closed_form():
    dispersions = jnp.asarray([[0.1, jnp.nan, 0.2], [0.05, 0.3, 0.4]])
    # V_max = [0.1, 0.3, 0.4]
    np.testing.assert_allclose(metrics.max_dispersion_per_cell(dispersions), [0.1, 0.3, 0.4])
    np.testing.assert_allclose(
        metrics.reproducibility_score(dispersions), [0.0 + 0.5, 0.5 + 0.0 + 0.0], atol=1e-6
    )
    np.testing.assert_allclose(metrics.fitness_reproducibility_score(dispersions), [0.5, 0.5])


def test_reproducibility_score_of_zero_dispersion_counts_filled_cells():
    dispersions = jnp.asarray([[0.0, 0.0, jnp.nan], [jnp.nan, 0.0, jnp.nan]])
    np.testing.assert_array_equal(metrics.reproducibility_score(dispersions), [2.0, 1.0])


def test_reproducibility_with_explicit_occupancy_and_bad_input():
    dispersions = jnp.asarray([[0.2, 0.4], [0.1, 0.0]])
    occupancy = jnp.asarray([[True, False], [True, True]])
    np.testing.assert_allclose(
        metrics.reproducibility_score(dispersions, occupancy), [0.0, 0.5 + 1.0]
    )
    with pytest.raises(ValueError, match="dispersions must be 2-D"):
        metrics.reproducibility_score(jnp.zeros(3))
    with pytest.raises(ValueError, match="finite and >= 0"):
        metrics.reproducibility_score(jnp.asarray([[-1.0, 0.0]]))
    with pytest.raises(ValueError, match="occupancy must have shape"):
        metrics.reproducibility_score(dispersions, jnp.ones((2, 3), bool))


def test_dispersion_archives_from_a_reevaluation(centroids):
    task = uqd_envs.make("arm-v0")
    original = _single_evaluation_archive(task, centroids)
    result = _reevaluate(task, original, centroids, seed=8, num_reevals=512)
    dispersion = metrics.dispersion_archives(result)
    assert dispersion.dispersion == "std"
    filled = np.asarray(original.occupancy)
    np.testing.assert_array_equal(dispersion.occupancy, filled)
    assert np.all(np.isnan(np.asarray(dispersion.descriptor)[~filled]))
    # the per-dimension std of N(0, 1e-4) noise is 0.01 (3.1% relative sd per cell)
    np.testing.assert_allclose(np.mean(np.asarray(dispersion.descriptor)[filled]), 0.01, rtol=0.03)
    variance = metrics.dispersion_archives(result, dispersion="variance")
    np.testing.assert_allclose(
        np.asarray(variance.descriptor)[filled],
        np.mean(np.asarray(result.descriptor_std)[filled] ** 2, axis=-1),
        rtol=1e-6,
    )
    np.testing.assert_allclose(
        np.asarray(variance.fitness)[filled], np.asarray(dispersion.fitness)[filled] ** 2
    )
    # a pool of one run: each cell's dispersion is its own maximum, so RS = 0
    assert float(metrics.reproducibility_score(dispersion.descriptor[None])[0]) == 0.0
    # a pool of two re-evaluations of the same archive: equal noise everywhere, so each cell's
    # two stds are within sampling error (ratios of stds of 512 samples, almost surely > 0.85)
    again = metrics.dispersion_archives(
        _reevaluate(task, original, centroids, seed=9, num_reevals=512)
    )
    pool = jnp.stack([dispersion.descriptor, again.descriptor])
    scores = np.asarray(metrics.reproducibility_score(pool))
    assert np.all(scores > 0) and scores.sum() < 0.15 * filled.sum()
    with pytest.raises(TypeError, match="ReevaluationResult"):
        metrics.dispersion_archives(original)
    with pytest.raises(ValueError, match=r"dispersion must be one of \('std', 'variance'\)"):
        metrics.dispersion_archives(result, dispersion="var")


def test_reproducibility_ranks_runs_on_standard_deviations_not_variances():
    # a reference run fills 1000 cells at sigma = 1 (V_max = 1 everywhere); run A fills the 1000
    # cells at sigma = 0.5, run B 600 of them at sigma = 0.1, each with two descriptor dims:
    # on sigma A scores 1000 * 0.5 = 500 and B 600 * 0.9 = 540 (B first); on sigma^2, 750 and
    # 600 * 0.99 = 594 (A first)
    cells = 1000

    def run(sigma, filled):
        occupancy = jnp.arange(cells) < filled
        std = jnp.where(occupancy, sigma, jnp.nan)
        return metrics.ReevaluationResult(
            corrected=None,
            fitness=jnp.zeros(cells),
            descriptors=jnp.zeros((cells, 2)),
            fitness_std=std,
            descriptor_std=jnp.stack([std, std], axis=-1),
            occupancy=occupancy,
        )

    pool = [run(1.0, 1000), run(0.5, 1000), run(0.1, 600)]
    for dispersion, expected in (("std", [0, 500, 540]), ("variance", [0, 750, 594])):
        archives = [metrics.dispersion_archives(r, dispersion=dispersion) for r in pool]
        rs = metrics.reproducibility_score(jnp.stack([a.descriptor for a in archives]))
        frs = metrics.fitness_reproducibility_score(jnp.stack([a.fitness for a in archives]))
        np.testing.assert_allclose(rs, expected, rtol=1e-5, atol=1e-3)
        np.testing.assert_allclose(frs, expected, rtol=1e-5, atol=1e-3)
    default = [metrics.dispersion_archives(r) for r in pool]
    scores = metrics.reproducibility_score(jnp.stack([a.descriptor for a in default]))
    assert scores[2] > scores[1]  # the default (std) ranks B above A


# -- time to convergence ------------------------------------------------------------------------


def test_time_to_convergence_closed_form():
    times = [0.0, 10.0, 20.0, 30.0, 40.0]
    assert metrics.time_to_convergence(times, [0, 50, 94, 96, 100]) == 30.0
    assert metrics.time_to_convergence(times, [0, 50, 95, 96, 100]) == 20.0  # >= 95%
    assert metrics.time_to_convergence(times, [0, 99, 80, 90, 100]) == 10.0  # first reach
    assert metrics.time_to_convergence(times, [0, 10, 20, 30, 100]) == 40.0
    assert metrics.time_to_convergence(times, [0, 60, 70, 80, 100], fraction=0.6) == 10.0
    # F < 0: the threshold F - 5% |F| = -10.5 stays below F
    assert metrics.time_to_convergence(times, [-50, -20, -10.6, -10.4, -10]) == 30.0
    assert metrics.time_to_convergence([5.0], [3.0]) == 5.0


@pytest.mark.parametrize(
    ("times", "values", "kwargs", "match"),
    [
        ([], [], {}, "non-empty"),
        ([0, 1], [1], {}, "shape of times"),
        ([1, 0], [1, 2], {}, "non-decreasing"),
        ([0, 1], [1, np.nan], {}, "finite"),
        ([0, 1], [1, 2], {"fraction": 0}, r"fraction must be in \(0, 1\]"),
    ],
)
def test_time_to_convergence_bad_input(times, values, kwargs, match):
    with pytest.raises(ValueError, match=match):
        metrics.time_to_convergence(times, values, **kwargs)


@pytest.mark.parametrize("deterministic_simulation", [True, False])
def test_host_tasks_reevaluate_like_jittable_ones(centroids, deterministic_simulation):
    """A non-jittable task (simulated on the host) gives the samples of the jitted one."""
    jitted = uqd_envs.make("arm-v0")
    spec = dataclasses.replace(
        jitted.spec, jittable=False, deterministic_simulation=deterministic_simulation
    )
    calls = []

    def host_simulate(params, keys):
        calls.append(isinstance(params, jax.core.Tracer))
        return uqd_envs.tasks.arm.arm_kinematics(np.asarray(params))

    host = Task(spec, host_simulate)
    original = _single_evaluation_archive(jitted, centroids)
    kwargs = dict(centroids=centroids, occupancy=original.occupancy, num_reevals=32)
    a = metrics.reevaluate(jitted, original.genotypes, key=jax.random.key(10), **kwargs)
    b = metrics.reevaluate(host, original.genotypes, key=jax.random.key(10), **kwargs)
    for x, y in zip(a[1:5], b[1:5], strict=True):
        np.testing.assert_allclose(x, y, atol=1e-6)
    assert calls and not any(calls)  # called on concrete arrays, never traced


def test_qd_metrics_refuse_nan_fitness_as_they_refuse_inf():
    fitness = np.array([1.0, np.nan, -np.inf], np.float32)
    with pytest.raises(ValueError, match=r"fitness must be finite in every filled cell.*\[1\]"):
        metrics.qd_score(fitness, qd_offset=0.0)  # NaN is no "empty" marker: only -inf is
    with pytest.raises(ValueError, match=r"cells \[1\] are not"):
        metrics.qd_score(fitness, qd_offset=0.0, occupancy=np.array([True, True, False]))
    # an unfilled NaN cell is ignored when the occupancy says so
    filled = np.array([True, False, False])
    assert float(metrics.qd_score(fitness, qd_offset=0.0, occupancy=filled)) == 1.0


def test_qd_offsets_may_be_numpy_numbers_but_not_bools():
    fitness = np.array([1.0, -np.inf], np.float32)
    for offset in (np.float32(2.0), np.float64(2.0), np.int64(2)):
        assert float(metrics.qd_score(fitness, qd_offset=offset)) == 3.0
    with pytest.raises(TypeError, match="qd_offset must be a number, got bool"):
        metrics.qd_score(fitness, qd_offset=True)
    with pytest.raises(ValueError, match="qd_offset must be finite"):
        metrics.qd_score(fitness, qd_offset=np.float32(np.inf))
    # a JAX scalar NaN gave a NaN QD-Score where a Python NaN is refused
    for offset in (jnp.float32(jnp.nan), jnp.asarray(jnp.inf), jnp.asarray(-jnp.inf)):
        with pytest.raises(ValueError, match="qd_offset must be finite"):
            metrics.qd_score(fitness, qd_offset=offset)
        with pytest.raises(ValueError, match="qd_offset must be finite"):
            metrics.qd_metrics(fitness, qd_offset=offset)
    with pytest.raises(ValueError, match=r"qd_offset must be one number, got .* shape \(2,\)"):
        metrics.qd_score(fitness, qd_offset=jnp.ones(2))
    assert float(metrics.qd_score(fitness, qd_offset=jnp.float32(2.0))) == 3.0
    traced = jax.jit(lambda offset: metrics.qd_score(fitness, qd_offset=offset))
    assert float(traced(jnp.float32(2.0))) == 3.0  # a traced offset is not checked


def test_nan_centroids_are_refused():
    centroids = np.array([[0.1, 0.2], [np.nan, 0.5]], np.float32)
    with pytest.raises(ValueError, match=r"centroids must be finite, but rows \[1\]"):
        archive.cell_lookup(centroids)
    task = uqd_envs.make("arm-v0")
    with pytest.raises(ValueError, match=r"centroids must be finite, but rows \[1\]"):
        metrics.reevaluate(
            task,
            np.zeros((2, 8), np.float32),
            key=jax.random.key(0),
            centroids=centroids,
            occupancy=np.array([True, False]),
            num_reevals=2,
        )


def _reevaluate_on_eight_arm_cells(genotypes, **arrays):
    """``metrics.reevaluate`` of ``genotypes`` on the Arm, 8 CVT cells, M = 4."""
    centroids = archive.cvt_centroids(jax.random.key(0), 8, descriptor_bounds=((0, 0), (1, 1)))
    return metrics.reevaluate(
        uqd_envs.make("arm-v0"),
        genotypes,
        key=jax.random.key(1),
        centroids=centroids,
        num_reevals=4,
        **arrays,
    )


def test_reevaluating_an_archive_with_no_filled_row_gives_an_empty_corrected_archive():
    result = _reevaluate_on_eight_arm_cells(
        np.zeros((8, 8), np.float32), fitness=np.full(8, -np.inf, np.float32)
    )
    assert np.all(np.asarray(result.corrected.fitness) == -np.inf)
    assert float(metrics.qd_score(result.corrected.fitness, qd_offset=1.0)) == 0.0


@pytest.mark.parametrize("uncorrected", ["matched", "authors"])
def test_reevaluating_an_archive_of_no_rows_gives_empty_results(uncorrected):
    # zero rows gave a gather TypeError from inside JAX
    result = _reevaluate_on_eight_arm_cells(
        np.zeros((0, 8), np.float32),
        fitness=np.zeros(0, np.float32),
        descriptors=np.zeros((0, 2), np.float32),
        uncorrected=uncorrected,
    )
    assert result.fitness.shape == result.fitness_std.shape == result.occupancy.shape == (0,)
    assert result.descriptors.shape == result.descriptor_std.shape == (0, 2)
    for built in (result.corrected, result.uncorrected):
        assert built.fitness.shape == (8,) and built.genotypes.shape == (8, 8)
        assert np.all(np.asarray(built.fitness) == -np.inf)


def test_reproducibility_scores_refuse_an_empty_pool():
    for score in (
        metrics.reproducibility_score,
        metrics.fitness_reproducibility_score,
        metrics.reproducibility_per_cell,
    ):
        with pytest.raises(ValueError, match=r"at least one run.*got shape \(0, 4\)"):
            score(np.zeros((0, 4), np.float32))


def test_per_cell_reproducibility_terms_closed_form_and_bad_input():
    # V_max = (0.5, 0.2, 0); run 0 leaves cell 1 empty
    stds = np.asarray([[0.25, np.nan, 0.0], [0.5, 0.2, 0.0]], np.float32)
    terms = np.asarray(metrics.reproducibility_per_cell(stds))
    np.testing.assert_allclose(terms, [[0.5, np.nan, 1.0], [0.0, 0.0, 1.0]])
    np.testing.assert_allclose(np.nansum(terms, axis=1), metrics.reproducibility_score(stds))
    with pytest.raises(ValueError, match="finite and >= 0"):
        metrics.reproducibility_per_cell(np.asarray([[-0.1, 0.2]], np.float32))
    with pytest.raises(ValueError, match="dispersions"):
        metrics.reproducibility_per_cell(np.zeros(3, np.float32))


@pytest.mark.parametrize("depth", [1, 8])
def test_reevaluation_scores_a_genotype_beyond_the_bounds_as_the_clipped_one(depth):
    # its fast path simulated the archive's genotypes unclipped (every evaluation clips them)
    spec = dataclasses.replace(
        uqd_envs.get_spec("arm-v0"), fitness_bounds=(0.0, 1.0), id="unclipped-linear-v0"
    )

    def linear(params, keys):  # clips nothing itself
        del keys
        return jnp.mean(params, axis=1), params[:, :2]

    task = Task(spec, linear)
    assert spec.has_outcome_only_noise  # the fast path: one simulation, redrawn noise
    genotypes = np.linspace(-3.0, 4.0, 4 * depth * 8, dtype=np.float32).reshape(4, depth, 8)
    fitness = np.zeros((4, depth), np.float32)
    centroids = archive.cvt_centroids(jax.random.key(0), 8, descriptor_bounds=((0, 0), (1, 1)))
    results = [
        metrics.reevaluate(
            task,
            g[:, 0] if depth == 1 else g,
            key=jax.random.key(1),
            centroids=centroids,
            fitness=fitness[:, 0] if depth == 1 else fitness,
            num_reevals=4,  # fewer samples than a deep row's slots: the samples are simulated
        )
        for g in (genotypes, np.clip(genotypes, 0.0, 1.0))
    ]
    np.testing.assert_array_equal(results[0].fitness, results[1].fitness)
    np.testing.assert_array_equal(results[0].descriptors, results[1].descriptors)
