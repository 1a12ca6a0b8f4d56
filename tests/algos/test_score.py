"""``uqd score``: archives saved by pyribs, QDax and ourselves, scored from the command line."""

import dataclasses
import json
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uqd_algos
import uqd_envs
from uqd_algos.cli import main, write_run
from uqd_algos.experiments import RunSpec
from uqd_envs import adapters, archive

CELLS, M = 32, 8


@pytest.fixture(scope="module")
def arm():
    """The noisy Arm, its CVT of 32 cells (seed 0) and 64 evaluated random solutions."""
    task = uqd_envs.make("arm-v0")
    centroids = np.asarray(
        archive.cvt_centroids(
            jax.random.key(0), CELLS, descriptor_bounds=task.spec.descriptor_bounds
        )
    )
    params = task.init_params(jax.random.key(1), 64)
    fitness, descriptors = task.evaluate(params, jax.random.split(jax.random.key(2), 64))
    return task, centroids, np.asarray(params), np.asarray(fitness), np.asarray(descriptors)


def _score(capsys, *argv) -> tuple[int, str, str]:
    status = main(["score", *map(str, argv)])
    out, err = capsys.readouterr()
    return status, out, err


def _expected(task, arrays, seed=0):
    scores = adapters.score_archive(task, arrays, key=jax.random.key(seed), num_reevals=M)
    return {k: v for k, v in scores._asdict().items() if k != "reevaluation"}


def _assert_scores(out: str, expected: dict) -> None:
    record = json.loads(out)
    for name, value in expected.items():
        assert record[name] == pytest.approx(value, rel=1e-6, abs=1e-9), name


@pytest.fixture(scope="module")
def pyribs_archive(arm):
    ribs = pytest.importorskip("ribs", reason="pyribs is in the test extra ('.[adapters]')")
    task, centroids, params, fitness, descriptors = arm
    saved = ribs.archives.CVTArchive(
        solution_dim=8,
        centroids=centroids,
        ranges=list(zip(*task.spec.descriptor_bounds, strict=True)),
    )
    saved.add(params, fitness, descriptors)
    return saved


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_a_pyribs_archive_scores_as_the_adapter_scores_it(
    arm, pyribs_archive, suffix, tmp_path, capsys
):
    task, centroids = arm[:2]
    frame = pyribs_archive.data(return_type="pandas")
    path = tmp_path / f"archive{suffix}"
    frame.to_csv(path, index=False) if suffix == ".csv" else frame.to_parquet(path)
    expected = _expected(task, adapters.from_pyribs(pyribs_archive))
    assert 0 < expected["coverage"] < 1
    # the cells: the CVT a sweep draws (--num-cells, --centroid-seed), or saved centroids
    status, out, err = _score(capsys, path, "--num-cells", CELLS, "--num-reevals", M, "--json")
    assert status == 0, err
    _assert_scores(out, expected)
    np.save(tmp_path / "centroids.npy", centroids)
    status, out, err = _score(
        capsys, path, "--centroids", tmp_path / "centroids.npy", "--num-reevals", M, "--json"
    )
    assert status == 0, err
    _assert_scores(out, expected)
    # another seed re-evaluates with other keys
    status, out, _ = _score(
        capsys, path, "--num-cells", CELLS, "--num-reevals", M, "--seed", 5, "--json"
    )
    assert json.loads(out)["corrected_qd_score"] != expected["corrected_qd_score"]
    # the table
    status, out, _ = _score(capsys, path, "--num-cells", CELLS, "--num-reevals", M)
    assert status == 0 and "| qd_score |" in out and "QD-Score loss:" in out
    # cells that do not fit: fewer centroids than the archive's cell indices
    status, _, err = _score(capsys, path, "--num-cells", 4, "--num-reevals", M)
    assert status == 2 and "cell indices reach" in err


def test_a_qdax_repertoire_saved_in_its_layout_scores_as_the_adapter_scores_it(
    arm, tmp_path, capsys
):
    pytest.importorskip("qdax", reason="QDax is in the test extra ('.[adapters]')")
    from qdax.core.containers.mapelites_repertoire import MapElitesRepertoire

    task, centroids, params, fitness, descriptors = arm
    repertoire = MapElitesRepertoire.init(
        jnp.asarray(params), jnp.asarray(fitness), jnp.asarray(descriptors), jnp.asarray(centroids)
    )
    directory = tmp_path / "repertoire"
    directory.mkdir()
    for name, values in (
        ("genotypes", repertoire.genotypes),
        ("fitnesses", repertoire.fitnesses),
        ("descriptors", repertoire.descriptors),
        ("centroids", repertoire.centroids),
    ):
        np.save(directory / f"{name}.npy", np.asarray(values))
    status, out, err = _score(capsys, directory, "--num-reevals", M, "--json")
    assert status == 0, err
    _assert_scores(out, _expected(task, adapters.from_qdax(repertoire)))


def test_our_own_archives_score_on_the_task_their_run_records(tmp_path, capsys):
    # a 4-joint deterministic Arm: the default task (arm-v0, 8 genes) would refuse it, and on
    # the deterministic task a re-evaluation finds the stored fitness again (no loss)
    task = uqd_envs.make("arm-deterministic-v0", num_joints=4)
    result = uqd_algos.run(
        "map-elites",
        task,
        64,
        2,
        jax.random.key(0),
        log_every=2,
        num_reevals=M,
        num_cells=CELLS,
        progress=False,
    )
    write_run(result, tmp_path / "run")  # run.json records the options
    for path in (tmp_path / "run" / "archives.npz", tmp_path / "run"):  # the file or its run
        status, out, err = _score(capsys, path, "--num-reevals", M, "--json")
        assert status == 0, err
        record = json.loads(out)
        assert record["task"] == "arm-deterministic-v0" and record["cells"] == CELLS
        assert record["qd_score"] == pytest.approx(result.final.qd_score, rel=1e-6)
        assert record["coverage"] == pytest.approx(result.final.coverage)
        assert record["corrected_qd_score"] == pytest.approx(record["qd_score"], rel=1e-6)
    status, out, _ = _score(capsys, tmp_path / "run", "--num-reevals", M)
    assert status == 0 and f"on arm-deterministic-v0 (the task of {tmp_path / 'run'}" in out
    # a store's run: result.npz beside spec.json
    store_run = tmp_path / "runs" / "one"
    store_run.mkdir(parents=True)
    (tmp_path / "run" / "archives.npz").rename(store_run / "result.npz")
    spec = RunSpec(
        task="arm-deterministic-v0",
        algorithm="map-elites",
        sampling_size=64,
        generations=2,
        task_options={"num_joints": 4},
    )
    (store_run / "spec.json").write_text(json.dumps(spec.to_dict()))
    status, out, err = _score(capsys, store_run, "--num-reevals", M, "--json")
    assert status == 0, err
    assert json.loads(out)["qd_score"] == pytest.approx(result.final.qd_score, rel=1e-6)
    # an option that JSON cannot hold (a noise model) is recorded as its repr; the record then
    # cannot make the task again, and the task says why
    noise = uqd_envs.noise.AdditiveGaussian(fitness_std=0.1, descriptor_std=0.0)
    assert uqd_envs.make("arm-v0", num_joints=4, noise=noise).options["noise"] is noise
    result = dataclasses.replace(result, task_options={"num_joints": 4, "noise": noise})
    write_run(result, tmp_path / "noisy")
    record = json.loads((tmp_path / "noisy" / "run.json").read_text())
    assert record["task_options"] == {"num_joints": 4, "noise": repr(noise)}
    status, _, err = _score(capsys, tmp_path / "noisy")
    assert status == 2 and "noise must be a uqd_envs.noise.NoiseModel, got str" in err
    # --task names another task (the recorded options are its task's, not taken over); a
    # --task-option alone goes on top of the recorded ones
    status, _, err = _score(capsys, store_run, "--task", "arm-v0")
    assert status == 2 and "genotypes of 4 genes" in err and "takes 8 genes" in err
    # another task that takes the archive scores it, saying in one line that it is another task
    argv = ["--task", "arm-v0", "--task-option", "num_joints=4", "--num-reevals", M, "--json"]
    status, out, err = _score(capsys, store_run, *argv)
    assert status == 0 and json.loads(out)["task"] == "arm-v0", err
    assert err == (
        f"uqd score: warning: --task arm-v0 scores {store_run} on another task than "
        "arm-deterministic-v0, the task its spec.json records\n"
    )
    status, _, err = _score(capsys, store_run, "--task", "arm-deterministic-v0", *argv[2:])
    assert status == 0 and err == "", err  # the recorded task named: nothing to warn about
    # an archive that holds its cells' centroids is scored on them: --centroids is refused
    np.save(tmp_path / "centroids.npy", result.centroids)
    status, _, err = _score(capsys, store_run, "--centroids", tmp_path / "centroids.npy")
    assert status == 2 and err.count("\n") == 1, err
    assert (
        f"--centroids is for pyribs files (.csv, .parquet), which hold no centroids; {store_run}"
        in err
    )
    status, _, err = _score(capsys, store_run, "--task-option", "num_joints=5")
    assert status == 2 and "arm-deterministic-v0 takes 5 genes" in err
    # a whole store is reported, not scored
    (tmp_path / "sweep.json").write_text("{}")
    status, _, err = _score(capsys, tmp_path)
    assert status == 2 and f"is a sweep's result store: score one of its 1 runs ({store_run}" in err
    assert f"uqd report {tmp_path}" in err


def test_an_archive_that_does_not_fit_the_task_is_refused_with_the_reason(
    arm, pyribs_archive, tmp_path, capsys
):
    path = tmp_path / "archive.csv"
    pyribs_archive.data(return_type="pandas").to_csv(path, index=False)
    status, _, err = _score(capsys, path, "--task", "direct-deceptive-v0", "--num-cells", CELLS)
    assert status == 2 and "genotypes of 8 genes" in err and "takes 3 genes" in err
    # the same genes and descriptor size, another descriptor box: the centroids lie outside
    _, centroids, params, fitness, descriptors = arm
    np.savez(
        tmp_path / "wide.npz",
        centroids=centroids * 10,
        genotypes=params[:CELLS],
        fitness=fitness[:CELLS],
        descriptors=descriptors[:CELLS],
    )
    status, _, err = _score(capsys, tmp_path / "wide.npz")
    assert status == 2 and "must lie in arm-v0's descriptor box" in err
    np.savez(
        tmp_path / "bounds.npz",
        centroids=centroids,
        genotypes=params[:CELLS] + 2,
        fitness=fitness[:CELLS],
        descriptors=descriptors[:CELLS],
    )
    status, _, err = _score(capsys, tmp_path / "bounds.npz")
    assert status == 2 and "beyond arm-v0's genotype bounds [0, 1] by more than" in err
    # a little beyond the bounds is an archive of the task: variation does not clip
    np.savez(
        tmp_path / "drifted.npz",
        centroids=centroids,
        genotypes=np.clip(params[:CELLS], 0.0, 1.0) * 1.1 - 0.05,
        fitness=fitness[:CELLS],
        descriptors=descriptors[:CELLS],
    )
    status, _, err = _score(capsys, tmp_path / "drifted.npz", "--num-reevals", M)
    assert status == 0, err
    status, _, err = _score(capsys, tmp_path / "missing.npz")
    assert status == 2 and "no archive at" in err
    (tmp_path / "other.csv").write_text("a,b\n1,2\n")
    status, _, err = _score(capsys, tmp_path / "other.csv")
    assert status == 2 and "not a pyribs archive's data" in err


def _readme_snippet(needle: str) -> str:
    readme = (Path(__file__).resolve().parents[2] / "README.md").read_text()
    blocks = re.findall(r"^```python\n(.*?)^```", readme, re.S | re.M)
    (block,) = [b for b in blocks if needle in b]
    return block


def test_the_readme_saves_a_pyribs_archive_that_uqd_score_scores_on_its_own_cells(
    arm, tmp_path, capsys, monkeypatch
):
    ribs = pytest.importorskip("ribs", reason="pyribs is in the test extra ('.[adapters]')")
    task, _, params, fitness, descriptors = arm
    built = []

    class Filled(ribs.archives.CVTArchive):  # "your pyribs loop", on fewer k-means samples
        def __init__(self, **kwargs):
            super().__init__(samples=4096, **kwargs)
            self.add(params, fitness, descriptors)
            built.append(self)

    monkeypatch.setattr(ribs.archives, "CVTArchive", Filled)
    monkeypatch.chdir(tmp_path)
    exec(compile(_readme_snippet("centroids.npy"), "README.md", "exec"), {})
    (saved,) = built
    expected = _expected(task, adapters.from_pyribs(saved))
    assert 0 < expected["coverage"] < 1 and expected["qd_score_loss"] > 0
    argv = ["archive.parquet", "--task", "arm-v0", "--num-reevals", M, "--json"]
    status, out, err = _score(capsys, *argv, "--centroids", "centroids.npy")  # the README's
    assert status == 0 and err == "", err
    record = json.loads(out)
    assert record["cells"] == 1024
    _assert_scores(out, expected)
    # without its centroids: our CVT, other cells, other scores, and a one-line warning
    status, out, err = _score(capsys, *argv)
    assert status == 0
    assert err == (
        "uqd score: warning: archive.parquet holds no centroids: it is scored on the CVT of "
        "--num-cells 1024 and --centroid-seed 0 (a sweep's cells), not the cells it was built on "
        "unless they are these; pass --centroids (np.save of the pyribs archive's centroids)\n"
    )
    assert json.loads(out)["corrected_qd_score"] != record["corrected_qd_score"]
