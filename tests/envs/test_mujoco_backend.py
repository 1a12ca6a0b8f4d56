"""The MuJoCo C backend: batched host episodes, seeds from keys, agreement with Brax's mjx."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

import uqd_envs
from tests.envs.tasks import MJX_ANT_GROUP
from uqd_envs.backends import brax as brax_backend
from uqd_envs.backends import mujoco as mujoco_backend
from uqd_envs.tasks.ant import AntModel
from uqd_envs.tasks.walker import WalkerModel


def _resets(model, rngs, noise_scale):
    """Stacked ``(qpos (n, nq), qvel (n, nv))`` of one reset per generator of ``rngs``."""
    starts = [model.reset_qpos_qvel(rng, noise_scale) for rng in rngs]
    return tuple(np.stack(part) for part in zip(*starts, strict=True))


def test_specs_say_the_backend():
    for task_id in ("hexapod-v0", "walker-v0", "ant-v0"):
        task = uqd_envs.make(task_id, episode_length=3, backend="mujoco")
        assert task.spec.backends == ("mujoco",) and not task.spec.jittable
        assert task.options["backend"] == "mujoco"


def test_bad_backend_options():
    with pytest.raises(ValueError, match="backend must be one of"):
        uqd_envs.make("ant-v0", backend="bullet")
    with pytest.raises(ValueError, match="pipeline is a Brax option"):
        uqd_envs.make("walker-v0", backend="mujoco", pipeline="mjx")
    with pytest.raises(ValueError, match="threads is a mujoco-backend option"):
        uqd_envs.make("ant-v0", threads=2)
    with pytest.raises(ValueError, match="threads must be a positive int"):
        uqd_envs.make("hexapod-v0", backend="mujoco", threads=0)


def test_thread_counts():
    model = AntModel().model
    assert mujoco_backend.BatchSimulator(model, 1).threads == 1
    assert mujoco_backend.BatchSimulator(model, 3).threads == 3
    with pytest.raises(ValueError, match="threads must be a positive int"):
        mujoco_backend.BatchSimulator(model, 0)


def test_seeds_are_the_key_words():
    keys = jax.random.split(jax.random.key(4), 3)
    seeds = mujoco_backend.seeds_from_keys(keys)
    words = np.asarray(jax.random.key_data(keys)).astype(np.uint64)
    assert [int(s) for s in seeds] == [int(a) << 32 | int(b) for a, b in words]
    assert len(set(seeds)) == 3


def test_a_still_ant_survives_every_step():
    task = uqd_envs.make("ant-deterministic-v0", episode_length=15, backend="mujoco", threads=1)
    fitness, descriptor = task.evaluate(jnp.zeros((2, 296)), jax.random.split(jax.random.key(0), 2))
    np.testing.assert_array_equal(fitness, [15.0, 15.0])
    np.testing.assert_allclose(descriptor, np.zeros((2, 2)), atol=1e-3)


@pytest.mark.parametrize("task_id", ["walker-v0", "ant-v0"])
def test_the_key_fixes_the_reset_noise_whatever_the_threads(task_id):
    one = uqd_envs.make(task_id, episode_length=12, backend="mujoco", threads=1)
    two = uqd_envs.make(task_id, episode_length=12, backend="mujoco", threads=2)
    params = one.init_params(jax.random.key(5), 6)
    keys = jax.random.split(jax.random.key(6), 6)
    first = one.evaluate(params, keys)
    np.testing.assert_array_equal(first[0], two.evaluate(params, keys)[0])
    np.testing.assert_array_equal(first[1], two.evaluate(params[::-1], keys[::-1])[1][::-1])
    same_policy = one.evaluate(jnp.repeat(params[:1], 6, axis=0), keys)
    assert len(np.unique(np.asarray(same_policy[0]))) == 6  # the reset noise changes it


def test_host_reset_noise_matches_brax_distribution():
    ant, walker = AntModel(), WalkerModel()
    rngs = [np.random.default_rng(seed) for seed in range(4000)]
    dq, qd = _resets(ant, rngs, 0.1)
    dq = dq - ant.init_q
    # 4000 draws: the sample variance is within 7% of U(+-0.1)'s 0.01/3 (> 3 sd), the std of
    # 0.1 N(0, 1) within 5%
    np.testing.assert_allclose(dq.var(axis=0), 0.01 / 3, rtol=0.07)
    np.testing.assert_allclose(qd.std(axis=0), 0.1, rtol=0.05)
    dq, qd = _resets(walker, rngs, 0.005)
    for draws in (dq - walker.init_q, qd):
        assert np.abs(draws).max() <= 0.005
        np.testing.assert_allclose(draws.var(axis=0), 0.005**2 / 3, rtol=0.07)


@pytest.mark.xdist_group(MJX_ANT_GROUP)  # its MJX Ant episode is test_pipelines.py's
def test_deterministic_agreement_with_brax_mjx_over_a_short_horizon():
    # MuJoCo C runs the same models with converged solver iterations where Brax's MJX runs a
    # limited solver in float32: over one control step the outcomes agree to a stated tolerance;
    # (closed-loop policies then drift apart, as any two integrators of a chaotic system do)
    for task_id, tolerance in (("walker-deterministic-v0", 0.05), ("ant-deterministic-v0", 0.01)):
        host = uqd_envs.make(task_id, episode_length=1, backend="mujoco", threads=1)
        brax = uqd_envs.make(task_id, episode_length=1, pipeline="mjx")
        params = host.init_params(jax.random.key(0), 16)
        keys = jax.random.split(jax.random.key(1), 16)
        host_f, host_d = host.evaluate(params, keys)
        brax_f, brax_d = brax.evaluate(params, keys)
        np.testing.assert_allclose(host_f, brax_f, atol=tolerance)
        np.testing.assert_allclose(host_d, brax_d, atol=tolerance)


def test_the_open_loop_hexapod_agrees_with_brax_mjx_over_five_seconds():
    # 8 random gaits and, last, the zero-amplitude genome, which stands still on both backends
    genomes = jnp.concatenate([jax.random.uniform(jax.random.key(0), (8, 36)), jnp.zeros((1, 36))])
    keys = jax.random.split(jax.random.key(1), 9)
    host = uqd_envs.make("hexapod-deterministic-v0", backend="mujoco", threads=1)
    brax = uqd_envs.make("hexapod-deterministic-v0", pipeline="mjx")
    host_d, brax_d = (
        np.asarray(host.evaluate(genomes, keys)[1]),
        np.asarray(brax.evaluate(genomes, keys)[1]),
    )
    gap = np.linalg.norm(host_d[:8] - brax_d[:8], axis=1)
    # measured: median 0.8 cm, worst 12 cm (gaits that slip differ most); stated: median < 3 cm
    assert np.median(gap) < 0.03
    assert np.hypot(*host_d[8]) < 0.01 and np.hypot(*brax_d[8]) < 0.01


def test_the_closed_loop_hexapod_agrees_with_brax_mjx_over_five_control_steps():
    # the same observation, policy, action scaling, force limits and dynamics on both backends.
    # Measured over 16 random policies: 8e-6 apart (fitness) after one control step; after
    # five, median 3e-5 and worst 0.02 (fitness), median 2e-7 m and worst 1e-4 m (xy): the
    # closed loop amplifies the backends' float differences. (The reset noise is drawn alike on
    # both, tests/envs/test_hexapod.py, so the noisy task agrees as well.)
    host = uqd_envs.make(
        "hexapod-closed-loop-deterministic-v0", episode_length=5, backend="mujoco", threads=1
    )
    brax = uqd_envs.make("hexapod-closed-loop-deterministic-v0", episode_length=5, pipeline="mjx")
    params = host.init_params(jax.random.key(0), 16)
    keys = jax.random.split(jax.random.key(1), 16)
    (host_f, host_d), (brax_f, brax_d) = host.evaluate(params, keys), brax.evaluate(params, keys)
    fitness_gap = np.abs(np.asarray(host_f) - np.asarray(brax_f))
    position_gap = np.abs(np.asarray(host_d) - np.asarray(brax_d)).max(axis=1)
    assert np.median(fitness_gap) < 1e-3 and fitness_gap.max() < 0.1
    assert np.median(position_gap) < 1e-5 and position_gap.max() < 1e-2
    assert np.ptp(np.asarray(host_f)) > 0.1  # the policies differ, and so do their outcomes


def test_some_hexapod_genomes_walk_on_mujoco_c():
    task = uqd_envs.make("hexapod-deterministic-v0", backend="mujoco")
    # 64 random gaits: measured, 3 end more than 0.5 m from the start (the farthest 0.77 m);
    # of 256, 18 (7%)
    genomes = jax.random.uniform(jax.random.key(3), (64, 36))
    _, descriptor = task.evaluate(genomes, jax.random.split(jax.random.key(1), 64))
    assert np.hypot(*np.asarray(descriptor).T).max() > 0.5
    _, at_rest = task.evaluate(jnp.zeros((1, 36)), jax.random.split(jax.random.key(1), 1))
    assert np.hypot(*np.asarray(at_rest[0])) < 0.01


def test_noisy_ant_distributions_agree_with_brax_mjx():
    # 300 reset-noise draws of one policy over 3 control steps on each backend: two-sample
    # Kolmogorov-Smirnov tests on the fitness and the final x; both must keep p > 0.001
    draws, steps = 300, 3
    host = uqd_envs.make("ant-v0", episode_length=steps, backend="mujoco")
    brax = uqd_envs.make("ant-v0", episode_length=steps, pipeline="mjx")
    params = jnp.repeat(host.init_params(jax.random.key(2), 1), draws, axis=0)
    host_f, host_d = host.evaluate(params, jax.random.split(jax.random.key(3), draws))
    brax_f, brax_d = brax.evaluate(params, jax.random.split(jax.random.key(4), draws))
    assert stats.ks_2samp(np.asarray(host_f), np.asarray(brax_f)).pvalue > 1e-3
    assert stats.ks_2samp(np.asarray(host_d[:, 0]), np.asarray(brax_d[:, 0])).pvalue > 1e-3


def test_noisy_walker_distributions_agree_with_brax_mjx_at_the_same_solver(monkeypatch):
    # 300 reset-noise draws of one policy over 3 control steps on each backend, with MJX given
    # MuJoCo C's converged solver (100 iterations, 50 line-search steps) instead of the task's
    # limited one: two-sample Kolmogorov-Smirnov test on the fitness, p > 0.001 (measured 0.79).
    # With the task's MJX limits (1 and 4 iterations) the Walker's one-step fitness spreads more
    # on Brax (std 0.022 against 0.014): the limited solver, not the reset noise, differs.
    # (The Hexapod needs no such test: its only noise is the outcome noise, which the task adds
    # in the same code on both backends.)
    converged = {
        "opt.iterations": mujoco_backend.DEFAULT_ITERATIONS,
        "opt.ls_iterations": mujoco_backend.DEFAULT_LS_ITERATIONS,
    }
    monkeypatch.setattr(brax_backend, "MJX_SOLVER_LIMITS", converged)
    draws, steps = 300, 3
    host = uqd_envs.make("walker-v0", episode_length=steps, backend="mujoco")
    brax = uqd_envs.make("walker-v0", episode_length=steps, pipeline="mjx")
    params = jnp.repeat(host.init_params(jax.random.key(5), 1), draws, axis=0)
    host_f = np.asarray(host.evaluate(params, jax.random.split(jax.random.key(6), draws))[0])
    brax_f = np.asarray(brax.evaluate(params, jax.random.split(jax.random.key(7), draws))[0])
    assert host_f.std() > 0.01  # the reset noise does spread the fitness
    assert stats.ks_2samp(host_f, brax_f).pvalue > 1e-3


@pytest.mark.parametrize(
    "task_id", ["hexapod-deterministic-v0", "walker-deterministic-v0", "ant-deterministic-v0"]
)
def test_non_finite_controls_on_mujoco_c_make_that_individual_invalid_only(task_id):
    # MuJoCo would zero a NaN control and carry on; the backend scores it invalid, as Brax does
    task = uqd_envs.make(task_id, episode_length=10, backend="mujoco", threads=1)
    params = task.init_params(jax.random.key(1), 3)
    keys = jax.random.split(jax.random.key(2), 3)
    clean = task.evaluate_fn(params, keys)
    fitness, descriptor = task.evaluate_fn(params.at[1].set(jnp.nan), keys)  # past the check
    assert float(fitness[1]) == -np.inf
    low, high = (np.asarray(b, np.float32) for b in task.spec.descriptor_bounds)
    np.testing.assert_array_equal(descriptor[1], (low + high) / 2)
    others = np.asarray([0, 2])
    np.testing.assert_array_equal(np.asarray(fitness)[others], np.asarray(clean[0])[others])
    np.testing.assert_array_equal(np.asarray(descriptor)[others], np.asarray(clean[1])[others])


def test_a_diverging_state_on_mujoco_c_is_nan_for_that_individual_only(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to ./MUJOCO_LOG.TXT
    walker = WalkerModel()
    simulator = mujoco_backend.BatchSimulator(walker.model, 1)
    rng = np.random.default_rng(0)
    qpos, qvel = _resets(walker, [rng] * 3, 0.005)
    qvel[1, 2] = 1e200  # a velocity no integrator survives: the state turns inf/NaN
    episode = dict(
        episode_length=5,
        substeps=walker.substeps,
        controller=lambda step, states, rows: np.zeros((len(rows), walker.model.nu)),
        reward_fn=lambda before, after, controls: np.ones(len(after)),
        done_fn=lambda states: np.zeros(len(states), bool),
        descriptor_fn=lambda states, sensors: states[:, 1:3],
    )
    result = mujoco_backend.run_episodes(simulator, simulator.initial_states(qpos, qvel), **episode)
    clean = mujoco_backend.run_episodes(
        simulator, simulator.initial_states(qpos[::2], qvel[::2]), **episode
    )
    simulator.close()
    assert np.isnan(result.fitness[1]) and np.isnan(result.descriptor[1]).all()
    np.testing.assert_array_equal(result.fitness[::2], clean.fitness)
    np.testing.assert_array_equal(result.fitness[::2], [5.0, 5.0])
    np.testing.assert_array_equal(result.descriptor[::2], clean.descriptor)
    assert "QVEL" in (tmp_path / "MUJOCO_LOG.TXT").read_text()  # MuJoCo saw it diverge


def test_initial_states_are_mujocos_reset_states_with_the_given_coordinates():
    import mujoco  # after uqd_envs, which chooses MuJoCo's headless GL for the render tests

    walker = WalkerModel()
    simulator = mujoco_backend.BatchSimulator(walker.model, 1)
    rng = np.random.default_rng(3)
    qpos = walker.init_q + rng.uniform(-0.1, 0.1, (4, walker.nq))
    qvel = rng.uniform(-0.1, 0.1, (4, walker.nv))
    states = simulator.initial_states(qpos, qvel)
    data = mujoco.MjData(walker.model)
    spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
    for i in range(4):  # one by one, as MuJoCo builds them
        mujoco.mj_resetData(walker.model, data)
        data.qpos[:], data.qvel[:] = qpos[i], qvel[i]
        expected = np.empty(simulator.state_size)
        mujoco.mj_getState(walker.model, data, expected, spec)
        np.testing.assert_array_equal(states[i], expected)
    with pytest.raises(ValueError, match=r"qpos must be \(B, 9\) and qvel \(B, 9\)"):
        simulator.initial_states(qpos, qvel[:3])
    simulator.close()


@pytest.mark.parametrize("average_descriptor", [True, False])
def test_scoring_in_small_batches_of_steps_gives_the_same_bits(average_descriptor, monkeypatch):
    # the per-step rewards and descriptors are buffered and scored SCORE_EVERY_ROWS rows at a
    # time; the float64 sums must be taken in step order whatever the batches. Random controls
    # make the Walkers fall at different steps, so rows leave the buffer at different times.
    walker = WalkerModel()
    simulator = mujoco_backend.BatchSimulator(walker.model, 1)
    rng = np.random.default_rng(8)
    qpos, qvel = _resets(walker, [rng] * 9, 0.005)
    table = rng.uniform(-1.0, 1.0, (9, 40, walker.model.nu))
    episode = dict(
        episode_length=40,
        substeps=walker.substeps,
        controller=lambda step, states, rows: table[rows, step],
        reward_fn=walker.reward,
        done_fn=walker.done,
        descriptor_fn=(
            walker.feet_contact if average_descriptor else lambda states, _: states[:, 1:4]
        ),
        average_descriptor=average_descriptor,
    )
    start = simulator.initial_states(qpos, qvel)
    once = mujoco_backend.run_episodes(simulator, start, **episode)
    lengths = set()
    for every in (1, 5, 23):  # every step scored alone; one step; two or three steps at once
        monkeypatch.setattr(mujoco_backend, "SCORE_EVERY_ROWS", every)
        often = mujoco_backend.run_episodes(simulator, start, **episode)
        np.testing.assert_array_equal(once.fitness, often.fitness)
        np.testing.assert_array_equal(once.descriptor, often.descriptor)
    # and one step at a time, as the sums are defined
    simulator.load(start)  # every simulation steps on; the stopped ones are masked
    current, total, running = start, np.zeros(9), np.ones(9, bool)
    for step in range(40):
        after, _ = simulator.step(table[:, step], walker.substeps)
        running &= ~walker.done(after)
        total = np.where(running, total + walker.reward(current, after, table[:, step]), total)
        lengths.add(int(running.sum()))
        current = after
    simulator.close()
    np.testing.assert_array_equal(once.fitness, total)
    assert len(lengths) > 3  # the episodes did end at different steps


def test_run_episodes_rejects_an_empty_batch_and_a_bad_length():
    walker = WalkerModel()
    simulator = mujoco_backend.BatchSimulator(walker.model, 1)
    episode = dict(
        substeps=walker.substeps,
        controller=lambda step, states, rows: np.zeros((len(rows), walker.model.nu)),
        reward_fn=walker.reward,
        done_fn=walker.done,
        descriptor_fn=walker.feet_contact,
    )
    empty = np.zeros((0, simulator.state_size))
    with pytest.raises(ValueError, match=r"with B >= 1, got shape \(0, "):
        mujoco_backend.run_episodes(simulator, empty, episode_length=3, **episode)
    start = simulator.initial_states(walker.init_q[None], np.zeros((1, walker.nv)))
    with pytest.raises(ValueError, match="episode_length must be a positive int, got 0"):
        mujoco_backend.run_episodes(simulator, start, episode_length=0, **episode)
    simulator.close()


def test_run_episodes_rejects_controls_and_terminations_of_the_wrong_shape():
    # a (1, nu) control or a scalar termination would broadcast over the rows: refused
    walker = WalkerModel()
    simulator = mujoco_backend.BatchSimulator(walker.model, 1)
    start = simulator.initial_states(np.tile(walker.init_q, (3, 1)), np.zeros((3, walker.nv)))
    episode = dict(
        episode_length=2,
        substeps=walker.substeps,
        controller=lambda step, states, rows: np.zeros((len(rows), walker.model.nu)),
        reward_fn=walker.reward,
        done_fn=walker.done,
        descriptor_fn=walker.feet_contact,
    )
    one_row = dict(episode, controller=lambda step, states, rows: np.zeros((1, walker.model.nu)))
    with pytest.raises(ValueError, match=r"the controller must return \(3, 6\), got \(1, 6\)"):
        mujoco_backend.run_episodes(simulator, start, **one_row)
    scalar = dict(episode, done_fn=lambda states: np.False_)
    with pytest.raises(ValueError, match=r"done_fn must return \(3,\), got \(\)"):
        mujoco_backend.run_episodes(simulator, start, **scalar)
    simulator.close()


@pytest.mark.parametrize("average_descriptor", [False, True])
def test_an_episode_that_ends_at_once_keeps_its_initial_descriptor_or_averages_none(
    average_descriptor,
):
    # row 1 starts out of bounds, so its first step terminates it (and is masked): its fitness
    # is zero and its descriptor its initial state's (or, averaged over no step, zero)
    walker = WalkerModel()
    simulator = mujoco_backend.BatchSimulator(walker.model, 1)
    qpos = np.tile(walker.init_q, (3, 1))
    qpos[1, 0] = 5.0  # rootx
    start = simulator.initial_states(qpos, np.zeros((3, walker.nv)))
    x = simulator.qpos.start
    result = mujoco_backend.run_episodes(
        simulator,
        start,
        episode_length=3,
        substeps=walker.substeps,
        controller=lambda step, states, rows: np.zeros((len(rows), walker.model.nu)),
        reward_fn=lambda before, after, controls: np.ones(len(after)),
        done_fn=lambda states: states[:, x] > 2.0,
        descriptor_fn=lambda states, sensors: np.stack([states[:, x], sensors[:, 2]], axis=1),
        average_descriptor=average_descriptor,
    )
    simulator.load(start[1:2])
    initial = [5.0, simulator.sensors()[0, 2]]
    simulator.close()
    np.testing.assert_array_equal(result.fitness, [3.0, 0.0, 3.0])
    expected = [0.0, 0.0] if average_descriptor else initial
    np.testing.assert_array_equal(result.descriptor[1], expected)
    assert result.descriptor[1, 1] != 0.0 or average_descriptor  # a real sensor reading
    np.testing.assert_array_equal(result.descriptor[0], result.descriptor[2])


def test_float32_controls_are_scored_in_float64():
    # the MLP gives float32 controls; the control cost is summed in float64 as before
    walker = WalkerModel()
    simulator = mujoco_backend.BatchSimulator(walker.model, 1)
    rng = np.random.default_rng(4)
    qpos, qvel = _resets(walker, [rng] * 4, 0.005)
    table = rng.uniform(-1.0, 1.0, (4, 6, walker.model.nu)).astype(np.float32)
    episode = dict(
        episode_length=6,
        substeps=walker.substeps,
        reward_fn=walker.reward,
        done_fn=walker.done,
        descriptor_fn=walker.feet_contact,
        average_descriptor=True,
    )
    start = simulator.initial_states(qpos, qvel)
    single = mujoco_backend.run_episodes(
        simulator, start, controller=lambda step, states, rows: table[rows, step], **episode
    )
    double = mujoco_backend.run_episodes(
        simulator,
        start,
        controller=lambda step, states, rows: table[rows, step].astype(np.float64),
        **episode,
    )
    simulator.close()
    np.testing.assert_array_equal(single.fitness, double.fitness)
    np.testing.assert_array_equal(single.descriptor, double.descriptor)


def _plain_mujoco_loop(model, states, controls, substeps):
    """Each simulation on its own ``MjData``: ``mj_setState``, then ``mj_step`` per substep."""
    import mujoco  # after uqd_envs, which chooses MuJoCo's headless GL for the render tests

    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    trajectories = []
    for state, per_step in zip(states, controls, strict=True):
        data = mujoco.MjData(model)
        mujoco.mj_setState(model, data, state, full)
        rows = []
        for control in per_step:
            data.ctrl[:] = control
            for _ in range(substeps):
                mujoco.mj_step(model, data)
            row = np.empty(len(state))
            mujoco.mj_getState(model, data, row, full)
            rows.append((row, data.sensordata.copy()))
        trajectories.append(rows)
    return trajectories


@pytest.mark.parametrize("threads", [1, 2])
def test_the_simulator_is_bit_identical_to_a_plain_mj_step_loop(threads):
    # what makes the Gymnasium environment a plain MuJoCo environment and the backend its
    # batched twin: each simulation is an MjData stepped by mj_step, whatever the threads,
    # with the rows that stop left out of later steps
    walker = WalkerModel()
    simulator = mujoco_backend.BatchSimulator(walker.model, threads)
    rng = np.random.default_rng(5)
    qpos, qvel = _resets(walker, [rng] * 5, 0.05)
    start = simulator.initial_states(qpos, qvel)
    controls = rng.uniform(-1.0, 1.0, (5, 6, walker.model.nu))
    expected = _plain_mujoco_loop(walker.model, start, controls, walker.substeps)
    simulator.load(start)
    subset = np.array([0, 2, 3], np.int32)
    for step in range(6):
        rows = None if step < 3 else subset  # rows 1 and 4 stop after three steps
        chosen = np.arange(5) if rows is None else subset
        after, sensors = simulator.step(controls[chosen, step], walker.substeps, rows)
        for k, row in enumerate(chosen):
            np.testing.assert_array_equal(after[k], expected[row][step][0])
            np.testing.assert_array_equal(sensors[k], expected[row][step][1])
    # the stopped simulations kept their state (warm start included) of step 3: one more step
    # of them is a plain loop's fourth step
    stopped = np.array([1, 4], np.int32)
    zeros = np.zeros((2, 1, walker.model.nu))
    resumed = np.concatenate([controls[stopped, :3], zeros], axis=1)
    check = _plain_mujoco_loop(walker.model, start[stopped], resumed, walker.substeps)
    after, _ = simulator.step(zeros[:, 0], walker.substeps, stopped)
    for k in range(2):
        np.testing.assert_array_equal(after[k], check[k][3][0])
    simulator.close()


def test_reading_sensors_leaves_the_dynamics_as_they_were():
    # sensors() runs mj_forward: it must not touch the state (the warm start included), so
    # that a Gymnasium reset, which reads the sensors, steps as the backend does
    walker = WalkerModel()
    simulator = mujoco_backend.BatchSimulator(walker.model, 1)
    rng = np.random.default_rng(6)
    qpos, qvel = _resets(walker, [rng] * 3, 0.05)
    start = simulator.initial_states(qpos, qvel)
    controls = rng.uniform(-1.0, 1.0, (3, walker.model.nu))
    simulator.load(start)
    plain, _ = simulator.step(controls, walker.substeps)
    simulator.load(start)
    read = simulator.sensors()
    sub = simulator.sensors(np.array([1], np.int32))
    after, _ = simulator.step(controls, walker.substeps)
    np.testing.assert_array_equal(after, plain)
    np.testing.assert_array_equal(sub[0], read[1])
    simulator.close()


_BOX_WITH_SENSORS = """
<mujoco>
  <worldbody>
    <body name="box" pos="0 0 1"><freejoint/><geom name="box" type="box" size=".1 .1 .1"/>
    <site name="corner" pos=".1 .1 .1"/></body>
  </worldbody>
  <sensor>{sensors}</sensor>
</mujoco>
"""


@pytest.mark.parametrize(
    ("sensors", "stage"),
    [
        ('<framepos objtype="site" objname="corner"/>', "mjSTAGE_POS"),
        ('<framepos objtype="site" objname="corner"/><velocimeter site="corner"/>', "mjSTAGE_VEL"),
        ('<velocimeter site="corner"/><accelerometer site="corner"/>', "mjSTAGE_ACC"),
    ],
)
def test_sensors_run_the_forward_stages_they_need_and_read_as_mj_forward(sensors, stage):
    import mujoco

    model = mujoco.MjModel.from_xml_string(_BOX_WITH_SENSORS.format(sensors=sensors))
    simulator = mujoco_backend.BatchSimulator(model, 1)
    assert simulator._sensor_stage == int(getattr(mujoco.mjtStage, stage))
    n = mujoco_backend.SENSORS_ON_THE_CALLING_THREAD + 4
    rng = np.random.default_rng(0)
    qpos = np.tile(model.qpos0, (n, 1))
    qpos[:, :3] += rng.uniform(-0.5, 0.5, (n, 3))
    qvel = rng.uniform(-1.0, 1.0, (n, model.nv))
    start = simulator.initial_states(qpos, qvel)
    simulator.load(start)
    data = mujoco.MjData(model)
    expected = np.empty((n, model.nsensordata))
    for row in range(n):  # each row as one MjData: mj_setState, then mj_forward
        mujoco.mj_setState(model, data, start[row], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        mujoco.mj_forward(model, data)
        expected[row] = data.sensordata
    assert np.ptp(expected, axis=0).min() > 0  # every sensor reads the state
    few = np.array([0, 2], np.int32)  # on the calling thread
    many = np.arange(1, n, dtype=np.int32)  # through the batch's threads
    np.testing.assert_array_equal(simulator.sensors(few), expected[few])
    np.testing.assert_array_equal(simulator.sensors(many), expected[many])
    np.testing.assert_array_equal(simulator.sensors(), expected)
    simulator.close()


def test_simulator_errors_name_what_was_expected():
    walker = WalkerModel()
    simulator = mujoco_backend.BatchSimulator(walker.model, 1)
    with pytest.raises(RuntimeError, match=r"load\(\) the simulations before step\(\)"):
        simulator.step(np.zeros((1, 6)), 4)
    with pytest.raises(
        ValueError, match=r"states must be \(B, 19\) with B >= 1 .*got shape \(2, 18\)"
    ):
        simulator.load(np.zeros((2, 18)))
    start = simulator.initial_states(np.tile(walker.init_q, (2, 1)), np.zeros((2, walker.nv)))
    simulator.load(start)
    assert simulator.size == 2
    with pytest.raises(ValueError, match=r"controls must be \(2, 6\), got \(1, 6\)"):
        simulator.step(np.zeros((1, 6)), 4)  # would broadcast over both simulations
    with pytest.raises(ValueError, match=r"controls must be \(1, 6\), got \(2, 6\)"):
        simulator.step(np.zeros((2, 6)), 4, np.array([1], np.int32))
    with pytest.raises(ValueError, match="sorted and unique"):
        simulator.step(np.zeros((2, 6)), 4, np.array([1, 0], np.int32))
    import gc
    import weakref

    batch = weakref.ref(simulator._batch._b)  # the C++ batch, which its bound views keep alive
    simulator.close()
    gc.collect()
    assert simulator.size == 0 and batch() is None  # its threads and memory are freed


def test_a_model_with_state_beyond_the_leading_components_is_refused(monkeypatch):
    # the simulator reads states as the first columns of mujoco.batch's state rows, which
    # holds only while the full physics state is time, qpos, qvel, act and history. No model
    # of ours has plugin or plastic state, so the check is tripped by narrowing what counts
    import mujoco  # after uqd_envs, which chooses MuJoCo's headless GL for the render tests

    model = WalkerModel().model
    narrowed = mujoco.mjtState.mjSTATE_TIME | mujoco.mjtState.mjSTATE_QPOS
    monkeypatch.setattr(mujoco_backend, "_LEADING_STATE", narrowed)
    with pytest.raises(
        ValueError, match=r"model must have no plugin or plastic state: .* 9 values"
    ):
        mujoco_backend.BatchSimulator(model, 1)
