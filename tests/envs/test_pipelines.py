"""The Brax pipeline option: MJX solver limits and the MJX pipeline on every physics task."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uqd_envs
from uqd_envs.backends import brax as brax_backend
from uqd_envs.tasks import hexapod


@pytest.mark.parametrize("name", ["walker2d", "ant"])
def test_mjx_environments_get_the_solver_limits(name):
    env = brax_backend.make_env(name, "mjx")
    assert (int(env.sys.opt.iterations), int(env.sys.opt.ls_iterations)) == (1, 4)
    assert int(brax_backend.make_env(name, "spring").sys.opt.iterations) != 1


def test_our_models_keep_their_own_solver_settings():
    # the Hexapod declares 4 iterations and 8 line-search steps; with Brax's Ant limits (1, 4)
    # MJX under-resolves its foot contacts and gaits drift far from MuJoCo C's
    for pipeline in ("mjx", "spring"):
        system = brax_backend.load_system(hexapod.HEXAPOD_XML, pipeline)
        assert (int(system.opt.iterations), int(system.opt.ls_iterations)) == (4, 8)


def test_the_ant_stands_on_mjx():
    task = uqd_envs.make("ant-deterministic-v0", episode_length=5, pipeline="mjx")
    assert task.spec.backends == ("brax-mjx",) and task.options["pipeline"] == "mjx"
    fitness, descriptor = task.evaluate(jnp.zeros((2, 296)), jax.random.split(jax.random.key(0), 2))
    np.testing.assert_array_equal(fitness, [5.0, 5.0])  # survival 1 per step, no control cost
    np.testing.assert_allclose(descriptor, np.zeros((2, 2)), atol=1e-4)


def test_the_walker_runs_on_mjx():
    task = uqd_envs.make("walker-deterministic-v0", episode_length=20, pipeline="mjx")
    params = task.init_params(jax.random.key(0), 3)
    fitness, descriptor = task.evaluate(params, jax.random.split(jax.random.key(1), 3))
    assert np.isfinite(np.asarray(fitness)).all()
    assert ((np.asarray(descriptor) >= 0) & (np.asarray(descriptor) <= 1)).all()
    # the walker starts in the air and lands within 20 steps of 8 ms on some foot
    assert np.asarray(descriptor).max() > 0


def test_the_hexapod_stands_still_on_mjx():
    task = uqd_envs.make("hexapod-deterministic-v0", episode_length=25, pipeline="mjx")
    _, descriptor = task.evaluate(jnp.zeros((1, 36)), jax.random.split(jax.random.key(0), 1))
    assert np.hypot(*np.asarray(descriptor[0])) < 0.01


def test_unsupported_hexapod_pipelines_are_refused():
    for pipeline in ("positional", "generalized"):
        with pytest.raises(ValueError, match="the Hexapod supports the pipelines"):
            uqd_envs.make("hexapod-v0", pipeline=pipeline)
