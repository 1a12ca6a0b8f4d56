"""The Ant on the Brax backend (short episodes)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uqd_envs
from tests.envs.tasks import SHORT_EPISODE, physics_group, unchecked_evaluation
from uqd_envs.backends import brax as brax_backend
from uqd_envs.tasks.ant import ANT_POLICY

EPISODE = SHORT_EPISODE
# the fixture's tests, in the Ant's worker: one computation of the fixture, and the episodes
# compiled by the Ant's conformance check
ANT_GROUP = physics_group("ant-deterministic-v0")


@pytest.fixture(scope="module")
def ant():
    return uqd_envs.make("ant-deterministic-v0", episode_length=EPISODE)


def test_declared_spec():
    spec = uqd_envs.get_spec("ant-v0")
    assert spec.genotype_size == ANT_POLICY.num_params == 296
    assert (spec.episode_length, spec.control_dt) == (250, 0.05)
    assert spec.fitness_bounds == (-750.0, 250.0) and spec.qd_offset == 750.0
    assert spec.descriptor_bounds == ((-30.0, -30.0), (30.0, 30.0))
    assert (
        not spec.deterministic_simulation
        and uqd_envs.get_spec("ant-deterministic-v0").is_deterministic
    )
    short = uqd_envs.make("ant-v0", episode_length=20).spec
    assert (short.episode_length, short.fitness_bounds, short.qd_offset) == (
        20,
        (-60.0, 20.0),
        60.0,
    )


@pytest.mark.xdist_group(ANT_GROUP)
def test_a_still_policy_survives_every_step(ant):
    # zero genes: zero actions, no control cost, the ant stands: fitness = 1 per step (a batch
    # of 16, the conformance check's: its compiled episode is reused)
    keys = jax.random.split(jax.random.key(0), 16)
    fitness, descriptor = ant.evaluate(jnp.zeros((16, 296)), keys)
    np.testing.assert_array_equal(fitness, np.full(16, EPISODE))
    np.testing.assert_allclose(descriptor, np.zeros((16, 2)), atol=1e-6)


@pytest.mark.xdist_group(ANT_GROUP)
def test_control_cost_is_half_the_squared_action(ant):
    # biases only on the output layer: a constant action tanh(0.5) on all 8 joints
    params = jnp.zeros(296).at[-8:].set(0.5)
    # (in a batch of 16, the conformance check's: its compiled episode is reused)
    fitness, _ = ant.evaluate(jnp.tile(params, (16, 1)), jax.random.split(jax.random.key(0), 16))
    per_step = 1.0 - 0.5 * 8 * np.tanh(0.5) ** 2  # and it stays up for the 10 steps
    np.testing.assert_allclose(np.asarray(fitness), EPISODE * per_step, rtol=1e-5)


@pytest.mark.xdist_group(ANT_GROUP)
def test_a_physics_blow_up_is_an_invalid_individual_only(ant):
    # the conformance check's task and batch: its compiled episode is reused
    assert ant is uqd_envs.make("ant-deterministic-v0", episode_length=SHORT_EPISODE)
    params = ant.init_params(jax.random.key(1), 16)
    keys = jax.random.split(jax.random.key(2), 16)
    clean = unchecked_evaluation(ant, params, keys)
    broken = unchecked_evaluation(ant, params.at[1].set(jnp.nan), keys)  # NaN actions: NaN state
    assert float(broken[0][1]) == -np.inf
    np.testing.assert_array_equal(broken[1][1], [0.0, 0.0])  # the box centre
    others = np.delete(np.arange(16), 1)
    np.testing.assert_allclose(
        np.asarray(broken[0])[others], np.asarray(clean[0])[others], rtol=1e-6
    )
    np.testing.assert_allclose(
        np.asarray(broken[1])[others], np.asarray(clean[1])[others], atol=1e-6
    )


def test_reset_noise_matches_its_declared_distribution():
    env = brax_backend.make_env("ant", "spring", reset_noise_scale=0.1)
    # one compiled program, not op-by-op dispatch of the reset over the batch
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), 4000))
    dq = np.asarray(states.pipeline_state.q - env.sys.init_q)
    qd = np.asarray(states.pipeline_state.qd)
    assert dq.shape == (4000, 15) and qd.shape == (4000, 14)
    # positions: U(-0.1, 0.1) on every coordinate, variance 0.01 / 3; 4000 draws: 5% is > 3 sd
    assert np.abs(dq).max() <= 0.1 + 1e-6
    np.testing.assert_allclose(dq.var(axis=0), 0.01 / 3, rtol=0.07)
    assert np.abs(dq.mean(axis=0)).max() < 0.006
    # velocities: 0.1 N(0, 1)
    np.testing.assert_allclose(qd.std(axis=0), 0.1, rtol=0.05)
    assert np.abs(qd.mean(axis=0)).max() < 0.006


@pytest.mark.xdist_group(physics_group("ant-v0"))
def test_the_noisy_ant_varies_with_the_key_and_repeats_with_it():
    # the conformance check's task and batch: its compiled episode is reused
    task = uqd_envs.make("ant-v0", episode_length=SHORT_EPISODE)
    params = jnp.zeros((16, 296))
    keys = jax.random.split(jax.random.key(3), 16)
    first = task.evaluate(params, jax.random.clone(keys))
    again = task.evaluate(params, keys)
    np.testing.assert_array_equal(first[1], again[1])
    assert len(np.unique(np.asarray(first[1][:, 0]))) == 16  # reset noise moves the torso


def test_bad_options():
    with pytest.raises(ValueError, match="pipeline must be one of"):
        uqd_envs.make("ant-v0", pipeline="euler")
    with pytest.raises(ValueError, match="episode_length must be a positive int"):
        uqd_envs.make("ant-v0", episode_length=0)
