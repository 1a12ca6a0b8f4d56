"""The native vector environments: exactly Gymnasium's SyncVectorEnv of the single environments.

Gymnasium ships no checker for third-party vector environments; its own vector tests
(``tests/vector/test_vector_env.py``, ``test_autoreset_mode.py``) compare implementations step
by step with ``gymnasium.utils.env_checker.data_equivalence``, and so do these, with
``exact=True``: every environment, every autoreset mode, across autoresets.
"""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import data_equivalence
from gymnasium.vector import AutoresetMode
from gymnasium.vector.utils import batch_space

from uqd_envs.gymnasium.envs import ENV_IDS
from uqd_envs.gymnasium.vector import UncertainVectorEnv

pytestmark = pytest.mark.filterwarnings("ignore:.*maximum and minimum values are equal")

NUM_ENVS = 3
SHORT = {"Ant": 4, "Walker": 6, "Hexapod": 3}
"""Episode lengths short enough for several autoresets in a few steps."""


def _options(env_id: str) -> dict:
    for name, length in SHORT.items():
        if env_id.startswith(f"Uncertain{name}"):
            return {"episode_length": length}
    return {}


def _pair(env_id, mode, **native_options):
    options = _options(env_id)
    native = gymnasium.make_vec(
        env_id,
        num_envs=NUM_ENVS,
        vectorization_mode="vector_entry_point",
        autoreset_mode=mode,
        **native_options,
        **options,
    )
    sync = gymnasium.make_vec(
        env_id,
        num_envs=NUM_ENVS,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": mode},
        **options,
    )
    return native, sync


def _same(a, b, what):
    assert data_equivalence(a, b, exact=True), f"{what} differ:\n{a}\n{b}"


@pytest.mark.parametrize("mode", list(AutoresetMode), ids=lambda m: m.name)
@pytest.mark.parametrize("env_id", ENV_IDS)
def test_the_vector_env_is_the_sync_vector_env_of_single_envs(env_id, mode):
    threads = {"threads": 2} if _options(env_id) else {}  # any thread count gives the same bits
    native, sync = _pair(env_id, mode, **threads)
    assert isinstance(native.unwrapped, UncertainVectorEnv)
    assert native.metadata["autoreset_mode"] == mode
    assert native.single_observation_space == sync.single_observation_space
    assert native.single_action_space == sync.single_action_space
    assert native.observation_space == batch_space(native.single_observation_space, NUM_ENVS)
    assert native.action_space == batch_space(native.single_action_space, NUM_ENVS)
    _same(native.reset(seed=11), sync.reset(seed=11), "reset")
    space = native.single_action_space
    rng = np.random.default_rng(0)
    ended = 0
    for t in range(10):
        actions = rng.uniform(space.low, space.high, (NUM_ENVS, *space.shape)).astype(np.float32)
        out, expected = native.step(actions), sync.step(actions)
        for name, a, b in zip(
            ("obs", "reward", "term", "trunc", "info"), out, expected, strict=True
        ):
            _same(a, b, f"step {t} {name}")
        done = out[2] | out[3]
        ended += int(done.sum())
        if mode == AutoresetMode.DISABLED and done.any():
            mask = {"reset_mask": done.copy()}
            _same(native.reset(options=mask), sync.reset(options=dict(mask)), "masked reset")
        if t == 6:  # a reseed mid-run: one environment keeps its generator
            seeds = [3, None, 4]
            _same(native.reset(seed=seeds), sync.reset(seed=list(seeds)), "reseed")
    assert ended >= NUM_ENVS  # the autoresets were exercised
    native.close()
    sync.close()


@pytest.mark.parametrize("env_id", ["UncertainAnt-v0", "UncertainArm-v0", "UncertainSphere-v0"])
def test_a_closed_env_steps_only_after_a_reset_and_then_as_a_new_one(env_id):
    # one of each batch: physics, the Arm's and a one-shot task's
    options = _options(env_id)
    fresh = gymnasium.make_vec(env_id, num_envs=NUM_ENVS, **options)
    closed = gymnasium.make_vec(env_id, num_envs=NUM_ENVS, **options)
    single = gymnasium.make(env_id, **options)
    actions = np.stack([closed.single_action_space.sample() for _ in range(NUM_ENVS)])
    closed.reset(seed=5)
    closed.step(actions)
    closed.close()
    single.reset(seed=5)
    single.close()
    # it says so (it said "call reset() before step()", as before a first reset)
    with pytest.raises(RuntimeError, match=r"VectorEnv is closed \(close\(\) was called\): reset"):
        closed.step(actions)
    with pytest.raises(RuntimeError, match=r"Env is closed \(close\(\) was called\): reset"):
        single.step(actions[0])
    never_reset = gymnasium.make_vec(env_id, num_envs=NUM_ENVS, **options)
    with pytest.raises(RuntimeError, match=r"call reset\(\) before step\(\)"):
        never_reset.step(actions)
    never_reset.close()
    with pytest.raises(RuntimeError, match=r"reset\(\) every environment"):
        closed.reset(options={"reset_mask": np.array([True] + [False] * (NUM_ENVS - 1))})
    _same(closed.reset(seed=7), fresh.reset(seed=7), "reset after close")
    _same(closed.step(actions), fresh.step(actions), "step after close")
    fresh.close()
    closed.close()


def test_make_vec_uses_the_native_vector_env_by_default_and_it_renders():
    env = gymnasium.make_vec(
        "UncertainAnt-v0", num_envs=4, threads=1, render_mode="rgb_array", render_envs=2
    )
    assert isinstance(env.unwrapped, UncertainVectorEnv)
    assert env.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP  # Gymnasium's default
    env.reset(seed=0)
    frames = env.render()
    assert len(frames) == 2
    assert all(f.dtype == np.uint8 and f.shape == (240, 320, 3) and f.std() > 0 for f in frames)
    single = gymnasium.make("UncertainAnt-v0", render_mode="rgb_array")
    single.reset(seed=1)
    np.testing.assert_array_equal(frames[1], single.render())  # environment 1 had seed 1
    single.close()
    env.close()


def test_the_episodes_end_in_the_vector_info_with_their_masks():
    env = gymnasium.make_vec(
        "UncertainHexapodDeterministic-v0", num_envs=2, episode_length=2, threads=1
    )
    _, info = env.reset(seed=0)
    assert set(info) == {"state_descriptor", "_state_descriptor"}
    env.step(np.zeros((2, 18)))
    _, reward, _, truncated, info = env.step(np.zeros((2, 18)))
    assert truncated.all() and set(info) >= {"fitness", "_fitness", "descriptor", "_descriptor"}
    assert info["_fitness"].all() and info["fitness"].shape == (2,)
    # next step: both reset (NEXT_STEP), reward 0, the reset's info only
    _, reward, terminated, truncated, info = env.step(np.zeros((2, 18)))
    assert not reward.any() and not (terminated | truncated).any() and "fitness" not in info


def test_bad_vector_inputs_name_what_was_expected():
    def make(**options):
        return gymnasium.make_vec("UncertainAntDeterministic-v0", num_envs=2, threads=1, **options)

    with pytest.raises(ValueError, match="autoreset_mode must be one of"):
        make(autoreset_mode="sometimes")
    with pytest.raises(ValueError, match="render_envs must be at most num_envs=2"):
        make(render_envs=3)
    with pytest.raises(ValueError, match="num_envs must be a positive int"):
        gymnasium.make_vec("UncertainArm-v0", num_envs=0, vectorization_mode="vector_entry_point")
    env = make(autoreset_mode=AutoresetMode.DISABLED, episode_length=1)
    with pytest.raises(RuntimeError, match="call reset"):
        env.step(np.zeros((2, 8)))
    with pytest.raises(ValueError, match="seed must be None, an int or a list of num_envs=2"):
        env.reset(seed=[1, 2, 3])
    env.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must have shape \(2, 8\), got \(8,\)"):
        env.step(np.zeros(8))
    bad = np.zeros((2, 8))
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match=r"action must be finite, but entries \[10\]"):
        env.step(bad)
    env.step(np.zeros((2, 8)))  # the refused step moved nothing: this one ends the episodes
    with pytest.raises(RuntimeError, match=r"environments \[0, 1\] ended"):
        env.step(np.zeros((2, 8)))
    with pytest.raises(TypeError, match="reset_mask'] must be a numpy bool array"):
        env.reset(options={"reset_mask": [True, False]})
    with pytest.raises(ValueError, match="at least one environment"):
        env.reset(options={"reset_mask": np.zeros(2, bool)})
    env.reset(options={"reset_mask": np.array([True, True])})
    env.step(np.zeros((2, 8)))


def test_gymnasiums_vector_wrappers_and_autoreset_values_apply():
    # Gymnasium's own vector tests: the mode may be given by its value (test_autoreset_metadata)
    env = gymnasium.make_vec(
        "UncertainArm-v0",
        num_envs=2,
        vectorization_mode="vector_entry_point",
        autoreset_mode="SameStep",
    )
    assert env.metadata["autoreset_mode"] == AutoresetMode.SAME_STEP
    # and the vector wrappers run on it as on SyncVectorEnv: the episode statistics agree
    from gymnasium.wrappers.vector import RecordEpisodeStatistics

    native, sync = (
        RecordEpisodeStatistics(env)
        for env in _pair("UncertainWalkerDeterministic-v0", AutoresetMode.NEXT_STEP, threads=1)
    )
    native.reset(seed=2)
    sync.reset(seed=2)
    episodes = 0
    for _ in range(14):
        action = np.full((NUM_ENVS, 6), 0.3)
        info, expected = native.step(action)[4], sync.step(action)[4]
        if "episode" in info:
            episodes += int(info["_episode"].sum())
            for key in ("r", "l"):
                _same(info["episode"][key], expected["episode"][key], f"episode {key}")
    assert episodes >= NUM_ENVS


def _blow_up(envs, row: int, velocity: float = np.nan) -> None:
    """Gives environment ``row``'s simulation a first velocity ``velocity`` (white-box).

    MuJoCo's automatic reset is off: with NaN, the next step's state is NaN, as after any
    blow-up.
    """
    batch = envs.unwrapped._batch
    state = batch.states[row].copy()
    state[batch.simulator.qvel.start] = velocity
    batch.simulator.load(state[None], np.array([row], np.int32))
    batch.states[row] = state


@pytest.mark.parametrize("env_id", [i for i in ENV_IDS if _options(i) and "Determ" not in i])
def test_a_blown_up_simulation_ends_its_episode_invalid_and_leaves_the_others_alone(
    env_id, tmp_path, monkeypatch
):
    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to ./MUJOCO_LOG.TXT
    blown, clean = (
        gymnasium.make_vec(env_id, NUM_ENVS, vectorization_mode="vector_entry_point", threads=1)
        for _ in range(2)
    )
    blown.reset(seed=5)
    clean.reset(seed=5)
    _blow_up(blown, 1)
    actions = np.zeros((NUM_ENVS, *blown.single_action_space.shape), np.float32)
    obs, reward, terminated, truncated, info = blown.step(actions)
    expected = clean.step(actions)
    # the blown-up episode ends, invalid, with a finite observation and a zero reward
    assert terminated[1] and not truncated[1] and reward[1] == 0.0
    assert np.isfinite(obs[1]).all() and obs[1].dtype == np.float32
    assert info["_fitness"][1] and np.isnan(info["fitness"][1])
    assert np.isnan(info["descriptor"][1]).all()
    assert "QVEL" in (tmp_path / "MUJOCO_LOG.TXT").read_text()  # MuJoCo saw it diverge
    # the other environments are those of a clean run
    others = [0, 2]
    for got, want in zip((obs, reward, terminated, truncated), expected[:4], strict=True):
        np.testing.assert_array_equal(got[others], want[others])
    np.testing.assert_array_equal(
        info["state_descriptor"][others], expected[4]["state_descriptor"][others]
    )
    assert not info["_fitness"][others].any()
    # the next step starts a new episode there (NEXT_STEP), a finite one
    obs, reward, terminated, _, info = blown.step(actions)
    assert np.isfinite(obs).all() and reward[1] == 0.0 and not terminated[1]
    obs, reward, *_ = blown.step(actions)
    assert np.isfinite(obs[1]).all() and np.isfinite(reward[1])


def test_a_state_beyond_float32s_range_shows_as_its_extremes_and_runs_on(tmp_path, monkeypatch):
    import warnings

    monkeypatch.chdir(tmp_path)  # MuJoCo appends its warning to ./MUJOCO_LOG.TXT
    envs = gymnasium.make_vec("UncertainAnt-v0", 2, vectorization_mode="vector_entry_point")
    envs.reset(seed=0)
    _blow_up(envs, 1, velocity=1e200)  # finite: the Ant slides along x at 1e200 m/s
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no overflow in the float32 cast
        obs, reward, terminated, *_ = envs.step(np.zeros((2, 8), np.float32))
    assert np.isfinite(obs).all() and obs[1].max() == np.finfo(np.float32).max
    # the state is finite, so the episode goes on (as the task scores it), and the others too
    assert not terminated.any() and np.isfinite(reward).all()
    assert np.abs(obs[0]).max() < 100


def test_next_step_ignores_a_resetting_environments_action_but_refuses_a_stepping_ones_nan():
    env = gymnasium.make_vec(
        "UncertainWalkerDeterministic-v0",
        2,
        vectorization_mode="vector_entry_point",
        episode_length=2,
        threads=1,
    )
    zeros = np.zeros((2, 6))
    env.reset(seed=0)
    env.step(zeros)
    env.reset(options={"reset_mask": np.array([True, False])})  # environment 0 starts again
    truncated = env.step(zeros)[3]
    assert truncated.tolist() == [False, True]  # environment 1 resets at the next step
    bad = zeros.copy()
    bad[0, 3] = np.nan
    with pytest.raises(ValueError, match=r"action must be finite, but entries \[3\]"):
        env.step(bad)  # environment 0 steps
    bad = zeros.copy()
    bad[1, 3] = np.nan
    obs, reward, terminated, truncated, _ = env.step(bad)  # environment 1 resets: ignored
    assert np.isfinite(obs).all() and reward[1] == 0.0
    assert truncated.tolist() == [True, False] and not terminated.any()


def test_an_unknown_option_is_named_with_the_options_an_environment_takes():
    with pytest.raises(TypeError, match=r"UncertainAntEnv takes the options deterministic, "):
        gymnasium.make("UncertainAnt-v0", bogus=1)
    message = (
        r"UncertainAntVectorEnv takes the options autoreset_mode, deterministic, "
        r"episode_length, render_envs, render_mode, threads; got unknown \['bogus', 'thread'\]"
    )
    with pytest.raises(TypeError, match=message):
        gymnasium.make_vec(
            "UncertainAnt-v0", 2, vectorization_mode="vector_entry_point", bogus=1, thread=2
        )
    with pytest.raises(TypeError, match=r"UncertainArmVectorEnv .*got unknown \['threads'\]"):
        gymnasium.make_vec("UncertainArm-v0", 2, vectorization_mode="vector_entry_point", threads=2)


def test_a_reset_refuses_an_unknown_option_and_a_bad_seed_changes_no_generator():
    single = gymnasium.make("UncertainAntDeterministic-v0", episode_length=3)
    message = r"UncertainAntEnv.reset takes no options; got unknown \['reset_mask'\]"
    with pytest.raises(ValueError, match=message):
        single.reset(seed=0, options={"reset_mask": np.ones(1, bool)})
    single.reset(seed=0, options={})  # what Gymnasium's SyncVectorEnv passes on
    with pytest.raises(TypeError, match="options must be a dict or None, got list"):
        single.reset(options=["reset_mask"])
    env, twin = (
        gymnasium.make_vec("UncertainAnt-v0", 3, vectorization_mode="vector_entry_point", threads=1)
        for _ in range(2)
    )
    env.reset(seed=[5, 6, 7])
    twin.reset(seed=[5, 6, 7])
    message = r"UncertainAntVectorEnv.reset takes the options \['reset_mask'\]; got unknown"
    with pytest.raises(ValueError, match=message + r" \['reset_masks'\]"):
        env.reset(options={"reset_masks": np.array([True, False, True])})
    with pytest.raises(gymnasium.error.Error, match="Seed must be greater or equal to zero"):
        env.reset(seed=[1, 2, -3])
    # the refused resets drew nothing and replaced no generator: the next reset's noise
    # continues the streams of seeds 5, 6 and 7, as the twin's does
    observations, _ = env.reset()
    expected, _ = twin.reset()
    np.testing.assert_array_equal(observations, expected)
