"""Registry-generated task tests: their short episodes, and one xdist worker per physics task."""

import pytest

import uqd_envs

SHORT_EPISODE = 10
"""Control steps of a physics task in the registry-generated tests (conformance, runner)."""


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
    if uqd_envs.get_spec(task_id).episode_length is None:
        return []
    factory = uqd_envs.registry.entry(task_id).factory
    return [pytest.mark.xdist_group(f"physics-{factory.__name__}")]
