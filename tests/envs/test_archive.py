"""Archive primitives: centroids, cell lookup, elitist insertion (hand-built and property-based)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from uqd_envs import archive
from uqd_envs import centroids as cvt

UNIT_BOX = ((0.0, 0.0), (1.0, 1.0))


def test_cvt_is_seeded_and_inside_the_box():
    bounds = ((-2.0, -2.0), (2.0, 2.0))
    first = archive.cvt_centroids(jax.random.key(0), 64, descriptor_bounds=bounds, num_samples=5000)
    again = archive.cvt_centroids(jax.random.key(0), 64, descriptor_bounds=bounds, num_samples=5000)
    other = archive.cvt_centroids(jax.random.key(1), 64, descriptor_bounds=bounds, num_samples=5000)
    assert first.shape == (64, 2) and first.dtype == jnp.float32
    np.testing.assert_array_equal(first, again)
    assert not np.array_equal(first, other)
    assert bool(jnp.all((first > -2) & (first < 2)))
    assert len(np.unique(np.asarray(first), axis=0)) == 64


def test_cvt_centroids_are_computed_once_per_process_and_stay_those_of_the_seed():
    bounds = ((-2.0, 0.0), (2.0, 1.0))
    first = archive.cvt_centroids(jax.random.key(5), 16, descriptor_bounds=bounds, num_samples=900)
    calls = cvt._unit_cvt.cache_info().hits
    unit_box = archive.cvt_centroids(
        jax.random.key(5), 16, descriptor_bounds=UNIT_BOX, num_samples=900
    )
    assert cvt._unit_cvt.cache_info().hits == calls + 1  # another box: the same unit centroids
    # what the cache holds is what a fresh computation gives, and it cannot be written to
    seed = tuple(int(w) for w in np.asarray(jax.random.key_data(jax.random.key(5))))
    fresh = cvt._unit_cvt.__wrapped__(seed, 16, 2, 900, 300, 1e-4)
    np.testing.assert_allclose(unit_box, fresh, rtol=1e-6)
    np.testing.assert_allclose(
        first, np.array([-2.0, 0.0]) + fresh * np.array([4.0, 1.0]), rtol=1e-6
    )
    kept = cvt._unit_cvt(seed, 16, 2, 900, 300, 1e-4)
    with pytest.raises(ValueError, match="read-only"):
        kept[0, 0] = 7.0


def test_cvt_cells_have_near_equal_areas():
    centroids = archive.cvt_centroids(
        jax.random.key(0), 64, descriptor_bounds=UNIT_BOX, num_samples=20_000
    )
    probe = jax.random.uniform(jax.random.key(1), (200_000, 2))
    counts = np.bincount(np.asarray(archive.cell_index(probe, centroids)), minlength=64)
    # a converged CVT of the square has near-equal cells: every cell within 40% of 1/64
    # (uniform random centroids would give cells 5x apart)
    assert counts.min() > 0.6 * 200_000 / 64
    assert counts.max() < 1.4 * 200_000 / 64


@pytest.mark.parametrize("num_centres", [1, 16, cvt._DIRECT_ASSIGNMENT_CELLS, 200])
@pytest.mark.parametrize("dims", [1, 2, 3])
def test_lloyd_assigns_each_point_to_its_nearest_centre_on_either_path(num_centres, dims):
    # the direct distances (up to _DIRECT_ASSIGNMENT_CELLS centres) and the k-d tree (beyond)
    # give every point the centre of smallest squared distance, as a brute-force argmin does
    rng = np.random.default_rng(num_centres * 10 + dims)
    points = rng.random((9000, dims))  # more than two of the direct path's blocks
    centres = rng.random((num_centres, dims))
    expected = np.argmin(((points[:, None, :] - centres[None]) ** 2).sum(-1), axis=1)
    labels = cvt._nearest_centres(points, centres)
    assert labels.shape == (9000,)
    np.testing.assert_array_equal(labels, expected)


@pytest.mark.parametrize("dims", [1, 2, 3, 6, 8, 9])
def test_kmeans_plus_plus_seeds_as_written_down_bit_for_bit(dims):
    # the running nearest distances, summed column by column below 8 dimensions: the seeding
    # of NumPy's row sums, so a key's centroids stay what they were
    points = np.random.default_rng(dims).random((3000, dims))
    rng, twin = np.random.default_rng(7), np.random.default_rng(7)
    seeded = cvt._kmeans_plus_plus(rng, points, 50)
    expected = np.empty((50, dims))
    expected[0] = points[twin.integers(len(points))]
    nearest = np.sum((points - expected[0]) ** 2, axis=1)
    for i in range(1, 50):
        cumulative = np.cumsum(nearest)
        index = np.searchsorted(cumulative, twin.random() * cumulative[-1], side="right")
        expected[i] = points[min(index, len(points) - 1)]
        nearest = np.minimum(nearest, np.sum((points - expected[i]) ** 2, axis=1))
    np.testing.assert_array_equal(seeded, expected)


def _plain_lloyd(points, centres, max_iterations, tolerance):
    """Lloyd's algorithm as written down: every point searched in every iteration."""
    threshold = tolerance * float(np.mean(np.var(points, axis=0)))
    for _ in range(max_iterations):
        labels = cvt._nearest_centres(points, centres)
        counts = np.bincount(labels, minlength=len(centres))
        sums = np.stack(
            [np.bincount(labels, weights=column, minlength=len(centres)) for column in points.T],
            axis=1,
        )
        updated = np.where(counts[:, None] > 0, sums / np.maximum(counts, 1)[:, None], centres)
        shift, centres = float(np.sum((updated - centres) ** 2)), updated
        if shift <= threshold:
            break
    return centres


@pytest.mark.parametrize(
    ("num_centres", "dims", "tolerance"),
    [
        (1, 2, 1e-4),
        (16, 2, 1e-4),
        (128, 2, 0.0),
        (200, 2, 1e-4),
        (64, 3, 1e-4),
        (40, 1, 0.0),
        (32, 6, 1e-4),
        (300, 2, 0.0),
    ],
)
def test_lloyd_with_bounds_gives_plain_lloyds_centroids_bit_for_bit(num_centres, dims, tolerance):
    # Hamerly's bounds only skip searches whose outcome they prove: the same assignments in
    # every iteration, so the same sums, the same stopping iteration and the same centroids
    # (tolerance 0: all 60 iterations, through the settled phase where most points skip)
    rng = np.random.default_rng(num_centres + dims)
    points = rng.random((6000, dims))
    start = cvt._kmeans_plus_plus(rng, points, num_centres)
    expected = _plain_lloyd(points, start.copy(), 60, tolerance)
    np.testing.assert_array_equal(cvt._lloyd(points, start.copy(), 60, tolerance), expected)


def test_lloyd_with_bounds_searches_again_the_points_of_tied_centres():
    # points exactly halfway between two centres, and two coincident centres: the bounds prove
    # nothing there, and the searches give what plain Lloyd gives
    points = np.array([[0.5, 0.0], [0.5, 1.0], [0.0, 0.5], [1.0, 0.5], [0.25, 0.25]] * 40)
    for centres in (
        np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [1.0, 1.0]]),
        np.array([[0.5, 0.5], [0.5, 0.5], [0.0, 0.0]]),
    ):
        np.testing.assert_array_equal(
            cvt._lloyd(points, centres.copy(), 20, 0.0),
            _plain_lloyd(points, centres.copy(), 20, 0.0),
        )


def test_cvt_rejects_bad_arguments():
    with pytest.raises(ValueError, match="num_samples must be >= num_cells"):
        archive.cvt_centroids(jax.random.key(0), 64, descriptor_bounds=UNIT_BOX, num_samples=10)
    with pytest.raises(ValueError, match="descriptor_bounds must be"):
        archive.cvt_centroids(jax.random.key(0), 4, descriptor_bounds=((1, 0), (0, 1)))
    with pytest.raises(ValueError, match="num_cells must be a positive int"):
        archive.cvt_centroids(jax.random.key(0), 0, descriptor_bounds=UNIT_BOX)
    with pytest.raises(TypeError, match="key must be a typed PRNG key"):
        archive.cvt_centroids(0, 4, descriptor_bounds=UNIT_BOX)


def test_grid_centroids_closed_form():
    grid = archive.grid_centroids((2, 3), descriptor_bounds=((0.0, 0.0), (1.0, 3.0)))
    np.testing.assert_allclose(
        grid, [[0.25, 0.5], [0.25, 1.5], [0.25, 2.5], [0.75, 0.5], [0.75, 1.5], [0.75, 2.5]]
    )
    with pytest.raises(ValueError, match="2 values per side"):
        archive.grid_centroids((2, 2), descriptor_bounds=((0.0,), (1.0,)))


def test_cell_index_is_the_nearest_centroid():
    centroids = jax.random.uniform(jax.random.key(0), (50, 2))
    points = jax.random.uniform(jax.random.key(1), (1000, 2), minval=-0.5, maxval=1.5)
    expected = np.argmin(
        ((np.asarray(points)[:, None] - np.asarray(centroids)[None]) ** 2).sum(-1), axis=1
    )
    np.testing.assert_array_equal(archive.cell_index(points, centroids), expected)
    with pytest.raises(ValueError, match=r"descriptors must have shape \(batch, 2\)"):
        archive.cell_index(jnp.zeros((3, 3)), centroids)
    with pytest.raises(TypeError, match="centroids must be a floating-point array"):
        archive.cell_index(points, np.zeros((3, 2), np.int32))


def _archive_with(fitness, genes=2):
    empty = archive.empty_archive(len(fitness), genes, 2)
    fitness = jnp.asarray(fitness, jnp.float32)
    return empty._replace(
        fitness=fitness,
        genotypes=jnp.where(jnp.isfinite(fitness)[:, None], 7.0, 0.0) * jnp.ones((1, genes)),
    )


def test_insertion_hand_built():
    base = _archive_with([-1.0, -np.inf, 0.5])
    cells = jnp.asarray([0, 0, 1, 2, 2])
    fitness = jnp.asarray([-2.0, -0.5, 0.1, 0.5, 0.2])
    genotypes = jnp.arange(10, dtype=jnp.float32).reshape(5, 2)
    descriptors = jnp.ones((5, 2))
    updated = archive.insert_elitist(base, cells, genotypes, fitness, descriptors)
    # cell 0: -0.5 beats the elite -1; cell 1 was empty; cell 2: a tie (0.5) keeps the elite
    np.testing.assert_array_equal(updated.fitness, np.float32([-0.5, 0.1, 0.5]))
    np.testing.assert_array_equal(updated.genotypes, [[2, 3], [4, 5], [7, 7]])
    np.testing.assert_array_equal(updated.occupancy, [True, True, True])
    assert updated.num_cells == 3


def test_insertion_batch_ties_go_to_the_lowest_index():
    base = archive.empty_archive(2, 1, 2)
    cells = jnp.asarray([1, 1, 1])
    updated = archive.insert_elitist(
        base,
        cells,
        jnp.asarray([[1.0], [2.0], [3.0]]),
        jnp.asarray([0.3, 0.7, 0.7]),
        jnp.zeros((3, 2)),
    )
    np.testing.assert_array_equal(updated.genotypes[:, 0], [0.0, 2.0])
    np.testing.assert_array_equal(updated.fitness, np.float32([-np.inf, 0.7]))


def test_insertion_never_takes_invalid_candidates():
    base = archive.empty_archive(3, 1, 2)
    cells = jnp.asarray([0, 1, 2, 5, -1])
    fitness = jnp.asarray([np.nan, np.inf, 1.0, 2.0, 3.0])
    descriptors = jnp.asarray([[0, 0], [0, 0], [np.nan, 0], [0, 0], [0, 0]], jnp.float32)
    updated = archive.insert_elitist(base, cells, jnp.ones((5, 1)), fitness, descriptors)
    np.testing.assert_array_equal(updated.occupancy, [False, False, False])


def test_insertion_rejects_bad_shapes():
    base = archive.empty_archive(3, 2, 2)
    ok = dict(
        cells=jnp.zeros(4, jnp.int32),
        genotypes=jnp.zeros((4, 2)),
        fitness=jnp.zeros(4),
        descriptors=jnp.zeros((4, 2)),
    )
    for name, bad, error, match in [
        ("genotypes", jnp.zeros((4, 3)), ValueError, r"genotypes must have shape \(batch, 2\)"),
        ("fitness", jnp.zeros(3), ValueError, r"fitness must have 4 rows"),
        ("fitness", jnp.zeros((4, 1)), ValueError, "fitness must be 1-D"),
        ("cells", jnp.zeros(4), TypeError, "cells must be an integer array"),
        ("cells", jnp.zeros(5, jnp.int32), ValueError, "cells must have 4 rows"),
        ("descriptors", jnp.zeros((4, 3)), ValueError, r"descriptors must have shape"),
    ]:
        arguments = {**ok, name: bad}
        with pytest.raises(error, match=match):
            archive.insert_elitist(base, **arguments)
    with pytest.raises(ValueError, match="num_cells must be a positive int"):
        archive.empty_archive(0, 2, 2)


def test_fill_archive_places_by_descriptor():
    centroids = jnp.asarray([[0.0, 0.0], [1.0, 1.0]])
    filled = archive.fill_archive(
        centroids,
        jnp.asarray([[1.0], [2.0], [3.0]]),
        jnp.asarray([0.1, 0.2, 0.3]),
        jnp.asarray([[0.1, 0.1], [0.2, 0.0], [0.9, 0.8]]),
    )
    np.testing.assert_array_equal(filled.fitness, np.asarray([0.2, 0.3], np.float32))
    np.testing.assert_array_equal(filled.genotypes[:, 0], [2.0, 3.0])
    np.testing.assert_allclose(filled.descriptors, [[0.2, 0.0], [0.9, 0.8]])


# -- properties ---------------------------------------------------------------------------------

NUM_CELLS = 6
finite = st.floats(-10, 10, allow_nan=False, width=32)
candidate = st.tuples(st.integers(0, NUM_CELLS - 1), finite)
batches = st.lists(candidate, min_size=1, max_size=20)


def _insert(base, batch):
    cells = jnp.asarray([c for c, _ in batch], jnp.int32)
    fitness = jnp.asarray([f for _, f in batch], jnp.float32)
    genotypes = jnp.arange(len(batch), dtype=jnp.float32)[:, None]
    return archive.insert_elitist(base, cells, genotypes, fitness, jnp.zeros((len(batch), 2)))


@given(first=batches, second=batches)
def test_property_a_better_elite_is_never_lost(first, second):
    after_first = _insert(archive.empty_archive(NUM_CELLS, 1, 2), first)
    after_second = _insert(after_first, second)
    old, new = np.asarray(after_first.fitness), np.asarray(after_second.fitness)
    assert np.all(new >= old)  # monotone per cell
    for cell in range(NUM_CELLS):
        seen = [f for c, f in first + second if c == cell]
        expected = max(np.float32(f) for f in seen) if seen else -np.inf
        assert new[cell] == expected  # each cell holds the best it ever saw


@given(batch=batches, seed=st.integers(0, 2**31 - 1))
def test_property_order_does_not_matter_apart_from_ties(batch, seed):
    order = np.random.default_rng(seed).permutation(len(batch))
    shuffled = [batch[i] for i in order]
    base = archive.empty_archive(NUM_CELLS, 1, 2)
    a, b = _insert(base, batch), _insert(base, shuffled)
    np.testing.assert_array_equal(a.fitness, b.fitness)
    # the stored genotype is the index of the winner: the same candidate unless tied
    for cell in range(NUM_CELLS):
        values = [np.float32(f) for c, f in batch if c == cell]
        if values and values.count(max(values)) == 1:
            winner_a = batch[int(a.genotypes[cell, 0])]
            winner_b = shuffled[int(b.genotypes[cell, 0])]
            assert winner_a == winner_b


@given(batch=batches)
def test_property_tie_break_is_deterministic(batch):
    base = archive.empty_archive(NUM_CELLS, 1, 2)
    a, b = _insert(base, batch), _insert(base, batch)
    np.testing.assert_array_equal(a.genotypes, b.genotypes)
    for cell in range(NUM_CELLS):
        indices = [i for i, (c, _) in enumerate(batch) if c == cell]
        if indices:
            best = max(np.float32(batch[i][1]) for i in indices)
            first_best = next(i for i in indices if np.float32(batch[i][1]) == best)
            assert int(a.genotypes[cell, 0]) == first_best


def test_lookup_and_insertion_run_inside_jit_and_scan():
    centroids = archive.grid_centroids((4, 4), descriptor_bounds=UNIT_BOX)

    def step(elites, batch):
        genotypes, fitness, descriptors = batch
        cells = archive.cell_index(descriptors, centroids)
        return archive.insert_elitist(elites, cells, genotypes, fitness, descriptors), None

    key_g, key_f, key_d = jax.random.split(jax.random.key(0), 3)
    batches = (
        jax.random.normal(key_g, (5, 32, 3)),
        jax.random.normal(key_f, (5, 32)),
        jax.random.uniform(key_d, (5, 32, 2)),
    )
    scanned, _ = jax.jit(lambda a, b: jax.lax.scan(step, a, b))(
        archive.empty_archive(16, 3, 2), batches
    )
    flat = archive.fill_archive(
        centroids, batches[0].reshape(-1, 3), batches[1].reshape(-1), batches[2].reshape(-1, 2)
    )
    np.testing.assert_array_equal(scanned.fitness, flat.fitness)
    np.testing.assert_array_equal(scanned.genotypes, flat.genotypes)


def test_fill_archive_bad_input():
    centroids = jnp.zeros((4, 2))
    with pytest.raises(ValueError, match=r"descriptors must have shape \(batch, 2\)"):
        archive.fill_archive(centroids, jnp.zeros((3, 1)), jnp.zeros(3), jnp.zeros((3, 5)))
    with pytest.raises(ValueError, match="fitness must have 3 rows"):
        archive.fill_archive(centroids, jnp.zeros((3, 1)), jnp.zeros(2), jnp.zeros((3, 2)))
    with pytest.raises(ValueError, match="centroids must be 2-D"):
        archive.fill_archive(jnp.zeros(4), jnp.zeros((3, 1)), jnp.zeros(3), jnp.zeros((3, 2)))


@pytest.mark.parametrize("dims", [1, 2, 3])
def test_cell_lookup_gives_the_brute_force_answer(dims):
    low, high = (0.0,) * dims, (1.0,) * dims
    centroids = archive.cvt_centroids(
        jax.random.key(dims), 100, descriptor_bounds=(low, high), num_samples=3000
    )
    lookup = archive.cell_lookup(centroids)
    assert lookup.candidates.shape[1] < 100  # it prunes
    inside = jax.random.uniform(jax.random.key(7), (5000, dims), minval=-0.2, maxval=1.2)
    np.testing.assert_array_equal(
        archive.cell_index(inside, lookup), archive.cell_index(inside, centroids)
    )
    # a descriptor far outside the grid: the whole batch takes the brute-force search
    far = inside.at[17].set(40.0)
    np.testing.assert_array_equal(
        archive.cell_index(far, lookup), archive.cell_index(far, centroids)
    )
    # exactly on centroids and on bucket edges
    edges = jnp.concatenate([centroids, lookup.low + lookup.bucket_size * jnp.arange(5)[:, None]])
    np.testing.assert_array_equal(
        archive.cell_index(edges, lookup), archive.cell_index(edges, centroids)
    )
    filled = archive.fill_archive(lookup, jnp.zeros((3, 1)), jnp.zeros(3), centroids[:3])
    np.testing.assert_array_equal(np.flatnonzero(filled.occupancy), [0, 1, 2])


def test_the_lookups_of_other_seeds_centroids_share_one_shape():
    # each bucket's candidates are padded to a power of two: the 16-cell CVTs of these seeds
    # need 5 to 7 candidates per bucket, and every lookup is 8 wide (a run's programs, which
    # take the lookup, then serve every seed)
    widths, shapes = set(), set()
    for seed in range(6):
        centroids = archive.cvt_centroids(
            jax.random.key(seed), 16, descriptor_bounds=UNIT_BOX, num_samples=2000
        )
        lookup = archive.cell_lookup(centroids)
        candidates = np.asarray(lookup.candidates)
        widths.add(max(len(np.unique(row)) for row in candidates))
        shapes.add(candidates.shape)
        assert np.all(np.diff(candidates, axis=1) >= 0)  # increasing, padded with the last
        points = jax.random.uniform(jax.random.key(seed + 10), (2000, 2))
        np.testing.assert_array_equal(
            archive.cell_index(points, lookup), archive.cell_index(points, centroids)
        )
    assert len(widths) > 1 and shapes == {(8 * 8, 8)}  # 2 * ceil(sqrt(16)) = 8 buckets a side


def test_cell_lookup_rejects_high_dimensions():
    with pytest.raises(ValueError, match="descriptor sizes up to 3"):
        archive.cell_lookup(jnp.zeros((4, 4)))
