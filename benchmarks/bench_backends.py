"""Time per generation of MAP-Elites and Archive-sampling on the Walker and the Ant, per backend.

For each task (``walker-v0``, ``ant-v0``, on episodes of ``--episode-length`` steps), algorithm
(``map-elites``, ``archive-sampling``), sampling size ``S`` and backend (Brax's spring pipeline;
MuJoCo C on 1 and 2 threads), the runner's own time per generation: the growth of
``uqd_algos.run``'s ``time_s`` over a generation, which counts ask, evaluate and tell and leaves
out compilation and scoring. Two points of a run:

* ``first``: generations 1 to ``k`` of a fresh run, on random policies. Most of them fall within
  a few steps, and MuJoCo C stops a fallen individual's episode while Brax steps every
  individual to the end.
* ``evolved``: generations 201 to ``200 + k`` of a run resumed from an archive evolved for 200
  generations (``--evolve``). The archive is evolved once per task and algorithm, on MuJoCo C
  with 2 threads (the fast backend) at ``--evolve-sampling-size``, and every backend and
  sampling size resumes from that same state: the same parents, on each backend's dynamics.
  Evolved policies stand longer, so MuJoCo C's early-stop gain shrinks.

MuJoCo C and Brax integrate the same models with different solvers, so an evolved policy does
not stand exactly as long on both; the table gives each backend's evaluations per second beside
its time. The issue's target: MuJoCo C at least 3x Brax spring per generation after 200
generations, on this CPU.

Usage::

    python benchmarks/bench_backends.py [--out benchmarks/results] [--sizes 1024 4096]
        [--episode-length 100] [--evolve 200] [--timed 2] [--num-cells 256] [--quick]
        [--tasks walker-v0 ant-v0] [--algorithms map-elites archive-sampling] [--name NAME]

Writes ``bench_backends.json`` and ``bench_backends.md`` into ``--out`` (``--name`` changes the
name; ``--tasks`` and ``--algorithms`` run a part of the grid).
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, write_results

import uqd_algos
import uqd_envs

TASKS = ("walker-v0", "ant-v0")
ALGORITHMS = ("map-elites", "archive-sampling")
# (label, task options): the backends compared
BACKENDS = (
    ("brax-spring", {}),
    ("mujoco-1", {"backend": "mujoco", "threads": 1}),
    ("mujoco-2", {"backend": "mujoco", "threads": 2}),
)
EVOLVE_BACKEND = "mujoco-2"


def _task(task_id: str, label: str, episode_length: int) -> uqd_envs.Task:
    return uqd_envs.make(task_id, episode_length=episode_length, **dict(BACKENDS)[label])


def _settings(num_cells: int) -> dict:
    # every generation is a log point (its time is then a row of its own); M = 1 keeps the
    # scoring, which the time leaves out, short; one archive geometry for every run
    return dict(log_every=1, num_reevals=1, num_cells=num_cells, centroid_seed=0, progress=False)


def evolve(task_id, algorithm, sampling_size, generations, episode_length, num_cells):
    """The checkpoint after ``generations`` generations on :data:`EVOLVE_BACKEND`, and seconds."""
    checkpoints = []
    start = time.perf_counter()
    uqd_algos.run(
        algorithm,
        _task(task_id, EVOLVE_BACKEND, episode_length),
        sampling_size,
        generations,
        jax.random.key(0),
        **{**_settings(num_cells), "log_every": generations},
        on_log=checkpoints.append,
    )
    return checkpoints[-1], time.perf_counter() - start


def timed(task, algorithm, sampling_size, timed_generations, num_cells, resume=None):
    """Seconds and evaluations of the ``timed_generations`` generations after ``resume`` (or 0)."""
    start = 0 if resume is None else resume.generation
    result = uqd_algos.run(
        algorithm,
        task,
        sampling_size,
        start + timed_generations,
        jax.random.key(0),
        **_settings(num_cells),
        resume=resume,
    )
    columns = result.columns()
    last = slice(-timed_generations - 1, None)
    seconds = np.diff(np.asarray(columns["time_s"])[last])
    evaluations = np.diff(np.asarray(columns["evaluations"])[last])
    return {
        "seconds": [float(s) for s in seconds],
        "evaluations": [int(e) for e in evaluations],
        "s_per_generation": float(np.mean(seconds)),
        "evaluations_per_s": float(np.sum(evaluations) / np.sum(seconds)),
        "compile_s": float(result.compile_s),
    }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1024, 4096])
    parser.add_argument("--episode-length", type=int, default=100)
    parser.add_argument("--evolve", type=int, default=200, help="generations of evolution")
    parser.add_argument("--evolve-sampling-size", type=int, default=1024)
    parser.add_argument("--timed", type=int, default=2, help="generations timed per point")
    parser.add_argument("--num-cells", type=int, default=256)
    parser.add_argument("--tasks", nargs="+", default=list(TASKS))
    parser.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS))
    parser.add_argument(
        "--name", default="bench_backends", help="the output files' name (without suffix)"
    )
    parser.add_argument(
        "--quick", action="store_true", help="tiny sizes and runs: checks that the script runs"
    )
    args = parser.parse_args(argv)
    if args.quick:  # (the sizes of the tests' runs on every task: batches of 16, 10 steps)
        args.sizes, args.episode_length, args.evolve = [16], 10, 2
        args.evolve_sampling_size, args.timed, args.num_cells = 16, 1, 16

    def write():
        """(Re)writes the files with the records so far: a stopped run keeps its figures."""

        def speedup(record, point):
            brax = next(
                r
                for r in records
                if (r["task"], r["algorithm"], r["sampling_size"], r["backend"])
                == (record["task"], record["algorithm"], record["sampling_size"], "brax-spring")
            )
            return brax[point]["s_per_generation"] / record[point]["s_per_generation"]

        rows = []
        for r in records:
            rows.append(
                [
                    r["task"],
                    r["algorithm"],
                    str(r["sampling_size"]),
                    r["backend"],
                    f"{r['first']['s_per_generation']:.3f}",
                    f"{r['first']['evaluations_per_s']:,.0f}",
                    f"{speedup(r, 'first'):.1f}x",
                    f"{r['evolved']['s_per_generation']:.3f}",
                    f"{r['evolved']['evaluations_per_s']:,.0f}",
                    f"{speedup(r, 'evolved'):.1f}x",
                ]
            )
        payload = {
            "machine": machine(),
            "episode_length": args.episode_length,
            "evolved_generations": args.evolve,
            "evolved_on": EVOLVE_BACKEND,
            "evolve_sampling_size": args.evolve_sampling_size,
            "timed_generations": args.timed,
            "num_cells": args.num_cells,
            "results": records,
            "targets": {"mujoco_over_brax_spring_evolved": ">= 3x"},
        }
        header = [
            "task",
            "algorithm",
            "S",
            "backend",
            "first s/gen",
            "first evals/s",
            "first vs Brax",
            f"after {args.evolve} s/gen",
            f"after {args.evolve} evals/s",
            f"after {args.evolve} vs Brax",
        ]
        return (*write_results(args.out, args.name, payload, header, rows), payload)

    records = []
    for task_id in args.tasks:
        for algorithm in args.algorithms:
            checkpoint, evolve_s = evolve(
                task_id,
                algorithm,
                args.evolve_sampling_size,
                args.evolve,
                args.episode_length,
                args.num_cells,
            )
            print(f"{task_id} {algorithm}: evolved {args.evolve} generations in {evolve_s:.0f} s")
            for sampling_size in args.sizes:
                for label, _ in BACKENDS:
                    task = _task(task_id, label, args.episode_length)
                    record = {
                        "task": task_id,
                        "algorithm": algorithm,
                        "sampling_size": sampling_size,
                        "backend": label,
                        "first": timed(task, algorithm, sampling_size, args.timed, args.num_cells),
                        "evolved": timed(
                            task,
                            algorithm,
                            sampling_size,
                            args.timed,
                            args.num_cells,
                            resume=checkpoint,
                        ),
                    }
                    records.append(record)
                    write()
                    print(
                        f"  S={sampling_size} {label}: first "
                        f"{record['first']['s_per_generation']:.3f} s, evolved "
                        f"{record['evolved']['s_per_generation']:.3f} s",
                        flush=True,
                    )

    json_path, md_path, payload = write()
    print(md_path.read_text())
    print(f"written: {json_path}, {md_path}")
    return payload


if __name__ == "__main__":
    main()
