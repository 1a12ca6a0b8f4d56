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
from uqd_envs.gymnasium_envs import ENV_IDS, episode_seeds
from uqd_envs.tasks.ant import ANT_POLICY
from uqd_envs.tasks.hexapod import hexapod_targets
from uqd_envs.tasks.walker import WALKER_POLICY


def test_every_task_has_a_noisy_and_a_deterministic_environment():
    assert len(ENV_IDS) == 2 * 11  # the Arm, three physics tasks and seven synthetic ones
    assert all(env_id in gymnasium.registry for env_id in ENV_IDS)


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
    ("env_id", "task_id", "policy"),
    [
        ("UncertainAnt-v0", "ant-v0", ANT_POLICY),
        ("UncertainWalker-v0", "walker-v0", WALKER_POLICY),
    ],
)
def test_an_environment_episode_is_the_backend_evaluation_of_its_key(env_id, task_id, policy):
    length = 40
    task = uqd_envs.make(task_id, episode_length=length, backend="mujoco")
    params = task.init_params(jax.random.key(0), 4)
    keys = jax.random.split(jax.random.key(1), 4)
    fitness, descriptor = task.evaluate(params, keys)
    for i, seed in enumerate(episode_seeds(keys)):
        act = policy.batch_on_host(np.asarray(params[i : i + 1]))
        info, _ = _roll(env_id, seed, lambda _, obs, act=act: act(obs[None])[0], length)
        assert np.float32(info["fitness"]) == fitness[i]
        np.testing.assert_array_equal(np.float32(info["descriptor"]), descriptor[i])


def test_a_hexapod_episode_is_the_backend_evaluation():
    length = 30
    task = uqd_envs.make("hexapod-deterministic-v0", episode_length=length, backend="mujoco")
    genomes = jax.random.uniform(jax.random.key(0), (2, 36))
    fitness, descriptor = task.evaluate(genomes, jax.random.split(jax.random.key(1), 2))
    tables = np.asarray(hexapod_targets(genomes), np.float64)
    for i in range(2):
        info, steps = _roll(
            "UncertainHexapodDeterministic-v0",
            0,
            lambda t, _, i=i: tables[i, (2 * t) % 100],
            length,
        )
        assert steps == length  # the Hexapod never terminates early
        assert np.float32(info["fitness"]) == fitness[i]
        np.testing.assert_array_equal(np.float32(info["descriptor"]), descriptor[i])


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
    with pytest.raises(ValueError, match="action must have 8 values"):
        env.step(jnp.zeros(3))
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
