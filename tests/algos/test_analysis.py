"""The analysis: per-run summaries, pooled Reproducibility-Scores, statistics and the report."""

import csv
import json
import shutil

import numpy as np
import pytest
from scipy import stats

import uqd_envs
from uqd_algos import analysis, experiments
from uqd_algos.analysis.statistics import pairwise_ranksums, pareto_front, quartiles
from uqd_algos.cli import main
from uqd_envs import metrics

CONFIG = {
    "name": "analysis",
    "replications": 2,
    "sampling_sizes": [64, 512],
    "log_every": 2,
    "num_reevals": 4,
    "num_cells": 32,
    "tasks": {"arm-v0": {"generations": 4}},
    "algorithms": ["map-elites", {"name": "deep-grid", "params": {"depth": 4}}],
}


@pytest.fixture(scope="module")
def store(tmp_path_factory):
    root = tmp_path_factory.mktemp("store")
    assert experiments.run_sweep(experiments.expand(CONFIG), root).ok
    return root


# -- statistics in closed form ------------------------------------------------------------------


def test_bonferroni_multiplies_by_the_family_size_and_caps_at_one():
    np.testing.assert_allclose(analysis.bonferroni([0.01, 0.2, 0.5], 3), [0.03, 0.6, 1.0])
    np.testing.assert_allclose(analysis.bonferroni([0.01], 10), [0.1])
    with pytest.raises(ValueError, match="smaller than the 2"):
        analysis.bonferroni([0.1, 0.2], 1)
    with pytest.raises(ValueError, match=r"lie in \[0, 1\]"):
        analysis.bonferroni([1.5])


def test_pairwise_ranksums_tests_every_pair_of_groups_with_two_values():
    values = {"a": [1.0, 2.0, 3.0], "b": [4.0, 5.0, 6.0], "c": [1.5, 2.5], "d": [9.0]}
    tests = pairwise_ranksums(values)
    assert [(t["a"], t["b"]) for t in tests] == [("a", "b"), ("a", "c"), ("b", "c")]
    for t in tests:
        expected = stats.ranksums(values[t["a"]], values[t["b"]]).pvalue
        assert t["p"] == pytest.approx(expected)
        assert t["p_bonferroni"] == pytest.approx(min(1.0, 3 * expected))
        assert t["family_size"] == 3
    assert tests[0]["median_a"] == 2.0 and tests[0]["median_b"] == 5.0


def test_pareto_front_keeps_the_undominated_points():
    quality = [100.0, 90.0, 90.0, 50.0, 100.0, 40.0]
    minutes = [10.0, 5.0, 6.0, 1.0, 12.0, 1.0]
    # (90, 6) is dominated by (90, 5); (100, 12) by (100, 10); (40, 1) by (50, 1)
    assert pareto_front(quality, minutes).tolist() == [True, True, False, True, False, False]


def test_quartiles_are_numpy_percentiles():
    assert quartiles([1.0, 2.0, 3.0, 4.0, 5.0]) == (2.0, 3.0, 4.0)


# -- summaries of a real store -------------------------------------------------------------------


@pytest.mark.xdist_group("test_analysis-store")  # one computation of the fixture
def test_summary_takes_the_final_rows_and_pools_v_max_over_the_task(store):
    runs = analysis.load_runs(store)
    assert len(runs) == 8
    records = analysis.summarise(runs)
    for run, record in zip(runs, records, strict=True):
        assert record["label"] == run.spec.label and record["seed"] == run.spec.seed
        assert record["corrected_qd_score"] == float(run.rows["corrected_qd_score"][-1])
        assert record["qd_score_loss"] == float(run.rows["qd_score_loss"][-1])
        assert record["generations"] == 4
        assert record["time_to_convergence_s"] == metrics.time_to_convergence(
            run.rows["time_s"], run.rows["corrected_qd_score"]
        )
        assert record["time_to_convergence_wall_s"] == metrics.time_to_convergence(
            run.rows["wall_s"], run.rows["corrected_qd_score"]
        )
        assert record["wall_s"] == float(run.rows["wall_s"][-1]) >= record["time_s"]
    stds = np.stack([r.arrays("descriptor_std")["descriptor_std"] for r in runs])
    expected = np.asarray(metrics.reproducibility_score(stds))
    np.testing.assert_allclose([r["reproducibility_score"] for r in records], expected)
    # pooled: the per-cell maximum over all 8 runs, so no run scores above its filled cells
    filled = (~np.isnan(stds)).sum(axis=1)
    assert np.all(expected <= filled) and np.all(expected >= 0)
    # the per-cell archives the report draws sum to the scores, and V_max is their pool's
    (pool,) = analysis.pool_archives(runs)
    assert pool.run_ids == tuple(r.store.run_id for r in runs)
    np.testing.assert_allclose(np.nansum(pool.reproducibility, axis=1), expected, rtol=1e-6)
    np.testing.assert_array_equal(np.isnan(pool.reproducibility), np.isnan(stds))
    # (0 in the cells no run filled)
    np.testing.assert_allclose(pool.max_descriptor_std, np.max(np.nan_to_num(stds), axis=0))
    # performance and reproducibility of the final archives
    task = uqd_envs.make("arm-v0")
    for run, record in zip(runs, records, strict=True):
        arrays = run.arrays("genotypes", "fitness", "corrected_fitness", "descriptor_std")
        filled = arrays["fitness"] > -np.inf
        corrected = arrays["corrected_fitness"][arrays["corrected_fitness"] > -np.inf]
        assert record["mean_corrected_fitness"] == pytest.approx(corrected.mean())
        assert record["archive_reproducibility"] == pytest.approx(
            -arrays["descriptor_std"][filled].mean()
        )
        # the Arm knows its spread: 0.01 on both descriptor dimensions, wherever the arm is
        assert record["mean_true_spread"] == pytest.approx(0.01)
        assert record["mean_true_spread"] == pytest.approx(
            metrics.mean_true_spread(task, arrays["genotypes"], filled)
        )
    # best-solution series: the main one for MAP-Elites, its own for Deep-Grid
    for record in records:
        if record["algorithm"] == "map-elites":
            assert record["best_corrected_qd_score"] == record["corrected_qd_score"]
            assert record["best_time_to_convergence_s"] == record["time_to_convergence_s"]
        else:
            assert np.isfinite(record["best_corrected_qd_score"])


@pytest.mark.xdist_group("test_analysis-store")  # one computation of the fixture
def test_report_writes_the_tables_and_figures(store, tmp_path):
    out = tmp_path / "report"
    assert main(["report", str(store), "--out", str(out)]) == 0
    summary = (out / "summary.md").read_text()
    assert "Left out" not in summary and "Task options" not in summary  # finished, no options
    names = sorted(p.name for p in out.iterdir())
    assert names == [
        "archives_arm-v0.png",
        "descriptor_std_arm-v0.png",
        "fitness_reproducibility_arm-v0.png",
        "max_descriptor_std_arm-v0.png",
        "max_fitness_std_arm-v0.png",
        "pareto_arm-v0.png",
        "pareto_best_arm-v0.png",
        "reproducibility_arm-v0.png",
        "summary.csv",
        "summary.md",
        "tradeoff_arm-v0.png",
        "vs_sampling_size_arm-v0.png",
        "wilcoxon.csv",
        "wilcoxon.md",
        "wilcoxon_general.csv",
        "wilcoxon_general.md",
    ]
    for name in names:
        if name.endswith(".png"):
            assert (out / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with (out / "wilcoxon.csv").open() as handle:
        tests = list(csv.DictReader(handle))
    # 2 sampling sizes x 5 metrics, one pair of algorithms each
    assert len(tests) == 2 * 5
    with (out / "summary.csv").open() as handle:
        summary = list(csv.DictReader(handle))
    for test in tests:

        def values(label, test=test):
            return [
                float(r[test["metric"]])
                for r in summary
                if r["label"] == label and r["sampling_size"] == test["sampling_size"]
            ]

        p = stats.ranksums(values(test["a"]), values(test["b"])).pvalue
        if np.isnan(p):  # identical constant samples
            assert test["p"] == "nan"
            continue
        assert float(test["p"]) == pytest.approx(p)
        assert float(test["p_bonferroni"]) == pytest.approx(min(1.0, p))
    # the general p-value of a pair is its largest corrected p over the sampling sizes
    with (out / "wilcoxon_general.csv").open() as handle:
        general = list(csv.DictReader(handle))
    assert len(general) == 5  # one pair, five metrics
    for row in general:
        sizes = [t for t in tests if t["metric"] == row["metric"]]
        assert row["sampling_sizes"] == "64 512"
        expected = max(float(t["p_bonferroni"]) for t in sizes)
        assert float(row["p_general"]) == pytest.approx(expected, nan_ok=True)
    table = (out / "summary.md").read_text()
    assert "| arm-v0 | jax | deep-grid[depth=4] | 512 | 2 |" in table
    assert "backends" not in table  # one backend: nothing to say
    assert {r["backend"] for r in experiments.ResultStore(store).index()} == {"jax"}


@pytest.mark.xdist_group("test_analysis-store")  # one computation of the fixture
def test_runs_of_one_task_on_two_backends_are_never_pooled(store, tmp_path, capsys):
    # the store's S = 512 runs recorded as run on a second backend, and one run's result.json
    # as written before runs recorded their backend (it is then the task's declared one)
    mixed = tmp_path / "mixed"
    shutil.copytree(store, mixed)
    relabelled = []
    stored = experiments.ResultStore(mixed)
    for run in (stored.run(run_id) for run_id in stored.run_ids()):
        meta = json.loads((run.path / "result.json").read_text())
        assert meta["backend"] == "jax"
        if run.read_spec().sampling_size == 512:
            meta["backend"] = "other-backend"
            relabelled.append(run.run_id)
        elif run.read_spec().seed == 0:
            del meta["backend"]
        (run.path / "result.json").write_text(json.dumps(meta))
    runs = analysis.load_runs(mixed)
    assert sorted(r.store.run_id for r in runs if r.backend == "other-backend") == sorted(
        relabelled
    )
    assert {r.backend for r in runs} == {"jax", "other-backend"}
    records = {(r["seed"], r["label"], r["sampling_size"]): r for r in analysis.summarise(runs)}
    # V_max is pooled within each backend: the scores are those of each backend's runs alone
    for backend in ("jax", "other-backend"):
        mine = [r for r in runs if r.backend == backend]
        stds = np.stack([r.arrays("descriptor_std")["descriptor_std"] for r in mine])
        expected = np.asarray(metrics.reproducibility_score(stds))
        got = [
            records[(r.spec.seed, r.spec.label, r.spec.sampling_size)]["reproducibility_score"]
            for r in mine
        ]
        np.testing.assert_allclose(got, expected)
    # a run that failed is left out of the report, which says so
    failed = experiments.RunSpec(
        task="arm-v0", algorithm="map-elites", sampling_size=64, generations=1, seed=99
    )
    (mixed / "runs" / failed.run_id).mkdir()
    (mixed / "runs" / failed.run_id / "spec.json").write_text(json.dumps(failed.to_dict()))
    (mixed / "runs" / failed.run_id / "error.txt").write_text("Traceback ...")
    out = tmp_path / "report"
    capsys.readouterr()
    assert main(["report", str(mixed), "--out", str(out)]) == 0
    total = len(stored.run_ids())
    left_out = f"1 of its {total} runs: 1 failed (a traceback: {mixed / 'runs'}"
    assert left_out in capsys.readouterr().err
    summary = (out / "summary.md").read_text()
    assert f"Left out: {left_out}" in summary
    assert "Task options" not in summary  # the store's runs gave none
    # a run that gave its task options is reported with them
    spec_path = stored.run(relabelled[0]).path / "spec.json"
    spec = json.loads(spec_path.read_text())
    spec_path.write_text(json.dumps({**spec, "task_options": {"num_joints": 8}}))
    assert main(["report", str(mixed), "--out", str(out)]) == 0
    summary = (out / "summary.md").read_text()
    assert "Task options (each task as declared otherwise): `arm-v0` with num_joints=8." in summary
    names = {p.name for p in out.iterdir()}
    for backend in ("jax", "other-backend"):
        assert f"pareto_arm-v0_{backend}.png" in names
        assert f"vs_sampling_size_arm-v0_{backend}.png" in names
        assert f"archives_arm-v0_{backend}.png" in names
    assert "pareto_arm-v0.png" not in names
    table = (out / "summary.md").read_text()
    assert "arm-v0 ran on 2 backends (jax, other-backend)" in table
    assert "| arm-v0 | other-backend | map-elites | 512 | 2 |" in table
    with (out / "wilcoxon.csv").open() as handle:
        tests = list(csv.DictReader(handle))
    # one family per backend (each holds one sampling size) and metric
    assert sorted({(t["backend"], t["sampling_size"]) for t in tests}) == [
        ("jax", "64"),
        ("other-backend", "512"),
    ]


def test_report_of_an_empty_directory_is_a_clear_error(tmp_path, capsys):
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    assert "no runs in" in capsys.readouterr().err
    # the directory of one `uqd run` is named for what it is
    (tmp_path / "run.json").write_text("{}")
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err
    assert "holds the results of one `uqd run`" in error and "`uqd sweep`" in error
    assert main(["report", str(tmp_path / "missing"), "--out", str(tmp_path / "out")]) == 2
    assert "no result store at" in capsys.readouterr().err
    # a store whose runs have not finished says why: they failed, or have yet to resume
    from uqd_algos.experiments import RunSpec

    store = tmp_path / "store"
    for seed in (0, 1):
        spec = RunSpec(
            task="arm-v0", algorithm="map-elites", sampling_size=64, generations=1, seed=seed
        )
        (store / "runs" / spec.run_id).mkdir(parents=True)
        (store / "runs" / spec.run_id / "spec.json").write_text(json.dumps(spec.to_dict()))
    assert main(["report", str(store), "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err
    assert "no finished run" in error and "2 of its 2 runs: 2 to resume" in error
    failed = store / "runs" / spec.run_id / "error.txt"
    failed.write_text("Traceback ...")
    assert main(["report", str(store), "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err
    assert f"1 failed (a traceback: {failed}), 1 to resume (run uqd sweep again)" in error


def test_metrics_are_drawn_against_the_sampling_sizes_on_a_log_axis(tmp_path, monkeypatch):
    import matplotlib.pyplot as plt

    from uqd_algos.analysis import plots

    figures = []
    monkeypatch.setattr(plt, "close", figures.append)  # keep the figure to look at it
    records = [
        {"task": "arm-v0", "label": label, "sampling_size": size, "qd_score_loss": loss}
        for label in ("a", "b")
        for size, loss in ((64, 0.2), (256, 0.1), (1024, 0.05))
    ]
    metrics = [("qd_score_loss", "QD-Score loss (%)", 100)]
    plots.metric_vs_sampling_size(records, "arm-v0", metrics, tmp_path / "f.png")
    (axis,) = figures[0].axes
    assert axis.get_xscale() == "log" and axis.xaxis.get_transform().base == 2
    assert list(axis.get_xticks()) == [64, 256, 1024]
    assert [tick.get_text() for tick in axis.get_xticklabels()] == ["64", "256", "1024"]
    np.testing.assert_array_equal(axis.lines[0].get_xdata(), [64, 256, 1024])
    np.testing.assert_allclose(axis.lines[0].get_ydata(), [20.0, 10.0, 5.0])
    # more sizes than plots.SPELLED_OUT_TICKS, all powers of two: labelled 2^k, not run together
    many = [2**k for k in range(5, 5 + plots.SPELLED_OUT_TICKS + 1)]
    records = [{**records[0], "sampling_size": size} for size in many]
    plots.metric_vs_sampling_size(records, "arm-v0", metrics, tmp_path / "g.png")
    (axis,) = figures[1].axes
    assert list(axis.get_xticks()) == many
    labels = [tick.get_text() for tick in axis.get_xticklabels()]
    assert labels == [f"$2^{{{k}}}$" for k in range(5, 5 + len(many))]
    monkeypatch.undo()
    for figure in figures:
        plt.close(figure)


@pytest.mark.parametrize(
    ("seconds", "unit", "drawn"),
    [
        ([0.5, 7.0], "seconds", [0.5, 7.0]),
        ([30.0, 600.0], "minutes", [0.5, 10.0]),
        ([3600.0, 36000.0], "hours", [1.0, 10.0]),
        ([1.0, 119.0], "seconds", [1.0, 119.0]),  # the bounds: below 120 of a unit
        ([60.0, 120.0], "minutes", [1.0, 2.0]),
    ],
)
def test_the_pareto_plot_reads_its_times_in_a_unit_that_suits_them(
    seconds, unit, drawn, tmp_path, monkeypatch
):
    import matplotlib.pyplot as plt

    from uqd_algos.analysis import plots

    figures = []
    monkeypatch.setattr(plt, "close", figures.append)  # keep the figure to look at it
    records = [
        {"task": "arm-v0", "label": label, "sampling_size": 64, "corrected_qd_score": qd}
        | {"time_to_convergence_s": time}
        for label, qd, time in zip(("a", "b"), (2.0, 1.0), seconds, strict=True)
    ]
    plots.pareto_plot(records, "arm-v0", tmp_path / "p.png")
    (axis,) = figures[0].axes
    assert axis.get_xlabel().startswith(f"time to convergence ({unit}, median")
    points = np.concatenate([c.get_offsets() for c in axis.collections if len(c.get_offsets())])
    np.testing.assert_allclose(points, np.column_stack([drawn, [100.0, 50.0]]))
    monkeypatch.undo()
    plt.close(figures[0])
