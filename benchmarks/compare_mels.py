"""MAP-Elites-Low-Spread against QDax's ``MELS`` on the noisy Arm: the same run, two codes.

Both run on the same task (``arm-v0``'s evaluation, wrapped as a QDax scoring function), the
same CVT centroids, sampling size, ``N`` and Iso+LineDD variation, from ``floor(S / N)``
initial genotypes, for the same generations, over several seeds each. Both final archives are
scored by the same function (:func:`uqd_envs.adapters.score_archive`, the median of ``M``
re-evaluations), and their mean spread (the stored spread averaged over filled cells) is
compared too. A two-sided Mann-Whitney rank-sum test per quantity says whether the two codes'
distributions differ; ``p > 0.05`` on both is the agreement the reference needs. Ours runs
twice: with its registered rule for several passing candidates of one cell in a batch (the
fittest wins) and with QDax's (the last wins, ``batch_ties="last"``), the like-for-like check.

Usage::

    python benchmarks/compare_mels.py [--seeds 5] [--generations 100] [--sampling-size 4096]
        [--ties fittest last]

Writes ``compare_mels.json`` and ``compare_mels.md``.
"""

from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, write_results

import uqd_algos
import uqd_envs
from uqd_envs import adapters

TASK = "arm-v0"
TIES = ("fittest", "last")  # ours: the registered rule, and QDax's


def _scores(task, arrays: adapters.ArchiveArrays, spreads, seed: int, num_reevals: int) -> dict:
    scores = adapters.score_archive(
        task, arrays, key=jax.random.key(10_000 + seed), num_reevals=num_reevals
    )
    filled = np.asarray(arrays.occupancy)
    return {
        "corrected_qd_score": scores.corrected_qd_score,
        "qd_score": scores.qd_score,
        "coverage": scores.coverage,
        "mean_spread": float(np.mean(np.asarray(spreads)[filled])) if filled.any() else 0.0,
    }


def run_ours(args, seed: int, ties: str) -> tuple[dict, np.ndarray]:
    """Our run and its scores, with the CVT centroids (a sweep's: ``centroid_seed=0``)."""
    task = uqd_envs.make(TASK)
    config = uqd_algos.make_config(
        "map-elites-low-spread", num_samples=args.num_samples, batch_ties=ties
    )
    result = uqd_algos.run(
        config,
        task,
        args.sampling_size,
        args.generations,
        jax.random.key(seed),
        log_every=args.generations,
        num_reevals=8,
        num_cells=args.num_cells,
        centroid_seed=0,
        progress=False,
    )
    centroids = np.asarray(result.centroids)
    top = result.archive
    filled = np.asarray(top.fitness) > -np.inf
    arrays = adapters.ArchiveArrays(
        np.asarray(top.genotypes),
        np.asarray(top.fitness),
        np.where(filled[:, None], np.asarray(top.descriptors), np.nan),
        filled,
        centroids,
    )
    spreads = np.asarray(result.store.extra["spread"][:, 0])
    return _scores(task, arrays, spreads, seed, args.num_reevals), centroids


def run_qdax(args, seed: int, centroids: np.ndarray) -> dict:
    """QDax's MELS run on the same task and centroids, and its scores."""
    from qdax.core.containers.mels_repertoire import MELSRepertoire
    from qdax.core.emitters.mutation_operators import isoline_variation
    from qdax.core.emitters.standard_emitters import MixingEmitter
    from qdax.core.mels import MELS
    from qdax.utils.metrics import default_qd_metrics

    task = uqd_envs.make(TASK)

    def scoring(genotypes, key):  # our task, one key per individual, as a QDax scorer
        fitness, descriptors = task.evaluate_fn(
            genotypes, jax.random.split(key, genotypes.shape[0])
        )
        return fitness, descriptors, {}

    batch = args.sampling_size // args.num_samples
    emitter = MixingEmitter(
        mutation_fn=None,
        variation_fn=functools.partial(isoline_variation, iso_sigma=0.005, line_sigma=0.05),
        variation_percentage=1.0,
        batch_size=batch,
    )
    mels = MELS(
        scoring_function=scoring,
        emitter=emitter,
        metrics_function=functools.partial(default_qd_metrics, qd_offset=task.spec.qd_offset),
        num_samples=args.num_samples,
    )
    centroids = jnp.asarray(centroids)
    init_key, params_key, loop_key = jax.random.split(jax.random.key(seed), 3)
    genotypes = task.init_params(params_key, batch)
    repertoire, emitter_state, _ = mels.init(genotypes, centroids, init_key)

    @jax.jit
    def generations(repertoire, emitter_state, key):
        (repertoire, emitter_state, _), _ = jax.lax.scan(
            mels.scan_update, (repertoire, emitter_state, key), None, length=args.generations
        )
        return repertoire

    repertoire = generations(repertoire, emitter_state, loop_key)
    assert isinstance(repertoire, MELSRepertoire)
    arrays = adapters.from_qdax(repertoire)
    return _scores(task, arrays, jnp.asarray(repertoire.spreads), seed, args.num_reevals)


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--generations", type=int, default=100)
    parser.add_argument("--sampling-size", type=int, default=4096)
    parser.add_argument("--num-samples", type=int, default=32)
    parser.add_argument("--num-cells", type=int, default=1024)
    parser.add_argument("--num-reevals", type=int, default=512)
    parser.add_argument("--ties", nargs="+", choices=TIES, default=list(TIES))
    args = parser.parse_args(argv)

    runs = {f"uqd_algos[{ties}]": [] for ties in args.ties} | {"qdax": []}
    for seed in range(args.seeds):
        for ties in args.ties:
            ours, centroids = run_ours(args, seed, ties)
            runs[f"uqd_algos[{ties}]"].append(ours)
        runs["qdax"].append(run_qdax(args, seed, centroids))
        print(f"seed {seed}: " + ", ".join(f"{code} {r[-1]}" for code, r in runs.items()))
    comparison = {}
    for ties in args.ties:
        for quantity in ("corrected_qd_score", "mean_spread", "coverage"):
            ours = [r[quantity] for r in runs[f"uqd_algos[{ties}]"]]
            theirs = [r[quantity] for r in runs["qdax"]]
            test = stats.mannwhitneyu(ours, theirs, alternative="two-sided")
            comparison[f"{quantity} [{ties}]"] = {
                "uqd_algos_median": float(np.median(ours)),
                "qdax_median": float(np.median(theirs)),
                "p_value": float(test.pvalue),
                "agree": bool(test.pvalue > 0.05),
            }
    payload = {
        "machine": machine(),
        "task": TASK,
        "settings": vars(args) | {"out": str(args.out)},
        "runs": runs,
        "comparison": comparison,
    }
    rows = [
        [
            quantity,
            f"{c['uqd_algos_median']:.4g}",
            f"{c['qdax_median']:.4g}",
            f"{c['p_value']:.3f}",
            "yes" if c["agree"] else "no",
        ]
        for quantity, c in comparison.items()
    ]
    json_path, md_path = write_results(
        args.out,
        "compare_mels",
        payload,
        [
            "quantity [our batch ties]",
            "uqd_algos median",
            "QDax MELS median",
            "rank-sum p",
            "agree",
        ],
        rows,
    )
    print(md_path.read_text())
    print(f"written: {json_path}, {md_path}")
    return payload


if __name__ == "__main__":
    main()
