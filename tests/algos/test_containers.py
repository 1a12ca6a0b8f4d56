"""The insertion rules and the parent selections, on hand-built cases and as properties."""

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from tests.algos.stores import numbered_store
from uqd_algos import containers
from uqd_algos.containers import Candidates
from uqd_algos.modules import insertion, selection
from uqd_envs import archive


def _batch(cells, fitness, first_id=100):
    """``(cells, candidates)``: candidate ``i`` has genotype ``first_id + i`` and count 7."""
    n = len(fitness)
    return jnp.asarray(cells, jnp.int32), Candidates(
        (first_id + jnp.arange(n, dtype=jnp.float32))[:, None],
        jnp.asarray(fitness, jnp.float32),
        jnp.zeros((n, 2)),
        jnp.full((n,), 7, jnp.int32),
    )


def test_top_depth_keeps_the_best_d_sorted_with_counts():
    store = numbered_store([[0.5, 0.1], [-jnp.inf, -jnp.inf], [0.9, -jnp.inf]])
    new = insertion.insert_top_depth(
        store, *_batch([0, 0, 1, 2, 2, 2], [0.3, 0.05, 0.2, 0.9, 0.95, -1.0])
    )
    # cell 0: {0.5, 0.1} + {0.3, 0.05} -> 0.5 (old slot 0), 0.3 (candidate 100)
    np.testing.assert_array_equal(new.fitness[0], np.float32([0.5, 0.3]))
    np.testing.assert_array_equal(new.genotypes[0, :, 0], [0, 100])
    np.testing.assert_array_equal(new.counts[0], [1, 7])
    # cell 1 was empty: one candidate, one empty slot left
    np.testing.assert_array_equal(new.fitness[1], np.float32([0.2, -np.inf]))
    # cell 2: 0.95 new best; 0.9 tie between old and new keeps the incumbent
    np.testing.assert_array_equal(new.fitness[2], np.float32([0.95, 0.9]))
    np.testing.assert_array_equal(new.genotypes[2, :, 0], [104, 20])


def test_top_depth_drops_invalid_candidates():
    store = numbered_store([[-jnp.inf, -jnp.inf]])
    cells, candidates = _batch([0, 0, 3], [0, 0, 0])
    fitness = jnp.asarray([jnp.nan, jnp.inf, 1.0])
    new = insertion.insert_top_depth(store, cells, candidates._replace(fitness=fitness))
    assert not bool(jnp.any(new.occupancy))


def test_elitist_single_depth_with_counts():
    store = numbered_store([[0.5], [-jnp.inf]])
    new = insertion.insert_elitist(store, *_batch([0, 0, 1], [0.4, 0.6, 0.1]))
    np.testing.assert_array_equal(new.fitness[:, 0], np.float32([0.6, 0.1]))
    np.testing.assert_array_equal(new.genotypes[:, 0, 0], [101, 102])
    np.testing.assert_array_equal(new.counts[:, 0], [7, 7])
    kept = insertion.insert_elitist(store, *_batch([0], [0.5]))  # a tie keeps the elite
    np.testing.assert_array_equal(kept.genotypes[0, 0, 0], 0)
    np.testing.assert_array_equal(kept.counts[0, 0], 1)


def test_add_all_fills_empty_slots_first_then_overwrites_at_most_d():
    store = numbered_store([[0.5, -jnp.inf, -jnp.inf], [0.1, 0.2, 0.3]])
    new = insertion.insert_add_all(
        store,
        jax.random.key(0),
        *_batch([0, 0, 0, 1, 1, 1, 1], [-5.0, -6.0, -7.0, -1.0, -2.0, -3.0, -4.0]),
    )
    # cell 0: the first two newcomers take the two empty slots (no fitness comparison), the
    # third overwrites the old occupant
    assert set(np.asarray(new.genotypes[0, :, 0]).tolist()) == {100, 101, 102}
    # cell 1: full; only D = 3 of the 4 newcomers are written (the first three in batch order),
    # whatever their fitness
    assert set(np.asarray(new.genotypes[1, :, 0]).tolist()) == {103, 104, 105}
    assert sorted(np.asarray(new.fitness[1]).tolist()) == [-3.0, -2.0, -1.0]


def test_add_all_overwrites_random_occupants():
    store = numbered_store([[0.1, 0.2, 0.3, 0.4]])
    overwritten = []
    for seed in range(40):
        new = insertion.insert_add_all(store, jax.random.key(seed), *_batch([0], [-1.0]))
        overwritten.append(int(np.flatnonzero(np.asarray(new.genotypes[0, :, 0]) == 100)[0]))
    # each of the 4 slots is hit (40 draws: P(a slot is never hit) = 0.75^40 ~ 1e-5)
    assert set(overwritten) == {0, 1, 2, 3}


def test_top_layer_is_the_best_slot():
    store = numbered_store([[0.1, 0.3, 0.2], [-jnp.inf, -jnp.inf, -jnp.inf]])
    top = containers.top_layer(store)
    np.testing.assert_array_equal(top.fitness, np.float32([0.3, -np.inf]))
    np.testing.assert_array_equal(top.genotypes[0, 0], 1)


def test_roulette_never_selects_the_worst_of_distinct_fitnesses():
    store = numbered_store(
        [[0.1, 0.5, 0.3, -jnp.inf], [0.2, 0.2, 0.2, 0.2], [0.7, -jnp.inf, 0.1, 0.4]]
    )
    parents = np.asarray(selection.select_roulette(jax.random.key(0), store, 30_000))[:, 0]
    assert 0 not in parents and 3 not in parents  # worst of cell 0, empty slot of cell 0
    assert 22 not in parents and 21 not in parents  # worst and empty slot of cell 2
    # cell 1: all equal, the uniform fallback draws all four
    assert {10, 11, 12, 13} <= set(parents.tolist())
    # cell 0: weights (0.3-0.1)/0.4 = 0.5 and 1 -> slot 1 twice as often as slot 2 (+-10%)
    ratio = np.sum(parents == 1) / np.sum(parents == 2)
    assert 1.8 < ratio < 2.2


def test_cell_selection_is_uniform_over_filled_cells():
    store = numbered_store([[0.1], [-jnp.inf], [0.5], [0.2]])
    cells = np.asarray(selection.select_cells(jax.random.key(1), store, 30_000))
    counts = np.bincount(cells, minlength=4)
    assert counts[1] == 0
    np.testing.assert_allclose(counts[[0, 2, 3]] / 30_000, [1 / 3] * 3, atol=0.015)
    best = selection.select_best(jax.random.key(2), numbered_store([[0.1, 0.9]]), 10)
    np.testing.assert_array_equal(np.asarray(best)[:, 0], 1)


# -- properties ---------------------------------------------------------------------------------

CELLS, DEPTH = 4, 3
# no subnormals: XLA's CPU kernels flush some of them to zero, others not
finite = st.floats(-10, 10, allow_nan=False, allow_subnormal=False, width=32)
batches = st.lists(st.tuples(st.integers(0, CELLS - 1), finite), min_size=1, max_size=24)


def _apply(rule, store, batch, padded=24):
    """Inserts ``batch`` padded with invalid rows to a fixed size (one compilation)."""
    pad = padded - len(batch)
    cells = jnp.asarray([c for c, _ in batch] + [0] * pad, jnp.int32)
    fitness = jnp.asarray([f for _, f in batch] + [-np.inf] * pad, jnp.float32)
    genotypes = (100 + jnp.arange(padded, dtype=jnp.float32))[:, None]
    return rule(
        store,
        cells,
        Candidates(genotypes, fitness, jnp.zeros((padded, 2)), jnp.ones(padded, jnp.int32)),
    )


@given(first=batches, second=batches)
def test_property_top_depth_keeps_the_d_best_ever_seen(first, second):
    empty = containers.empty_store(CELLS, DEPTH, 1, 2)
    store = _apply(
        insertion.insert_top_depth, _apply(insertion.insert_top_depth, empty, first), second
    )
    for cell in range(CELLS):
        seen = sorted((np.float32(f) for c, f in first + second if c == cell), reverse=True)
        expected = (seen + [-np.inf] * DEPTH)[:DEPTH]
        np.testing.assert_array_equal(np.asarray(store.fitness[cell]), np.float32(expected))


@given(batch=batches)
def test_property_top_depth_with_depth_one_is_map_elites_insertion(batch):
    empty = containers.empty_store(CELLS, 1, 1, 2)
    top = _apply(insertion.insert_top_depth, empty, batch)
    elitist = _apply(insertion.insert_elitist, empty, batch)
    np.testing.assert_array_equal(top.fitness, elitist.fitness)
    np.testing.assert_array_equal(top.genotypes, elitist.genotypes)
    # and both agree with uqd_envs' archive insertion
    flat = archive.insert_elitist(
        archive.empty_archive(CELLS, 1, 2),
        jnp.asarray([c for c, _ in batch], jnp.int32),
        (100 + jnp.arange(len(batch), dtype=jnp.float32))[:, None],
        jnp.asarray([f for _, f in batch], jnp.float32),
        jnp.zeros((len(batch), 2)),
    )  # unpadded: a different batch size, the same result
    np.testing.assert_array_equal(flat.fitness, top.fitness[:, 0])


@given(batch=batches, seed=st.integers(0, 1000))
def test_property_add_all_writes_min_of_newcomers_and_depth(batch, seed):
    empty = containers.empty_store(CELLS, DEPTH, 1, 2)
    store = _apply(
        lambda *a: insertion.insert_add_all(a[0], jax.random.key(seed), *a[1:]), empty, batch
    )
    for cell in range(CELLS):
        newcomers = [i for i, (c, _) in enumerate(batch) if c == cell][:DEPTH]
        stored = sorted(int(g) - 100 for g in np.asarray(store.genotypes[cell, :, 0]) if g >= 100)
        assert stored == newcomers  # the first D newcomers in batch order, all of them
