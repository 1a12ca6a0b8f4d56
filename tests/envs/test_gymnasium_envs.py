"""The Gymnasium environments: registration, check_env, rendering, and exact agreement of an
environment episode with the MuJoCo backend for the matching key."""

import subprocess
import sys
import warnings

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import uqd_envs
from uqd_envs.gymnasium.envs import ENV_IDS, clip_actions, episode_seeds


def test_every_task_has_a_noisy_and_a_deterministic_environment():
    assert len(ENV_IDS) == 2 * 12  # the Arm, four physics tasks and seven synthetic ones
    assert all(env_id in gymnasium.registry for env_id in ENV_IDS)


def test_the_old_module_paths_re_export_the_gymnasium_layer():
    import uqd_envs.episode_batches
    import uqd_envs.gymnasium_envs
    import uqd_envs.gymnasium_vector
    import uqd_envs.rollout
    from uqd_envs.gymnasium import envs, episode_batches, physics_batches, rollout, vector

    assert uqd_envs.gymnasium_envs.episode_seeds is envs.episode_seeds
    assert uqd_envs.gymnasium_vector.UncertainVectorEnv is vector.UncertainVectorEnv
    assert uqd_envs.episode_batches.ArmEpisodes is episode_batches.ArmEpisodes
    assert uqd_envs.episode_batches.AntEpisodes is physics_batches.AntEpisodes
    assert uqd_envs.rollout is rollout.rollout  # the package's attribute stays the function
    assert sys.modules["uqd_envs.rollout"].genotype_policy is uqd_envs.genotype_policy
    assert gymnasium.__name__ == "gymnasium" and hasattr(gymnasium, "make")  # not shadowed


def test_the_module_prefix_registers_without_a_prior_import():
    code = (
        "import gymnasium, sys; env = gymnasium.make('uqd_envs:UncertainAnt-v0'); "
        "print(env.observation_space.shape, 'uqd_envs' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip().splitlines()[-1] == "(27,) True"


@pytest.mark.parametrize("env_id", ENV_IDS)
def test_gymnasium_env_checker_and_rendering(env_id):
    env = gymnasium.make(env_id, render_mode="rgb_array")
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*infinity.*")  # unbounded observations
        check_env(env.unwrapped)
    env.reset(seed=3)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.ndim == 3 and frame.shape[2] == 3
    assert frame.std() > 0  # something is drawn
    env.close()


def _roll(env_id, seed, act, episode_length):
    env = gymnasium.make(env_id, episode_length=episode_length)
    obs, info = env.reset(seed=seed)
    steps = 0
    assert "state_descriptor" in info
    while True:
        obs, _, terminated, truncated, info = env.step(act(steps, obs))
        steps += 1
        assert "state_descriptor" in info
        if terminated or truncated:
            return info, steps
        assert "fitness" not in info  # only at the end of an episode


@pytest.mark.parametrize(
    ("env_id", "task_id", "length"),
    [
        ("UncertainAnt-v0", "ant-v0", 40),
        ("UncertainWalker-v0", "walker-v0", 40),
        ("UncertainHexapodClosedLoop-v0", "hexapod-closed-loop-v0", 30),
        ("UncertainHexapodDeterministic-v0", "hexapod-deterministic-v0", 30),
    ],
)
def test_a_rollout_of_a_genotype_is_the_backend_evaluation_of_its_key(env_id, task_id, length):
    task = uqd_envs.make(task_id, episode_length=length, backend="mujoco")
    params = task.init_params(jax.random.key(0), 3)
    keys = jax.random.split(jax.random.key(1), 3)
    fitness, descriptor = task.evaluate(params, keys)
    env = gymnasium.make(env_id, episode_length=length)
    for i, seed in enumerate(episode_seeds(keys)):
        episode_fitness, episode_descriptor = uqd_envs.rollout(env, np.asarray(params[i]), seed)
        assert np.float32(episode_fitness) == fitness[i]
        np.testing.assert_array_equal(np.float32(episode_descriptor), descriptor[i])
    # the batched policy is the single one, row by row
    observations = np.random.default_rng(0).normal(size=(3, *env.observation_space.shape))
    batch = uqd_envs.genotype_policy(task_id, np.asarray(params))(observations, 7)
    for i in range(3):
        one = uqd_envs.genotype_policy(task_id, np.asarray(params[i]))(observations[i], 7)
        np.testing.assert_array_equal(one, batch[i])
        assert env.action_space.contains(one.astype(np.float32))


def test_rollout_and_genotype_policy_refuse_what_they_cannot_run():
    env = gymnasium.make("UncertainAntDeterministic-v0", episode_length=3)
    with pytest.raises(ValueError, match=r"genotypes must have shape \(batch, 296\)"):
        uqd_envs.genotype_policy("ant-v0", np.zeros(5))
    with pytest.raises(ValueError, match="must not contain NaN"):
        uqd_envs.rollout(env, np.full(296, np.nan), 0)
    with pytest.raises(TypeError, match="env must be a uqdbench environment"):
        uqd_envs.rollout(gymnasium.make_vec("UncertainArm-v0", 2), np.zeros(8), 0)
    cut = gymnasium.wrappers.TimeLimit(env, max_episode_steps=2)
    with pytest.raises(RuntimeError, match="ended at step 2 without its fitness"):
        uqd_envs.rollout(cut, np.zeros(296, np.float32), 0)
    # an MLP's policy names the observation shape it takes; the environment names its task
    policy = uqd_envs.genotype_policy(env, np.zeros((2, 296)))
    assert policy(np.zeros((2, 27))).shape == (2, 8)
    for observations in (np.zeros((2, 26)), np.zeros((3, 27)), np.zeros(27)):
        with pytest.raises(ValueError, match=r"27 values per genotype, shape \(2, 27\)"):
            policy(observations)
    with pytest.raises(ValueError, match=r"shape \(1, 27\), got shape \(1, 26\)"):
        uqd_envs.genotype_policy("ant-v0", np.zeros(296))(np.zeros(26))
    with pytest.raises(TypeError, match="a uqdbench Gymnasium environment, got int"):
        uqd_envs.genotype_policy(3, np.zeros(296))
    # a one-step task's policy is its genotype, which the environment evaluates
    genome = np.linspace(0.1, 0.9, 8)
    np.testing.assert_array_equal(
        uqd_envs.genotype_policy("arm-v0", genome)(None), genome.astype(np.float32)
    )


def test_the_arm_episode_scores_like_the_task():
    genome = np.linspace(0.1, 0.9, 8)
    clean = uqd_envs.make("arm-deterministic-v0").evaluate(
        genome[None], jax.random.split(jax.random.key(0), 1)
    )
    info, steps = _roll("UncertainArmDeterministic-v0", 0, lambda *_: genome, 1)
    assert steps == 1
    np.testing.assert_allclose(info["fitness"], clean[0][0], rtol=1e-6)
    np.testing.assert_allclose(info["descriptor"], clean[1][0], rtol=1e-6)


@pytest.mark.parametrize(
    ("env_id", "std"), [("UncertainArm-v0", 0.01), ("UncertainHexapod-v0", 0.05)]
)
def test_outcome_noise_comes_from_the_seeded_generator(env_id, std):
    env = gymnasium.make(env_id, episode_length=1)
    outcomes = []
    for seed in range(1500):
        env.reset(seed=seed)
        info = env.step(np.full(env.action_space.shape, 0.2))[4]
        outcomes.append([info["fitness"], *info["descriptor"]])
    outcomes = np.asarray(outcomes)
    # one genome, 1500 seeds: the spread is the declared noise (std within 6%, > 3 sd)
    np.testing.assert_allclose(outcomes.std(axis=0), std, rtol=0.06)
    env.reset(seed=7)
    first = env.step(np.full(env.action_space.shape, 0.2))[4]["fitness"]
    env.reset(seed=7)
    assert env.step(np.full(env.action_space.shape, 0.2))[4]["fitness"] == first


def test_bad_actions_are_refused():
    env = gymnasium.make("UncertainAnt-v0").unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"action must have shape \(8,\), got \(3,\)"):
        env.step(jnp.zeros(3))
    for shape in ((1, 8), (8, 1)):  # the right number of values, never reshaped silently
        with pytest.raises(ValueError, match=rf"got \({shape[0]}, {shape[1]}\)"):
            env.step(np.zeros(shape))
    with pytest.raises(RuntimeError, match="call reset"):
        gymnasium.make("UncertainWalker-v0").unwrapped.step(np.zeros(6))


@pytest.mark.parametrize("env_id", ENV_IDS)
@pytest.mark.parametrize("bad", [np.nan, np.inf])
def test_a_non_finite_action_is_refused_and_the_episode_goes_on(env_id, bad):
    env = gymnasium.make(env_id, disable_env_checker=True).unwrapped
    env.reset(seed=0)
    action = env.action_space.sample() * 0
    broken = action.copy()
    broken[1] = bad
    with pytest.raises(ValueError, match=r"action must be finite, but entries \[1\]"):
        env.step(broken)
    # the refused step changed nothing: the episode matches one that never saw it
    reference = gymnasium.make(env_id, disable_env_checker=True).unwrapped
    reference.reset(seed=0)
    for _ in range(3):
        obs, reward, terminated, truncated, _ = env.step(action)
        expected = reference.step(action)
        np.testing.assert_array_equal(obs, expected[0])
        assert (reward, terminated, truncated) == expected[1:4]
        if terminated or truncated:
            break


@pytest.mark.parametrize("vector", [False, True])
def test_an_action_beyond_the_action_space_steps_as_the_clipped_one(vector):
    # an action of 1e30 was stepped raw: MuJoCo clamps the controls, but the Ant's control cost
    # gave a reward of -4e60
    def make():
        if vector:
            return gymnasium.make_vec("UncertainAnt-v0", num_envs=2, episode_length=3)
        return gymnasium.make("UncertainAnt-v0", episode_length=3)

    raw_env, clipped_env = make(), make()
    space = raw_env.action_space
    inside = np.linspace(-0.9, 0.9, np.prod(space.shape)).reshape(space.shape)
    beyond = inside.copy()
    beyond.reshape(-1)[0::2], beyond.reshape(-1)[1::3] = 1e30, -1.5
    raw_env.reset(seed=4)
    clipped_env.reset(seed=4)
    for action in (beyond, inside):
        raw = raw_env.step(action)
        clipped = clipped_env.step(np.clip(action, space.low, space.high))
        np.testing.assert_array_equal(raw[0], clipped[0])
        np.testing.assert_array_equal(raw[1], clipped[1])
        assert np.all(np.abs(raw[1]) < 10)
    # an action inside the space is stepped as given, bit for bit
    single_space = raw_env.single_action_space if vector else space
    assert np.array_equal(clip_actions(inside, single_space), inside)
    raw_env.close()
    clipped_env.close()
