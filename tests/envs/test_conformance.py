"""Conformance checks generated from the registry: every registered task is checked."""

import dataclasses
import os
import subprocess
import sys

import jax
import jax.numpy as jnp
import pytest

import uqd_envs
from tests.envs.tasks import SHORT_EPISODE, backends, physics_group, task_group
from uqd_envs import noise
from uqd_envs.task import Task
from uqd_envs.testing import check_task


@pytest.mark.parametrize(
    "task_id", [pytest.param(t, marks=task_group(t)) for t in uqd_envs.list_tasks()]
)
def test_every_registered_task_conforms(task_id):
    spec = uqd_envs.get_spec(task_id)
    if spec.episode_length is None:
        check_task(uqd_envs.make(task_id))
    else:  # on short episodes, batch invariance at the check's batch size only, bit for bit
        # a batch of one would compile the episode a second time (as long as the rest of the
        # check) to other kernels, whose float32 differences physics integrates: 1e-4 apart
        task = uqd_envs.make(task_id, episode_length=SHORT_EPISODE)
        check_task(task, rtol=0, atol=0, batch_of_one=False)


def _other_backends():
    for task_id in uqd_envs.list_tasks():
        for backend in backends(task_id)[1:]:
            yield pytest.param(task_id, backend, id=f"{task_id}-{backend}")


@pytest.mark.parametrize(("task_id", "backend"), list(_other_backends()))
def test_every_registered_task_conforms_on_its_other_backends(task_id, backend):
    # MuJoCo C steps each simulation alone, whatever the batch: bit for bit, a batch of one
    # included (host episodes compile nothing)
    task = uqd_envs.make(task_id, episode_length=SHORT_EPISODE, backend=backend, threads=2)
    assert task.spec.backends[0] == backend
    check_task(task, rtol=0, atol=0)


def _arm_like(simulate, **spec_changes):
    spec = dataclasses.replace(uqd_envs.get_spec("arm-v0"), **spec_changes)
    return Task(spec, simulate)


def _arm(params, keys):
    del keys
    from uqd_envs.tasks.arm import arm_kinematics

    return arm_kinematics(params)


def test_check_task_accepts_a_hand_wrapped_task():
    check_task(_arm_like(_arm))


def test_check_task_catches_a_task_that_ignores_its_keys():
    # declares Gaussian noise but draws it from a fixed key: the sample never changes
    class FixedKeyNoise(noise.AdditiveGaussian):
        def perturb_outcome(self, key, params, fitness, descriptor):
            return super().perturb_outcome(jax.random.key(0), params, fitness, descriptor)

    task = _arm_like(_arm, noise=FixedKeyNoise(0.01, 0.01))
    with pytest.raises(AssertionError, match="changed with the keys"):
        check_task(task)


def test_check_task_catches_batch_dependence():
    def leaky(params, keys):
        fitness, descriptor = _arm(params, keys)
        return fitness + jnp.mean(params), descriptor  # depends on the rest of the batch

    with pytest.raises(AssertionError, match="batch invariance"):
        check_task(_arm_like(leaky, noise=noise.NoNoise(), fitness_bounds=(-1.0, 1.0)))


def test_check_task_catches_position_dependence_at_its_batch_size():
    def by_position(params, keys):
        fitness, descriptor = _arm(params, keys)
        return fitness - 1e-3 * jnp.arange(params.shape[0]), descriptor

    with pytest.raises(AssertionError, match="individual 0 at position 15 among other"):
        check_task(_arm_like(by_position, noise=noise.NoNoise()), batch_of_one=False)


def test_check_task_evaluates_a_batch_of_one_unless_told_not_to():
    def alone_differs(params, keys):
        fitness, descriptor = _arm(params, keys)
        return (fitness - 0.5 if params.shape[0] == 1 else fitness), descriptor

    task = _arm_like(alone_differs, noise=noise.NoNoise())
    with pytest.raises(AssertionError, match="individual 0 alone gave"):
        check_task(task)
    check_task(task, batch_of_one=False)


def test_check_task_catches_undeclared_descriptor_range():
    def shifted(params, keys):
        fitness, descriptor = _arm(params, keys)
        return fitness, descriptor + 2.0

    with pytest.raises(AssertionError, match="descriptors left the declared box"):
        check_task(_arm_like(shifted, noise=noise.NoNoise()))


def test_check_task_catches_hidden_state_on_a_host_task():
    calls = []

    def stateful(params, keys):
        calls.append(1)
        fitness, descriptor = _arm(params, keys)
        return fitness - 1e-3 * len(calls), descriptor  # drifts from call to call

    task = _arm_like(stateful, jittable=False, noise=noise.NoNoise())
    with pytest.raises(AssertionError, match=r"(give|gave) different samples"):
        check_task(task)


def test_check_task_passes_a_pure_host_task():
    check_task(_arm_like(_arm, jittable=False))


def test_check_task_catches_retracing():
    task = _arm_like(_arm)
    original = task._traced_evaluate

    def always_new(params, keys):
        # a different jitted function every call: every call traces again
        return jax.jit(lambda p, k: original(p, k))(params, keys)

    task._jitted_evaluate = always_new
    with pytest.raises(AssertionError, match="traced"):
        check_task(task)


def test_check_task_rejects_non_tasks():
    with pytest.raises(TypeError, match="task must be a uqd_envs Task"):
        check_task("arm-v0")
    with pytest.raises(TypeError, match="batch_of_one must be a bool, got 'no'"):
        check_task(_arm_like(_arm), batch_of_one="no")


def test_check_task_catches_a_task_that_evaluates_genes_beyond_its_bounds():
    def linear(params, keys):  # no clipping of its own
        del keys
        return jnp.mean(params, axis=1), jnp.clip(params[:, :2], 0.0, 1.0)

    task = _arm_like(linear, noise=noise.NoNoise(), fitness_bounds=(0.0, 1.0))
    check_task(task)  # the task core clips
    task.clip_params = lambda params: params  # as before every evaluation clipped
    task._jitted_evaluate = jax.jit(task._traced_evaluate)
    with pytest.raises(AssertionError, match="did not evaluate as the clipped genotypes"):
        check_task(task)


@pytest.mark.parametrize("jittable", [True, False])
def test_a_simulator_output_of_another_shape_is_refused_never_broadcast(jittable):
    # a (B, 1) descriptor for a 2-D spec was broadcast into two equal columns, and passed
    def one_column(params, keys):
        fitness, descriptor = _arm(params, keys)
        return fitness, descriptor[:, :1]

    task = _arm_like(one_column, noise=noise.NoNoise(), jittable=jittable)
    with pytest.raises(AssertionError, match=r"shapes \(\(16,\), \(16, 1\)\) for 16 genotypes"):
        check_task(task)
    params = task.random_params(jax.random.key(0), 4)
    with pytest.raises(ValueError, match=r"descriptor of shape \(4, 1\) .* descriptor \(4, 2\)"):
        task.evaluate(params, jax.random.split(jax.random.key(1), 4))

    def fitness_column(params, keys):
        fitness, descriptor = _arm(params, keys)
        return fitness[:, None], descriptor

    task = _arm_like(fitness_column, noise=noise.NoNoise(), jittable=jittable)
    with pytest.raises(ValueError, match=r"fitness of shape \(4, 1\)"):
        task.evaluate(params, jax.random.split(jax.random.key(1), 4))


_AT_DEFAULT_XLA = """
import os, sys
assert "XLA_FLAGS" not in os.environ, os.environ["XLA_FLAGS"]
import jax
jax.config.update("jax_debug_key_reuse", True)
import uqd_envs
from uqd_envs.spec import BATCH_INVARIANCE_STEPS
from uqd_envs.testing import check_task
for task_id in sys.argv[1:]:
    episodic = uqd_envs.get_spec(task_id).episode_length is not None
    options = {"episode_length": BATCH_INVARIANCE_STEPS} if episodic else {}
    check_task(uqd_envs.make(task_id, **options))  # the declared tolerances, a batch of one too
    print("conforms", task_id, flush=True)
"""


def _groups_at_default_xla():
    groups: dict[str, list[str]] = {}
    for task_id in uqd_envs.list_tasks():
        groups.setdefault(physics_group(task_id) or "one-step", []).append(task_id)
    return [pytest.param(ids, id=name) for name, ids in groups.items()]


@pytest.mark.parametrize("task_ids", _groups_at_default_xla())
def test_every_registered_task_conforms_at_the_default_xla_settings(task_ids):
    # the suite compiles at XLA optimisation level 0 (tests/conftest.py): users get the default
    # level, whose programs round differently (the Ant at 20 steps failed its own batch
    # invariance there, 4.766872 alone against 4.766804 in the batch, with the checker's old
    # 1e-5 tolerance). One child per physics model (its noisy and deterministic tasks), one for
    # every one-step task, at the declared tolerances and the checks' longest episodes
    env = {k: v for k, v in os.environ.items() if k != "XLA_FLAGS"}
    out = subprocess.run(
        [sys.executable, "-c", _AT_DEFAULT_XLA, *task_ids],
        capture_output=True,
        text=True,
        env=env,
        timeout=900,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert out.stdout.split() == [word for t in task_ids for word in ("conforms", t)]


def test_check_task_holds_a_task_to_its_declared_batch_invariance_tolerance():
    def alone_rounds_otherwise(params, keys):  # as XLA's program for a batch of one may
        fitness, descriptor = _arm(params, keys)
        return (fitness + 1e-4 if params.shape[0] == 1 else fitness), descriptor

    exact = _arm_like(alone_rounds_otherwise, noise=noise.NoNoise())
    assert exact.spec.batch_invariance_rtol == exact.spec.batch_invariance_atol == 0.0
    with pytest.raises(AssertionError, match="individual 0 alone gave"):
        check_task(exact)  # bit for bit, as every one-step task declares
    declared = _arm_like(alone_rounds_otherwise, noise=noise.NoNoise(), batch_invariance_atol=2e-4)
    check_task(declared)
    with pytest.raises(AssertionError, match="individual 0 alone gave"):
        check_task(declared, atol=5e-5)  # the caller's tolerance wins
    # a long episode's failure says for which episodes the tolerance is declared (a 250-step
    # Ant failed and blamed the task)
    long = _arm_like(
        alone_rounds_otherwise,
        noise=noise.NoNoise(),
        batch_invariance_atol=5e-5,
        episode_length=250,
    )
    with pytest.raises(AssertionError, match=r"declared for episodes of at most 20 steps, and"):
        check_task(long)
    with pytest.raises(ValueError, match="batch_invariance_rtol must be finite and >= 0"):
        _arm_like(_arm, batch_invariance_rtol=-1.0)
