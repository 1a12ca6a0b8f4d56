"""The experiment runner: algorithm + task + sampling-size budget, metrics outside the clock.

:func:`run` builds the algorithm for the task and sampling size, draws seeded CVT centroids,
evaluates the initial population and then runs generations of ``ask -> evaluate -> tell``. Each
generation's evaluations are counted from the request masks and checked against the sampling
size. Two ways of running our algorithms' generations draw the same keys:

* **fused** (the default for tasks without a simulated episode, the Arm): the generations between
  two log points are one compiled loop, so a generation costs no host round trip
  (:mod:`~uqd_algos.runner.fused`);
* **staged** (the default for the physics tasks, and the only way for host-simulated ones): a
  host loop over compiled ``ask``, ``evaluate`` and ``tell`` (:mod:`~uqd_algos.runner.staged`).
  The simulation, which dominates compile time (about 10 s for a Brax episode on a CPU), is
  then the task's own program (see :attr:`uqd_envs.Task.stages_evaluation`), compiled once per
  task and request size and shared by every algorithm and run of the process and by the
  re-evaluations of the same size, instead of once per algorithm, sampling size and log
  interval; a host round trip per generation is negligible next to an episode.

Another library's algorithm (:mod:`uqd_algos.external`) runs as a host loop over its ``ask`` and
``tell`` (:mod:`~uqd_algos.runner.external`). Both kinds are drivers
(:class:`~uqd_algos.runner.driver.Driver`) of the one log loop (:mod:`~uqd_algos.runner.loop`).

At generation 0, every ``log_every`` generations and at the end, the archive is scored
(:mod:`~uqd_algos.runner.scoring`): QD-Score, coverage and max fitness of its best solutions,
the same three on the corrected archive (M re-evaluations, median), and the QD-Score loss;
Deep-Grid's are in-cell (docs/methodology.md: In-cell corrected archive (Deep-Grid)). The time
column is the algorithm's own wall-clock time (:mod:`~uqd_algos.runner.clock`). Metric
computation is excluded, and so is XLA compilation (the paper's times include it): every
compiled stage of a jittable task is compiled ahead of the clock, so a run's times do not depend
on what its process compiled before, and runs of one sweep compare fairly.
:attr:`RunResult.compile_s` reports the compilation time apart.

The modules, by job: :mod:`~uqd_algos.runner.setup` (arguments, task, algorithm, keys,
centroids), :mod:`~uqd_algos.runner.rounds` (one round, both loops),
:mod:`~uqd_algos.runner.fused`, :mod:`~uqd_algos.runner.staged`,
:mod:`~uqd_algos.runner.builtin` and :mod:`~uqd_algos.runner.external` (the drivers),
:mod:`~uqd_algos.runner.loop`, :mod:`~uqd_algos.runner.scoring`,
:mod:`~uqd_algos.runner.clock`, :mod:`~uqd_algos.runner.progress` and
:mod:`~uqd_algos.runner.api` (:func:`run`, :func:`state_template`). The run's records
(:class:`~uqd_algos.records.LogRow`, :class:`~uqd_algos.records.RunResult`,
:class:`~uqd_algos.records.Checkpoint`) live in :mod:`uqd_algos.records`, the compile cache in
:mod:`uqd_algos.executables`.
"""

from uqd_algos.records import BudgetExceededError, Checkpoint, LogRow, RunResult
from uqd_algos.runner.api import run, state_template
from uqd_algos.runner.rounds import play_round

__all__ = [
    "BudgetExceededError",
    "Checkpoint",
    "LogRow",
    "RunResult",
    "play_round",
    "run",
    "state_template",
]

_MOVED = {
    "_compiled_segment": "uqd_algos.runner.fused.compiled_segment",
    "_round_keys": "uqd_algos.runner.staged.round_keys",
    "_round_stages": "uqd_algos.runner.staged.round_stages",
    "_StagedSegment": "uqd_algos.runner.staged.StagedGenerations",
    "_compiled_evaluation": "uqd_envs.Task.compiled_evaluation",
    "_traced_evaluation": "uqd_envs.evaluation.traced_evaluation",
    "_outcome_shapes": "uqd_envs.evaluation.outcome_shapes",
    "_ask_stage": "uqd_algos.runner.rounds.ask_stage",
    "_tell_stage": "uqd_algos.runner.rounds.tell_stage",
    "_score": "uqd_algos.runner.scoring.score_store",
    "_score_elites": "uqd_algos.runner.scoring.score_elites",
    "_Progress": "uqd_algos.runner.progress.Progress",
    "_run_external": "uqd_algos.runner.external.ExternalDriver",
    "_initial_state": "uqd_algos.runner.builtin.initial_state",
    "_run_keys": "uqd_algos.runner.setup.run_keys",
}


def __getattr__(name: str):
    """An old private name of ``runner.py`` says where it went (the module became a package)."""
    if name in _MOVED:
        raise AttributeError(
            f"uqd_algos.runner.{name} is gone: the runner is a package now; see {_MOVED[name]}"
        )
    raise AttributeError(f"module 'uqd_algos.runner' has no attribute {name!r}")
