"""ME-Sampling-Reprod, ME-Weighted and ME-Delta: their rules on hand-built cells, and runs."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import uqd_algos
import uqd_envs
from tests.algos.recording import check_sample_means, recording_evaluator
from tests.algos.stores import numbered_candidates, one_slot_store
from uqd_algos.compose import Composition
from uqd_algos.containers import empty_store
from uqd_algos.core import Problem
from uqd_algos.modules import insertion
from uqd_algos.modules.extraction import Extraction
from uqd_envs import archive


def _store(fitness, reproducibility):
    return one_slot_store(fitness, reproducibility=reproducibility)


def _candidates(fitness, reproducibility):
    return numbered_candidates(fitness, reproducibility=reproducibility)


def _winners(store):
    return np.asarray(store.genotypes[:, 0, 0]).tolist()


@pytest.mark.parametrize(
    ("candidate", "replaces"),
    [
        ((1.6, -0.9), True),  # (A) f > f_c + delta_f, however unreproducible
        ((1.4, -0.9), False),  # fitter, but by less than delta_f and less reproducible
        ((1.0, -0.5), True),  # (B) as fit and as reproducible: the newcomer wins
        ((0.95, -0.39), True),  # (C) within delta_f, and reproducible by delta_r more
        ((0.95, -0.41), False),  # within delta_f, but not reproducible enough
        ((0.4, 0.0), False),  # too unfit for (C) whatever its reproducibility
    ],
)
def test_the_delta_rule_on_one_cell(candidate, replaces):
    # occupant (f, r) = (1.0, -0.5); preference (delta_f, delta_r) = (0.5, 0.1)
    store = _store([1.0], [-0.5])
    new = insertion.insert_delta(
        store, jnp.zeros(1, jnp.int32), _candidates(*zip(candidate)), 0.5, 0.1
    )
    assert _winners(new) == ([100.0] if replaces else [0.0])
    assert bool(insertion.delta_rule(*map(jnp.float32, candidate), 1.0, -0.5, 0.5, 0.1)) == replaces


def test_the_delta_rule_fills_empty_cells_and_drops_invalid_candidates():
    store = _store([-jnp.inf, -jnp.inf], [jnp.nan, jnp.nan])
    cells = jnp.asarray([0, 1, 1], jnp.int32)
    new = insertion.insert_delta(
        store, cells, _candidates([-5.0, jnp.nan, -jnp.inf], [-10.0, 0.0, 0.0]), 0.5, 0.1
    )
    assert _winners(new)[0] == 100.0  # any valid candidate takes an empty cell
    assert float(new.fitness[1, 0]) == -np.inf  # the invalid ones leave theirs empty
    np.testing.assert_array_equal(new.counts[:, 0], [32, 0])


def test_the_delta_rule_depends_on_the_batch_order_and_repeats_it():
    # two candidates neither of which replaces the other: whichever comes first keeps the cell
    store = _store([-jnp.inf], [jnp.nan])
    cells = jnp.zeros(2, jnp.int32)
    x, y = (1.35, -0.9), (1.3, -0.85)
    for a, b in ((x, y), (y, x)):
        assert not bool(insertion.delta_rule(*map(jnp.float32, b), *a, 0.3, 0.1))
    forward = insertion.insert_delta(
        store, cells, _candidates([1.35, 1.3], [-0.9, -0.85]), 0.3, 0.1
    )
    backward = insertion.insert_delta(
        store, cells, _candidates([1.3, 1.35], [-0.85, -0.9]), 0.3, 0.1
    )
    assert _winners(forward) == [100.0] and float(forward.fitness[0, 0]) == np.float32(1.35)
    assert _winners(backward) == [100.0] and float(backward.fitness[0, 0]) == np.float32(1.3)
    # the same batch in the same order: the same store
    again = insertion.insert_delta(store, cells, _candidates([1.35, 1.3], [-0.9, -0.85]), 0.3, 0.1)
    jax.tree_util.tree_map(np.testing.assert_array_equal, forward, again)


def test_a_deeper_cell_walks_the_evicted_occupant_down():
    store = empty_store(1, 2, 1, 2, {"reproducibility": jnp.zeros((1, 2))})
    store = store._replace(
        genotypes=jnp.asarray([[[0.0], [1.0]]]),
        fitness=jnp.asarray([[1.0, 0.5]]),
        counts=jnp.full((1, 2), 32, jnp.int32),
        extra={"reproducibility": jnp.asarray([[-0.5, -0.2]])},
    )
    # beats slot 0 by (A): it takes it, and the old slot 0 beats slot 1 by (A) in turn
    new = insertion.insert_delta(
        store, jnp.zeros(1, jnp.int32), _candidates([2.0], [-1.0]), 0.3, 0.1
    )
    np.testing.assert_array_equal(new.genotypes[0, :, 0], [100.0, 0.0])
    np.testing.assert_array_equal(new.extra["reproducibility"][0], np.float32([-1.0, -0.5]))


def _problem(preference=None):
    return Problem(
        sampling_size=64,
        num_cells=16,
        genotype_size=8,
        descriptor_size=2,
        genotype_bounds=(0.0, 1.0),
        preference=preference,
    )


def _lookup():
    centroids = archive.cvt_centroids(
        jax.random.key(0), 16, descriptor_bounds=((0, 0), (1, 1)), num_samples=2000
    )
    return archive.cell_lookup(centroids)


def _one_generation(name, preference=(0.0, 0.2), **overrides):
    task = uqd_envs.make("arm-two-var-v0")
    algorithm = uqd_algos.make_config(name, num_samples=4, **overrides).build(_problem(preference))
    keys = iter(jax.random.split(jax.random.key(3), 8))
    samples: dict[bytes, list] = {}
    evaluate = recording_evaluator(task, keys, samples)
    request = algorithm.init_request(task.init_params(next(keys), algorithm.budget.init_batch_size))
    state = algorithm.init(next(keys), _lookup(), request, *evaluate(request))
    return state.store, samples


@pytest.mark.parametrize("name", ["map-elites-sampling-reprod", "map-elites-weighted"])
def test_stored_reproducibility_is_minus_the_mean_descriptor_std_of_the_samples(name):
    store, samples = _one_generation(name)
    filled = np.flatnonzero(np.asarray(store.occupancy[:, 0]))
    assert filled.size > 0
    for cell in filled:
        drawn = samples[np.asarray(store.genotypes[cell, 0]).tobytes()]
        descriptors = np.asarray([d for _, d in drawn])
        assert descriptors.shape == (4, 2)
        expected = -descriptors.std(axis=0).mean()
        assert float(store.extra["reproducibility"][cell, 0]) == pytest.approx(expected, rel=1e-5)
        assert float(store.fitness[cell, 0]) == pytest.approx(np.mean([f for f, _ in drawn]))


def test_weighted_and_reprod_keep_the_best_score_and_leave_ties_to_the_elite():
    build = Composition(samples=2, ordering="weighted", preference=(1.0, 0.0))
    assert build.needs_preference and build.reproducible
    store = _store([1.0, -jnp.inf], [-0.5, jnp.nan])
    weight = (1.0 + 1e-4) / (0.0 + 1e-4)  # w = (delta_f + rho) / (delta_r + rho)

    def score(slots):
        filled = slots.fitness > -jnp.inf
        return slots.fitness + weight * jnp.where(filled, slots.extra["reproducibility"], 0.0)

    cells = jnp.asarray([0, 0, 1], jnp.int32)
    # cell 0: 1.0 - 0.5 w is the elite's; 0.0 - 0.49 w is better, 5.0 - 0.6 w is worse
    new = insertion.insert_top_depth(
        store, cells, _candidates([5.0, 0.0, -3.0], [-0.6, -0.49, -1.0]), score
    )
    assert _winners(new) == [101.0, 102.0]
    tie = insertion.insert_top_depth(store, cells[:1], _candidates([1.0], [-0.5]), score)
    assert _winners(tie) == [0.0, -1.0]  # strict: an equal score keeps the elite


def test_the_weighted_and_delta_algorithms_take_the_tasks_preference_or_their_own():
    with pytest.raises(ValueError, match="map-elites-weighted needs a preference"):
        uqd_algos.make_config("map-elites-weighted").build(_problem(None))
    with pytest.raises(ValueError, match="map-elites-delta needs a preference"):
        uqd_algos.run("map-elites-delta", "arm-v0", 64, 1, jax.random.key(0), progress=False)
    # the reprod rule takes none; the others take their own over the task's
    uqd_algos.make_config("map-elites-sampling-reprod").build(_problem(None))
    own = uqd_algos.make_config("map-elites-weighted", preference=(0.5, 0.5))
    assert own.composition.preference == (0.5, 0.5)
    own.build(_problem(None))
    with pytest.raises(ValueError, match="preference must be finite"):
        uqd_algos.make_config("map-elites-weighted", preference=(-1.0, 0.5))
    with pytest.raises(ValueError, match="rule must be one of"):
        uqd_algos.make_config("map-elites-weighted", rule="pareto")
    with pytest.raises(ValueError, match="rho must be a finite number > 0"):
        uqd_algos.make_config("map-elites-weighted", rho=0.0)
    with pytest.raises(ValueError, match="ordering 'weighted' needs the elitist or top-k"):
        Composition(ordering="weighted", insertion="add-all", depth=2)
    with pytest.raises(ValueError, match="need a fixed number of samples"):
        Composition(ordering="reproducibility", adaptive_samples=True)


def test_budgets_are_those_of_map_elites_sampling():
    for name in ("map-elites-sampling-reprod", "map-elites-weighted", "map-elites-delta"):
        budget = uqd_algos.make_config(name).budget(4096)
        assert (budget.batch_size, budget.evaluations_per_generation) == (128, 4096)
        with pytest.raises(ValueError, match="smallest valid sampling_size is 32"):
            uqd_algos.make_config(name).budget(31)


def test_on_the_two_variance_arm_the_reproducibility_rules_prefer_low_noise_genotypes():
    # the Arm Two-Var has zero fitness: the only thing to prefer is the low-noise half of the
    # genotype space (prod(x - 0.5) >= 0); MAP-Elites-sampling keeps whichever came first
    kwargs = dict(log_every=20, num_reevals=4, num_cells=64, progress=False)
    share = {}
    for name in ("map-elites-sampling", "map-elites-weighted", "map-elites-delta"):
        result = uqd_algos.run(name, "arm-two-var-v0", 1024, 20, jax.random.key(0), **kwargs)
        genotypes = np.asarray(result.archive.genotypes)[
            np.asarray(result.archive.fitness) > -np.inf
        ]
        share[name] = float(np.mean(np.prod(genotypes - 0.5, axis=1) >= 0))
    assert share["map-elites-weighted"] > share["map-elites-sampling"] + 0.1, share
    assert share["map-elites-delta"] > share["map-elites-sampling"] + 0.1, share


# -- Archive-sampling-Reprod, -Weighted and -Delta: the depth ordered by sample windows -----------

AS_NAMES = ("archive-sampling-reprod", "archive-sampling-weighted", "archive-sampling-delta")


def _generations(name, count, preference=(0.02, 0.02)):
    """Init and ``count`` generations of ``name`` on the linear trade-off, every sample recorded."""
    task = uqd_envs.make("direct-linear-trade-off-v0")
    spec = task.spec
    problem = Problem(
        sampling_size=96,
        num_cells=16,
        genotype_size=spec.genotype_size,
        descriptor_size=2,
        genotype_bounds=spec.genotype_bounds,
        preference=preference,
    )
    algorithm = uqd_algos.make_config(name).build(problem)
    keys = iter(jax.random.split(jax.random.key(5), 3 * count + 4))
    samples: dict[bytes, list] = {}
    evaluate = recording_evaluator(task, keys, samples)
    # a uniform initial population, so that it fills many cells at once
    population = jax.random.uniform(next(keys), (algorithm.budget.init_batch_size, 3))
    request = algorithm.init_request(population)
    state = jax.jit(algorithm.init)(next(keys), _lookup(), request, *evaluate(request))
    ask, tell = jax.jit(algorithm.ask), jax.jit(algorithm.tell)
    for _ in range(count):
        request = ask(next(keys), state)
        state = tell(next(keys), state, request, *evaluate(request))
    return algorithm, state, samples


@pytest.mark.parametrize("name", AS_NAMES)
def test_archive_sampling_rules_order_each_cell_by_their_window_scores(name):
    algorithm, state, samples = _generations(name, 3)
    store = state.store
    # every slot's estimates are its window's means, its reproducibility the window's
    assert check_sample_means(store, samples, window=500) > 4
    filled = np.asarray(store.occupancy)
    reproducibility = np.asarray(store.extra["reproducibility"])
    for cell, slot in zip(*np.nonzero(filled), strict=True):
        drawn = np.asarray(
            [d for _, d in samples[np.asarray(store.genotypes[cell, slot]).tobytes()]]
        )
        assert reproducibility[cell, slot] == pytest.approx(-drawn.std(axis=0).mean(), abs=1e-6)
    fitness = np.asarray(store.fitness)
    both = filled.all(axis=1)
    assert both.any()  # some cells hold two solutions
    if name == "archive-sampling-reprod":  # the top layer is the more reproducible
        assert np.all(reproducibility[both, 0] >= reproducibility[both, 1])
    elif name == "archive-sampling-weighted":  # w = 1 here: by f + r
        score = fitness + (0.02 + 1e-4) / (0.02 + 1e-4) * reproducibility
        assert np.all(score[both, 0] >= score[both, 1] - 1e-6)
    else:  # the lower slot never beats the top one by the Delta rule
        beats = insertion.delta_rule(
            fitness[both, 1],
            reproducibility[both, 1],
            fitness[both, 0],
            reproducibility[both, 0],
            0.02,
            0.02,
        )
        assert not np.any(np.asarray(beats) & (fitness[both, 1] != fitness[both, 0]))
    # the final archive and the parents are the top layer
    final = algorithm.final_archive(store)
    np.testing.assert_array_equal(final.genotypes[filled[:, 0]], store.genotypes[filled[:, 0], 0])


def test_archive_sampling_rules_budget_and_refusals():
    for name in AS_NAMES:
        budget = uqd_algos.make_config(name).budget(4096, 1024)
        # B = (S - C D r) // N and an initial population of S // N
        assert (budget.batch_size, budget.init_batch_size) == (1024, 2048)
        assert budget.evaluations_per_generation == 4096
        with pytest.raises(ValueError, match="smallest valid sampling_size is 2050"):
            uqd_algos.make_config(name).budget(2048, 1024)
    with pytest.raises(ValueError, match="archive-sampling-weighted needs a preference"):
        uqd_algos.make_config("archive-sampling-weighted").build(_problem(None))
    uqd_algos.make_config("archive-sampling-reprod").build(_problem(None))
    with pytest.raises(ValueError, match="buffer_size must be at least num_samples"):
        uqd_algos.make_config("archive-sampling-delta", buffer_size=1)
    # cumulative means forget the samples a re-evaluated solution's reproducibility needs
    with pytest.raises(ValueError, match="sample buffers"):
        Composition(
            ordering="reproducibility", extraction=Extraction("all"), depth=2, insertion="top-k"
        )


def _delta_reference(occupants, batch, delta_f, delta_r):
    """The Delta rule's walk as a plain loop: ``occupants[c][k]`` is ``(id, f, r)`` or None."""
    cells = [list(row) for row in occupants]
    for i, (cell, f, r) in enumerate(batch):
        carried = (100 + i, f, r)
        for k, occupant in enumerate(cells[cell]):
            if carried is None:
                break
            if occupant is None:
                cells[cell][k], carried = carried, None
                continue
            _, f_c, r_c = occupant
            _, f_x, r_x = carried
            if (
                f_x > f_c + delta_f
                or (f_x >= f_c and r_x >= r_c)
                or (f_x > f_c - delta_f and r_x >= r_c + delta_r)
            ):
                cells[cell][k], carried = carried, occupant
    return cells


quarters = st.integers(-8, 8).map(lambda v: v / 4)  # exact in float32
_jitted_delta = jax.jit(functools.partial(insertion.insert_delta, delta_f=0.5, delta_r=0.25))


@settings(max_examples=30, deadline=None)
@given(
    depth=st.integers(1, 3),
    occupied=st.lists(st.one_of(st.none(), st.tuples(quarters, quarters)), min_size=9, max_size=9),
    batch=st.lists(st.tuples(st.integers(0, 2), quarters, quarters), min_size=1, max_size=10),
)
def test_the_delta_walk_on_many_cells_is_the_sequential_loop(depth, occupied, batch):
    # 3 cells of `depth` slots (a filled slot above an empty one, as the walk leaves them)
    occupants = []
    for cell in range(3):
        row = sorted(occupied[3 * cell : 3 * cell + depth], key=lambda p: p is None)
        occupants.append([None if p is None else (10 * cell + k, *p) for k, p in enumerate(row)])
    store = empty_store(3, depth, 1, 2, {"reproducibility": jnp.zeros((3, depth))})
    for cell, row in enumerate(occupants):
        for k, slot in enumerate(row):
            if slot is not None:
                store = store._replace(
                    genotypes=store.genotypes.at[cell, k, 0].set(slot[0]),
                    fitness=store.fitness.at[cell, k].set(slot[1]),
                    extra={
                        "reproducibility": store.extra["reproducibility"].at[cell, k].set(slot[2])
                    },
                )
    # padded to 10 with invalid (NaN) candidates, which the rule skips: one compilation a depth
    padding = [(0, np.nan, 0.0)] * (10 - len(batch))
    cells = jnp.asarray([c for c, _, _ in batch + padding], jnp.int32)
    candidates = _candidates([f for _, f, _ in batch + padding], [r for *_, r in batch + padding])
    new = _jitted_delta(store, cells, candidates)
    expected = _delta_reference(occupants, batch, 0.5, 0.25)
    for cell in range(3):
        for k in range(depth):
            slot = expected[cell][k]
            if slot is None:
                assert float(new.fitness[cell, k]) == -np.inf
            else:
                assert float(new.genotypes[cell, k, 0]) == slot[0], (cell, k, expected)
                assert float(new.fitness[cell, k]) == slot[1]
                assert float(new.extra["reproducibility"][cell, k]) == slot[2]
