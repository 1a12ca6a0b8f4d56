"""Every registered task on every backend it offers runs under the runner, with the real backends.

Generated from the task registry: a task whose factory takes a ``backend`` option is run on each
of :data:`uqd_envs._validation.BACKENDS`, the others on their one backend. Each pair runs one
single-depth algorithm (MAP-Elites) and one deep one (Deep-Grid) for two generations on short
episodes, through the same task object, so that the two share its compiled simulation (and, on
the default backend, with the task's conformance check: see :mod:`tests.envs.tasks`).

Every task runs the staged loop, the physics tasks' default. The tasks without an episode (the
Arm and its variants, the direct mappings, Sphere and Rastrigin) would fuse by default, which
compiles each algorithm's whole segment once per task (two thirds of these runs' time); staged,
they share the algorithms' ``ask`` and ``tell`` programs and compile only their own evaluation.
The fused loop is run on the Arm by every algorithm in ``test_algorithms.py``, which also checks,
for two of them, that both loops give the same run.
"""

import jax
import numpy as np
import pytest

import uqd_algos
import uqd_envs
from tests.envs.tasks import SHORT_EPISODE, backends, task_group
from uqd_envs import _validation

# every request, initial population and re-evaluation is a batch of 16 (16 cells, M = 1), the
# conformance check's batch: a physics task's runs then compile one simulation program
SETTINGS = dict(log_every=1, num_reevals=1, num_cells=16, progress=False)
SAMPLING_SIZE = 16
GENERATIONS = 2


def _pairs():
    for task_id in uqd_envs.list_tasks():
        offered = backends(task_id)
        for backend in offered:
            # on the default backend, in the worker of the task's conformance check, whose
            # compiled episodes it shares
            marks = task_group(task_id) if backend == offered[0] else []
            yield pytest.param(task_id, backend, id=f"{task_id}-{backend}", marks=marks)
        if not offered:
            yield pytest.param(task_id, None, id=task_id)


@pytest.mark.parametrize(("task_id", "backend"), list(_pairs()))
def test_single_depth_and_deep_algorithms_run_on_every_task_and_backend(task_id, backend):
    options = {}
    if uqd_envs.get_spec(task_id).episode_length is not None:
        options["episode_length"] = SHORT_EPISODE
    # the default backend is left out: the task is then the one of the conformance check, made
    # with the same options (test_conformance.py)
    if backend not in (None, _validation.BACKENDS[0]):
        options["backend"] = backend
    task = uqd_envs.make(task_id, **options)
    assert task.spec.jittable == (backend != "mujoco")
    for name in ("map-elites", "deep-grid"):
        result = uqd_algos.run(
            name, task, SAMPLING_SIZE, GENERATIONS, jax.random.key(0), fused=False, **SETTINGS
        )
        assert [row.generation for row in result.rows] == [0, 1, 2]
        assert result.backend == task.spec.backends[0]
        assert result.backend == {None: "jax", "brax": "brax-spring", "mujoco": "mujoco"}[backend]
        evaluations = result.columns()["evaluations"]
        assert 0 < evaluations[0] <= SAMPLING_SIZE
        assert np.all(np.diff(evaluations) > 0)
        assert evaluations[-1] <= evaluations[0] + GENERATIONS * SAMPLING_SIZE
        assert result.archive.fitness.shape == (SETTINGS["num_cells"],)
        assert result.corrected.fitness.shape == (SETTINGS["num_cells"],)
        assert result.final.coverage > 0, (name, result.final)
        assert np.all(np.isfinite(result.columns()["time_s"]))
        if task.spec.is_deterministic:  # noisy descriptors may leave the box
            filled = np.asarray(result.archive.fitness) > -np.inf
            low, high = (np.asarray(side) for side in task.spec.descriptor_bounds)
            descriptors = np.asarray(result.archive.descriptors)[filled]
            assert np.all((descriptors >= low) & (descriptors <= high)), (name, descriptors)
            # exactly zero up to the float32 difference between batch sizes, which physics
            # integrates (see test_conformance.py)
            tolerance = 1e-6 if task.spec.episode_length is None else 1e-4
            assert abs(result.final.qd_score_loss) <= tolerance, result.final
