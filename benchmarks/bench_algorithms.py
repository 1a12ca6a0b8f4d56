"""Time per generation of every algorithm on the Arm, and MAP-Elites and ME-LS beside QDax's.

For each algorithm and sampling size (S = 1024 and 16384; Archive-sampling, PAS and the
Archive-sampling trade-off variants only where defined, S > 2048; the algorithms that take a
preference get the authors' Arm default, (1, 0)), the generations of one log segment are timed
as the runner runs them: one compiled ``lax.scan`` of ``ask -> evaluate -> tell``, warm
(compilation reported separately). Where QDax is installed, its ``MAPElites`` and ``MELS`` (``N
= 32``) run at the same batch, on the same centroids, with the same Iso+LineDD variation and the
noisy Arm scoring, under the same kind of ``lax.scan``. Targets: MAP-Elites at least 1.5x (S =
1024) and 3x (S = 16384) QDax's, ME-LS at least 3x QDax's MELS, Extract-MAP-Elites within 1.5x
of Archive-sampling's time per generation at the same S.

Usage::

    python benchmarks/bench_algorithms.py [--out benchmarks/results] [--generations 20]

Writes ``bench_algorithms.json`` and ``bench_algorithms.md``.
"""

from __future__ import annotations

import argparse
import functools
import sys
import time
from pathlib import Path

import jax
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, write_results

import uqd_algos
import uqd_envs
from uqd_algos.core import Problem
from uqd_algos.runner.fused import compiled_segment
from uqd_envs import archive

try:
    from qdax.core.containers.mapelites_repertoire import MapElitesRepertoire
    from qdax.core.emitters.mutation_operators import isoline_variation
    from qdax.core.emitters.standard_emitters import MixingEmitter
    from qdax.core.map_elites import MAPElites
    from qdax.core.mels import MELS
    from qdax.tasks.arm import noisy_arm_scoring_function
    from qdax.utils.metrics import default_qd_metrics

    HAVE_QDAX = True
except ImportError:  # pragma: no cover - depends on the environment
    HAVE_QDAX = False

NUM_CELLS = 1024
EXTRACT_VS_ARCHIVE = ("extract-map-elites", "archive-sampling")
MELS_SAMPLES = 32  # ME-LS's N, as registered
# (delta_f, delta_r) for the algorithms that take a preference: the authors' default for the Arm
# noise tasks (arm-v0 declares none); the timings do not depend on it
ARM_PREFERENCE = (1.0, 0.0)


def _centroids():
    return archive.cvt_centroids(jax.random.key(0), NUM_CELLS, descriptor_bounds=((0, 0), (1, 1)))


def _timed_segment(segment, state, key, generations, repeats):
    start = time.perf_counter()
    state, _ = segment(state, jax.random.fold_in(key, 0))
    jax.block_until_ready(state)
    first = time.perf_counter() - start
    times = []
    for repeat in range(repeats):
        start = time.perf_counter()
        state, _ = segment(state, jax.random.fold_in(key, repeat + 1))
        jax.block_until_ready(state)
        times.append(time.perf_counter() - start)
    warm = min(times)
    return warm / generations, first - warm


def bench_ours(name: str, sampling_size: int, generations: int, repeats: int) -> dict:
    task = uqd_envs.make("arm-v0")
    config = uqd_algos.make_config(name)
    problem = Problem(
        sampling_size=sampling_size,
        num_cells=NUM_CELLS,
        genotype_size=8,
        descriptor_size=2,
        genotype_bounds=(0.0, 1.0),
        preference=ARM_PREFERENCE,
    )
    algorithm = config.build(problem)
    lookup = archive.cell_lookup(_centroids())
    keys = jax.random.split(jax.random.key(1), 4)
    request = algorithm.init_request(task.init_params(keys[0], algorithm.budget.init_batch_size))
    fitness, descriptors = task.evaluate(
        request.genotypes, jax.random.split(keys[1], request.genotypes.shape[0])
    )
    state = jax.jit(algorithm.init)(keys[2], lookup, request, fitness, descriptors)
    if name == "adaptive-sampling" and sampling_size > 4096:
        generations = max(1, generations // 10)  # sequential: S rounds per generation
    fused = compiled_segment(algorithm, task, generations)

    def segment(state, key):
        return fused(state, key, np.int32(generations))

    per_generation, compile_s = _timed_segment(segment, state, keys[3], generations, repeats)
    return {
        "algorithm": name,
        "sampling_size": sampling_size,
        "batch_size": algorithm.budget.batch_size,
        "ms_per_generation": 1e3 * per_generation,
        "compile_s": compile_s,
        "generations_timed": generations,
    }


def bench_qdax(sampling_size: int, generations: int, repeats: int, *, mels: bool = False) -> dict:
    """QDax's ``MAPElites`` (batch ``S``) or ``MELS`` (``N = 32``, batch ``S // 32``)."""
    centroids = _centroids()
    scoring = functools.partial(
        noisy_arm_scoring_function, fit_variance=0.01, desc_variance=0.01, params_variance=0.0
    )
    batch = sampling_size // MELS_SAMPLES if mels else sampling_size
    emitter = MixingEmitter(
        mutation_fn=None,
        variation_fn=functools.partial(isoline_variation, iso_sigma=0.005, line_sigma=0.05),
        variation_percentage=1.0,
        batch_size=batch,
    )
    metrics = functools.partial(default_qd_metrics, qd_offset=1.0)
    if mels:
        algorithm = MELS(scoring, emitter, metrics, num_samples=MELS_SAMPLES)
    else:
        algorithm = MAPElites(
            scoring_function=scoring,
            emitter=emitter,
            metrics_function=metrics,
            repertoire_init=MapElitesRepertoire.init,
        )
    init_key, loop_key = jax.random.split(jax.random.key(2))
    genotypes = jax.random.uniform(jax.random.key(3), (batch, 8))
    repertoire, emitter_state, _ = algorithm.init(genotypes, centroids, init_key)

    @jax.jit
    def segment(carry, key):
        repertoire, emitter_state = carry
        (repertoire, emitter_state, _), _ = jax.lax.scan(
            algorithm.scan_update, (repertoire, emitter_state, key), None, length=generations
        )
        return (repertoire, emitter_state), None

    per_generation, compile_s = _timed_segment(
        segment, (repertoire, emitter_state), loop_key, generations, repeats
    )
    return {"ms_per_generation": 1e3 * per_generation, "compile_s": compile_s}


def _ours(results, size, name):
    return next((r for r in results if r["sampling_size"] == size and r["algorithm"] == name), None)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--generations", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--sizes", type=int, nargs="+", default=[1024, 16384])
    parser.add_argument("--algorithms", nargs="+", default=list(uqd_algos.list_algorithms()))
    args = parser.parse_args(argv)

    results, comparisons, ratios = [], [], []
    for size in args.sizes:
        for name in args.algorithms:
            try:
                uqd_algos.make_config(name).budget(size, NUM_CELLS)
            except ValueError:
                continue  # undefined at this sampling size (AS, PAS for S <= 2048)
            results.append(bench_ours(name, size, args.generations, args.repeats))
            print(f"S={size} {name}: {results[-1]['ms_per_generation']:.2f} ms/generation")
        for name, mels in (("map-elites", False), ("map-elites-low-spread", True)):
            ours = _ours(results, size, name)
            if not HAVE_QDAX or ours is None:
                continue
            theirs = bench_qdax(size, args.generations, args.repeats, mels=mels)
            comparisons.append(
                {
                    "algorithm": name,
                    "qdax": "MELS" if mels else "MAPElites",
                    "sampling_size": size,
                    "uqd_ms_per_generation": ours["ms_per_generation"],
                    "qdax_ms_per_generation": theirs["ms_per_generation"],
                    "speedup": theirs["ms_per_generation"] / ours["ms_per_generation"],
                    "qdax_compile_s": theirs["compile_s"],
                }
            )
            print(f"S={size} QDax {comparisons[-1]['qdax']}: {theirs['ms_per_generation']:.2f} ms")
        extract, sampling = (_ours(results, size, n) for n in EXTRACT_VS_ARCHIVE)
        if extract and sampling:
            ratios.append(
                {
                    "sampling_size": size,
                    "extract_ms_per_generation": extract["ms_per_generation"],
                    "archive_sampling_ms_per_generation": sampling["ms_per_generation"],
                    "ratio": extract["ms_per_generation"] / sampling["ms_per_generation"],
                }
            )
    payload = {
        "machine": machine(),
        "num_cells": NUM_CELLS,
        "algorithms": results,
        "vs_qdax": comparisons,
        "extract_vs_archive_sampling": ratios,
        "targets": {
            "map-elites": {"S=1024": ">= 1.5x QDax", "S=16384": ">= 3x QDax"},
            "map-elites-low-spread": ">= 3x QDax MELS",
            "extract-map-elites": "<= 1.5x archive-sampling's time per generation",
        },
    }
    rows = [
        [
            r["algorithm"],
            r["sampling_size"],
            r["batch_size"],
            f"{r['ms_per_generation']:.2f}",
            f"{r['compile_s']:.1f}",
            "",
        ]
        for r in results
    ]
    for c in comparisons:
        rows.append(
            [
                f"QDax {c['qdax']}",
                c["sampling_size"],
                c["sampling_size"] // (MELS_SAMPLES if c["qdax"] == "MELS" else 1),
                f"{c['qdax_ms_per_generation']:.2f}",
                f"{c['qdax_compile_s']:.1f}",
                f"{c['algorithm']} is {c['speedup']:.1f}x faster",
            ]
        )
    for r in ratios:
        rows.append(
            [
                "extract-map-elites / archive-sampling",
                r["sampling_size"],
                "",
                f"{r['ratio']:.2f}x",
                "",
                "time per generation ratio (target <= 1.5)",
            ]
        )
    json_path, md_path = write_results(
        args.out,
        "bench_algorithms",
        payload,
        ["algorithm", "S", "batch", "ms / generation", "compile (s)", "note"],
        rows,
    )
    print(md_path.read_text())
    print(f"written: {json_path}, {md_path}")
    return payload


if __name__ == "__main__":
    main()
