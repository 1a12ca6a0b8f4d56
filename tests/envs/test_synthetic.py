"""The synthetic tasks: closed forms, declared noise, ground truth and preferences."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uqd_envs
from uqd_envs import metrics, noise
from uqd_envs.archive import cvt_centroids
from uqd_envs.spec import check_preference
from uqd_envs.tasks.synthetic import RASTRIGIN_WORST_TERM, direct_mapping, rastrigin, sphere

DIRECT = (
    "direct-no-trade-off-v0",
    "direct-linear-trade-off-v0",
    "direct-avoidable-peak-v0",
    "direct-unavoidable-peak-v0",
    "direct-deceptive-v0",
)


def _samples(task, genotype, count, seed=0):
    params = jnp.broadcast_to(jnp.asarray(genotype, jnp.float32), (count, len(genotype)))
    fitness, descriptor = task.evaluate(params, jax.random.split(jax.random.key(seed), count))
    return np.asarray(fitness), np.asarray(descriptor)


def test_direct_mapping_in_closed_form():
    fitness, descriptor = direct_mapping(jnp.array([[0.2, 0.7, 0.4], [-1.0, 2.0, 0.5]]), 0.2)
    np.testing.assert_allclose(fitness, [0.08, 0.1], rtol=1e-6)
    np.testing.assert_allclose(descriptor, [[0.2, 0.7], [0.0, 1.0]])


def test_sphere_and_rastrigin_in_closed_form():
    centre, corner = np.full((1, 8), 0.5), np.zeros((1, 8))  # x = 0 and x = -5
    np.testing.assert_allclose(sphere(centre)[0], [0.0], atol=1e-5)
    np.testing.assert_allclose(sphere(corner)[0], [-200.0])
    np.testing.assert_allclose(rastrigin(centre)[0], [0.0], atol=1e-4)
    # at x = -5: 25 - 10 cos(-10 pi) = 15 per dimension, plus 10
    np.testing.assert_allclose(rastrigin(corner)[0], [-200.0], rtol=1e-6)
    np.testing.assert_allclose(sphere(corner)[1], [[-5.0, -5.0]])
    # the declared fitness bound holds at the worst point of every dimension (x = +-4.523)
    worst = np.full((1, 8), (4.523 + 5) / 10)
    assert -(10 + RASTRIGIN_WORST_TERM) * 8 <= float(rastrigin(worst)[0][0]) < -320


def test_declared_specs_and_preferences():
    expected = {
        "direct-no-trade-off-v0": None,
        "direct-linear-trade-off-v0": (0.02, 0.02),
        "direct-avoidable-peak-v0": (0.2, 0.02),
        "direct-unavoidable-peak-v0": (0.02, 0.02),
        "direct-deceptive-v0": (0.05, 0.05),
        "sphere-v0": None,
        "rastrigin-v0": None,
        "arm-v0": None,
        "arm-two-var-v0": (0.0, 0.2),
        "arm-fitprop-desc-v0": (0.0, 0.2),
        "hexapod-v0": (140.0, 0.14),
        "walker-v0": (260.0, 0.04),
        "ant-v0": (220.0, 6.0),
    }
    for task_id, preference in expected.items():
        assert uqd_envs.get_spec(task_id).preference == preference, task_id
    sphere_spec, rastrigin_spec = uqd_envs.get_spec("sphere-v0"), uqd_envs.get_spec("rastrigin-v0")
    assert (sphere_spec.qd_offset, rastrigin_spec.qd_offset) == (400.0, 450.0)
    assert sphere_spec.descriptor_bounds == ((-5.0, -5.0), (5.0, 5.0))
    assert uqd_envs.get_spec("direct-linear-trade-off-v0").fitness_bounds == (0.0, 0.2)
    small = uqd_envs.make("rastrigin-v0", num_dims=3).spec
    assert (small.genotype_size, small.qd_offset) == (3, 200.0)
    assert small.fitness_bounds == pytest.approx((-(10 + RASTRIGIN_WORST_TERM) * 3, 0.0))


def test_check_preference_refuses_bad_pairs():
    assert check_preference("p", (1, 0)) == (1.0, 0.0)
    with pytest.raises(TypeError, match="p must be a pair"):
        check_preference("p", 0.5)
    with pytest.raises(TypeError, match="p must be a pair"):
        check_preference("p", (True, 0.1))
    with pytest.raises(ValueError, match="finite and >= 0"):
        check_preference("p", (-0.1, 0.1))
    with pytest.raises(ValueError, match="must not be"):
        check_preference("p", (0, 0))


def test_the_direct_mapping_population_starts_half_normal_near_the_origin():
    params = np.asarray(uqd_envs.make("direct-deceptive-v0").init_params(jax.random.key(0), 4000))
    assert params.min() >= 0.0
    # |N(0, 0.1^2)| has mean 0.1 sqrt(2 / pi) = 0.0798; 12000 draws: standard error 0.0006
    assert params.mean() == pytest.approx(0.1 * math.sqrt(2 / math.pi), abs=0.003)


@pytest.mark.parametrize(
    ("task_id", "genotype", "std"),
    [
        ("direct-linear-trade-off-v0", (0.3, 0.6, 0.5), 0.1),  # f = 0.2 x_2 = 0.1
        ("direct-avoidable-peak-v0", (0.3, 0.6, 0.95), 0.05),  # on the peak
        ("direct-avoidable-peak-v0", (0.3, 0.6, 0.85), 0.0),  # below it
        ("direct-deceptive-v0", (0.3, 0.6, 0.65), 0.1),  # in the band
        ("direct-deceptive-v0", (0.3, 0.6, 0.75), 0.0),  # above it
        ("arm-two-var-v0", (0.6,) * 8, 0.01),  # prod(x - 0.5) > 0
        ("arm-two-var-v0", (0.4,) + (0.6,) * 7, 0.1),  # prod(x - 0.5) < 0
    ],
)
def test_descriptor_noise_has_the_declared_spread_and_ground_truth(task_id, genotype, std):
    task = uqd_envs.make(task_id)
    fitness, descriptor = _samples(task, genotype, 4000)
    truth = task.ground_truth(np.asarray([genotype], np.float32))
    np.testing.assert_allclose(truth.descriptor_std[0], std, rtol=1e-6)
    assert float(truth.spread[0]) == pytest.approx(std, rel=1e-6)
    np.testing.assert_array_equal(fitness, float(truth.fitness[0]))  # no fitness noise
    if std == 0:
        np.testing.assert_array_equal(descriptor, np.broadcast_to(truth.descriptor, (4000, 2)))
    else:  # 4000 samples: the std within 5% (> 3 standard errors), the mean within 4 errors
        np.testing.assert_allclose(descriptor.std(axis=0), std, rtol=0.05)
        np.testing.assert_allclose(
            descriptor.mean(axis=0), truth.descriptor[0], atol=4 * std / math.sqrt(4000)
        )


def test_the_ground_truth_is_the_limit_of_512_reevaluations():
    # the corrected metrics from the ground truth agree with M = 512 re-evaluations within
    # their sampling error, on a noisy-descriptor task and on the Arm
    for task_id in ("direct-linear-trade-off-v0", "arm-v0"):
        task = uqd_envs.make(task_id)
        centroids = cvt_centroids(
            jax.random.key(0), 64, descriptor_bounds=task.spec.descriptor_bounds
        )
        genotypes = task.random_params(jax.random.key(1), 64)
        filled = jnp.ones(64, bool)
        sampled = metrics.reevaluate(
            task,
            genotypes,
            key=jax.random.key(2),
            centroids=centroids,
            occupancy=filled,
            num_reevals=512,
        )
        exact = metrics.reevaluate(
            task,
            genotypes,
            key=jax.random.key(3),
            centroids=centroids,
            occupancy=filled,
            ground_truth=True,
        )
        truth = task.ground_truth(genotypes)
        np.testing.assert_array_equal(exact.fitness, truth.fitness)
        np.testing.assert_array_equal(exact.descriptor_std, truth.descriptor_std)
        std_f = np.asarray(truth.fitness_std)[:, None]
        std_d = np.asarray(truth.descriptor_std)
        # the median of 512 normal samples has a standard error of 1.2533 std / sqrt(512)
        error = 1.2533 / math.sqrt(512)
        assert np.all(np.abs(sampled.fitness - exact.fitness) <= 5 * error * std_f[:, 0] + 1e-6)
        assert np.all(np.abs(sampled.descriptors - exact.descriptors) <= 5 * error * std_d + 1e-6)
        # the sample stds within 25% (512 samples: a relative standard error of 3%)
        np.testing.assert_allclose(sampled.descriptor_std, std_d, rtol=0.25, atol=1e-6)
        offset = task.spec.qd_offset
        corrected = metrics.qd_score(exact.corrected.fitness, qd_offset=offset)
        assert float(corrected) == pytest.approx(
            float(metrics.qd_score(sampled.corrected.fitness, qd_offset=offset)), rel=0.1
        )


def test_tasks_without_a_ground_truth_refuse_it():
    for task_id in ("arm-multimodal-fit-v0", "arm-selected-joints-v0", "walker-v0"):
        task = uqd_envs.make(task_id, **({"episode_length": 2} if "walker" in task_id else {}))
        assert not task.spec.has_ground_truth
        with pytest.raises(ValueError, match="has no ground truth"):
            task.ground_truth(task.random_params(jax.random.key(0), 2))
    arm = uqd_envs.make("arm-multimodal-fit-v0")
    with pytest.raises(ValueError, match="needs a task with a ground truth"):
        metrics.reevaluate(
            arm,
            arm.random_params(jax.random.key(0), 4),
            key=jax.random.key(1),
            centroids=jnp.full((4, 2), 0.5),
            occupancy=jnp.ones(4, bool),
            ground_truth=True,
        )
    with pytest.raises(NotImplementedError, match="declares no expected outcome"):
        noise.BimodalFitness().true_outcome(jnp.zeros(3), jnp.float32(0), jnp.zeros(2))


def test_gated_noise_refuses_a_bad_band():
    with pytest.raises(ValueError, match="low <= high"):
        noise.FitnessGatedDescriptor(std=0.1, fitness_range=(0.7, 0.6))
    with pytest.raises(ValueError, match="factor must be"):
        noise.FitnessScaledDescriptor(factor=-1.0)


def test_trade_off_metrics_from_the_ground_truth():
    task = uqd_envs.make("arm-two-var-v0")
    low, high = (0.6,) * 8, (0.4,) + (0.6,) * 7  # prod(x - 0.5) >= 0 (std 0.01) and < 0 (0.1)
    genotypes = np.asarray([low, low, high, low, high], np.float32)
    filled = np.asarray([True, True, True, True, False])
    # four filled cells: three low-noise (spread 0.01), one at 0.1
    assert metrics.low_noise_share(task, genotypes, filled, max_spread=0.01) == 0.75
    assert metrics.mean_true_spread(task, genotypes, filled) == pytest.approx(0.0325, rel=1e-6)
    assert metrics.low_noise_share(task, genotypes, max_spread=0.1) == 1.0  # all five cells
    assert metrics.low_noise_share(task, genotypes, max_spread=0.0) == 0.0
    nothing = np.zeros(5, bool)
    assert math.isnan(metrics.mean_true_spread(task, genotypes, nothing))
    assert math.isnan(metrics.low_noise_share(task, genotypes, nothing, max_spread=0.01))
    with pytest.raises(ValueError, match="max_spread must be a finite number >= 0"):
        metrics.low_noise_share(task, genotypes, max_spread=-0.1)
    with pytest.raises(TypeError, match="max_spread must be a number"):
        metrics.low_noise_share(task, genotypes, max_spread="0.01")
    with pytest.raises(ValueError, match=r"genotypes must have shape \(N, 8\)"):
        metrics.mean_true_spread(task, genotypes[:, :3])
    with pytest.raises(ValueError, match="occupancy must be a bool array of shape"):
        metrics.mean_true_spread(task, genotypes, filled[:3])
    with pytest.raises(ValueError, match="has no ground truth"):
        metrics.mean_true_spread(uqd_envs.make("arm-multimodal-fit-v0"), genotypes)


def test_trade_off_metrics_compile_once_per_archive_size_whatever_is_filled():
    # a report scores hundreds of archives of one size with different filled counts; task
    # objects of their own, whose ground-truth programs no other test has compiled
    entry = uqd_envs.registry.entry("arm-two-var-v0")
    task, reference = (entry.factory(entry.spec, **entry.options) for _ in range(2))
    genotypes = np.asarray(task.init_params(jax.random.key(0), 12))
    for filled in (1, 5, 12):
        occupancy = np.arange(12) < filled
        alone = metrics.mean_true_spread(reference, genotypes[:filled])
        assert metrics.mean_true_spread(task, genotypes, occupancy) == pytest.approx(alone)
    assert task._ground_truth._cache_size() == 1
    assert reference._ground_truth._cache_size() == 3
