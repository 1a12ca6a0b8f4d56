"""The Arm: closed-form kinematics, the declared noise models, invalid input."""

import dataclasses
import math
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uqd_envs
from uqd_envs import noise
from uqd_envs.task import OUTCOME_STREAM, PARAMS_STREAM, Task, subkeys
from uqd_envs.tasks.arm import arm_kinematics

N_SAMPLES = 20_000  # statistical checks: 20k samples, tolerances stated per test


def _evaluate_many(task_id, genotype, n=N_SAMPLES, seed=0, **overrides):
    task = uqd_envs.make(task_id, **overrides)
    params = jnp.tile(jnp.asarray(genotype, jnp.float32)[None], (n, 1))
    fitness, descriptor = task.evaluate(params, jax.random.split(jax.random.key(seed), n))
    return np.asarray(fitness), np.asarray(descriptor)


@pytest.mark.parametrize(
    ("genes", "fitness", "descriptor"),
    [
        # all zeros: theta = -pi everywhere, phi_j = -j pi: cosines alternate and cancel
        ([0.0] * 8, 0.0, (0.5, 0.5)),
        # all 0.5: a straight arm along +x of length 8 / 16
        ([0.5] * 8, 0.0, (1.0, 0.5)),
        # alternating 0, 1: phi alternates -pi, 0; std 0.5
        ([0.0, 1.0] * 4, -0.5, (0.5, 0.5)),
        # first joint at +pi/2, the rest straight: the arm points along +y
        ([0.75] + [0.5] * 7, -math.sqrt(7) / 32, (0.5, 1.0)),
        # clipping: genes outside [0, 1] act as the bounds
        ([2.0, -3.0] * 4, -0.5, (0.5, 0.5)),
    ],
)
def test_arm_closed_form(genes, fitness, descriptor):
    f, d = arm_kinematics(jnp.asarray([genes], jnp.float32))
    np.testing.assert_allclose(f, [fitness], atol=1e-6)
    np.testing.assert_allclose(d, [descriptor], atol=1e-6)
    task = uqd_envs.make("arm-deterministic-v0")
    f2, d2 = task.evaluate(
        jnp.asarray([genes], jnp.float32), jax.random.split(jax.random.key(0), 1)
    )
    np.testing.assert_allclose(f2, [fitness], atol=1e-6)  # jit and eager agree to float32 ulps
    np.testing.assert_allclose(d2, [descriptor], atol=1e-6)


def test_arm_quarter_turn_joints():
    # each joint +pi/2 (x = 0.75): the end effector follows a closed square, 8 links = 2 laps
    f, d = arm_kinematics(jnp.full((1, 8), 0.75))
    np.testing.assert_allclose(d, [[0.5, 0.5]], atol=1e-6)
    np.testing.assert_allclose(f, [0.0], atol=1e-7)


def test_arm_variable_joint_count_keeps_the_unit_box():
    params = jax.random.uniform(jax.random.key(0), (1000, 31))
    fitness, descriptor = arm_kinematics(params)
    assert descriptor.shape == (1000, 2)
    assert bool(jnp.all((descriptor >= 0) & (descriptor <= 1)))
    assert bool(jnp.all((fitness <= 0) & (fitness >= -0.5)))
    straight = arm_kinematics(jnp.full((1, 31), 0.5))[1]
    np.testing.assert_allclose(straight, [[1.0, 0.5]], atol=1e-5)


GENOTYPE = [0.3, 0.6, 0.45, 0.5, 0.55, 0.4, 0.62, 0.5]


def test_paper_arm_noise_is_gaussian_with_std_001():
    clean_f, clean_d = arm_kinematics(jnp.asarray([GENOTYPE]))
    fitness, descriptor = _evaluate_many("arm-v0", GENOTYPE)
    # mean error std 0.01 / sqrt(20000) = 7e-5: 5e-4 is > 7 sd
    assert abs(fitness.mean() - float(clean_f[0])) < 5e-4
    np.testing.assert_allclose(descriptor.mean(0), clean_d[0], atol=5e-4)
    # std estimate relative error ~ 1 / sqrt(2 * 20000) = 0.5%: 3% is 6 sd
    np.testing.assert_allclose(fitness.std(), 0.01, rtol=0.03)
    np.testing.assert_allclose(descriptor.std(0), [0.01, 0.01], rtol=0.03)
    # independent dimensions: correlation ~ N(0, 1/sqrt(n)) = 0.007 sd
    assert abs(np.corrcoef(fitness, descriptor[:, 0])[0, 1]) < 0.04
    assert abs(np.corrcoef(descriptor[:, 0], descriptor[:, 1])[0, 1]) < 0.04


def test_gaussian_fit_and_desc_variants():
    fitness, descriptor = _evaluate_many("arm-gaussian-fit-v0", GENOTYPE)
    np.testing.assert_allclose(fitness.std(), 0.1, rtol=0.03)
    assert np.all(descriptor == descriptor[0])  # descriptor std 0: exactly noiseless
    fitness, descriptor = _evaluate_many("arm-gaussian-desc-v0", GENOTYPE)
    assert np.all(fitness == fitness[0])
    np.testing.assert_allclose(descriptor.std(0), [0.03, 0.03], rtol=0.03)


def test_multimodal_fitness_mixture():
    clean_f = float(arm_kinematics(jnp.asarray([GENOTYPE]))[0][0])
    fitness, _ = _evaluate_many("arm-multimodal-fit-v0", GENOTYPE)
    second = fitness < clean_f - 0.5
    # binomial(20000, 0.15): sd 0.0025, tolerance 0.01 = 4 sd
    assert abs(second.mean() - 0.15) < 0.01
    np.testing.assert_allclose(fitness[~second].mean(), clean_f, atol=1e-3)
    np.testing.assert_allclose(fitness[second].mean(), clean_f - 1.0, atol=2e-3)
    np.testing.assert_allclose(fitness[~second].std(), 0.01, rtol=0.05)


def test_multimodal_descriptor_mixture_moves_both_dimensions_together():
    clean_d = np.asarray(arm_kinematics(jnp.asarray([GENOTYPE]))[1][0])
    _, descriptor = _evaluate_many("arm-multimodal-desc-v0", GENOTYPE)
    second = descriptor[:, 0] > clean_d[0] + 0.5
    np.testing.assert_array_equal(second, descriptor[:, 1] > clean_d[1] + 0.5)
    assert abs(second.mean() - 0.15) < 0.01
    np.testing.assert_allclose(descriptor[second].mean(0), clean_d + 1.0, atol=2e-3)
    np.testing.assert_allclose(descriptor[~second].std(0), [0.01, 0.01], rtol=0.05)


def test_selected_joint_noise_is_applied_to_joint_6_before_the_kinematics():
    task = uqd_envs.make("arm-selected-joints-v0")
    keys = jax.random.split(jax.random.key(3), 500)
    params = jnp.tile(jnp.asarray([GENOTYPE]), (500, 1))
    fitness, descriptor = task.evaluate(params, jax.random.clone(keys))
    np.testing.assert_array_equal(fitness, np.zeros(500))
    # rebuild the draw from the documented key streams
    joint_noise = 0.1 * jax.vmap(lambda k: jax.random.normal(k, (1,)))(subkeys(keys, PARAMS_STREAM))
    expected = arm_kinematics(params.at[:, 6].add(joint_noise[:, 0]))[1]
    np.testing.assert_allclose(descriptor, expected, atol=1e-6)
    assert float(jnp.std(joint_noise)) == pytest.approx(0.1, rel=0.15)


def test_bivariance_descriptor_noise_uses_the_sign_of_the_product():
    # about the centre 0.5: the genes are clipped to [0, 1] first, so about 0 no product of
    # genes is negative
    model = noise.BiVarianceDescriptor(std_nonnegative=0.01, std_negative=0.05, centre=0.5)
    positive = [0.75] * 8
    negative = [0.25, *positive[1:]]  # the product of the genes minus 0.5 is negative
    _, d_pos = _evaluate_many("arm-bivariance-desc-v0", positive, noise=model)
    f_neg, d_neg = _evaluate_many("arm-bivariance-desc-v0", negative, noise=model)
    np.testing.assert_allclose(d_pos.std(0), [0.01, 0.01], rtol=0.03)
    np.testing.assert_allclose(d_neg.std(0), [0.05, 0.05], rtol=0.03)
    assert np.all(f_neg == 0.0)


def test_fitness_proportional_descriptor_noise():
    # fitness of an arm with genes 0.5 +- 0.25 alternating: std 0.25 -> s = 0.1 * 0.5 = 0.05
    genes = [0.25, 0.75] * 4
    fitness, descriptor = _evaluate_many("arm-fitprop-desc-v0", genes)
    np.testing.assert_allclose(descriptor.std(0), [0.05, 0.05], rtol=0.03)
    assert np.all(fitness == 0.0)
    _, still = _evaluate_many("arm-fitprop-desc-v0", [0.5] * 8)  # fitness 0: no noise at all
    np.testing.assert_array_equal(still, np.tile([[1.0, 0.5]], (N_SAMPLES, 1)))


def test_outcome_noise_uses_the_outcome_stream():
    task = uqd_envs.make("arm-v0")
    keys = jax.random.split(jax.random.key(5), 64)
    params = task.random_params(jax.random.key(6), 64)
    fitness, descriptor = task.evaluate(params, jax.random.clone(keys))
    clean_f, clean_d = arm_kinematics(params)
    standard = jax.vmap(lambda k: jax.random.normal(k, (3,)))(subkeys(keys, OUTCOME_STREAM))
    np.testing.assert_allclose(fitness, clean_f + 0.01 * standard[:, 0], atol=1e-6)
    np.testing.assert_allclose(descriptor, clean_d + 0.01 * standard[:, 1:], atol=1e-6)


def test_evaluate_is_traceable_inside_user_jit_and_vmap():
    task = uqd_envs.make("arm-v0")
    params = task.random_params(jax.random.key(0), 8)
    keys = jax.random.split(jax.random.key(1), 8)
    eager = task.evaluate(params, jax.random.clone(keys))
    jitted = jax.jit(task.evaluate)(params, jax.random.clone(keys))
    pure = jax.jit(task.evaluate_fn)(params, keys)
    for a, b in ((eager, jitted), (eager, pure)):
        np.testing.assert_allclose(a[0], b[0], atol=1e-6)
        np.testing.assert_allclose(a[1], b[1], atol=1e-6)


def test_invalid_simulations_become_dead_individuals():
    spec = uqd_envs.get_spec("arm-v0")

    def blows_up(params, keys):
        fitness, descriptor = arm_kinematics(params)
        broken = params[:, 0] > 0.5
        fitness = jnp.where(broken & (params[:, 1] > 0.5), jnp.nan, fitness)
        descriptor = jnp.where((broken & (params[:, 1] <= 0.5))[:, None], jnp.inf, descriptor)
        return fitness, descriptor

    task = Task(spec, blows_up)
    params = jnp.asarray([[0.9, 0.9] + [0.5] * 6, [0.9, 0.1] + [0.5] * 6, [0.1] * 8])
    fitness, descriptor = task.evaluate(params, jax.random.split(jax.random.key(0), 3))
    np.testing.assert_array_equal(fitness[:2], [-np.inf, -np.inf])
    np.testing.assert_array_equal(descriptor[:2], [[0.5, 0.5], [0.5, 0.5]])  # the box centre
    assert np.isfinite(fitness[2]) and np.all(np.isfinite(descriptor[2]))
    healthy = uqd_envs.make("arm-v0").evaluate(
        params[2:], jax.random.split(jax.random.key(0), 3)[2:]
    )
    np.testing.assert_allclose(fitness[2], healthy[0][0], atol=1e-6)


@pytest.mark.parametrize(
    ("params", "keys", "error", "match"),
    [
        (np.zeros((4, 7), np.float32), 4, ValueError, r"params must have shape \(batch, 8\)"),
        (np.zeros((4,), np.float32), 4, ValueError, r"params must have shape \(batch, 8\)"),
        (np.zeros((0, 8), np.float32), 0, ValueError, "at least one genotype"),
        (np.zeros((4, 8), np.int32), 4, TypeError, "params must be a floating-point array"),
        ("zeros", 4, TypeError, "params must be an array"),
        (np.zeros((4, 8), np.float32), 3, ValueError, r"expected 4 keys \(params.shape\[0\]\)"),
        (np.zeros((4, 8), np.float32), "int", TypeError, "keys must be typed PRNG keys"),
        (np.zeros((4, 8), np.float32), "2d-typed", ValueError, "1-D array of typed keys"),
    ],
)
def test_bad_input_raises_a_clear_error(params, keys, error, match):
    task = uqd_envs.make("arm-v0")
    if keys == "int":
        keys = np.zeros((4, 2), np.int64)
    elif keys == "2d-typed":
        keys = jax.random.split(jax.random.key(0), (2, 2))
    else:
        keys = jax.random.split(jax.random.key(0), keys) if keys else jax.random.key(0)[None][:0]
    with pytest.raises(error, match=match):
        task.evaluate(params, keys)


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_params_are_rejected_with_their_rows(value):
    # an inf gene would otherwise be clipped to a bound by the Arm (a valid individual) and
    # turn an MLP's output into NaN (an invalid one): refused, as NaN is
    task = uqd_envs.make("arm-v0")
    params = np.full((5, 8), 0.5, np.float32)
    params[3, 2] = params[1, 0] = value
    match = r"params must not contain NaN or inf; rows \[1, 3\] do \(2 of 5\)"
    with pytest.raises(ValueError, match=match):
        task.evaluate(params, jax.random.split(jax.random.key(0), 5))


def test_a_float64_gene_beyond_float32s_range_is_refused_as_the_inf_it_would_become():
    task = uqd_envs.make("arm-v0")
    params = np.full((3, 8), 0.5)
    params[2, 4] = 1e300
    match = r"must not contain NaN or inf \(a float64 gene beyond float32's range is inf\)"
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the cast's overflow is the error, not a warning
        with pytest.raises(ValueError, match=match + r"; rows \[2\]"):
            task.evaluate(params, jax.random.split(jax.random.key(0), 3))


def test_float64_params_are_accepted_as_float32():
    task = uqd_envs.make("arm-deterministic-v0")
    params = np.random.default_rng(0).random((6, 8))
    fitness, _ = task.evaluate(params, jax.random.split(jax.random.key(0), 6))
    assert fitness.dtype == jnp.float32
    np.testing.assert_allclose(fitness, arm_kinematics(params.astype(np.float32))[0], atol=1e-7)


def test_population_samplers():
    task = uqd_envs.make("arm-v0")
    init = task.init_params(jax.random.key(0), 1000)
    assert init.shape == (1000, 8) and init.dtype == jnp.float32
    assert 0.45 < float(init.mean()) < 0.55 and float(init.min()) >= 0 and float(init.max()) <= 1
    with pytest.raises(ValueError, match="n must be a positive int"):
        task.init_params(jax.random.key(0), 0)
    with pytest.raises(TypeError, match="n must be a positive int"):
        task.random_params(jax.random.key(0), 2.0)
    with pytest.raises(TypeError, match="key must be a typed PRNG key"):
        task.init_params(np.zeros(2, np.int64), 3)
    with pytest.raises(ValueError, match="key must be a single key"):
        task.init_params(jax.random.split(jax.random.key(0), 2), 3)
    raw = task.random_params(np.asarray(jax.random.key_data(jax.random.key(9))), 4)
    np.testing.assert_array_equal(raw, task.random_params(jax.random.key(9), 4))
    clipped = task.clip_params(jnp.asarray([[-1.0, 2.0] * 4]))
    np.testing.assert_array_equal(clipped, [[0.0, 1.0] * 4])


def test_task_constructor_checks():
    spec = uqd_envs.get_spec("arm-v0")
    with pytest.raises(TypeError, match="spec must be a TaskSpec"):
        Task("arm-v0", arm_kinematics)
    with pytest.raises(TypeError, match="simulate must be callable"):
        Task(spec, None)
    bad_noise = dataclasses.replace(spec, noise=noise.AdditiveGaussian(0.1, (0.1, 0.1, 0.1)))
    with pytest.raises(ValueError, match="descriptor_std must be a number or have 2 values"):
        Task(bad_noise, arm_kinematics)
    bad_index = dataclasses.replace(spec, noise=noise.SelectedParameterGaussian((8,), 0.1))
    with pytest.raises(ValueError, match=r"indices must be < genotype_size \(8\)"):
        Task(bad_index, arm_kinematics)
    mlp = dataclasses.replace(spec, init_sampler="mlp-lecun-uniform")
    with pytest.raises(ValueError, match="needs an init_fn"):
        Task(mlp, arm_kinematics)


@pytest.mark.parametrize(
    ("build", "match"),
    [
        (lambda: noise.AdditiveGaussian(-0.1, 0.1), "fitness_std must be >= 0"),
        (lambda: noise.AdditiveGaussian(float("nan"), 0.1), "fitness_std must be a finite"),
        (lambda: noise.AdditiveGaussian((0.1, 0.1), 0.1), "fitness_std must be one number"),
        (lambda: noise.BimodalFitness(p_first=1.5), "p_first must be a probability"),
        (lambda: noise.BimodalFitness(std_second=-1), "std_second must be >= 0"),
        (lambda: noise.BimodalDescriptor(mean_second=(float("inf"), 0)), "mean_second"),
        (lambda: noise.SelectedParameterGaussian(indices=()), "indices must be non-negative"),
        (lambda: noise.SelectedParameterGaussian(indices=(1, 1)), "indices must be distinct"),
        (lambda: noise.BiVarianceDescriptor(std_negative=-0.1), "std_negative must be >= 0"),
        (lambda: noise.FitnessProportionalDescriptor(fitness_range=(0, 0)), "low < high"),
    ],
)
def test_noise_parameters_are_validated(build, match):
    with pytest.raises(ValueError, match=match):
        build()


def test_evaluate_fn_vmaps_over_an_extra_axis_of_runs():
    task = uqd_envs.make("arm-v0")
    params = task.random_params(jax.random.key(0), 12).reshape(3, 4, 8)
    keys = jax.random.split(jax.random.key(1), (3, 4))
    fitness, descriptor = jax.vmap(task.evaluate_fn)(params, jax.random.clone(keys))
    assert fitness.shape == (3, 4) and descriptor.shape == (3, 4, 2)
    flat_f, flat_d = task.evaluate(params.reshape(12, 8), keys.reshape(12))
    np.testing.assert_allclose(fitness.reshape(12), flat_f, atol=1e-6)
    np.testing.assert_allclose(descriptor.reshape(12, 2), flat_d, atol=1e-6)
