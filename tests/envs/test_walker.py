"""The Walker on the Brax backend (short episodes)."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uqd_envs
from tests.envs.tasks import SHORT_EPISODE, physics_group, unchecked_evaluation
from uqd_envs.backends import brax as brax_backend
from uqd_envs.tasks.walker import FEET, WALKER_POLICY, foot_floor_distance

EPISODE = 150


def constant_action_genome(action: np.ndarray) -> jnp.ndarray:
    """An MLP whose output biases alone act: a constant action ``tanh(bias)``."""
    return jnp.zeros(198).at[-6:].set(jnp.arctanh(jnp.asarray(action, jnp.float32)))


def test_declared_spec():
    spec = uqd_envs.get_spec("walker-v0")
    assert spec.genotype_size == WALKER_POLICY.num_params == 198
    assert (spec.episode_length, spec.control_dt) == (1000, 0.008)
    assert spec.qd_offset == pytest.approx(1413.0)
    assert spec.descriptor_bounds == ((0.0, 0.0), (1.0, 1.0))
    assert not spec.deterministic_simulation
    assert uqd_envs.get_spec("walker-deterministic-v0").is_deterministic
    assert uqd_envs.make("walker-v0", episode_length=50).spec.qd_offset == pytest.approx(70.65)


def about_y(angle):
    return jnp.array([np.cos(angle / 2), 0.0, np.sin(angle / 2), 0.0])


def test_foot_floor_distance_in_closed_form():
    # capsules of radius 0.06 and half-length 0.1 (the Walker's feet). (1) lying along x at
    # height 0.05: distance -0.01. (2) link turned -30 deg about y, capsule another -30 deg in
    # it: the axis is 60 deg from the vertical, its lower end 0.1 cos 60 below the centre; the
    # centre is the link origin (z = 0.2) plus the offset (0.1, 0, 0) turned: z += 0.1 sin 30
    distance = foot_floor_distance(
        jnp.array([[0.0, 0.0, 0.05], [1.0, 2.0, 0.2]]),
        jnp.stack([about_y(0.0), about_y(-np.pi / 6)]),
        jnp.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0]]),
        jnp.stack([about_y(-np.pi / 2), about_y(-np.pi / 6)]),
        jnp.array([0.06, 0.06]),
        jnp.array([0.1, 0.1]),
    )
    second = 0.2 + 0.1 * np.sin(np.pi / 6) - 0.1 * np.cos(np.pi / 3) - 0.06
    np.testing.assert_allclose(distance, [-0.01, second], atol=1e-6)


@pytest.fixture(scope="module")
def forced_gait():
    """A constant-action episode stepped by hand with Brax's collision data recorded."""
    action = np.array([0.6, -0.4, 0.8, -0.7, 0.3, -0.9], np.float32)
    genome = constant_action_genome(action)
    env = brax_backend.make_env("walker2d", "spring", reset_noise_scale=0.0, debug=True)
    step = jax.jit(env.step)
    state = jax.jit(env.reset)(jax.random.key(0))  # compiled: op by op it costs seconds
    model = env.sys.mj_model
    foot_links = [model.geom_bodyid[model.geom(name).id] - 1 for name in FEET]
    alive, fitness, touching, steps = True, 0.0, np.zeros(2), 0
    applied = jnp.asarray(WALKER_POLICY.apply(genome, state.obs))
    for _ in range(EPISODE):
        before = float(state.pipeline_state.x.pos[0, 0])
        state = step(state, applied)
        if float(state.done):
            alive = False
        if not alive:
            continue
        steps += 1
        after = float(state.pipeline_state.x.pos[0, 0])
        fitness += (after - before) / env.dt + 1.0 - 1e-3 * float(np.sum(np.asarray(applied) ** 2))
        contact = state.pipeline_state.contact
        for foot, link in enumerate(foot_links):
            hit = (np.asarray(contact.link_idx[1]) == link) & (np.asarray(contact.dist) <= 0)
            touching[foot] += bool(hit.any())
    task = uqd_envs.make("walker-deterministic-v0", episode_length=EPISODE)
    result = task.evaluate(genome[None], jax.random.split(jax.random.key(0), 1))
    return result, fitness, touching / max(steps, 1), steps


def test_the_policy_acts_through_the_output_biases():
    action = np.array([0.6, -0.4, 0.8, -0.7, 0.3, -0.9], np.float32)
    np.testing.assert_allclose(
        WALKER_POLICY.apply(constant_action_genome(action), jnp.ones(17)), action, rtol=1e-5
    )


@pytest.mark.xdist_group("test_walker-forced_gait")  # one computation of the fixture
def test_fitness_of_a_hand_stepped_episode(forced_gait):
    (fitness, _), expected, _, steps = forced_gait
    assert 0 < steps < EPISODE  # the walker falls: every step after that is masked
    np.testing.assert_allclose(float(fitness[0]), expected, rtol=1e-4)


@pytest.mark.xdist_group("test_walker-forced_gait")  # one computation of the fixture
def test_feet_contact_fraction_matches_brax_collision_data(forced_gait):
    (_, descriptor), _, expected, _ = forced_gait
    np.testing.assert_allclose(np.asarray(descriptor[0]), expected, atol=1e-6)
    assert ((expected > 0) & (expected < 1)).any()  # a gait, not an all-or-nothing case


def test_reset_noise_matches_its_declared_distribution():
    env = brax_backend.make_env("walker2d", "spring", reset_noise_scale=0.005)
    # one compiled program, not op-by-op dispatch of the reset over the batch
    states = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), 4000))
    dq = np.asarray(states.pipeline_state.q - env.sys.init_q)
    qd = np.asarray(states.pipeline_state.qd)
    assert dq.shape == (4000, 9) and qd.shape == (4000, 9)
    # U(-0.005, 0.005) on all 9 coordinates: variance 0.005^2 / 3; over 4000 draws 7% is more
    # than 3 sd of the sample variance, and the 18 means stay within 4 standard errors
    # (family-wise false-alarm rate about 1e-3)
    for draws in (dq, qd):
        assert np.abs(draws).max() <= 0.005 + 1e-7
        np.testing.assert_allclose(draws.var(axis=0), 0.005**2 / 3, rtol=0.07)
        assert np.abs(draws.mean(axis=0)).max() < 4 * 0.005 / np.sqrt(3 * 4000)


@pytest.mark.xdist_group(physics_group("walker-v0"))
def test_the_noisy_walker_varies_with_the_key_and_repeats_with_it():
    # the conformance check's task and batch: its compiled episode is reused
    task = uqd_envs.make("walker-v0", episode_length=SHORT_EPISODE)
    params = task.init_params(jax.random.key(5), 1).repeat(16, axis=0)
    keys = jax.random.split(jax.random.key(3), 16)
    first = task.evaluate(params, jax.random.clone(keys))
    again = task.evaluate(params, keys)
    np.testing.assert_array_equal(first[0], again[0])
    np.testing.assert_array_equal(first[1], again[1])
    assert len(np.unique(np.asarray(first[0]))) == 16  # the reset noise changes the return


@pytest.mark.xdist_group(physics_group("walker-deterministic-v0"))
def test_a_physics_blow_up_is_an_invalid_individual_only():
    # the conformance check's task and batch: its compiled episode is reused
    task = uqd_envs.make("walker-deterministic-v0", episode_length=SHORT_EPISODE)
    params = task.init_params(jax.random.key(1), 16)
    keys = jax.random.split(jax.random.key(2), 16)
    clean = unchecked_evaluation(task, params, keys)
    fitness, descriptor = unchecked_evaluation(task, params.at[1].set(jnp.nan), keys)
    assert float(fitness[1]) == -np.inf
    np.testing.assert_array_equal(descriptor[1], [0.5, 0.5])  # the box centre
    others = np.delete(np.arange(16), 1)
    np.testing.assert_allclose(np.asarray(fitness)[others], np.asarray(clean[0])[others])
    np.testing.assert_allclose(np.asarray(descriptor)[others], np.asarray(clean[1])[others])


@pytest.mark.xdist_group(physics_group("walker-deterministic-v0"))
@pytest.mark.parametrize("backend", ["brax", "mujoco"])
def test_a_genotype_beyond_the_bounds_scores_as_the_clipped_one_on_every_backend(backend):
    # genes of 3e38 overflowed the policy (MuJoCo scored -inf, Brax 13.44) and 1e30 scored
    # 10.99639 where the clipped genotype scores 10.99637; batch 16: the conformance check's
    # compiled Brax episode is reused
    options = {"backend": "mujoco", "threads": 1} if backend == "mujoco" else {}
    task = uqd_envs.make("walker-deterministic-v0", episode_length=SHORT_EPISODE, **options)
    params = np.array(task.init_params(jax.random.key(1), 16))
    params[0::2, 0::3], params[1::2, 1::3] = 3e38, -1e30
    keys = np.asarray(jax.random.key_data(jax.random.split(jax.random.key(2), 16)))
    outside = task.evaluate(params, keys)
    clipped = task.evaluate(np.clip(params, -5.0, 5.0), keys)
    np.testing.assert_array_equal(outside[0], clipped[0])
    np.testing.assert_array_equal(outside[1], clipped[1])
    assert np.isfinite(np.asarray(outside[0])).all()
