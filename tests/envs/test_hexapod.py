"""The Hexapod: our MJCF model, the open-loop controller, the orientation-error fitness."""

import math

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import uqd_envs
from tests.envs.tasks import SHORT_EPISODE, physics_group, unchecked_evaluation
from uqd_envs.backends import brax as brax_backend
from uqd_envs.tasks import hexapod
from uqd_envs.tasks.hexapod import hexapod_targets, orientation_error, yaw


def tripod_gait() -> np.ndarray:
    """Legs 0, 2, 4 against 1, 3, 5; the left hips (legs 3-5) in antiphase with the right ones,
    the lift a quarter period ahead of the swing."""
    genes = np.zeros((6, 2, 3), np.float32)
    for leg in range(6):
        group = 0.5 * (leg % 2)
        genes[leg, 0] = (1.0, (group + (0.5 if leg >= 3 else 0.0)) % 1.0, 0.5)
        genes[leg, 1] = (1.0, (group + 0.25) % 1.0, 0.5)
    return genes.reshape(36)


@pytest.fixture(scope="module")
def five_seconds():
    """Full 5 s episodes of the Hexapod on Brax: a standing and a walking genome.

    One program: the task's own rollout (its reward, the base position ``q[:3]`` kept whole for
    its height). That the task evaluates exactly this rollout is the hand-stepped test's.
    """
    params = jnp.stack([jnp.zeros(36), jnp.asarray(tripod_gait())])
    system = brax_backend.load_system(hexapod.HEXAPOD_XML, "spring")

    @jax.jit  # (op by op, the work around the episode's scan compiles some 170 small programs)
    def rollout(params):
        return brax_backend.rollout_open_loop(
            system,
            "spring",
            hexapod_targets(params),
            episode_length=250,
            substeps=hexapod.SUBSTEPS,
            samples_per_step=2,
            reward_fn=lambda s: -orientation_error(s.q[:2], s.q[3:7]),
            descriptor_fn=lambda s: s.q[:3],
        )

    fitness, final = rollout(params)
    return np.asarray(fitness), np.asarray(final)


def test_declared_spec():
    spec = uqd_envs.get_spec("hexapod-v0")
    assert spec.genotype_size == 36 and spec.genotype_bounds == (0.0, 1.0)
    assert (spec.episode_length, spec.control_dt) == (250, 0.02)
    assert spec.fitness_bounds == (-250 * math.pi, 0.0) and spec.qd_offset == 900.0
    assert spec.descriptor_bounds == ((-2.0, -2.0), (2.0, 2.0))
    assert spec.deterministic_simulation and spec.has_outcome_only_noise
    assert (spec.noise.fitness_std, spec.noise.descriptor_std) == (0.05, 0.05)
    assert uqd_envs.get_spec("hexapod-deterministic-v0").is_deterministic
    short = uqd_envs.make("hexapod-v0", episode_length=10).spec
    assert (short.fitness_bounds, short.qd_offset) == ((-10 * math.pi, 0.0), 36.0)


def test_the_model_has_the_declared_structure():
    model = mujoco.MjModel.from_xml_path(str(hexapod.HEXAPOD_XML))
    assert (model.nq, model.nv, model.nu) == (25, 24, 18)
    assert model.body_mass.sum() == pytest.approx(5.0 + 18 * 1.0)
    hinge = model.jnt_type == mujoco.mjtJoint.mjJNT_HINGE
    assert hinge.sum() == 18
    np.testing.assert_allclose(model.actuator_ctrlrange, model.jnt_range[hinge])
    colliding = {model.geom(i).name for i in range(model.ngeom) if model.geom_contype[i]}
    assert colliding == {"base"} | {f"foot_{leg}" for leg in range(6)}
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    lowest = min(data.geom_xpos[model.geom(f"foot_{leg}").id, 2] - 0.025 for leg in range(6))
    assert abs(lowest) < 1e-4  # the feet touch the floor at the initial pose


def test_controller_signal_in_closed_form():
    # a = 1, tau = 0.5, phi = 0 on every joint: +1 for samples 0-49, -1 for 50-99, smoothed
    genes = np.tile(np.array([1.0, 0.0, 0.5], np.float32), 12)
    targets = np.asarray(hexapod_targets(jnp.asarray(genes)[None]))[0]  # (100, 18)
    assert targets.shape == (100, 18)
    hip, lift, third = targets[:, 0], targets[:, 1], targets[:, 2]
    offsets = np.arange(-10, 11)
    kernel = np.exp(-0.5 * (offsets / (10 / 3)) ** 2)
    kernel /= kernel.sum()
    np.testing.assert_allclose(lift[25], math.pi / 4, rtol=1e-6)  # 10 samples from the edges
    np.testing.assert_allclose(lift[75], -math.pi / 4, rtol=1e-6)
    # at sample 0 the window holds 10 samples of -1 (90-99) and 11 of +1 (0-10)
    np.testing.assert_allclose(lift[0], kernel[10] * math.pi / 4, rtol=1e-5)
    np.testing.assert_allclose(hip, 0.5 * lift, rtol=1e-6)
    np.testing.assert_array_equal(third, -lift)
    # the phase rotates left by floor(100 phi) samples; genes are clipped to [0, 1]
    shifted = genes.reshape(12, 3).copy()
    shifted[:, 1] = 0.25
    shifted[:, 0] = 3.0
    rotated = np.asarray(hexapod_targets(jnp.asarray(shifted.reshape(36))[None]))[0]
    np.testing.assert_allclose(rotated[:, 1], np.roll(lift, -25), rtol=1e-6)
    # zero amplitude: all targets zero
    assert not np.asarray(hexapod_targets(jnp.zeros((1, 36)))).any()


def test_orientation_error_in_closed_form():
    def about_z(angle):
        return jnp.array([math.cos(angle / 2), 0.0, 0.0, math.sin(angle / 2)])

    np.testing.assert_allclose(yaw(about_z(0.7)), 0.7, rtol=1e-6)
    np.testing.assert_allclose(yaw(about_z(-2.5)), -2.5, rtol=1e-6)
    # at (1, 1) the arc from the origin tangent to x heads along +y: beta = pi / 2
    np.testing.assert_allclose(orientation_error(jnp.array([1.0, 1.0]), about_z(0.0)), math.pi / 2)
    np.testing.assert_allclose(
        orientation_error(jnp.array([1.0, 1.0]), about_z(math.pi / 2)), 0.0, atol=1e-6
    )
    # straight ahead and straight behind (beta = wrap(2 pi) = 0): facing +x is no error
    np.testing.assert_allclose(orientation_error(jnp.array([2.0, 0.0]), about_z(0.0)), 0.0)
    np.testing.assert_allclose(
        orientation_error(jnp.array([-1.0, 0.0]), about_z(0.0)), 0.0, atol=1e-6
    )
    # errors wrap: facing -x at (2, 0) is pi off, never more
    np.testing.assert_allclose(
        orientation_error(jnp.array([2.0, 0.0]), about_z(math.pi)), math.pi, rtol=1e-6
    )


@pytest.mark.xdist_group(physics_group("hexapod-deterministic-v0"))
def test_fitness_of_a_short_episode_is_the_accumulated_error():
    # step the pipeline by hand and accumulate the error with Brax's own Euler angles
    from brax import math as brax_math

    steps = SHORT_EPISODE
    genome = jnp.asarray(tripod_gait())
    # the conformance check's task and batch: its compiled episode is reused
    task = uqd_envs.make("hexapod-deterministic-v0", episode_length=steps)
    batch = jnp.tile(genome, (16, 1))
    fitness, descriptor = task.evaluate(batch, jax.random.split(jax.random.key(0), 16))

    system = brax_backend.load_system(hexapod.HEXAPOD_XML, "spring")
    pipe = brax_backend.pipeline_module("spring")
    table = hexapod_targets(genome[None])[0]
    # compiled: op by op, Brax's initialisation costs seconds
    state = jax.jit(lambda: pipe.init(system, system.init_q, jnp.zeros(system.qd_size())))()
    physics = jax.jit(lambda s, a: pipe.step(system, s, a))
    expected = 0.0
    for step in range(steps):
        for _ in range(5):
            state = physics(state, table[(2 * step) % 100])
        x, y = (float(v) for v in state.q[:2])
        psi = float(brax_math.quat_to_euler(state.q[3:7])[2])
        beta = math.atan2(math.sin(2 * math.atan2(y, x)), math.cos(2 * math.atan2(y, x)))
        expected -= abs(math.atan2(math.sin(psi - beta), math.cos(psi - beta)))
    np.testing.assert_allclose(float(fitness[0]), expected, rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(descriptor[0], state.q[:2], atol=1e-5)


def test_it_walks_and_a_zero_amplitude_genome_stands_still(five_seconds):
    fitness, final = five_seconds
    standing, walking = final
    assert np.hypot(*standing[:2]) < 0.03  # within 3 cm of the origin after 5 s
    assert 0.08 < standing[2] < 0.14  # still standing on its legs
    assert np.hypot(*walking[:2]) > 0.5  # the tripod gait walks more than 0.5 m in 5 s
    assert np.all(fitness <= 0) and np.all(fitness >= -250 * math.pi)


@pytest.mark.xdist_group(physics_group("hexapod-deterministic-v0"))
def test_noise_is_additive_gaussian_around_the_deterministic_outcome():
    # The Hexapod's noise is outcome-only: 2000 draws of it around one simulated outcome, which
    # is simulated once and the noise redrawn (as re-evaluation does), on the conformance
    # check's task and batch (16 rows of SHORT_EPISODE steps) and its compiled episode
    rounds, batch = 125, 16
    draws = rounds * batch
    clean = uqd_envs.make("hexapod-deterministic-v0", episode_length=SHORT_EPISODE)
    noisy = uqd_envs.make("hexapod-v0", episode_length=SHORT_EPISODE)
    assert noisy.spec.has_outcome_only_noise and not noisy.spec.is_deterministic
    params = jnp.tile(jnp.asarray(tripod_gait()), (batch, 1))
    clean_key, *round_keys = jax.random.split(jax.random.key(7), rounds + 1)
    outcome = clean.evaluate(params, jax.random.split(clean_key, batch))
    outcome_fitness, outcome_descriptor = (np.asarray(side, np.float64) for side in outcome)
    fitness_noise, descriptor_noise = [], []
    for number, round_key in enumerate(round_keys):
        keys = jax.random.split(round_key, batch)
        _, _, outcome_keys = noisy.simulation_inputs(params, jax.random.clone(keys))
        fitness, descriptor = noisy.apply_outcome_noise(outcome_keys, params, *outcome)
        if number == 0:  # evaluate() is that simulation with this noise applied
            evaluated = noisy.evaluate(params, keys)
            np.testing.assert_allclose(fitness, evaluated[0], rtol=1e-6)
            np.testing.assert_allclose(descriptor, evaluated[1], rtol=1e-6)
        fitness_noise.append(np.asarray(fitness, np.float64) - outcome_fitness)
        descriptor_noise.append(np.asarray(descriptor, np.float64) - outcome_descriptor)
    fitness_noise, descriptor_noise = (
        np.concatenate(fitness_noise),
        np.concatenate(descriptor_noise),
    )
    assert fitness_noise.shape == (draws,) and descriptor_noise.shape == (draws, 2)
    # 2000 draws of 0.05 N(0, 1): the std within 5% (> 3 sd), the mean within 3 standard errors
    # (the noise is added in float32 to outcomes of magnitude ~1: 1e-6 slack)
    np.testing.assert_allclose(fitness_noise.std(), 0.05, rtol=0.05)
    np.testing.assert_allclose(descriptor_noise.std(axis=0), [0.05, 0.05], rtol=0.05)
    assert abs(fitness_noise.mean()) < 3 * 0.05 / math.sqrt(draws) + 1e-6
    assert np.abs(descriptor_noise.mean(axis=0)).max() < 3 * 0.05 / math.sqrt(draws) + 1e-6


@pytest.mark.xdist_group(physics_group("hexapod-deterministic-v0"))
def test_a_physics_blow_up_is_an_invalid_individual_only():
    # the conformance check's task and batch: its compiled episode is reused
    task = uqd_envs.make("hexapod-deterministic-v0", episode_length=SHORT_EPISODE)
    gaits = jnp.stack([jnp.asarray(tripod_gait()), jnp.full(36, 0.6), jnp.full(36, 0.3)])
    params = jnp.concatenate([gaits, task.init_params(jax.random.key(1), 13)])
    keys = jax.random.split(jax.random.key(2), 16)
    # (evaluate() itself refuses NaN genes up front)
    clean = unchecked_evaluation(task, params, keys)
    fitness, descriptor = unchecked_evaluation(task, params.at[1].set(jnp.nan), keys)  # NaN state
    assert float(fitness[1]) == -np.inf
    np.testing.assert_array_equal(descriptor[1], [0.0, 0.0])  # the box centre
    others = np.delete(np.arange(16), 1)
    np.testing.assert_allclose(np.asarray(fitness)[others], np.asarray(clean[0])[others], rtol=1e-6)
    np.testing.assert_allclose(
        np.asarray(descriptor)[others], np.asarray(clean[1])[others], atol=1e-6
    )


def test_bad_options():
    with pytest.raises(ValueError, match="supports the pipelines"):
        uqd_envs.make("hexapod-v0", pipeline="euler")
    with pytest.raises(ValueError, match="episode_length must be a positive int"):
        uqd_envs.make("hexapod-v0", episode_length=-3)


def test_closed_loop_declared_spec_and_policy_layout():
    spec = uqd_envs.get_spec("hexapod-closed-loop-v0")
    assert spec.genotype_size == hexapod.CLOSED_LOOP_POLICY.num_params == 554
    assert hexapod.CLOSED_LOOP_POLICY.layer_sizes == (48, 8, 18)
    assert (spec.episode_length, spec.control_dt, spec.qd_offset) == (250, 0.02, 900.0)
    assert spec.descriptor_bounds == ((-2.0, -2.0), (2.0, 2.0))
    assert not spec.deterministic_simulation and not spec.has_outcome_only_noise
    assert uqd_envs.get_spec("hexapod-closed-loop-deterministic-v0").is_deterministic
    # the tanh outputs are scaled to the joint ranges of the model (hip, then the two lifts)
    model = mujoco.MjModel.from_xml_path(str(hexapod.HEXAPOD_XML))
    np.testing.assert_allclose(model.actuator_ctrlrange[:, 1], hexapod.JOINT_HALF_RANGES, 1e-6)
    np.testing.assert_allclose(model.actuator_ctrlrange[:, 0], -hexapod.JOINT_HALF_RANGES, 1e-6)


def test_closed_loop_actuators_are_force_limited_on_both_backends_and_random_policies_run():
    host = hexapod.HexapodClosedLoopModel().model
    assert host.actuator_forcelimited.all()
    np.testing.assert_array_equal(host.actuator_forcerange, np.tile([-50.0, 50.0], (18, 1)))
    system = brax_backend.load_system(
        hexapod.HEXAPOD_XML, "spring", edit_model=hexapod.limit_actuator_forces
    )
    np.testing.assert_array_equal(system.actuator.force_range, np.tile([-50.0, 50.0], (18, 1)))
    # the open-loop task keeps the model it was calibrated on
    assert not hexapod.HexapodModel().model.actuator_forcelimited.any()
    # without the limit MuJoCo C blew up on 64 of 64 random policies within 5 s; with it, none
    task = uqd_envs.make("hexapod-closed-loop-v0", backend="mujoco")
    params = task.init_params(jax.random.key(0), 16)
    fitness, descriptor = task.evaluate(params, jax.random.split(jax.random.key(1), 16))
    assert np.isfinite(np.asarray(fitness)).all()
    assert np.hypot(*np.asarray(descriptor).T).max() > 0.3  # and some of them go places


def test_euler_angles_are_the_intrinsic_xyz_decomposition():
    from scipy.spatial.transform import Rotation

    rotations = Rotation.random(200, random_state=0)
    angles = rotations.as_euler("XYZ")  # intrinsic x-y'-z''
    x, y, z, w = rotations.as_quat().T
    quaternion = np.stack([w, x, y, z], axis=1)
    np.testing.assert_allclose(hexapod.euler_angles(quaternion), angles, atol=1e-9)
    np.testing.assert_allclose(hexapod.euler_angles(quaternion)[:, 2], yaw(quaternion), 0, 1e-12)
    np.testing.assert_allclose(
        np.asarray(hexapod.euler_angles(jnp.asarray(quaternion, jnp.float32))), angles, atol=1e-5
    )


@pytest.mark.parametrize("backend", ["mujoco", "brax"])
def test_closed_loop_reset_noise_is_uniform_on_the_joints_only(backend):
    model = hexapod.HexapodClosedLoopModel()
    if backend == "mujoco":
        rngs = [np.random.default_rng(seed) for seed in range(2000)]
        starts = [model.reset_qpos_qvel(rng, 0.05) for rng in rngs]
        qpos, qvel = (np.stack(x) for x in zip(*starts, strict=True))
    else:
        keys = jax.random.split(jax.random.key(0), 2000)
        init_q = jnp.asarray(model.init_q, jnp.float32)
        qpos, qvel = jax.vmap(lambda k: hexapod.closed_loop_reset(init_q, k, 0.05))(keys)
        qpos, qvel = np.asarray(qpos, np.float64), np.asarray(qvel)
        rest, rest_v = hexapod.closed_loop_reset(init_q, None, 0.05)
        np.testing.assert_array_equal(rest, init_q)
        assert rest_v.shape == (24,) and not np.asarray(rest_v).any()
    assert qvel.shape == (2000, 24) and not qvel.any()
    np.testing.assert_allclose(qpos[:, :7], np.tile(model.init_q[:7], (2000, 1)), atol=1e-7)
    joints = qpos[:, 7:] - model.init_q[7:]
    assert np.abs(joints).max() <= 0.05 + 1e-7
    # U(+-0.05): variance 0.05^2 / 3 on every joint (2000 draws: within 10%, > 3 sd)
    np.testing.assert_allclose(joints.var(axis=0), 0.05**2 / 3, rtol=0.1)
    np.testing.assert_allclose(joints.mean(axis=0), 0.0, atol=0.003)


def test_closed_loop_observation_layout():
    model = hexapod.HexapodClosedLoopModel()
    qpos, _ = model.reset_qpos_qvel(np.random.default_rng(0), 0.05)
    qpos = qpos[None]
    quaternion = np.array([0.9, 0.1, -0.3, 0.2])
    qpos[0, 3:7] = quaternion / np.linalg.norm(quaternion)  # a tilted, turned base
    states = np.zeros((1, 1 + 25 + 24))
    states[0, 1:26], states[0, 26:] = qpos[0], np.arange(24.0)
    observation = model.observe(states)[0]
    assert observation.shape == (48,)
    np.testing.assert_array_equal(observation[:3], qpos[0, :3])
    np.testing.assert_array_equal(observation[3:6], hexapod.euler_angles(qpos[0, 3:7]))
    np.testing.assert_array_equal(observation[6:24], qpos[0, 7:])
    np.testing.assert_array_equal(observation[24:], np.arange(24.0))
