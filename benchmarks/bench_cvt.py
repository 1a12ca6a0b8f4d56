"""CVT centroids: the seconds of one fresh computation, side by side with QDax where installed.

:func:`uqd_envs.archive.cvt_centroids` computes a key's centroids once per process (k-means++
seeding, then Lloyd iterations with Hamerly's bounds, on 50,000 uniform samples); every run of
a new seed, and every fresh process (a ``uqd`` command, a sweep worker), pays one computation.
Each figure is the median of ``--repeats`` computations (after one outside the figures) with
the process's kept centroids cleared before each; QDax's ``compute_cvt_centroids``
(scikit-learn's ``KMeans``, one k-means++ start) runs on the same sizes.

Usage::

    python benchmarks/bench_cvt.py [--out benchmarks/results] [--repeats 5] [--cells 64 1024]

Writes ``bench_cvt.json`` and ``bench_cvt.md`` into ``--out``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, time_call, write_results

from uqd_envs import archive, centroids

try:  # optional: side-by-side figures
    from qdax.core.containers.mapelites_repertoire import compute_cvt_centroids

    HAVE_QDAX = True
except ImportError:  # pragma: no cover - depends on the environment
    HAVE_QDAX = False

NUM_SAMPLES = 50_000


def bench_cells(num_cells: int, dims: int, repeats: int, num_samples: int) -> dict:
    bounds = ((0.0,) * dims, (1.0,) * dims)

    def ours():
        centroids._unit_cvt.cache_clear()  # a fresh computation, as in a new process
        archive.cvt_centroids(
            jax.random.key(0), num_cells, descriptor_bounds=bounds, num_samples=num_samples
        ).block_until_ready()

    # a first call outside the figures (JAX's few eager operations compile), then the repeats
    record = {"cells": num_cells, "dims": dims, "num_samples": num_samples}
    record["uqd"] = time_call(ours, repeats=repeats, min_seconds=0)
    record["uqd_s"] = record["uqd"]["median_s"]
    if HAVE_QDAX:

        def theirs():
            return compute_cvt_centroids(dims, num_samples, num_cells, 0.0, 1.0, jax.random.key(0))

        record["qdax"] = time_call(theirs, repeats=max(1, repeats // 2), min_seconds=0)
        record["qdax_s"] = record["qdax"]["median_s"]
        record["ratio_qdax_over_uqd"] = record["qdax_s"] / record["uqd_s"]
    return record


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cells", type=int, nargs="+", default=[64, 256, 1024])
    parser.add_argument("--dims", type=int, nargs="+", default=[2], help="descriptor sizes")
    parser.add_argument("--num-samples", type=int, default=NUM_SAMPLES)
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    results = [
        bench_cells(cells, dims, args.repeats, args.num_samples)
        for dims in args.dims
        for cells in args.cells
    ]
    payload = {
        "machine": machine(),
        "settings": {"repeats": args.repeats, "num_samples": args.num_samples},
        "results": results,
    }

    def fmt(value, spec=".2f"):
        return "n/a" if value is None else format(value, spec)

    rows = [
        [
            f"{r['cells']} cells, {r['dims']} dims, {r['num_samples']:,} samples (s)",
            fmt(r["uqd_s"]),
            fmt(r.get("qdax_s")),
            fmt(r.get("ratio_qdax_over_uqd")) + "x",
        ]
        for r in results
    ]
    paths = write_results(
        args.out, "bench_cvt", payload, ["CVT", "uqdbench", "QDax", "ratio"], rows
    )
    print(paths[1].read_text())
    return payload


if __name__ == "__main__":
    main()
