"""Executing runs and sweeps: in process, on a local process pool, or on Ray.

:func:`execute_run` runs one :class:`~uqd_algos.experiments.RunSpec` into a result store: a
finished run is skipped, an unfinished one resumes from its last checkpoint (written at every log
point), and the finished run's archives are written before it is marked finished.
:func:`run_sweep` does that for every run of a sweep, on ``executor="local"`` (a pool of
``workers`` spawned processes; ``workers=1`` runs in this process) or ``executor="ray"`` (Ray,
connecting to ``RAY_ADDRESS`` or starting a local instance of its own, see :data:`LOCAL_RAY`;
``pip install 'uqdbench[ray]'``). On
a Ray cluster the store's directory must be on a file system every node shares.

**Compilation cache.** Runs share their compiled programs through JAX's persistent compilation
cache, by default in the store's ``compilation-cache`` directory (or in the directory JAX is
configured with, ``JAX_COMPILATION_CACHE_DIR``, if it is): every worker process (and, on Ray,
every node of a shared store) compiles a simulation once, and a resumed or repeated sweep
compiles nothing it compiled before. JAX keys the cache by the program, the JAX version and the
device, so a stale entry is never used. Only the runs' ``compile_s`` changes with it, never a
result.

A run that raises is recorded (``error.txt``, status ``failed``) and the sweep carries on; its
checkpoint is kept, so running the sweep again retries it from there.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import traceback
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path

from uqd_algos.core import check_int
from uqd_algos.experiments.config import Sweep
from uqd_algos.experiments.spec import RunSpec
from uqd_algos.experiments.store import ResultStore, RunStore, remove_temporaries

__all__ = [
    "COMPILATION_CACHE",
    "EXECUTORS",
    "RestartWarning",
    "SweepOutcome",
    "compilation_cache",
    "default_compilation_cache",
    "execute_run",
    "run_spec",
    "run_sweep",
    "state_template",
]

EXECUTORS = ("local", "ray")


class RestartWarning(UserWarning):
    """An unfinished run restarts from generation 0 instead of resuming from its checkpoint."""


LOCAL_RAY = {
    "address": "local",
    "_node_ip_address": "127.0.0.1",
    "include_dashboard": False,
    "_system_config": {"worker_niceness": 0},
}
"""How a sweep starts a local Ray instance: its own (``address="local"``: never a cluster that
happens to run on this machine), with a loopback node address, no dashboard, and its workers at
niceness 0.

Ray starts its workers at niceness 15 by default, so that they yield the CPU to its own servers;
a run is the sweep's whole work, and at niceness 15 any other busy process on the machine takes
nearly all of the CPU from it (beside two busy processes on 2 cores, a two-run sweep took 206 s
instead of 27 s), and its times, which the paper compares, measure that load. The workers of
the local instance run at niceness 0, and every run records the niceness it ran at
(``niceness`` in ``result.json``). A cluster's owner sets it when starting the nodes (see
``docs/ray.md``).

Ray has no authentication: anyone who reaches its ports can run code as this user. So every
server of the instance (the GCS, the raylet, the workers, the agents) listens on 127.0.0.1 only:
Ray 2.61 would otherwise swap the loopback node address for the machine's own and listen on
every interface (see ``_loopback_node_address``; ``tests/algos/test_experiments.py`` checks
every listening socket of the instance). A cluster is started, and secured, by its owner (see
``docs/ray.md``).

A killed driver ends its local instance: Ray's fate sharing stops the GCS, the raylet and the
workers, and :mod:`uqd_algos.experiments.watchdog` kills the agents Ray leaves behind. On a
cluster (``RAY_ADDRESS``), the driver's death ends its job and Ray stops its tasks; the cluster
stays up.
"""


def state_template(spec: RunSpec):
    """The shapes of the run's algorithm state (see :func:`uqd_algos.runner.state_template`)."""
    from uqd_algos import runner

    return runner.state_template(
        spec.make_config(),
        spec.make_task(),
        spec.sampling_size,
        spec.key(),
        num_cells=spec.num_cells,
        centroid_seed=spec.centroid_seed,
    )


def run_spec(spec: RunSpec, *, progress: bool = False, on_log=None, resume=None, **options):
    """:func:`uqd_algos.run` with every argument from the spec; returns its ``RunResult``.

    ``options`` go to :func:`uqd_algos.run` as they are (those that are not part of a run's
    definition, such as ``fused``).
    """
    from uqd_algos import runner

    settings = {name: getattr(spec, name) for name in _RUN_SETTINGS}
    return runner.run(
        spec.make_config(),
        spec.make_task(),
        spec.sampling_size,
        spec.generations,
        spec.key(),
        progress=progress,
        on_log=on_log,
        resume=resume,
        **settings,
        **options,
    )


_RUN_SETTINGS = ("log_every", "num_reevals", "num_cells", "centroid_seed")
"""The fields of a :class:`RunSpec` that :func:`uqd_algos.run` takes by the same name."""


def execute_run(spec: RunSpec, root: str | os.PathLike, *, progress: bool = False) -> str:
    """Runs (or resumes, or skips) one run into the store at ``root``.

    Returns:
        ``"skipped"`` (it had finished), ``"resumed"`` or ``"finished"``.
    """
    store = RunStore(root, spec.run_id)
    if store.check_finished():
        return "skipped"
    remove_temporaries(store.path)  # left by a killed write; no one else writes here
    store.write_spec(spec)
    template = state_template(spec)
    if template is None:  # an external algorithm whose state only a pickle could save
        checkpoint = None
        if store.discard_checkpoint():
            config = spec.make_config()
            warnings.warn(
                f"run {spec.run_id}: {config.library or 'external'} algorithm {config.name!r} "
                "keeps no checkpointable state; the run restarts from generation 0",
                RestartWarning,
                stacklevel=2,
            )
    else:
        try:
            checkpoint = store.load_checkpoint(template)
        except ValueError as error:  # the state of another version of the algorithm
            warnings.warn(
                f"run {spec.run_id}: its checkpoint does not fit this version's state ({error}); "
                "the run restarts from generation 0",
                RestartWarning,
                stacklevel=2,
            )
            store.discard_checkpoint()
            checkpoint = None
    result = run_spec(spec, progress=progress, on_log=store.save_checkpoint, resume=checkpoint)
    store.write_result(result)
    return "finished" if checkpoint is None else "resumed"


COMPILATION_CACHE = "compilation-cache"


def default_compilation_cache(root: str | os.PathLike) -> str:
    """The compilation cache a sweep into ``root`` uses unless told otherwise.

    JAX's own cache directory when the user has configured one (``jax_compilation_cache_dir``,
    which JAX reads from ``JAX_COMPILATION_CACHE_DIR``), so that sweeps, ``uqd run`` and the
    user's other programs share one cache; otherwise the store's ``compilation-cache``
    directory, which every worker and node of a shared store sees.
    """
    import jax

    return jax.config.jax_compilation_cache_dir or str(Path(root) / COMPILATION_CACHE)


@contextlib.contextmanager
def compilation_cache(directory: str | os.PathLike | None):
    """Uses JAX's persistent compilation cache in ``directory`` (``None``: leaves it as it is).

    The previous setting is restored on exit, so an in-process sweep leaves the caller's JAX
    configuration, and the programs it compiles afterwards, as it found them. JAX decides once
    per process whether it uses a cache and which directory it opens, and keeps that decision
    when the setting changes; so the cache is reset on entry (a process that compiled before
    would ignore ``directory``) and on exit (the caller's later programs would still be written
    to ``directory``).
    """
    if directory is None:
        yield
        return
    import jax
    from jax.experimental.compilation_cache import compilation_cache as jax_cache

    previous = jax.config.jax_compilation_cache_dir
    jax.config.update("jax_compilation_cache_dir", str(directory))
    jax_cache.reset_cache()
    try:
        yield
    finally:
        jax.config.update("jax_compilation_cache_dir", previous)
        jax_cache.reset_cache()


def _attempt(
    spec: RunSpec, root: str, cache: str | None = None, progress: bool = False
) -> tuple[str, str, str]:
    """``(run_id, outcome, error)``: a worker's call, which never raises."""
    _share_accelerators()
    try:
        with compilation_cache(cache):
            return spec.run_id, execute_run(spec, root, progress=progress), ""
    except Exception:  # recorded, so that one bad run does not stop a sweep
        text = traceback.format_exc()
        RunStore(root, spec.run_id).write_error(text)
        return spec.run_id, "failed", text


def _init_worker() -> None:
    """A local pool's worker: shares the accelerators, and ends when its driver dies."""
    import threading

    _share_accelerators()
    threading.Thread(
        target=_exit_when_orphaned, args=(os.getppid(),), name="uqd-driver-watch", daemon=True
    ).start()


def _exit_when_orphaned(parent: int) -> None:
    """Ends this process once its parent is not ``parent`` any more (the driver died).

    A killed driver must not leave its workers running for hours.
    """
    import time

    while os.getppid() == parent:
        time.sleep(0.5)
    os._exit(1)


def _share_accelerators() -> None:
    """Several runs share one accelerator: each worker process allocates what it needs.

    JAX reads the variable when it first starts a GPU backend, which in a worker happens in its
    first run, after this (set here rather than in a Ray ``runtime_env``, which makes Ray start
    a second pool of worker processes beside the ones it has started already).
    """
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")


@dataclasses.dataclass(frozen=True)
class SweepOutcome:
    """What :func:`run_sweep` did.

    Attributes:
        outcomes: ``run_id -> "skipped" | "resumed" | "finished" | "failed"``.
        errors: ``run_id -> traceback`` of the failed runs.
    """

    outcomes: dict[str, str]
    errors: dict[str, str]

    @property
    def ok(self) -> bool:
        """Whether every run has finished."""
        return not self.errors


def run_sweep(
    sweep: Sweep | Sequence[RunSpec],
    root: str | os.PathLike,
    *,
    executor: str = "local",
    workers: int = 1,
    on_done: Callable[[str, str], None] | None = None,
    cache: str | os.PathLike | bool = True,
) -> SweepOutcome:
    """Runs every unfinished run of a sweep into the store at ``root``.

    Args:
        sweep: An expanded config (see :func:`~uqd_algos.experiments.expand`) or runs.
        root: The store's directory.
        executor: ``"local"`` or ``"ray"``.
        workers: Local worker processes (``1``: this process); ignored by Ray, which schedules
            one CPU per run.
        on_done: Called with ``(run_id, outcome)`` as each run ends.
        cache: The persistent compilation cache's directory; ``True`` (the default) is the
            directory JAX is configured with (``jax_compilation_cache_dir``, for example from
            ``JAX_COMPILATION_CACHE_DIR``) if there is one, else ``root/compilation-cache``;
            ``False`` uses none (see the module docstring).

    The store is locked for the sweep (see :class:`~uqd_algos.experiments.store.StoreLock`);
    temporary files a killed write left are removed, and a run whose files cannot be read is
    redone (a damaged checkpoint restarts it, damaged results run it again), with a
    :class:`~uqd_algos.experiments.store.DamagedFileWarning` naming the file.

    Raises:
        ValueError: For an unknown executor or a bad worker count, or a store made by a sweep
            of another config.
        StoreInUseError: If another live process is sweeping into the store.
        ImportError: For ``executor="ray"`` without Ray installed.
    """
    if executor not in EXECUTORS:
        raise ValueError(f"executor must be one of {EXECUTORS}, got {executor!r}")
    check_int("workers", workers, type_error=ValueError)
    runs = tuple(sweep.runs) if isinstance(sweep, Sweep) else tuple(sweep)
    root = str(Path(root))
    cache = _cache_directory(cache, root)
    store = ResultStore(root)
    with store.lock():  # one sweep at a time on a store
        remove_temporaries(store.root)
        if isinstance(sweep, Sweep):
            store.write_sweep(sweep)
        recorder = _Recorder.start(store, runs, on_done)
        _run_pending(recorder, root, cache, executor, workers)
        return SweepOutcome(outcomes=recorder.outcomes, errors=recorder.errors)


def _run_pending(
    recorder: _Recorder, root: str, cache: str | None, executor: str, workers: int
) -> None:
    """Runs the recorder's pending runs on Ray, in this process or on a local pool."""
    if executor == "ray":
        _run_on_ray(recorder.pending, root, cache, recorder.record)
    elif workers == 1 or len(recorder.pending) <= 1:
        for spec in recorder.pending:
            recorder.record(*_attempt(spec, root, cache))
    else:
        _run_on_pool(recorder.pending, root, cache, workers, recorder.record)


def _cache_directory(cache: str | os.PathLike | bool, root: str) -> str | None:
    """The compilation cache's directory from :func:`run_sweep`'s ``cache`` (``None``: none)."""
    if cache is True:
        return default_compilation_cache(root)
    if cache is False:
        return None
    if isinstance(cache, str | os.PathLike):
        return str(Path(cache))
    raise TypeError(f"cache must be a bool or a directory, got {type(cache).__name__}")


@dataclasses.dataclass(frozen=True, kw_only=True)
class _Recorder:
    """A locked sweep's bookkeeping: each run's outcome, and the store's index kept current.

    Attributes:
        store: The store.
        pending: The runs to do, in sweep order.
        outcomes: ``run_id -> outcome`` so far (filled in as runs end).
        errors: ``run_id -> traceback`` of the failed runs so far.
        index: ``run_id -> index record`` of every run of the store.
        on_done: Called with ``(run_id, outcome)`` as each run ends.
    """

    store: ResultStore
    pending: tuple[RunSpec, ...]
    outcomes: dict[str, str]
    errors: dict[str, str]
    index: dict[str, dict]
    on_done: Callable[[str, str], None] | None

    @classmethod
    def start(
        cls,
        store: ResultStore,
        runs: Sequence[RunSpec],
        on_done: Callable[[str, str], None] | None,
    ) -> _Recorder:
        """Lists every run in the index from the start, the finished ones as skipped."""
        for spec in runs:
            store.run(spec.run_id).write_spec(spec)
        outcomes: dict[str, str] = {}
        pending = []
        for spec in runs:  # before the index, so that it lists a damaged run as the rerun it is
            if store.run(spec.run_id).check_finished():
                outcomes[spec.run_id] = "skipped"
            else:
                pending.append(spec)
        index = {record["run_id"]: record for record in store.index()}
        store.write_index(list(index.values()))
        return cls(
            store=store,
            pending=tuple(pending),
            outcomes=outcomes,
            errors={},
            index=index,
            on_done=on_done,
        )

    def record(self, run_id: str, outcome: str, error: str) -> None:
        """Notes that a run ended with ``outcome`` (and ``error``) and rewrites the index."""
        self.outcomes[run_id] = outcome
        if error:
            self.errors[run_id] = error
        changed = self.store.index_record(run_id)  # only this run changed
        if changed is not None:
            self.index[run_id] = changed
        self.store.write_index(list(self.index.values()))
        if self.on_done is not None:
            self.on_done(run_id, outcome)


def _run_on_pool(
    pending: Sequence[RunSpec],
    root: str,
    cache: str | None,
    workers: int,
    record: Callable[[str, str, str], None],
) -> None:
    """Runs ``pending`` on a pool of ``workers`` spawned processes, recording each as it ends."""
    import concurrent.futures
    import multiprocessing

    context = multiprocessing.get_context("spawn")  # JAX is not fork-safe
    with concurrent.futures.ProcessPoolExecutor(
        workers, mp_context=context, initializer=_init_worker
    ) as pool:
        futures = [pool.submit(_attempt, spec, root, cache) for spec in pending]
        for future in concurrent.futures.as_completed(futures):
            record(*future.result())


_WATCHDOGS: list = []  # the watchdogs of the local Ray instances (their pipes stay open)


@contextlib.contextmanager
def _loopback_node_address():
    """Keeps the loopback node address of :data:`LOCAL_RAY` while a local instance starts.

    Ray 2.61 replaces a loopback ``_node_ip_address`` by the machine's own address, and its
    servers then listen on every interface, unless its cluster support is off (the switch
    ``RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER=0`` sets, read once at Ray's import): it is turned off
    for the start, so that every server of the instance listens on 127.0.0.1 only.
    """
    from ray._private import ray_constants

    previous = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        yield
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = previous


def _run_on_ray(pending: Sequence[RunSpec], root: str, cache: str | None, record) -> None:
    try:
        import ray
    except ImportError as error:
        raise ImportError("executor='ray' needs Ray: pip install 'uqdbench[ray]'") from error
    if not ray.is_initialized():
        address = os.environ.get("RAY_ADDRESS")
        if address:  # a cluster the user started and secured (see docs/ray.md)
            ray.init(address=address, log_to_driver=False)
        else:  # a local instance, reachable from this machine only
            from uqd_algos.experiments import watchdog

            # what Ray's fate sharing leaves behind when this driver is killed, even while the
            # instance starts (see watchdog)
            before = watchdog.children()
            guard = watchdog.start(before)
            try:
                with _loopback_node_address():
                    ray.init(**LOCAL_RAY, log_to_driver=False)
            except BaseException:  # what it started goes, and nothing of the driver's later
                watchdog.stop(guard)
                raise
            _WATCHDOGS.append(guard)
            watchdog.tell_roots(guard, watchdog.children() - before - {getattr(guard, "pid", 0)})
    attempt = ray.remote(num_cpus=1)(_attempt)
    waiting = {attempt.remote(spec, root, cache): spec for spec in pending}
    while waiting:
        done, _ = ray.wait(list(waiting), num_returns=1)
        for reference in done:
            waiting.pop(reference)
            record(*ray.get(reference))
