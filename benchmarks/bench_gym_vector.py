"""Gymnasium vector environments: the native vector env against sync, async and raw stepping.

Figures (environment steps per second, never asserted), per environment (the Walker, the Ant,
the open- and closed-loop Hexapods), number of environments (64, 256) and thread count (1, 2),
random actions, autoreset on (``NEXT_STEP``, Gymnasium's default). Each timed run is
``reset(seed=0)`` then ``--steps`` steps, the same episodes every time:

* ``native``: ``gymnasium.make_vec(id, n, vectorization_mode="vector_entry_point",
  threads=T)``: one ``mujoco.batch`` call per control step for every simulation, the task's
  numpy per-step quantities, the vector info.
* ``raw``: the native env's physics replayed on a bare ``mujoco.batch.Batch`` of ``n``
  simulations and ``T`` threads: its recorded loads and steps (the same states, rows and
  controls, autoresets included), nothing else between them (no observation, reward or info):
  the limit of this machine for that work.
* ``sync``: ``vectorization_mode="sync"`` (one Python ``env.step`` per environment, one
  thread; the same figure on both thread rows).
* ``async``: ``vectorization_mode="async"`` (one process per environment, forked from a
  process that has not started JAX). Each worker holds its own copy of the model and of the
  JAX runtime the environment's construction starts (measured per worker, ``async_worker_mb``);
  an ``n`` whose workers would not fit in 70% of the machine's available memory is not run
  (``null``), and the table says so.

The native, raw and sync rates of a cell run in interleaved rounds (one of each per round) and
"native / raw" and "native / sync" are medians of the per-round ratios, so that the machine's
drift falls on all alike. Further interleaved rounds of native and raw time each
``mujoco.batch.Batch.step`` call (medians, microseconds per vector step): the C stepping inside
the native env against the raw replay's back-to-back stepping, and the native env's time outside
it (the Python and numpy of observations, rewards, resets and info). With worker threads, a
pause between two steps slows the next one (on the 2-core machine, a 0.45 ms busy pause between
the 2-thread steps of 64 raw Walkers made each 0.11-0.14 ms slower, a 0.45 ms sleep 0.24-0.37
ms), so on 2 threads the native env's C stepping is slower than raw's.

Targets of the issue: native at least 80% of raw, and at least 3x sync on 2 threads where
raw / sync allows it (the cap: the native env cannot beat raw stepping, so the reachable ratio
is at most raw / sync).

Usage::

    python benchmarks/bench_gym_vector.py [--out benchmarks/results] [--envs 64 256]
        [--threads 1 2] [--steps 100] [--repeats 5] [--quick]

Writes ``bench_gym_vector.json`` and ``bench_gym_vector.md`` into ``--out``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, time_interleaved, write_results

ENVS = (
    "UncertainWalker-v0",
    "UncertainAnt-v0",
    "UncertainHexapod-v0",
    "UncertainHexapodClosedLoop-v0",
)


def _actions(space, num_envs: int, steps: int) -> np.ndarray:
    """``steps`` batches of uniform random actions ``(num_envs, A)`` (float32, fixed seed)."""
    rng = np.random.default_rng(0)
    shape = (steps, num_envs, *space.shape)
    return rng.uniform(space.low, space.high, shape).astype(np.float32)


def _stepper(env, actions):
    """``reset(seed=0)`` then ``len(actions)`` steps of a vector env, as a callable.

    Every call runs the same episodes, so that the raw replay of one call is the same work.
    """

    def run():
        env.reset(seed=0)
        for batch in actions:
            env.step(batch)

    return run


def _raw(env, run, threads):
    """The physics of one ``run()`` of the native env, replayed on a bare ``mujoco.batch``.

    The simulator's loads and steps are recorded during one run (the same states, rows and
    controls, autoresets included) and replayed back to back on a ``mujoco.batch.Batch`` of
    the same model with ``threads`` threads: no observation, reward, info or numpy between the
    calls but the writes of the recorded controls and reset states.
    """
    import mujoco
    import mujoco.batch

    from uqd_envs.backends.mujoco import BatchSimulator

    ops: list[tuple] = []
    load, step = BatchSimulator.load, BatchSimulator.step

    def recording_load(self, states, rows=None):
        ops.append(("load", None if rows is None else rows.copy(), np.array(states)))
        return load(self, states, rows)

    def recording_step(self, controls, substeps, rows=None):
        ops.append(("step", None if rows is None else rows.copy(), np.array(controls), substeps))
        return step(self, controls, substeps, rows)

    BatchSimulator.load, BatchSimulator.step = recording_load, recording_step
    try:
        run()
    finally:
        BatchSimulator.load, BatchSimulator.step = load, step
    model = env.unwrapped._batch.task_model.model
    raw = mujoco.batch.Batch(model, nsim=env.num_envs, nthread=threads)
    ctrl = raw.bind("ctrl")
    raw.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
    reset_row = raw.state[0].copy()
    size = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_FULLPHYSICS)

    def replay():
        for op in ops:
            if op[0] == "load":
                rows = slice(None) if op[1] is None else op[1]
                raw.state[rows] = reset_row
                raw.state[rows, :size] = op[2]
            else:
                _, rows, controls, substeps = op
                if rows is None:
                    ctrl[:] = controls
                else:
                    ctrl[rows] = controls
                raw.step(rows, nstep=substeps)

    return replay


def _timed_stepping(fn) -> tuple[float, float]:
    """``(whole, stepping)`` seconds of one call of ``fn``.

    All of it, and its time inside ``mujoco.batch.Batch.step``.
    """
    import mujoco.batch

    inside = 0.0
    step = mujoco.batch.Batch.step

    def timed(self, *args, **kwargs):
        nonlocal inside
        start = time.perf_counter()
        try:
            return step(self, *args, **kwargs)
        finally:
            inside += time.perf_counter() - start

    mujoco.batch.Batch.step = timed
    try:
        start = time.perf_counter()
        fn()
        whole = time.perf_counter() - start
    finally:
        mujoco.batch.Batch.step = step
    return whole, inside


def _per_step_us(native, raw, steps: int, repeats: int) -> dict:
    """Where a native vector step's time goes, in microseconds (medians of interleaved rounds).

    Returns:
        ``native`` (the whole step), ``native_c`` (its C stepping), ``python`` (the rest) and
        ``raw_c`` (the raw replay's C stepping).
    """
    rounds = [(*_timed_stepping(native), *_timed_stepping(raw)) for _ in range(repeats)]
    columns = zip(*rounds, strict=True)
    whole, stepping, _, raw_stepping = (1e6 * statistics.median(x) / steps for x in columns)
    python = statistics.median(1e6 * (w - c) / steps for w, c, _, _ in rounds)
    return {"native": whole, "native_c": stepping, "raw_c": raw_stepping, "python": python}


def bench_cell(env_id, num_envs, threads, steps, repeats):
    """Native, raw and sync rates of one cell, in interleaved rounds."""
    import gymnasium

    import uqd_envs  # noqa: F401  (registers the environments)

    native = gymnasium.make_vec(
        env_id, num_envs, vectorization_mode="vector_entry_point", threads=threads
    )
    actions = _actions(native.single_action_space, num_envs, steps)
    sync = gymnasium.make_vec(env_id, num_envs, vectorization_mode="sync")
    run = _stepper(native, actions)
    fns = {"native": run, "raw": _raw(native, run, threads), "sync": _stepper(sync, actions)}
    timings = time_interleaved(fns, repeats=repeats)
    rounds = zip(*(timings[name]["times"] for name in ("native", "raw", "sync")), strict=True)
    of_raw, of_sync = [], []
    for ours, raw, loop in rounds:
        of_raw.append(raw / ours)
        of_sync.append(loop / ours)
    per_step = _per_step_us(fns["native"], fns["raw"], steps, repeats)
    native.close()
    sync.close()
    return timings, of_raw, of_sync, per_step


def _available_mb() -> float:
    with open("/proc/meminfo") as meminfo:
        fields = dict(line.split(":", 1) for line in meminfo)
    return int(fields["MemAvailable"].split()[0]) / 1024


def _pss_mb(pid: int) -> float:
    with open(f"/proc/{pid}/smaps_rollup") as rollup:
        for line in rollup:
            if line.startswith("Pss:"):
                return int(line.split()[1]) / 1024
    return 0.0


def async_cell(env_id: str, num_envs: int, steps: int, repeats: int) -> dict:
    """The async vector env's rate, in this (fresh) process: run by ``--async-cell``."""
    import gymnasium

    import uqd_envs  # noqa: F401  (registers; starts no JAX runtime, so forking is safe)

    env = gymnasium.make_vec(
        env_id, num_envs, vectorization_mode="async", vector_kwargs={"context": "fork"}
    )
    actions = _actions(env.single_action_space, num_envs, steps)
    run = _stepper(env, actions)
    run()  # warm
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        run()
        times.append(time.perf_counter() - start)
    workers = [process.pid for process in env.processes]
    worker_mb = statistics.mean(_pss_mb(pid) for pid in workers)
    env.close()
    return {"median_s": statistics.median(times), "times": times, "worker_mb": worker_mb}


def run_async(env_id, num_envs, steps, repeats, worker_mb) -> dict | None:
    """:func:`async_cell` in a fresh interpreter, unless its workers would not fit in memory.

    ``worker_mb`` ``None`` (nothing measured yet) runs it whatever its size.
    """
    if worker_mb is not None and num_envs * worker_mb > 0.7 * _available_mb():
        return None
    command = [sys.executable, __file__, "--async-cell", env_id, str(num_envs), str(steps)]
    command.append(str(repeats))
    out = subprocess.run(command, capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--envs", type=int, nargs="+", default=[64, 256])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--ids", nargs="+", choices=ENVS, default=list(ENVS))
    parser.add_argument("--steps", type=int, default=100, help="control steps per timed run")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--quick", action="store_true", help="tiny settings (smoke test)")
    parser.add_argument("--async-cell", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.async_cell:
        env_id, num_envs, steps, repeats = args.async_cell
        print(json.dumps(async_cell(env_id, int(num_envs), int(steps), int(repeats))))
        return {}
    if args.quick:
        args.envs, args.threads, args.steps, args.repeats, args.ids = [4], [1], 5, 1, ENVS[1:2]
    results, rows = [], []
    worker_mb = None  # the first async run (the fewest environments) measures a worker's memory
    for env_id in args.ids:
        for num_envs in sorted(args.envs):
            asynchronous = run_async(env_id, num_envs, args.steps, args.repeats, worker_mb)
            if asynchronous is not None and worker_mb is None:
                worker_mb = asynchronous["worker_mb"]
            for threads in args.threads:
                timings, of_raw, of_sync, per_step = bench_cell(
                    env_id, num_envs, threads, args.steps, args.repeats
                )
                rate = {
                    name: num_envs * args.steps / timings[name]["median_s"]
                    for name in ("native", "raw", "sync")
                }
                async_rate = (
                    None
                    if asynchronous is None
                    else num_envs * args.steps / asynchronous["median_s"]
                )
                record = {
                    "env": env_id,
                    "num_envs": num_envs,
                    "threads": threads,
                    "steps": args.steps,
                    "timings": timings,
                    "async": asynchronous,
                    "steps_per_s": rate | {"async": async_rate},
                    "fraction_of_raw_per_round": of_raw,
                    "fraction_of_raw": statistics.median(of_raw),
                    "speedup_vs_sync_per_round": of_sync,
                    "speedup_vs_sync": statistics.median(of_sync),
                    "cap_raw_over_sync": rate["raw"] / rate["sync"],
                    "per_step_us": per_step,
                }
                results.append(record)
                rows.append(
                    [
                        env_id,
                        num_envs,
                        threads,
                        f"{rate['native']:.0f}",
                        f"{rate['raw']:.0f}",
                        f"{100 * record['fraction_of_raw']:.0f}%",
                        f"{rate['sync']:.0f}",
                        "not run (memory)" if async_rate is None else f"{async_rate:.0f}",
                        f"{record['speedup_vs_sync']:.1f}x",
                        f"{record['cap_raw_over_sync']:.1f}x",
                        f"{per_step['native_c']:.0f} / {per_step['raw_c']:.0f}",
                        f"{per_step['python']:.0f}",
                    ]
                )
                print(" | ".join(map(str, rows[-1])), flush=True)
    settings = vars(args) | {"out": str(args.out), "async_worker_mb": worker_mb}
    settings["available_mb"] = _available_mb()
    payload = {"machine": machine(), "settings": settings, "results": results}
    headers = [
        "env",
        "envs",
        "threads",
        "native steps/s",
        "raw steps/s",
        "native / raw",
        "sync steps/s",
        "async steps/s",
        "native / sync",
        "cap (raw / sync)",
        "C stepping native / raw (us per step)",
        "native outside C (us per step)",
    ]
    paths = write_results(args.out, "bench_gym_vector", payload, headers, rows)
    print("wrote", *paths)
    return payload


if __name__ == "__main__":
    os.environ.setdefault("PYTHONWARNINGS", "ignore")  # the workers' env-checker warnings
    main()
