"""Loading a result store and the per-run figures of the paper's comparison.

See docs/methodology.md: Reproducibility-Score and Fitness-Reproducibility-Score; Time to
convergence; Pareto plot.

:func:`load_runs` reads the finished runs of a store; :func:`summarise` gives one record per run:
the final QD-Score and corrected QD-Score, the QD-Score loss, the corrected coverage, the time to
convergence (the first logged time at which the corrected QD-Score reaches 95% of its final
value, paper definition) on two clocks (``time_to_convergence_s`` on the algorithm's time,
compilation excluded, which compares algorithms fairly; ``time_to_convergence_wall_s`` with the
compilation, the paper's clock), and the Reproducibility-Score and Fitness-Reproducibility-Score
with the per-cell ``V_max`` pooled over every compared run of the same task
(:func:`pool_archives` gives the per-cell terms and ``V_max`` themselves). The ``best_*`` fields
are the paper's best-solution variant (its appendix "Notes on metric computation"): each cell's
best solution re-evaluated, which differs from the main fields only for Deep-Grid.

Runs pool only when they share an archive geometry and dynamics: same task, backend, number of
cells and centroid seed (a sweep's default). Runs of one task on two backends (Brax's spring
pipeline and MuJoCo, say) simulate different dynamics and are never compared with each other.
"""

from __future__ import annotations

import dataclasses
import os
import warnings
from collections import defaultdict
from collections.abc import Sequence
from typing import Any

import numpy as np

from uqd_algos.experiments.spec import RunSpec
from uqd_algos.experiments.store import DamagedFileWarning, ResultStore, RunStore

__all__ = [
    "SUMMARY_FIELDS",
    "PoolArchives",
    "RunRecord",
    "finished_record",
    "load_runs",
    "pool_archives",
    "summarise",
]

SUMMARY_FIELDS = (
    "task",
    "backend",
    "label",
    "algorithm",
    "sampling_size",
    "seed",
    "generations",
    "evaluations",
    "time_s",
    "wall_s",
    "qd_score",
    "corrected_qd_score",
    "qd_score_loss",
    "corrected_coverage",
    "time_to_convergence_s",
    "time_to_convergence_wall_s",
    "reproducibility_score",
    "fitness_reproducibility_score",
    "best_corrected_qd_score",
    "best_qd_score_loss",
    "best_time_to_convergence_s",
    "mean_corrected_fitness",
    "archive_reproducibility",
    "mean_true_spread",
)


@dataclasses.dataclass(frozen=True, kw_only=True)
class RunRecord:
    """A finished run: its spec, log rows, and its store for the archives.

    Attributes:
        spec: The run spec.
        rows: The log rows as columns.
        store: The run's directory, whose :meth:`~RunStore.read_result` gives the archives.
        backend: The backend its task ran on (see :attr:`uqd_algos.RunResult.backend`).
    """

    spec: RunSpec
    rows: dict[str, np.ndarray]
    store: RunStore
    backend: str

    def arrays(self, *names: str) -> dict[str, np.ndarray]:
        """Some of the final archive arrays (only those are read from disk)."""
        with np.load(self.store.path / "result.npz", allow_pickle=False) as data:
            return {name: data[name] for name in names}

    @property
    def pool(self) -> tuple[str, str, int, int]:
        """The runs it is compared with share this: ``(task, backend, cells, centroid seed)``."""
        return (self.spec.task, self.backend, self.spec.num_cells, self.spec.centroid_seed)


def load_runs(root: str | os.PathLike) -> list[RunRecord]:
    """The finished runs of the store at ``root``, sorted by run id.

    A finished run with an unreadable result, rows or spec file, and a run directory without
    its ``spec.json``, are left out, each with a
    :class:`~uqd_algos.experiments.store.DamagedFileWarning` naming the file.

    Raises:
        FileNotFoundError: If ``root`` holds no run.
    """
    store = ResultStore(root)
    ids = store.run_ids()
    if not ids:
        where = os.fspath(root)
        if os.path.isfile(os.path.join(where, "run.json")):  # the --out of `uqd run`
            raise FileNotFoundError(
                f"{where!r} holds the results of one `uqd run` (run.json, rows.csv): a report "
                "reads the store of a sweep (the --out of `uqd sweep`, which runs the "
                "algorithms, tasks and seeds of a config)"
            )
        if not os.path.exists(where):
            raise FileNotFoundError(f"no result store at {where!r}: it does not exist")
        unnamed = store.runs_without_spec()
        if unnamed:
            raise FileNotFoundError(
                f"no runs in {where!r} with a spec: {len(unnamed)} run directories have lost "
                f"their spec.json (for example {unnamed[0]}); run uqd sweep again to rewrite them"
            )
        raise FileNotFoundError(f"no runs in {where!r} (expected {root}/runs/*/spec.json)")
    for path in store.runs_without_spec():
        warnings.warn(
            f"{path / 'spec.json'} is missing; the run in {path} is left out (uqd sweep "
            "rewrites it)",
            DamagedFileWarning,
            stacklevel=2,
        )
    records = (finished_record(store.run(run_id)) for run_id in ids)
    return [record for record in records if record is not None]


def finished_record(run: RunStore) -> RunRecord | None:
    """The record of a finished run; ``None`` if it is unfinished or damaged.

    A damaged file is named in a :class:`~uqd_algos.experiments.store.DamagedFileWarning`.
    """
    spec = run.read_spec_or_none()
    if spec is None or not run.check_finished(repair=False):
        return None
    rows = run.read_rows_or_none()
    if rows is None:
        return None
    backend = run.read_backend() or _declared_backend(spec)
    return RunRecord(spec=spec, rows=rows, store=run, backend=backend)


def _declared_backend(spec: RunSpec) -> str:
    """The backend of a run stored before runs recorded theirs: its task's, with its options."""
    import uqd_envs

    return uqd_envs.make(spec.task, **dict(spec.task_options)).spec.backends[0]


@dataclasses.dataclass(frozen=True, kw_only=True)
class PoolArchives:
    """The per-cell reproducibility terms of one pool of compared runs.

    Attributes:
        pool: ``(task, backend, cells, centroid seed)``.
        centroids: float32 ``(C, d)``, shared by the pool.
        run_ids: The ``R`` runs, in the row order of the arrays below.
        descriptor_std: float32 ``(R, C)`` each run's descriptor std archive (NaN where empty).
        fitness_std: float32 ``(R, C)``.
        reproducibility: float32 ``(R, C)`` each run's per-cell RS terms
            ``1 - v / V_max`` (NaN where empty); their sum over a run's cells is its RS.
        fitness_reproducibility: float32 ``(R, C)``, the same on fitness (FRS).
        max_descriptor_std: float32 ``(C,)``, ``V_max`` of the descriptor stds.
        max_fitness_std: float32 ``(C,)``, ``V_max`` of the fitness stds.
    """

    pool: tuple
    centroids: np.ndarray
    run_ids: tuple[str, ...]
    descriptor_std: np.ndarray
    fitness_std: np.ndarray
    reproducibility: np.ndarray
    fitness_reproducibility: np.ndarray
    max_descriptor_std: np.ndarray
    max_fitness_std: np.ndarray


def pool_archives(runs: Sequence[RunRecord]) -> list[PoolArchives]:
    """The per-cell reproducibility archives of every pool (see the module docstring).

    Raises:
        ValueError: If two runs of a pool have different centroids.
    """
    from uqd_envs import metrics

    pools: dict[tuple, list[RunRecord]] = defaultdict(list)
    for run in runs:
        pools[run.pool].append(run)
    archives = []
    for pool, members in pools.items():
        loaded = [m.arrays("centroids", "descriptor_std", "fitness_std") for m in members]
        reference = loaded[0]["centroids"]
        for member, arrays in zip(members, loaded, strict=True):
            if not np.array_equal(arrays["centroids"], reference):
                raise ValueError(
                    f"runs {members[0].store.run_id} and {member.store.run_id} of pool {pool} "
                    "have different centroids; their per-cell stds cannot be pooled"
                )
        descriptor = np.stack([a["descriptor_std"] for a in loaded])
        fitness = np.stack([a["fitness_std"] for a in loaded])
        archives.append(
            PoolArchives(
                pool=pool,
                centroids=reference,
                run_ids=tuple(m.store.run_id for m in members),
                descriptor_std=descriptor,
                fitness_std=fitness,
                reproducibility=np.asarray(metrics.reproducibility_per_cell(descriptor)),
                fitness_reproducibility=np.asarray(metrics.reproducibility_per_cell(fitness)),
                max_descriptor_std=np.asarray(metrics.max_dispersion_per_cell(descriptor)),
                max_fitness_std=np.asarray(metrics.max_dispersion_per_cell(fitness)),
            )
        )
    return archives


def _pooled_scores(pools: Sequence[PoolArchives]) -> dict[str, tuple[float, float]]:
    """``run_id -> (RS, FRS)`` with ``V_max`` pooled within each geometry pool."""
    from uqd_envs import metrics

    scores = {}
    for pool in pools:
        rs = np.asarray(metrics.reproducibility_score(pool.descriptor_std))
        frs = np.asarray(metrics.fitness_reproducibility_score(pool.fitness_std))
        for run_id, r, f in zip(pool.run_ids, rs, frs, strict=True):
            scores[run_id] = (float(r), float(f))
    return scores


def summarise(
    runs: Sequence[RunRecord],
    *,
    fraction: float = 0.95,
    pools: Sequence[PoolArchives] | None = None,
) -> list[dict[str, Any]]:
    """One record per run with the fields of :data:`SUMMARY_FIELDS` (see the module docstring).

    Args:
        runs: Finished runs (see :func:`load_runs`).
        fraction: The time-to-convergence threshold, a fraction of the final corrected QD-Score.
        pools: :func:`pool_archives` of ``runs``, if the caller has them already (each run's
            archives are then not read again).
    """
    scores = _pooled_scores(pool_archives(runs) if pools is None else pools)
    return [_summary_record(run, *scores[run.store.run_id], fraction) for run in runs]


def _summary_record(run: RunRecord, rs: float, frs: float, fraction: float) -> dict[str, Any]:
    """The :data:`SUMMARY_FIELDS` of one run, given its pooled RS and FRS."""
    from uqd_envs import metrics

    rows, spec = run.rows, run.spec
    return {
        "task": spec.task,
        "backend": run.backend,
        "label": spec.label,
        "algorithm": spec.algorithm,
        "sampling_size": spec.sampling_size,
        "seed": spec.seed,
        "generations": int(rows["generation"][-1]),
        "evaluations": int(rows["evaluations"][-1]),
        "time_s": float(rows["time_s"][-1]),
        "wall_s": float(rows["wall_s"][-1]),
        "qd_score": float(rows["qd_score"][-1]),
        "corrected_qd_score": float(rows["corrected_qd_score"][-1]),
        "qd_score_loss": float(rows["qd_score_loss"][-1]),
        "corrected_coverage": float(rows["corrected_coverage"][-1]),
        "time_to_convergence_s": metrics.time_to_convergence(
            rows["time_s"], rows["corrected_qd_score"], fraction=fraction
        ),
        "time_to_convergence_wall_s": metrics.time_to_convergence(
            rows["wall_s"], rows["corrected_qd_score"], fraction=fraction
        ),
        "reproducibility_score": rs,
        "fitness_reproducibility_score": frs,
        "best_corrected_qd_score": float(rows["best_corrected_qd_score"][-1]),
        "best_qd_score_loss": float(rows["best_qd_score_loss"][-1]),
        "best_time_to_convergence_s": _convergence_or_nan(
            rows["time_s"], rows["best_corrected_qd_score"], fraction
        ),
        **_tradeoff(run),
    }


def _tradeoff(run: RunRecord) -> dict[str, float]:
    """The final archive's performance and reproducibility (docs/methodology.md: Report).

    ``mean_corrected_fitness``: the mean corrected fitness of the corrected archive's filled
    cells; ``archive_reproducibility``: minus the mean descriptor std of the archive's
    re-evaluations over its filled cells; ``mean_true_spread``: the mean true descriptor spread
    of the archive's solutions where the task knows it (NaN otherwise). NaN for an empty archive.
    """
    import uqd_envs
    from uqd_envs import metrics

    arrays = run.arrays("genotypes", "fitness", "corrected_fitness", "descriptor_std")
    filled = arrays["fitness"] > -np.inf
    corrected = arrays["corrected_fitness"]
    corrected_filled = corrected > -np.inf
    spread = np.nan
    if filled.any() and uqd_envs.get_spec(run.spec.task).has_ground_truth:
        task = uqd_envs.make(run.spec.task, **dict(run.spec.task_options))
        spread = metrics.mean_true_spread(task, arrays["genotypes"], filled)
    return {
        "mean_corrected_fitness": (
            float(np.mean(corrected[corrected_filled])) if corrected_filled.any() else np.nan
        ),
        "archive_reproducibility": (
            -float(np.mean(arrays["descriptor_std"][filled])) if filled.any() else np.nan
        ),
        "mean_true_spread": float(spread),
    }


def _convergence_or_nan(times, values, fraction: float) -> float:
    """Time to convergence of a series, NaN for one stored before it was logged."""
    from uqd_envs import metrics

    if np.any(np.isnan(values)):
        return float("nan")
    return metrics.time_to_convergence(times, values, fraction=fraction)
