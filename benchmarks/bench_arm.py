"""Arm throughput and corrected-archive time, side by side with QDax where it is installed.

Figures (whole seconds and rates, never asserted):

* Arm evaluations per second at batch 1024, 16384 and 262144: ``task.evaluate`` (checked entry
  point, keys already split) and the jitted in-loop form (``evaluate_fn`` with the key split
  inside, as a runner uses it); QDax's ``noisy_arm_scoring_function`` under ``jax.jit``.
* The corrected archive of a full 1024-cell archive with M = 512 re-evaluations
  (:func:`uqd_envs.metrics.reevaluate`, median, with the standard deviations) against QDax's
  ``reevaluation_function`` (median, corrected archive only).
* Peak working memory of a re-evaluation of 1024 cells x 512 x 296 genes, chunked (default) and
  unchunked, measured by sampling the process RSS in a subprocess.

Usage::

    python benchmarks/bench_arm.py [--out benchmarks/results] [--quick]

Writes ``bench_arm.json`` and ``bench_arm.md`` into ``--out``.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import block, machine, time_call, write_results

import uqd_envs
from uqd_envs import archive, metrics

try:  # optional: side-by-side figures
    import qdax  # noqa: F401
    from qdax.core.containers.mapelites_repertoire import MapElitesRepertoire
    from qdax.tasks.arm import noisy_arm_scoring_function
    from qdax.utils.uncertainty_metrics import reevaluation_function

    HAVE_QDAX = True
except ImportError:  # pragma: no cover - depends on the environment
    HAVE_QDAX = False

NOISE_STD = 0.01
GENES_FOR_MEMORY = 296  # the Ant's genotype size


def bench_throughput(batch: int, repeats: int) -> dict:
    task = uqd_envs.make("arm-v0")
    params_key, keys_key, loop_key = jax.random.split(jax.random.key(0), 3)
    params = task.random_params(params_key, batch)
    keys = jax.random.split(keys_key, batch)
    result = {"batch": batch}

    checked = time_call(lambda: task.evaluate(params, jax.random.clone(keys)), repeats=repeats)
    result["uqd_checked_evals_per_s"] = batch / checked["median_s"]

    @jax.jit
    def in_loop(params, key):
        return task.evaluate_fn(params, jax.random.split(key, params.shape[0]))

    loop = time_call(lambda: in_loop(params, jax.random.clone(loop_key)), repeats=repeats)
    result["uqd_jit_evals_per_s"] = batch / loop["median_s"]
    result["uqd_jit_compile_s"] = loop["first_s"] - loop["median_s"]

    if HAVE_QDAX:
        scoring = jax.jit(
            functools.partial(
                noisy_arm_scoring_function,
                fit_variance=NOISE_STD,
                desc_variance=NOISE_STD,
                params_variance=0.0,
            )
        )
        qdax_time = time_call(lambda: scoring(params, jax.random.clone(loop_key)), repeats=repeats)
        result["qdax_jit_evals_per_s"] = batch / qdax_time["median_s"]
        result["ratio_uqd_jit_over_qdax"] = (
            result["uqd_jit_evals_per_s"] / result["qdax_jit_evals_per_s"]
        )
    return result


def _full_archive(task, centroids):
    """A full archive: one genotype per cell, with its stored noisy evaluation."""
    params_key, keys_key = jax.random.split(jax.random.key(1))
    genotypes = task.random_params(params_key, centroids.shape[0])
    fitness, descriptors = task.evaluate(genotypes, jax.random.split(keys_key, genotypes.shape[0]))
    return genotypes, fitness, descriptors


def bench_corrected(repeats: int, num_cells: int, num_reevals: int) -> dict:
    task = uqd_envs.make("arm-v0")
    centroids = archive.cvt_centroids(
        jax.random.key(0), num_cells, descriptor_bounds=task.spec.descriptor_bounds
    )
    genotypes, fitness, descriptors = _full_archive(task, centroids)
    occupancy = jnp.ones((num_cells,), bool)
    key = jax.random.key(2)

    def ours():
        return metrics.reevaluate(
            task,
            genotypes,
            key=jax.random.clone(key),
            centroids=centroids,
            occupancy=occupancy,
            num_reevals=num_reevals,
        )

    timing = time_call(ours, repeats=repeats)
    result = {
        "cells": num_cells,
        "num_reevals": num_reevals,
        "uqd_s": timing["median_s"],
        "uqd_first_call_s": timing["first_s"],
    }
    if HAVE_QDAX:
        # QDax stores fitness as (C, 1); every cell filled, as for ours
        repertoire = MapElitesRepertoire.init(
            genotypes=genotypes,
            fitnesses=fitness[:, None],
            descriptors=descriptors,
            centroids=centroids,
        )
        repertoire = repertoire.replace(genotypes=genotypes, fitnesses=fitness[:, None])
        empty = MapElitesRepertoire.init_default(genotype=genotypes[0], centroids=centroids)
        scoring = functools.partial(
            noisy_arm_scoring_function,
            fit_variance=NOISE_STD,
            desc_variance=NOISE_STD,
            params_variance=0.0,
        )

        def theirs():
            return reevaluation_function(
                repertoire=repertoire,
                key=jax.random.clone(key),
                empty_corrected_repertoire=empty,
                scoring_fn=scoring,
                num_reevals=num_reevals,
            )

        qdax_timing = time_call(theirs, repeats=repeats)
        result["qdax_s"] = qdax_timing["median_s"]
        result["qdax_first_call_s"] = qdax_timing["first_s"]
        result["ratio_qdax_over_uqd"] = qdax_timing["median_s"] / timing["median_s"]
    return result


def _rss_bytes() -> int:
    with open("/proc/self/statm") as statm:
        return int(statm.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def memory_probe(chunked: bool, task_id: str, num_cells: int, num_reevals: int) -> dict:
    """Peak RSS growth of a warm re-evaluation of num_cells x num_reevals x 296 genes."""
    task = uqd_envs.make(task_id, num_joints=GENES_FOR_MEMORY)
    centroids = archive.cvt_centroids(
        jax.random.key(0), num_cells, descriptor_bounds=task.spec.descriptor_bounds
    )
    genotypes = task.random_params(jax.random.key(1), num_cells)
    occupancy = jnp.ones((num_cells,), bool)
    chunk = 65_536 if chunked else num_cells * num_reevals

    def call(seed):
        return metrics.reevaluate(
            task,
            genotypes,
            key=jax.random.key(seed),
            centroids=centroids,
            occupancy=occupancy,
            num_reevals=num_reevals,
            max_evaluations_per_chunk=chunk,
        )

    block(call(0))  # compile
    baseline = _rss_bytes()
    peak = [baseline]
    done = threading.Event()

    def sample():
        while not done.is_set():
            peak[0] = max(peak[0], _rss_bytes())
            time.sleep(0.0005)

    sampler = threading.Thread(target=sample)
    sampler.start()
    start = time.perf_counter()
    block(call(1))
    elapsed = time.perf_counter() - start
    done.set()
    sampler.join()
    return {
        "task": task_id,
        "genes": GENES_FOR_MEMORY,
        "cells": num_cells,
        "num_reevals": num_reevals,
        "chunked": chunked,
        "max_evaluations_per_chunk": chunk,
        "peak_working_mb": (peak[0] - baseline) / 2**20,
        "seconds": elapsed,
        "path": "fast (simulate once)" if task.spec.has_outcome_only_noise else "full",
    }


def bench_memory(num_cells: int, num_reevals: int, task_ids: tuple[str, ...]) -> list[dict]:
    results = []
    for task_id in task_ids:
        for chunked in (True, False):
            probe = [task_id, str(int(chunked)), str(num_cells), str(num_reevals)]
            output = subprocess.run(
                [sys.executable, __file__, "--memory-probe", *probe],
                capture_output=True,
                text=True,
                check=True,
            )
            results.append(json.loads(output.stdout.strip().splitlines()[-1]))
    return results


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--quick", action="store_true", help="fewer repeats, skip 262144")
    parser.add_argument(
        "--smoke", action="store_true", help="tiny sizes: checks that the script runs (tests)"
    )
    parser.add_argument("--memory-probe", nargs=4, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.memory_probe:
        task_id, chunked, num_cells, num_reevals = args.memory_probe
        print(
            json.dumps(memory_probe(bool(int(chunked)), task_id, int(num_cells), int(num_reevals)))
        )
        return {}

    if args.smoke:
        repeats, batches, num_cells, num_reevals = 1, (64,), 32, 16
    elif args.quick:
        repeats, batches, num_cells, num_reevals = 3, (1024, 16384), 1024, 512
    else:
        repeats, batches, num_cells, num_reevals = 10, (1024, 16384, 262144), 1024, 512
    throughput = [bench_throughput(b, repeats) for b in batches]
    corrected = bench_corrected(repeats, num_cells, num_reevals)
    # the full path (parameter noise) and the fast one (outcome noise only); a smoke run
    # checks the probes on the full path alone
    memory_tasks = (
        ("arm-selected-joints-v0",) if args.smoke else ("arm-selected-joints-v0", "arm-v0")
    )
    memory = bench_memory(num_cells, num_reevals, memory_tasks)
    payload = {
        "machine": machine(),
        "throughput": throughput,
        "corrected_archive": corrected,
        "reevaluation_memory": memory,
        "targets": {"arm_throughput_vs_qdax": ">= 1.0x", "corrected_archive_vs_qdax": ">= 3x"},
    }

    def fmt(value, spec=",.0f"):
        return "n/a" if value is None else format(value, spec)

    rows = []
    for r in throughput:
        rows.append(
            [
                f"Arm evals/s, batch {r['batch']}",
                fmt(r["uqd_jit_evals_per_s"]),
                fmt(r.get("qdax_jit_evals_per_s")),
                fmt(r.get("ratio_uqd_jit_over_qdax"), ".2f") + "x",
                f"checked evaluate: {fmt(r['uqd_checked_evals_per_s'])}/s",
            ]
        )
    rows.append(
        [
            f"Corrected archive, {num_cells} cells x M={num_reevals} (s)",
            fmt(corrected["uqd_s"], ".4f"),
            fmt(corrected.get("qdax_s"), ".4f"),
            fmt(corrected.get("ratio_qdax_over_uqd"), ".2f") + "x",
            "ours includes the standard deviations",
        ]
    )
    for m in memory:
        rows.append(
            [
                f"Re-eval peak memory, {m['task']}, {m['cells']} cells x M={m['num_reevals']} x "
                f"{m['genes']} genes, "
                f"{'chunked' if m['chunked'] else 'unchunked'} (MB)",
                fmt(m["peak_working_mb"], ".1f"),
                "",
                "",
                f"{m['path']}, {m['seconds']:.2f} s",
            ]
        )
    json_path, md_path = write_results(
        args.out, "bench_arm", payload, ["figure", "uqdbench", "QDax", "ratio", "note"], rows
    )
    print(md_path.read_text())
    print(f"written: {json_path}, {md_path}")
    return payload


if __name__ == "__main__":
    main()
