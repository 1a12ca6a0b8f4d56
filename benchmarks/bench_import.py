"""Start-up cost: the seconds a fresh Python process takes to import JAX and the package.

Every ``uqd`` command, every sweep worker (a process of its own) and every test process pays
it before any work, so a slow import multiplies. Each module is imported in a fresh
interpreter, ``--repeats`` times, the modules in turn within each round (a slow phase of the
machine falls on all alike); the figure is the median wall time of ``python -c "import M"``
less that of ``python -c "pass"`` (the interpreter's own start). The record names the
versions of the packages whose import dominates (ml_dtypes 0.7.0 alone took 1.1 s with NumPy
2.4, hence its exclusion in ``pyproject.toml``).

Usage::

    python benchmarks/bench_import.py [--out benchmarks/results] [--repeats 7]

Writes ``bench_import.json`` and ``bench_import.md`` into ``--out``.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import time
from importlib import metadata
from pathlib import Path

from _common import machine, write_results

MODULES = ("numpy", "ml_dtypes", "jax", "uqd_envs", "uqd_algos.cli")
"""What is imported, each in a fresh process: the chain from NumPy to the ``uqd`` command."""


def _wall_s(code: str) -> float:
    start = time.perf_counter()
    subprocess.run([sys.executable, "-c", code], check=True)
    return time.perf_counter() - start


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--repeats", type=int, default=7, help="fresh processes per module")
    parser.add_argument(
        "--modules", nargs="+", default=list(MODULES), help="modules to import, in this order"
    )
    args = parser.parse_args(argv)
    if args.repeats < 1:
        parser.error(f"--repeats must be >= 1, got {args.repeats}")
    times: dict[str, list[float]] = {"(interpreter)": []}
    times |= {module: [] for module in args.modules}
    for _ in range(args.repeats):
        for name in times:
            times[name].append(_wall_s("pass" if name == "(interpreter)" else f"import {name}"))
    start_s = statistics.median(times["(interpreter)"])
    results = [
        {
            "module": module,
            "import_s": statistics.median(times[module]) - start_s,
            "min_import_s": min(times[module]) - start_s,
            "times": times[module],
        }
        for module in args.modules
    ]
    versions = {}
    for package in ("numpy", "ml_dtypes", "jax", "jaxlib", "scipy"):
        try:
            versions[package] = metadata.version(package)
        except metadata.PackageNotFoundError:
            versions[package] = None
    payload = {
        "machine": machine(),
        "settings": {"repeats": args.repeats, "interpreter_s": start_s},
        "import_versions": versions,
        "results": results,
    }
    headers = ["module", "import (s, median)", "fastest (s)"]
    rows = [
        [
            r["module"] + (f" {versions[r['module']]}" if versions.get(r["module"]) else ""),
            f"{r['import_s']:.2f}",
            f"{r['min_import_s']:.2f}",
        ]
        for r in results
    ]
    paths = write_results(args.out, "bench_import", payload, headers, rows)
    print("versions: " + ", ".join(f"{name} {version}" for name, version in versions.items()))
    for row in rows:
        print("  ".join(row))
    print("wrote " + ", ".join(str(p) for p in paths))
    return payload


if __name__ == "__main__":
    main()
