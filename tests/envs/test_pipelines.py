"""The Brax pipeline option: MJX solver limits and the MJX pipeline on every physics task.

(The Hexapod's standing still on MJX is checked beside MuJoCo C's, in one MJX episode program,
by ``test_mujoco_backend.py``'s open-loop agreement test.)
"""

import os

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest

import uqd_envs
from tests.envs.tasks import MJX_ANT_GROUP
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


@pytest.mark.xdist_group(MJX_ANT_GROUP)
def test_the_ant_stands_on_mjx():
    # the task, episode and batch of test_mujoco_backend.py's one-step agreement check, which
    # then shares this compiled MJX episode
    task = uqd_envs.make("ant-deterministic-v0", episode_length=1, pipeline="mjx")
    assert task.spec.backends == ("brax-mjx",) and task.options["pipeline"] == "mjx"
    fitness, descriptor = task.evaluate(
        jnp.zeros((16, 296)), jax.random.split(jax.random.key(0), 16)
    )
    np.testing.assert_array_equal(fitness, np.ones(16))  # survival 1 per step, no control cost
    np.testing.assert_allclose(descriptor, np.zeros((16, 2)), atol=1e-4)


def test_the_walker_runs_on_mjx():
    task = uqd_envs.make("walker-deterministic-v0", episode_length=20, pipeline="mjx")
    params = task.init_params(jax.random.key(0), 3)
    fitness, descriptor = task.evaluate(params, jax.random.split(jax.random.key(1), 3))
    assert np.isfinite(np.asarray(fitness)).all()
    assert ((np.asarray(descriptor) >= 0) & (np.asarray(descriptor) <= 1)).all()
    # the walker starts in the air and lands within 20 steps of 8 ms on some foot
    assert np.asarray(descriptor).max() > 0


def test_unsupported_hexapod_pipelines_are_refused():
    for pipeline in ("positional", "generalized"):
        with pytest.raises(ValueError, match="the Hexapod supports the pipelines"):
            uqd_envs.make("hexapod-v0", pipeline=pipeline)


def test_brax_accepts_mujoco_models_without_geom_solmix():
    # MuJoCo 4.1 dropped MjModel.geom_solmix, which Brax 0.14's validate_model reads: every
    # Brax task failed to load with an AttributeError
    model = mujoco.MjModel.from_xml_path(os.fspath(hexapod.HEXAPOD_XML))

    class WithoutSolmix:  # the model as MuJoCo 4.1 gives it, whatever MuJoCo is installed
        def __getattr__(self, name):
            if name == "geom_solmix":
                raise AttributeError(name)
            return getattr(model, name)

    mjcf = brax_backend._brax_mjcf()
    mjcf.validate_model(WithoutSolmix())  # no AttributeError: there is nothing uneven to refuse
    assert brax_backend._brax_mjcf().validate_model is mjcf.validate_model  # wrapped once
    if hasattr(model, "geom_solmix"):  # an older MuJoCo: Brax's own check still refuses
        uneven = mujoco.MjModel.from_xml_path(os.fspath(hexapod.HEXAPOD_XML))
        uneven.geom_solmix[0] = 0.5
        with pytest.raises(NotImplementedError, match="geom_solmix"):
            mjcf.validate_model(uneven)
