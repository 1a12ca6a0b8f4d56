"""Experiments at scale: run specs, sweep configs, the result store and the executors.

Quick use::

    from uqd_algos import experiments

    sweep = experiments.expand(experiments.load_config("configs/smoke.yaml"))
    experiments.run_sweep(sweep, "results/smoke", workers=2)      # or executor="ray"
    experiments.ResultStore("results/smoke").index()               # one record per run

Run it again after a crash: finished runs are skipped and unfinished ones resume from their last
checkpoint. ``uqd sweep CONFIG --out DIR`` does the same from the command line.
"""

from uqd_algos.experiments.config import Sweep, expand, load_config
from uqd_algos.experiments.spec import RunSpec, run_key
from uqd_algos.experiments.store import (
    DamagedFileWarning,
    ResultStore,
    RunStore,
    StoreInUseError,
    StoreLock,
    result_arrays,
)
from uqd_algos.experiments.sweep import (
    EXECUTORS,
    RestartWarning,
    SweepOutcome,
    compilation_cache,
    default_compilation_cache,
    execute_run,
    run_spec,
    run_sweep,
    state_template,
)

__all__ = [
    "EXECUTORS",
    "DamagedFileWarning",
    "RestartWarning",
    "ResultStore",
    "RunSpec",
    "RunStore",
    "StoreInUseError",
    "StoreLock",
    "Sweep",
    "SweepOutcome",
    "compilation_cache",
    "default_compilation_cache",
    "execute_run",
    "expand",
    "load_config",
    "result_arrays",
    "run_key",
    "run_spec",
    "run_sweep",
    "state_template",
]
