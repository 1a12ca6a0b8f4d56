"""The modules and their composition: Extract-MAP-Elites' extraction and sample buffers, ME-LS."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uqd_algos
import uqd_envs
from tests.algos.recording import check_sample_means, recording_evaluator
from tests.algos.stores import numbered_candidates, numbered_store, one_slot_store
from uqd_algos.compose import Composition
from uqd_algos.compose.estimation import mean_pairwise_distance, modal_cells
from uqd_algos.core import Problem
from uqd_algos.modules import estimates, insertion
from uqd_algos.modules.extraction import Extraction, extract
from uqd_envs import archive

# -- Extract-MAP-Elites' budget (docs/methodology.md: Extract-MAP-Elites) -----------------------

# the authors' table: S -> (B_x extracted solutions, B offspring of N = 2 evaluations)
EME_SIZES = {256: (64, 96), 1024: (256, 384), 4096: (1024, 1536), 16384: (2048, 7168)}


@pytest.mark.parametrize(("size", "expected"), EME_SIZES.items())
def test_extract_map_elites_budget_table(size, expected):
    config = uqd_algos.make_config("extract-map-elites")
    composition = config.composition
    extracted = composition.extraction.size(size, 1024 * composition.depth)
    budget = config.budget(size, 1024)
    assert (extracted, budget.batch_size) == expected
    assert budget.init_batch_size == size // 2  # floor(S / N) initial individuals
    assert budget.request_size == budget.evaluations_per_generation == size
    assert extracted + 2 * budget.batch_size <= size


def test_budgets_of_the_new_algorithms_refuse_impossible_sizes():
    with pytest.raises(ValueError, match=r"extraction share 0\.25 of it is below"):
        uqd_algos.make_config("extract-map-elites").budget(3)
    with pytest.raises(ValueError, match="smallest valid sampling_size is 32"):
        uqd_algos.make_config("map-elites-low-spread").budget(31)
    assert uqd_algos.make_config("map-elites-low-spread").budget(4096).batch_size == 128
    # Archive-sampling's N: B = (S - C D) // N
    assert uqd_algos.make_config("archive-sampling", num_samples=2).budget(4096).batch_size == 1024


# -- rank-weighted extraction --------------------------------------------------------------------


def test_rank_weighted_draws_follow_exponential_rank_weights():
    depth = 4
    store = numbered_store([[4.0, 3.0, 2.0, 1.0], [4.0, 3.0, 2.0, 1.0]])
    draws = 40_000
    keys = jax.random.split(jax.random.key(0), draws)
    slots, valid = jax.vmap(lambda k: extract(k, Extraction("rank-weighted"), store, 1))(keys)
    assert bool(valid.all())
    frequency = np.bincount(np.asarray(slots[:, 0]) % depth, minlength=depth) / draws
    weights = np.exp(-np.arange(depth))
    # 40 000 draws: each frequency within 0.01 of e^-k / sum (binomial std <= 0.0025)
    np.testing.assert_allclose(frequency, weights / weights.sum(), atol=0.01)


def test_rank_weighted_draws_are_without_replacement_and_skip_empty_slots():
    store = numbered_store([[1.0, 0.5, -jnp.inf], [2.0, -jnp.inf, -jnp.inf], [-jnp.inf] * 3])
    for seed in range(20):
        slots, valid = extract(jax.random.key(seed), Extraction("rank-weighted"), store, 5)
        slots, valid = np.asarray(slots), np.asarray(valid)
        # only three slots are occupied: all three are drawn, once each, listed first
        assert valid.tolist() == [True, True, True, False, False]
        assert sorted(slots[valid].tolist()) == [0, 1, 3]


def test_extraction_sizes():
    assert Extraction("none").size(4096, 2048) == 0
    assert Extraction("all").size(4096, 2048) == 2048
    assert Extraction("rank-weighted").size(4096, 8192) == 1024
    assert Extraction("rank-weighted", samples=2).size(4096, 8192) == 512
    assert Extraction("rank-weighted").size(100_000, 8192) == 2048  # the cap
    with pytest.raises(ValueError, match="extraction kind must be"):
        Extraction("some")
    with pytest.raises(ValueError, match="extraction share must be in"):
        Extraction("rank-weighted", share=1.5)


def _problem(sampling_size, num_cells=16):
    return Problem(
        sampling_size=sampling_size,
        num_cells=num_cells,
        genotype_size=8,
        descriptor_size=2,
        genotype_bounds=(0.0, 1.0),
    )


def _lookup(num_cells=16):
    centroids = archive.cvt_centroids(
        jax.random.key(0), num_cells, descriptor_bounds=((0, 0), (1, 1)), num_samples=2000
    )
    return archive.cell_lookup(centroids)


def test_a_sparse_container_gives_the_unused_extraction_budget_to_offspring():
    config = uqd_algos.make_config("extract-map-elites", buffer_size=8)
    algorithm = config.build(_problem(64))  # B_x = 16, B = 24, N = 2
    genotypes = jnp.full((3, 8), 0.5)
    request = algorithm.init_request(genotypes)  # 3 individuals, 2 rows each
    assert request.genotypes.shape == (6, 8)
    state = jax.jit(algorithm.init)(
        jax.random.key(1), _lookup(), request, jnp.zeros(6), jnp.full((6, 2), 0.5)
    )
    occupied = int(state.store.occupancy.sum())
    assert occupied == 3  # the same cell, three slots deep
    request = jax.jit(algorithm.ask)(jax.random.key(2), state)
    layout = request.info
    assert int(layout.offset) == occupied and int(layout.extracted.sum()) == occupied
    assert int(layout.offspring) == (64 - occupied) // 2  # 30 offspring, not 24
    assert int(request.mask.sum()) == occupied + 2 * int(layout.offspring) <= 64
    stored = set(map(bytes, np.asarray(state.store.genotypes[state.store.occupancy])))
    assert all(bytes(g) in stored for g in np.asarray(request.genotypes[:occupied]))


# -- sample buffers --------------------------------------------------------------------------------


def test_sample_windows_keep_the_last_e_samples():
    pool = estimates.empty_pool(2, 3, 2)
    rows = jnp.asarray([0])
    fitness, _, counts = estimates.means(pool, rows)
    assert float(fitness[0]) == -np.inf and int(counts[0]) == 0
    pool = estimates.fill(
        pool, rows, jnp.asarray([[1.0, 2.0]]), jnp.asarray([[[1.0, -1], [2, -2]]])
    )
    fitness, descriptors, counts = estimates.means(pool, rows)
    assert (float(fitness[0]), int(counts[0])) == (1.5, 2)
    for value in (3.0, 4.0):  # the ring fills, then 1 falls out
        pool = estimates.append(
            pool, rows, jnp.asarray([[value]]), jnp.asarray([[[value, -value]]])
        )
    fitness, descriptors, counts = estimates.means(pool, rows)
    assert (float(fitness[0]), int(counts[0])) == (3.0, 3)
    np.testing.assert_allclose(descriptors[0], [3.0, -3.0])
    # several samples at once, in the order they were drawn: 2 and 3 fall out
    pool = estimates.append(pool, rows, jnp.asarray([[5.0, 6.0]]), jnp.zeros((1, 2, 2)))
    assert sorted(np.asarray(pool.fitness[0]).tolist()) == [4.0, 5.0, 6.0]
    # an out-of-range row writes nothing; row 1 was never written
    untouched = estimates.append(pool, jnp.asarray([2]), jnp.ones((1, 1)), jnp.ones((1, 1, 2)))
    np.testing.assert_array_equal(untouched.fitness, pool.fitness)
    assert int(estimates.means(pool, jnp.asarray([1]))[2][0]) == 0


def test_extract_map_elites_keeps_the_means_of_the_last_e_samples():
    task = uqd_envs.make("arm-v0")
    buffer_size = 3
    config = uqd_algos.make_config(
        "extract-map-elites", buffer_size=buffer_size, extraction_share=0.5
    )
    algorithm = config.build(_problem(64))
    keys = iter(jax.random.split(jax.random.key(3), 40))
    samples: dict[bytes, list] = {}
    evaluate = recording_evaluator(task, keys, samples)
    request = algorithm.init_request(task.init_params(next(keys), algorithm.budget.init_batch_size))
    state = jax.jit(algorithm.init)(next(keys), _lookup(), request, *evaluate(request))
    ask, tell = jax.jit(algorithm.ask), jax.jit(algorithm.tell)
    for _ in range(12):
        request = ask(next(keys), state)
        assert int(request.mask.sum()) <= 64
        state = tell(next(keys), state, request, *evaluate(request))
    store = state.store
    checked = check_sample_means(store, samples, window=buffer_size)
    assert checked >= 16
    assert int(store.counts.max()) == buffer_size  # re-evaluated members filled their buffer
    # each cell sorted best first
    fitness = np.asarray(store.fitness)
    assert np.all(fitness[:, :-1] >= fitness[:, 1:])


# -- MAP-Elites-Low-Spread (docs/methodology.md: MAP-Elites-Low-Spread) --------------------------


def test_modal_cell_ties_go_to_the_smallest_index():
    cells = jnp.asarray([[3, 1, 3, 1, 2], [4, 4, 0, 0, 0], [7, 6, 5, 8, 9]], jnp.int32)
    np.testing.assert_array_equal(modal_cells(cells), [1, 0, 5])


def test_spread_is_the_mean_pairwise_distance():
    points = jnp.asarray([[[0.0, 0.0], [3.0, 0.0], [0.0, 4.0]]])  # distances 3, 4 and 5
    np.testing.assert_allclose(mean_pairwise_distance(points), [4.0], rtol=1e-6)
    np.testing.assert_array_equal(mean_pairwise_distance(points[:, :1]), [0.0])


def _low_spread_store(fitness, spread):
    return one_slot_store(fitness, spread=spread)


def _candidates(fitness, spread):
    return numbered_candidates(fitness, spread=spread)


def test_low_spread_inserts_iff_fitter_and_not_more_spread():
    store = _low_spread_store([1.0, -jnp.inf], [0.5, jnp.nan])
    cells = jnp.asarray([0, 0, 0, 1], jnp.int32)
    # cell 0: fitter but wider (rejected), fitter and as narrow (kept), fitter still but wider
    new = insertion.insert_low_spread(
        store, cells, _candidates([2.0, 1.5, 3.0, -5.0], [0.6, 0.5, 0.9, 7.0])
    )
    np.testing.assert_array_equal(new.genotypes[:, 0, 0], [101, 103])
    np.testing.assert_array_equal(new.extra["spread"][:, 0], [0.5, 7.0])  # an empty cell takes any
    # not fitter: kept out even with a smaller spread; ties in fitness keep the elite
    kept = insertion.insert_low_spread(store, cells[:2], _candidates([0.5, 1.0], [0.0, 0.0]))
    np.testing.assert_array_equal(kept.genotypes[0, 0, 0], store.genotypes[0, 0, 0])
    # two candidates that may: the larger mean fitness wins, or the last in batch order
    both = _candidates([1.4, 1.2], [0.1, 0.4])
    fittest = insertion.insert_low_spread(store, cells[:2], both)
    np.testing.assert_array_equal(fittest.genotypes[0, 0, 0], 100)
    last = insertion.insert_low_spread(store, cells[:2], both, ties="last")
    np.testing.assert_array_equal(last.genotypes[0, 0, 0], 101)
    np.testing.assert_array_equal(last.fitness[0, 0], np.float32(1.2))
    # "last" applies the same two tests: a wider or a less fit last candidate does not win
    mixed = insertion.insert_low_spread(
        store, cells, _candidates([2.0, 1.5, 3.0, -5.0], [0.6, 0.5, 0.9, 7.0]), ties="last"
    )
    np.testing.assert_array_equal(mixed.genotypes[:, 0, 0], [101, 103])
    np.testing.assert_array_equal(mixed.counts[:, 0], [32, 32])


def test_map_elites_low_spread_stores_centroids_means_and_spreads():
    task = uqd_envs.make("arm-v0")
    algorithm = uqd_algos.make_config("map-elites-low-spread", num_samples=4).build(_problem(64))
    lookup = _lookup()
    keys = iter(jax.random.split(jax.random.key(5), 8))
    samples: dict[bytes, list] = {}
    evaluate = recording_evaluator(task, keys, samples)
    request = algorithm.init_request(task.init_params(next(keys), algorithm.budget.init_batch_size))
    state = jax.jit(algorithm.init)(next(keys), lookup, request, *evaluate(request))
    request = jax.jit(algorithm.ask)(next(keys), state)
    state = jax.jit(algorithm.tell)(next(keys), state, request, *evaluate(request))
    store = state.store
    centroids = np.asarray(lookup.centroids)
    for cell in np.flatnonzero(np.asarray(store.occupancy[:, 0])):
        history = samples[np.asarray(store.genotypes[cell, 0]).tobytes()]
        assert len(history) == 4
        np.testing.assert_allclose(store.fitness[cell, 0], np.mean([f for f, _ in history]), 1e-5)
        np.testing.assert_array_equal(store.descriptors[cell, 0], centroids[cell])
        points = np.stack([d for _, d in history])
        pairs = [np.linalg.norm(a - b) for i, a in enumerate(points) for b in points[i + 1 :]]
        np.testing.assert_allclose(store.extra["spread"][cell, 0], np.mean(pairs), rtol=1e-5)
        sample_cells = np.asarray(archive.cell_index(jnp.asarray(points), lookup))
        assert np.sum(sample_cells == cell) == np.max(np.bincount(sample_cells))  # modal


# -- the composition's own checks ----------------------------------------------------------------


def test_a_composition_refuses_combinations_it_cannot_run():
    with pytest.raises(ValueError, match="insertion 'elitist' needs depth 1"):
        Composition(depth=2)
    with pytest.raises(ValueError, match="adaptive_samples needs"):
        Composition(adaptive_samples=True, estimates="buffer", insertion="top-k", depth=2)
    with pytest.raises(ValueError, match="insertion must be one of"):
        Composition(insertion="best")
    with pytest.raises(ValueError, match="samples must be a positive int"):
        Composition(samples=0)
    with pytest.raises(ValueError, match="line_sigma must be >= 0"):
        uqd_algos.make_config("extract-map-elites", line_sigma=-1.0)
    with pytest.raises(ValueError, match="buffer_size must be at least num_samples"):
        uqd_algos.make_config("extract-map-elites", buffer_size=1)
    with pytest.raises(ValueError, match=r"batch_ties must be one of \('fittest', 'last'\)"):
        uqd_algos.make_config("map-elites-low-spread", batch_ties="first")
    with pytest.raises(ValueError, match="batch_ties 'last' needs the low-spread insertion"):
        Composition(batch_ties="last")


def test_every_composed_algorithm_declares_its_modules():
    for name in uqd_algos.list_algorithms():
        config = uqd_algos.make_config(name)
        if name == "adaptive-sampling":  # sequential: its own rule, no composition
            continue
        composition = config.composition
        assert isinstance(composition, Composition)
        assert config.budget(4096, 1024) == composition.budget(name, 4096, 1024)
