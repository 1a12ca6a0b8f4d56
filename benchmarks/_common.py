"""Shared helpers of the benchmark scripts: timing, machine facts, JSON and markdown output."""

from __future__ import annotations

import json
import os
import platform
import statistics
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import jax


def block(tree: Any) -> Any:
    """Waits for every array of a pytree."""
    return jax.tree_util.tree_map(
        lambda x: x.block_until_ready() if hasattr(x, "block_until_ready") else x, tree
    )


def time_call(fn: Callable[[], Any], *, repeats: int, min_seconds: float = 0.5) -> dict:
    """Times ``fn`` once cold (compile included) then ``repeats`` times warm.

    Returns:
        ``{"first_s", "median_s", "min_s", "repeats"}``; at least ``repeats`` warm calls and at
        least ``min_seconds`` of warm calls in total.
    """
    start = time.perf_counter()
    block(fn())
    first = time.perf_counter() - start
    warm: list[float] = []
    while len(warm) < repeats or sum(warm) < min_seconds:
        start = time.perf_counter()
        block(fn())
        warm.append(time.perf_counter() - start)
        if len(warm) >= 1000:
            break
    return {
        "first_s": first,
        "median_s": statistics.median(warm),
        "min_s": min(warm),
        "repeats": len(warm),
    }


def time_interleaved(fns: dict[str, Callable[[], Any]], *, repeats: int) -> dict[str, dict]:
    """Times several callables against each other: each once cold, then ``repeats`` rounds warm.

    Within a round every callable runs once, in turn, so a slow phase of the machine (another
    process, frequency scaling) falls on all of them alike rather than on whichever ran then.

    Returns:
        Per name, the :func:`time_call` record (``first_s``, ``median_s``, ``min_s``,
        ``repeats``) with the warm ``times`` in round order.
    """
    first: dict[str, float] = {}
    for name, fn in fns.items():
        start = time.perf_counter()
        block(fn())
        first[name] = time.perf_counter() - start
    warm: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(repeats):
        for name, fn in fns.items():
            start = time.perf_counter()
            block(fn())
            warm[name].append(time.perf_counter() - start)
    return {
        name: {
            "first_s": first[name],
            "median_s": statistics.median(times),
            "min_s": min(times),
            "repeats": len(times),
            "times": times,
        }
        for name, times in warm.items()
    }


def machine() -> dict:
    """Facts about the machine and the library versions."""
    versions = {}
    for name in ("jax", "jaxlib", "numpy", "scipy", "qdax", "mujoco", "brax", "gymnasium"):
        try:
            versions[name] = __import__(name).__version__
        except ImportError:
            versions[name] = None
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_count": os.cpu_count(),
        "jax_backend": jax.default_backend(),
        "devices": [str(d) for d in jax.devices()],
        "versions": versions,
    }


def write_results(
    out_dir: Path, name: str, payload: dict, headers: Sequence[str], rows: Sequence[Sequence]
) -> tuple[Path, Path]:
    """Writes ``name.json`` (the payload) and ``name.md`` (a markdown table) into ``out_dir``."""
    out_dir.mkdir(parents=True, exist_ok=True)
    json_path = out_dir / f"{name}.json"
    md_path = out_dir / f"{name}.md"
    json_path.write_text(json.dumps(payload, indent=2, sort_keys=True) + "\n")
    lines = [
        f"# {name}",
        "",
        f"Machine: {payload['machine']['processor']}, {payload['machine']['cpu_count']} cores, "
        f"backend {payload['machine']['jax_backend']}; "
        + ", ".join(
            f"{package} {version}"
            for package, version in payload["machine"]["versions"].items()
            if package in ("jax", "qdax", "mujoco") and version is not None
        )
        + ".",
        "",
        "| " + " | ".join(headers) + " |",
        "|" + "---|" * len(headers),
    ]
    lines += ["| " + " | ".join(str(cell) for cell in row) + " |" for row in rows]
    md_path.write_text("\n".join(lines) + "\n")
    return json_path, md_path
