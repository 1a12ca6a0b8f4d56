"""MOME-R: Pareto fronts per cell, crowding distances, the final projections, and runs."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import uqd_algos
import uqd_envs
from tests.algos.stores import numbered_candidates
from uqd_algos.compose import Composition
from uqd_algos.containers import empty_store, take_slots
from uqd_algos.core import Problem
from uqd_algos.modules import pareto, selection
from uqd_envs import metrics


def _front(size, points=()):
    """One cell of ``size`` slots holding ``points`` ``(f, r)`` (genotypes 0, 1, ...)."""
    store = empty_store(1, size, 1, 2, {"reproducibility": jnp.zeros((1, size))})
    for k, (f, r) in enumerate(points):
        store = store._replace(
            genotypes=store.genotypes.at[0, k, 0].set(k),
            fitness=store.fitness.at[0, k].set(f),
            counts=store.counts.at[0, k].set(32),
            extra={"reproducibility": store.extra["reproducibility"].at[0, k].set(r)},
        )
    return store


def _insert(store, points, overflow="first"):
    f, r = zip(*points, strict=True) if points else ((), ())
    candidates = numbered_candidates(list(f), reproducibility=list(r))
    cells = jnp.zeros(len(points), jnp.int32)
    return pareto.insert_pareto(store, cells, candidates, overflow)


def _members(store):
    """The genotype ids of the filled slots, sorted."""
    filled = np.asarray(store.occupancy[0])
    return sorted(np.asarray(store.genotypes[0, :, 0])[filled].tolist())


def test_dominance_is_strict_in_one_objective():
    assert bool(pareto.dominates(1.0, 1.0, 1.0, 0.5))
    assert bool(pareto.dominates(2.0, 1.0, 1.0, 1.0))
    assert not bool(pareto.dominates(1.0, 1.0, 1.0, 1.0))  # equal points: neither
    assert not bool(pareto.dominates(2.0, 0.0, 1.0, 1.0))  # a trade-off: neither


def test_crowding_distances_by_hand():
    # f = (0, 1, 2, 4), r = (4, 3, 1, 0), both ranges 4. Member 1: f gap (2 - 0) / 4 = 0.5,
    # r gap (4 - 1) / 4 = 0.75; member 2: f gap (4 - 1) / 4 = 0.75, r gap (3 - 0) / 4 = 0.75
    objectives = jnp.asarray([[0.0, 4.0], [1.0, 3.0], [2.0, 1.0], [4.0, 0.0], [9.0, 9.0]])
    members = jnp.asarray([True, True, True, True, False])
    distance = np.asarray(pareto.crowding_distances(objectives, members))
    np.testing.assert_allclose(distance, [np.inf, 1.25, 1.5, np.inf, -np.inf])
    # one or two members are both ends
    two = pareto.crowding_distances(objectives[:2], jnp.asarray([True, True]))
    np.testing.assert_array_equal(two, [np.inf, np.inf])


def test_a_front_admits_non_dominated_candidates_and_evicts_the_dominated():
    store = _front(4, [(1.0, -0.5), (0.5, -0.1)])
    # 100 dominated by member 0: refused; 101 dominates member 1: evicts it; 102 trades off;
    # 103 equals member 0: both stay; 104 is NaN: dropped
    new = _insert(store, [(0.9, -0.6), (0.6, -0.1), (2.0, -2.0), (1.0, -0.5), (np.nan, 0.0)])
    assert _members(new) == [0.0, 101.0, 102.0, 103.0]
    # every member left is non-dominated by every other
    f, r = np.asarray(new.fitness[0]), np.asarray(new.extra["reproducibility"][0])
    for a in range(4):
        for b in range(4):
            assert not bool(pareto.dominates(f[a], r[a], f[b], r[b]))
    # an empty cell takes any valid candidate, and the evicted slot is empty again
    assert _members(_insert(_front(2), [(-5.0, -9.0)])) == [100.0]
    assert float(new.counts[0].sum()) == 4 * 32


def test_a_full_front_keeps_its_members_or_its_largest_crowding_distances():
    points = [(0.0, 4.0), (1.0, 3.0), (2.0, 1.0), (4.0, 0.0)]
    full = _front(4, points)
    # a non-dominated candidate X between members 1 and 2 has distance (1 + 2) / 4 = 0.75 there
    # (ranges 4); member 1 has (f_X + 4 - r_X) / 4 and member 2 (4 - f_X + r_X) / 4
    first = _insert(full, [(1.4, 2.6)])
    assert _members(first) == [0.0, 1.0, 2.0, 3.0]  # the old members win
    crowding = _insert(full, [(1.4, 2.6)], overflow="crowding")
    assert _members(crowding) == [0.0, 2.0, 3.0, 100.0]  # member 1 (0.7) leaves
    np.testing.assert_array_equal(crowding.genotypes[0, :, 0], [0.0, 100.0, 2.0, 3.0])
    # X = (1.5, 2): members 1 and 2 have 0.875 and 1.125, so the candidate is the one to leave
    crowded = _insert(full, [(1.5, 2.0)], overflow="crowding")
    assert _members(crowded) == [0.0, 1.0, 2.0, 3.0]
    # X = (1.5, 2.5) ties member 1 at 0.75: on a tie the candidate leaves
    tied = _insert(full, [(1.5, 2.5)], overflow="crowding")
    assert _members(tied) == [0.0, 1.0, 2.0, 3.0]
    with pytest.raises(ValueError, match="overflow must be one of"):
        _insert(full, [(1.5, 2.5)], overflow="random")
    with pytest.raises(ValueError, match="selection 'crowding' needs the pareto insertion"):
        Composition(selection="crowding")
    with pytest.raises(ValueError, match="overflow 'crowding' needs the pareto insertion"):
        Composition(overflow="crowding")
    with pytest.raises(ValueError, match="final must be one of"):
        Composition(final="fit")


_jitted_pareto = jax.jit(pareto.insert_pareto)


@settings(max_examples=25, deadline=None)
@given(
    st.lists(
        st.tuples(st.integers(0, 2), st.integers(-3, 3), st.integers(-3, 3)).map(
            lambda p: (p[0], p[1] / 2, p[2] / 2)
        ),
        min_size=1,
        max_size=12,
    )
)
def test_one_candidate_at_a_time_gives_the_non_dominated_subset(points):
    # with room for all, inserting in batch order gives each cell the non-dominated points of
    # the batch's candidates for it
    store = empty_store(3, 12, 1, 2, {"reproducibility": jnp.zeros((3, 12))})
    # padded to 12 with invalid (NaN) candidates, which the rule skips: one compilation
    padded = points + [(0, np.nan, 0.0)] * (12 - len(points))
    f, r = [p[1] for p in padded], [p[2] for p in padded]
    cells = jnp.asarray([p[0] for p in padded], jnp.int32)
    new = _jitted_pareto(store, cells, numbered_candidates(f, reproducibility=r))
    for cell in range(3):
        mine = [(i, g, s) for i, (c, g, s) in enumerate(points) if c == cell]
        expected = [
            100.0 + i
            for i, g, s in mine
            if not any(pareto.dominates(h, t, g, s) for _, h, t in mine)
        ]
        filled = np.asarray(new.occupancy[cell])
        assert sorted(np.asarray(new.genotypes[cell, :, 0])[filled].tolist()) == expected


def _final(store, projection, preference=None):
    scores = pareto.projection_scores(store, projection, preference)
    return take_slots(store, jnp.argmax(scores, axis=1))


def test_the_final_archive_projects_each_front_by_preference_fitness_or_reproducibility():
    store = _front(3, [(1.0, -0.5), (0.8, -0.1), (0.2, 0.0)])
    assert float(_final(store, "fitness").genotypes[0, 0]) == 0.0
    assert float(_final(store, "reproducibility").genotypes[0, 0]) == 2.0
    # f + (delta_f / delta_r) r: 1.0 - 0.5 w, 0.8 - 0.1 w, 0.2; w = 1 picks member 1
    assert float(_final(store, "preference", (0.1, 0.1)).genotypes[0, 0]) == 1.0
    assert float(_final(store, "preference", (0.1, 10.0)).genotypes[0, 0]) == 0.0  # w = 0.01
    assert float(_final(store, "preference", (1.0, 0.0)).genotypes[0, 0]) == 2.0  # r alone
    with pytest.raises(ValueError, match="needs a preference"):
        pareto.projection_scores(store, "preference")
    # an empty cell stays empty
    empty = _final(_front(3), "fitness")
    assert float(empty.fitness[0]) == -np.inf


def test_parents_come_from_filled_slots_in_proportion_to_crowding():
    store = _front(6, [(0.0, 4.0), (1.0, 3.0), (2.0, 1.0), (4.0, 0.0)])
    drawn = selection.select_crowding(jax.random.key(0), store, 20000)[:, 0]
    counts = np.bincount(np.asarray(drawn).astype(int), minlength=6)
    # the ends weigh as the largest finite distance, 1.5: (1.5, 1.25, 1.5, 1.5) / 5.75
    expected = np.asarray([1.5, 1.25, 1.5, 1.5, 0, 0]) / 5.75
    # 5 standard errors of a frequency of 20000 draws
    tolerance = 5 * np.sqrt(expected * (1 - expected) / 20000) + 1e-12
    np.testing.assert_array_less(np.abs(counts / 20000 - expected), tolerance)
    uniform = selection.select_member(jax.random.key(1), store, 4000)[:, 0]
    counts = np.bincount(np.asarray(uniform).astype(int), minlength=6)
    assert counts[4:].sum() == 0 and np.all(np.abs(counts[:4] / 4000 - 0.25) < 0.04)


def test_mome_r_budget_options_and_preference():
    config = uqd_algos.make_config("mome-r")
    budget = config.budget(4096)
    assert (budget.batch_size, budget.evaluations_per_generation) == (128, 4096)
    problem = Problem(
        sampling_size=64,
        num_cells=16,
        genotype_size=8,
        descriptor_size=2,
        genotype_bounds=(0.0, 1.0),
        preference=None,
    )
    with pytest.raises(ValueError, match="mome-r needs a preference"):
        config.build(problem)
    # the fit and reprod projections need none
    uqd_algos.make_config("mome-r", projection="fitness").build(problem)
    with pytest.raises(ValueError, match="projection must be one of"):
        uqd_algos.make_config("mome-r", projection="fit")
    with pytest.raises(TypeError, match="crowding must be a bool"):
        uqd_algos.make_config("mome-r", crowding=1)
    with pytest.raises(ValueError, match="front_size must be a positive int"):
        uqd_algos.make_config("mome-r", front_size=0)
    assert config.composition.depth == 50 and config.composition.insertion == "pareto"
    biased = uqd_algos.make_config("mome-r", crowding=True).composition
    assert (biased.selection, biased.overflow) == ("crowding", "crowding")


@pytest.mark.parametrize("crowding", [False, True])
def test_on_the_linear_trade_off_the_reprod_projection_is_less_noisy_than_the_fit_one(crowding):
    task = uqd_envs.make("direct-linear-trade-off-v0")
    config = uqd_algos.make_config("mome-r", crowding=crowding, front_size=8)
    kwargs = dict(log_every=20, num_reevals=4, num_cells=16, progress=False)
    result = uqd_algos.run(config, task, 512, 20, jax.random.key(0), **kwargs)
    store = result.store
    f, r = np.asarray(store.fitness), np.asarray(store.extra["reproducibility"])
    filled = f > -np.inf
    assert np.any(filled.sum(axis=1) > 1)  # some fronts hold several members
    for cell in range(filled.shape[0]):  # every front is non-dominated
        members = np.flatnonzero(filled[cell])
        for a in members:
            assert not any(
                pareto.dominates(f[cell, b], r[cell, b], f[cell, a], r[cell, a]) for b in members
            )
    spread = {}
    for projection in ("fitness", "reproducibility"):
        final = _final(store, projection)
        occupied = final.fitness > -jnp.inf
        spread[projection] = float(metrics.mean_true_spread(task, final.genotypes, occupied))
    assert spread["reproducibility"] < spread["fitness"], spread
    # the run's own final archive is the preference projection
    np.testing.assert_array_equal(
        result.archive.genotypes, _final(store, "preference", task.spec.preference).genotypes
    )


def test_only_the_fitness_projection_does_without_a_reproducibility():
    # a composition projected by fitness keeps no reproducibility, and its store has none
    for final in ("fitness", "reproducibility", "preference"):
        composition = Composition(samples=4, final=final, preference=(1.0, 1.0))
        assert composition.reproducible == (final != "fitness")
    bare = _front(2, [(0.5, -0.2), (0.7, -0.9)])._replace(extra=None)
    scores = pareto.projection_scores(bare, "fitness")
    np.testing.assert_array_equal(scores, np.float32([[0.5, 0.7]]))
