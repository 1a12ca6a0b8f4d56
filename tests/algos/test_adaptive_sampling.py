"""Adaptive-sampling as its authors implemented it: scripted outcomes, then a real run.

The scripted tests feed ``tell`` chosen samples, so every step of the procedure
(docs/methodology.md: Adaptive-sampling) is checked against values worked out by hand.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uqd_algos
import uqd_envs
from tests.algos.recording import recording_evaluator
from uqd_algos.core import Problem
from uqd_envs import archive

# four cells, one per quadrant of [0, 1]^2
CENTROIDS = jnp.asarray([[0.25, 0.25], [0.75, 0.25], [0.25, 0.75], [0.75, 0.75]], jnp.float32)
IN = {0: (0.2, 0.2), 1: (0.8, 0.2), 2: (0.2, 0.8), 3: (0.8, 0.8)}  # a descriptor in each cell


@functools.cache
def _compiled(sampling_size, depth, most):
    """The algorithm of one setting with its jitted ``init``, ``ask`` and ``tell``: built once,
    so that the tests of one setting trace and compile them once (jit caches by function)."""
    config = uqd_algos.make_config("adaptive-sampling", depth=depth, max_samples_per_solution=most)
    algorithm = config.build(
        Problem(
            sampling_size=sampling_size,
            num_cells=4,
            genotype_size=8,
            descriptor_size=2,
            genotype_bounds=(0.0, 1.0),
        )
    )
    return algorithm, jax.jit(algorithm.init), jax.jit(algorithm.ask), jax.jit(algorithm.tell)


# the scripted tests in one worker, which compiles each setting's programs once
pytestmark = pytest.mark.xdist_group("adaptive-sampling-script")


class Script:
    """Drives one built algorithm with outcomes chosen by the test."""

    def __init__(self, sampling_size, population, *, depth=2, most=500):
        self.algorithm, init, self.ask, self.tell = _compiled(sampling_size, depth, most)
        self.keys = iter(jax.random.split(jax.random.key(0), 1000))
        genotypes = jnp.asarray([np.full(8, g, np.float32) for g, _, _ in population])
        fitness = jnp.asarray([f for _, f, _ in population], jnp.float32)
        descriptors = jnp.asarray([IN[c] for _, _, c in population], jnp.float32)
        request = self.algorithm.init_request(genotypes)
        self.state = init(
            next(self.keys), archive.cell_lookup(CENTROIDS), request, fitness, descriptors
        )

    def round(self, fitness, where):
        """One round with the sample ``(fitness, descriptor)``; ``where`` is a descriptor or a
        cell (then a descriptor inside it). Returns the evaluated genotype's first gene (the
        test's label for it) and whether the row was a real evaluation."""
        request = self.ask(next(self.keys), self.state)
        descriptor = jnp.asarray([IN.get(where, where)], jnp.float32)
        self.state = self.tell(
            next(self.keys), self.state, request, jnp.asarray([fitness], jnp.float32), descriptor
        )
        return float(request.genotypes[0, 0]), bool(request.mask[0])

    def cell(self, index):
        """``[(label, mean fitness, count), ...]`` of a cell's filled slots, best first."""
        store = self.state.store
        return [
            (
                float(store.genotypes[index, k, 0]),
                pytest.approx(float(store.fitness[index, k]), abs=1e-6),
                int(store.counts[index, k]),
            )
            for k in range(store.depth)
            if bool(store.occupancy[index, k])
        ]


def test_a_newcomer_not_better_than_the_worst_makes_the_cell_reevaluate_and_drifters_move():
    # cell 0 is full: label 1 (f=1.0) and label 2 (f=0.9), one sample each
    script = Script(8, [(1.0, 1.0, 0), (2.0, 0.9, 0)])
    label, _ = script.round(0.5, 0)  # the newcomer, worse than the worst member (0.9)
    assert label not in (1.0, 2.0)
    # the two members are evaluated once more, in slot order
    assert script.round(1.0, 0) == (1.0, True)
    # label 2 drifts: its mean descriptor (0.55, 0.25) is in cell 1
    assert script.round(0.1, (0.9, 0.3)) == (2.0, True)
    # label 2 is considered in cell 1 (empty: inserted); the newcomer finds room in cell 0
    assert script.cell(1) == [(2.0, 0.5, 2)]
    assert script.cell(0) == [(1.0, 1.0, 2), (label, 0.5, 1)]
    assert int(script.state.spent) == 3 and int(script.state.rollbacks) == 0


def test_a_newcomer_still_not_better_after_the_reevaluation_is_discarded():
    script = Script(8, [(1.0, 1.0, 0), (2.0, 0.9, 0)])
    script.round(0.5, 0)
    script.round(1.0, 0)
    script.round(0.8, 0)  # label 2 stays in cell 0 with mean 0.85 > 0.5: the newcomer is out
    assert script.cell(0) == [(1.0, 1.0, 2), (2.0, 0.85, 2)]
    label, _ = script.round(0.3, 3)  # the next offspring is considered at once
    assert label not in (1.0, 2.0) and [n for _, _, n in script.cell(3)] == [1]


def test_a_better_newcomer_is_resampled_until_it_has_as_many_samples_as_the_worst():
    script = Script(8, [(1.0, 1.0, 0), (2.0, 0.9, 0)])
    script.round(0.5, 0)
    script.round(1.0, 0)
    script.round(0.9, 0)  # members: 1.0 (n=2) and 0.9 (n=2); the newcomer (0.5) is discarded
    newcomer, _ = script.round(0.97, 0)  # better than the worst (0.9, n=2): sampled again
    assert script.round(0.95, 0) == (newcomer, True)
    # now n = 2 = n_worst and mean 0.96 > 0.9: inserted, the worst member falls out
    assert script.cell(0) == [(1.0, 1.0, 2), (newcomer, 0.96, 2)]


def test_a_candidate_that_would_exceed_the_budget_is_rolled_back_and_ends_the_generation():
    script = Script(3, [(1.0, 1.0, 0), (2.0, 0.9, 0)])
    before = jax.tree_util.tree_map(np.asarray, script.state.store)
    script.round(0.5, 0)  # worse than the worst: both members are evaluated (3 of 3 spent)
    script.round(1.0, 0)
    script.round(0.0, 0)  # label 2's mean falls to 0.45 < 0.5: the newcomer needs a 4th sample
    assert int(script.state.rollbacks) == 1 and int(script.state.generation) == 1
    after = jax.tree_util.tree_map(np.asarray, script.state.store)
    jax.tree_util.tree_map(np.testing.assert_array_equal, before, after)  # members restored
    assert script.round(0.4, 3)[1] is True  # the next generation starts a new candidate


def test_the_last_rounds_of_a_spent_generation_evaluate_nothing():
    script = Script(8, [(1.0, 1.0, 0), (2.0, 0.9, 0)])
    for _ in range(2):  # a worse newcomer, both members re-evaluated (3 evaluations), twice
        script.round(0.5, 0)
        script.round(1.0, 0)
        script.round(0.9, 0)
    script.round(0.5, 0)  # the 7th evaluation; the members' two would make 9 > 8
    assert int(script.state.rollbacks) == 1
    assert script.round(0.0, 3)[1] is False  # the 8th round evaluates nothing
    assert int(script.state.generation) == 1 and int(script.state.spent) == 0


def test_an_emptied_slot_counts_no_samples():
    # the authors' code refilled emptied slots with -inf buffers, worth 500 samples each
    script = Script(8, [(1.0, 1.0, 0), (2.0, 0.9, 0)])
    newcomer, _ = script.round(0.5, 0)
    script.round(1.0, (0.2, 1.0))  # label 1's mean (0.2, 0.6) is in cell 2
    script.round(0.9, (1.0, 0.2))  # label 2's mean (0.6, 0.2) is in cell 1: cell 0 is empty
    assert script.cell(2) == [(1.0, 1.0, 2)] and script.cell(1) == [(2.0, 0.9, 2)]
    assert script.cell(0) == [(newcomer, 0.5, 1)]
    second, _ = script.round(0.2, 0)  # a worse newcomer: the slot is free, it gets in at once
    assert script.cell(0) == [(newcomer, 0.5, 1), (second, 0.2, 1)]
    assert int(script.state.spent) == 4


def test_a_member_holding_the_most_samples_is_not_evaluated_again():
    script = Script(8, [(1.0, 1.0, 0), (2.0, 0.9, 0)], most=2)
    script.round(0.5, 0)
    script.round(1.0, 0)
    script.round(0.9, 0)  # both members now hold 2 = most samples
    script.round(0.2, 0)  # worse, but the worst member is at the cap: discarded at once
    assert script.cell(0) == [(1.0, 1.0, 2), (2.0, 0.9, 2)]
    assert int(script.state.spent) == 4


def _run_by_hand(generations, sampling_size, seed):
    """A real run on the noisy Arm, recording the samples each genotype received."""
    task = uqd_envs.make("arm-v0")
    num_cells = 16
    config = uqd_algos.make_config("adaptive-sampling", depth=3, max_samples_per_solution=8)
    algorithm = config.build(
        Problem(
            sampling_size=sampling_size,
            num_cells=num_cells,
            genotype_size=8,
            descriptor_size=2,
            genotype_bounds=(0.0, 1.0),
        )
    )
    centroids = archive.cvt_centroids(
        jax.random.key(0), num_cells, descriptor_bounds=((0, 0), (1, 1)), num_samples=2000
    )
    lookup = archive.cell_lookup(centroids)
    keys = iter(jax.random.split(jax.random.key(seed), 3 * generations * sampling_size + 8))
    samples: dict[bytes, list] = {}

    evaluate = recording_evaluator(task, keys, samples)
    request = algorithm.init_request(task.init_params(next(keys), sampling_size))
    state = jax.jit(algorithm.init)(next(keys), lookup, request, *evaluate(request))
    ask, tell = jax.jit(algorithm.ask), jax.jit(algorithm.tell)
    used, saved = [], None
    for _ in range(generations):
        spent = 0
        for _ in range(sampling_size):
            if int(state.pending) == 1:  # a new candidate: the archive a rollback returns to
                saved = {k: list(v) for k, v in samples.items()}
            request = ask(next(keys), state)
            spent += int(request.mask.sum())
            rollbacks = int(state.rollbacks)
            state = tell(next(keys), state, request, *evaluate(request))
            if int(state.rollbacks) > rollbacks:
                samples.clear()  # the archive forgot them: so does the record
                samples.update(saved)
        used.append(spent)
    return state, samples, lookup, used


def test_a_real_run_keeps_exact_means_sorted_cells_and_its_budget():
    state, samples, lookup, used = _run_by_hand(4, 48, seed=0)
    assert all(0 < u <= 48 for u in used) and int(state.generation) == 4
    store = state.store
    occupied = np.asarray(store.occupancy)
    assert occupied.sum() >= 16
    counts = np.asarray(store.counts)
    assert counts.max() > 1 and counts.max() <= 8  # re-evaluated, never past E
    for cell, slot in zip(*np.nonzero(occupied), strict=True):
        history = samples[np.asarray(store.genotypes[cell, slot]).tobytes()]
        assert counts[cell, slot] == len(history)
        np.testing.assert_allclose(
            float(store.fitness[cell, slot]), np.mean([f for f, _ in history]), atol=1e-5
        )
        mean_d = np.mean([d for _, d in history], axis=0)
        np.testing.assert_allclose(np.asarray(store.descriptors[cell, slot]), mean_d, atol=1e-5)
        assert int(archive.cell_index(jnp.asarray(mean_d[None]), lookup)[0]) == cell
    fitness = np.where(occupied, np.asarray(store.fitness), -np.inf)
    assert np.all(fitness[:, :-1] >= fitness[:, 1:])  # sorted best first
    assert np.all(occupied[:, :-1] >= occupied[:, 1:])  # empty slots last


def test_bad_adaptive_sampling_settings_are_refused():
    for field in ("depth", "max_samples_per_solution", "max_drift_depth"):
        with pytest.raises(ValueError, match=f"{field} must be a positive int, got 0"):
            uqd_algos.make_config("adaptive-sampling", **{field: 0})
