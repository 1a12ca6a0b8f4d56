"""Registry-generated task tests: their short episodes, and one xdist worker per physics model."""

import pytest

import uqd_envs
from uqd_envs import _validation

SHORT_EPISODE = 10
"""Control steps of a physics task in the registry-generated tests (conformance, runner)."""

MJX_ANT_GROUP = "mjx-ant-deterministic-one-step"
"""The xdist group of the tests that run the deterministic Ant on MJX for one step, batch 16.

They share that compiled episode: ``test_mujoco_backend.py``'s agreement with MuJoCo C and
``test_pipelines.py``'s Ant standing still.
"""


def backends(task_id: str) -> tuple[str, ...]:
    """The backends a registered task offers, its default first (none: a task of one backend).

    A task whose factory takes a ``backend`` option runs on each of
    :data:`uqd_envs._validation.BACKENDS`.
    """
    if "backend" in uqd_envs.registry.entry(task_id).option_names:
        return _validation.BACKENDS
    return ()


def task_group(task_id: str) -> list:
    """The xdist group mark of a physics task's tests on its default backend (else none).

    One group per physics model (per factory: the Walker's, the Ant's, the Hexapod's), so that
    its tasks' tests run in one process. The conformance check and the runner test of a task at
    :data:`SHORT_EPISODE` steps share one task object (:func:`uqd_envs.make` hands out the same
    one for the same options), and so its compiled episode programs; a noisy and a
    deterministic variant with the same simulation (the Hexapod's) compile one program, which
    the second finds in the run's compilation cache. About 6 s less per task on 2 cores. A
    one-step task's tests share no program (the runner fuses the evaluation into the
    algorithm's generation), so they are left to the load balancing.
    """
    group = physics_group(task_id)
    return [] if group is None else [pytest.mark.xdist_group(group)]


def physics_group(task_id: str) -> str | None:
    """The name of the xdist group of a physics task's model (``None`` for a one-step task)."""
    if uqd_envs.get_spec(task_id).episode_length is None:
        return None
    return f"physics-{uqd_envs.registry.entry(task_id).factory.__name__}"


def unchecked_evaluation(task, params, keys):
    """``task.evaluate`` of a staged task through its public stages, without its input checks.

    For the tests that feed NaN genes to the simulation (``evaluate`` refuses them up front): the
    simulation is the task's own compiled program, shared with its other tests.
    """
    simulated, simulation_keys, outcome_keys = task.simulation_inputs(params, keys)
    fitness, descriptor = task.simulate_stage(simulated, simulation_keys)
    return task.apply_outcome_noise(outcome_keys, params, fitness, descriptor)
