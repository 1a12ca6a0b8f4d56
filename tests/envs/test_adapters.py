"""The pyribs and QDax adapters, against the real packages (the ``adapters`` extra)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uqd_envs
from uqd_envs import adapters, archive, metrics
from uqd_envs.tasks.walker import WALKER_POLICY

ribs_archives = pytest.importorskip("ribs.archives", reason="pyribs is the 'adapters' extra")
qdax_repertoire = pytest.importorskip(
    "qdax.core.containers.mapelites_repertoire", reason="QDax is the 'adapters' extra"
)


@pytest.fixture(scope="module")
def task():
    return uqd_envs.make("arm-v0")


@pytest.fixture(scope="module")
def population(task):
    params = task.random_params(jax.random.key(0), 300)
    fitness, descriptors = task.evaluate(params, jax.random.split(jax.random.key(1), 300))
    return np.asarray(params), np.asarray(fitness), np.asarray(descriptors)


def _ours(centroids, population):
    return archive.fill_archive(jnp.asarray(centroids, jnp.float32), *map(jnp.asarray, population))


def _cvt_archive(centroids, population):
    cvt = ribs_archives.CVTArchive(
        solution_dim=8, centroids=centroids, ranges=[(0.0, 1.0), (0.0, 1.0)], dtype=np.float32
    )
    cvt.add(*population)
    return cvt


def _same_cells(arrays, ours):
    filled = np.asarray(ours.fitness) > -np.inf
    np.testing.assert_array_equal(arrays.occupancy, filled)
    np.testing.assert_array_equal(arrays.fitness, np.asarray(ours.fitness))
    np.testing.assert_array_equal(arrays.genotypes[filled], np.asarray(ours.genotypes)[filled])
    np.testing.assert_array_equal(arrays.descriptors[filled], np.asarray(ours.descriptors)[filled])
    assert np.all(np.isnan(arrays.descriptors[~filled]))


def test_a_pyribs_cvt_archive_reads_as_our_archive_of_the_same_solutions(task, population):
    centroids = np.asarray(
        archive.cvt_centroids(jax.random.key(2), 64, descriptor_bounds=task.spec.descriptor_bounds)
    )
    cvt = _cvt_archive(centroids, population)
    arrays = adapters.from_pyribs(cvt)
    assert arrays.occupancy.sum() == len(cvt)
    np.testing.assert_array_equal(arrays.centroids, centroids)
    _same_cells(arrays, _ours(centroids, population))


def test_a_pyribs_grid_archive_gives_its_cell_centres_in_index_order(task, population):
    grid = ribs_archives.GridArchive(
        solution_dim=8, dims=(4, 6), ranges=[(0.0, 1.0), (0.0, 1.0)], dtype=np.float32
    )
    grid.add(*population)
    arrays = adapters.from_pyribs(grid)
    expected = archive.grid_centroids((4, 6), descriptor_bounds=((0.0, 0.0), (1.0, 1.0)))
    np.testing.assert_allclose(arrays.centroids, np.asarray(expected), atol=1e-6)
    # every stored solution lies in the cell of the centre it was given: nearest-centre
    # insertion over these centroids is the grid's own insertion
    filled = np.flatnonzero(arrays.occupancy)
    nearest = np.asarray(archive.cell_index(arrays.descriptors[filled], arrays.centroids))
    np.testing.assert_array_equal(nearest, filled)


def test_a_qdax_repertoire_reads_as_our_archive_of_the_same_solutions(task, population):
    centroids = archive.cvt_centroids(
        jax.random.key(3), 64, descriptor_bounds=task.spec.descriptor_bounds
    )
    params, fitness, descriptors = population
    repertoire = qdax_repertoire.MapElitesRepertoire.init(
        jnp.asarray(params), jnp.asarray(fitness), jnp.asarray(descriptors), centroids
    )
    arrays = adapters.from_qdax(repertoire)
    _same_cells(arrays, _ours(centroids, population))


def test_qdax_mlp_params_flatten_to_our_policy_layout():
    from qdax.core.neuroevolution.networks.networks import MLP

    network = MLP(layer_sizes=(8, 6), final_activation=jnp.tanh)
    keys = jax.random.split(jax.random.key(4), 5)
    params = jax.vmap(network.init, in_axes=(0, None))(keys, jnp.zeros(17))
    flat = adapters.flatten_dense_params(params, WALKER_POLICY)
    assert flat.shape == (5, 198)
    observations = jax.random.normal(jax.random.key(5), (5, 17))
    theirs = jax.vmap(network.apply)(params, observations)
    ours = jax.vmap(WALKER_POLICY.apply)(jnp.asarray(flat), observations)
    np.testing.assert_allclose(np.asarray(ours), np.asarray(theirs), atol=1e-6)
    with pytest.raises(ValueError, match="policy"):
        adapters.flatten_dense_params(params, uqd_envs.policies.MLPPolicy((17, 8, 8, 6)))


def test_score_archive_is_the_corrected_metrics_in_two_lines(task, population):
    centroids = np.asarray(
        archive.cvt_centroids(jax.random.key(6), 32, descriptor_bounds=task.spec.descriptor_bounds)
    )
    cvt = _cvt_archive(centroids, population)
    scores = adapters.score_archive(
        task, adapters.from_pyribs(cvt), key=jax.random.key(7), num_reevals=64
    )
    ours = _ours(centroids, population)
    direct = metrics.reevaluate(
        task,
        ours.genotypes,
        key=jax.random.key(7),
        centroids=centroids,
        occupancy=ours.fitness > -jnp.inf,
        num_reevals=64,
    )
    corrected = metrics.qd_metrics(direct.corrected.fitness, qd_offset=task.spec.qd_offset)
    assert scores.corrected_qd_score == pytest.approx(float(corrected.qd_score))
    plain = metrics.qd_metrics(ours.fitness, qd_offset=task.spec.qd_offset)
    assert scores.qd_score == pytest.approx(float(plain.qd_score))
    assert scores.coverage == pytest.approx(len(cvt) / 32)
    # one noisy evaluation per solution overstates the archive (docs/methodology.md: Metrics)
    assert scores.qd_score_loss > 0


def test_adapters_refuse_other_objects():
    with pytest.raises(TypeError, match="pyribs archive"):
        adapters.from_pyribs(np.zeros(3))
    with pytest.raises(TypeError, match="MapElitesRepertoire"):
        adapters.from_qdax({"genotypes": 1})
    with pytest.raises(TypeError, match="ArchiveArrays"):
        adapters.score_archive(None, {}, key=jax.random.key(0))


def test_empty_archives_read_as_empty_arrays_and_score_zero(task):
    centroids = np.asarray(
        archive.cvt_centroids(jax.random.key(3), 16, descriptor_bounds=task.spec.descriptor_bounds)
    )
    empty_ribs = ribs_archives.CVTArchive(
        solution_dim=8, centroids=centroids, ranges=[(0.0, 1.0), (0.0, 1.0)], dtype=np.float32
    )
    empty_qdax = qdax_repertoire.MapElitesRepertoire.init_default(
        genotype=jnp.zeros((8,)), centroids=jnp.asarray(centroids)
    )
    for arrays in (adapters.from_pyribs(empty_ribs), adapters.from_qdax(empty_qdax)):
        assert arrays.genotypes.shape == (16, 8) and arrays.descriptors.shape == (16, 2)
        assert not arrays.occupancy.any() and np.all(arrays.fitness == -np.inf)
        scores = adapters.score_archive(task, arrays, key=jax.random.key(0), num_reevals=4)
        assert (scores.qd_score, scores.coverage) == (0.0, 0.0)
        assert (scores.corrected_qd_score, scores.corrected_coverage) == (0.0, 0.0)


def test_score_archive_refuses_an_archive_of_another_descriptor_box(task, population):
    # the same solutions in an archive whose measures were rescaled to [-1, 1]
    centroids = (
        2
        * np.asarray(
            archive.cvt_centroids(
                jax.random.key(3), 16, descriptor_bounds=task.spec.descriptor_bounds
            )
        )
        - 1
    )
    params, fitness, descriptors = population
    cvt = ribs_archives.CVTArchive(
        solution_dim=8, centroids=centroids, ranges=[(-1.0, 1.0), (-1.0, 1.0)], dtype=np.float32
    )
    cvt.add(params, fitness, 2 * descriptors - 1)
    with pytest.raises(ValueError, match=r"archive.centroids must lie in arm-v0's descriptor box"):
        adapters.score_archive(task, adapters.from_pyribs(cvt), key=jax.random.key(0))
    arrays = adapters.from_pyribs(cvt)
    nan_centroids = arrays._replace(centroids=np.full_like(arrays.centroids, np.nan))
    with pytest.raises(ValueError, match=r"archive.centroids must be finite, but rows \[0, 1"):
        adapters.score_archive(task, nan_centroids, key=jax.random.key(0))
