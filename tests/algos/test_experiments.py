"""Run specs, sweep configs, the result store, checkpoints and resuming a killed sweep."""

import contextlib
import dataclasses
import json
import os
import pickle
import re
import signal
import subprocess
import sys
import time
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest

import uqd_envs
from tests.algos.registry import SMALL_RUN, per_algorithm, task_for
from uqd_algos import experiments
from uqd_algos.experiments import RunSpec, RunStore

REPO = Path(__file__).resolve().parents[2]
TINY = {"task": "arm-v0", "num_cells": 32, "num_reevals": 4}


def tiny_spec(algorithm="map-elites", **changes):
    fields = {**TINY, "algorithm": algorithm, "sampling_size": 512, "generations": 6}
    fields["log_every"] = 2
    return RunSpec(**{**fields, **changes})


# -- run specs ---------------------------------------------------------------------------------


def test_runs_of_two_algorithms_at_one_seed_draw_independent_keys():
    spec = tiny_spec(generations=2)

    def key_data(**changes):
        return np.asarray(jax.random.key_data(dataclasses.replace(spec, **changes).key()))

    same = key_data()
    np.testing.assert_array_equal(same, np.asarray(jax.random.key_data(spec.key())))
    for changes in (
        dict(label="deep-grid"),
        dict(sampling_size=1024),
        dict(task="arm-deterministic-v0"),
        dict(seed=1),
    ):
        assert not np.array_equal(key_data(**changes), same), changes
    # two labels of one algorithm: different initial populations and archives over one shared
    # CVT geometry; one run repeated is bit-identical
    first = experiments.run_spec(spec)
    again = experiments.run_spec(spec)
    other = experiments.run_spec(dataclasses.replace(spec, label="map-elites-copy"))
    np.testing.assert_array_equal(first.store.genotypes, again.store.genotypes)
    np.testing.assert_array_equal(first.columns()["qd_score"], again.columns()["qd_score"])
    assert not np.array_equal(first.store.genotypes, other.store.genotypes)
    np.testing.assert_array_equal(first.centroids, other.centroids)


def test_run_spec_round_trips_and_names_itself():
    spec = tiny_spec(params={"depth": 4}, algorithm="deep-grid", task_options={})
    assert spec.params == (("depth", 4),)
    assert spec.label == "deep-grid[depth=4]"
    assert RunSpec.from_dict(spec.to_dict()) == spec
    assert pickle.loads(pickle.dumps(spec)) == spec
    assert hash(spec) == hash(RunSpec.from_dict(spec.to_dict()))
    assert spec.run_id.startswith("arm-v0__deep-grid_depth_4___S512__seed0__")
    assert spec.run_id == RunSpec.from_dict(spec.to_dict()).run_id
    others = {tiny_spec().run_id, tiny_spec(seed=1).run_id, tiny_spec(num_reevals=8).run_id}
    assert len(others) == 3


@pytest.mark.parametrize(
    ("changes", "error", "match"),
    [
        ({"sampling_size": 0}, ValueError, "sampling_size must be a positive int, got 0"),
        ({"generations": -1}, ValueError, "generations must be an int >= 0"),
        ({"seed": 1.5}, ValueError, "seed must be an int >= 0"),
        ({"task": 3}, TypeError, "task must be a str"),
        ({"params": {"depth": [object()]}}, TypeError, r"params\['depth'\]"),
        ({"task_options": ["episode_length"]}, TypeError, "task_options must be a mapping"),
    ],
)
def test_run_spec_rejects_bad_fields(changes, error, match):
    with pytest.raises(error, match=match):
        tiny_spec(**changes)


def test_run_spec_from_dict_rejects_unknown_fields():
    with pytest.raises(ValueError, match=r"unknown run-spec fields \['colour'\]"):
        RunSpec.from_dict({**tiny_spec().to_dict(), "colour": "red"})


# -- configs -----------------------------------------------------------------------------------


def test_shipped_configs_expand_to_the_paper_grids():
    paper = experiments.expand(experiments.load_config(REPO / "configs" / "paper.yaml"))
    # 4 tasks x (5 algorithms x 4 sizes + AS and PAS at the 2 sizes > C * D = 2048) x 10 seeds
    assert len(paper.runs) == 4 * (5 * 4 + 2 * 2) * 10
    assert len(paper.skipped) == 4 * 2 * 2
    assert {s[2] for s in paper.skipped} == {256, 1024}
    assert {r.generations for r in paper.runs if r.task == "hexapod-v0"} == {3000}
    assert {r.num_reevals for r in paper.runs} == {512}
    smoke = experiments.expand(experiments.load_config(REPO / "configs" / "smoke.yaml"))
    assert len(smoke.runs) == 4 * (5 * 4 + 2 * 2)  # the same grid, one replication
    assert {(r.task, r.algorithm, r.sampling_size) for r in smoke.runs} == {
        (r.task, r.algorithm, r.sampling_size * 128 // 1024) for r in paper.runs
    }
    cpu = experiments.expand(experiments.load_config(REPO / "configs" / "paper-cpu.yaml"))
    assert len(cpu.runs) == 4 * (5 * 4 + 2 * 2) * 3  # the same grid, three replications
    assert {(r.task, r.algorithm, r.sampling_size) for r in cpu.runs} == {
        (r.task, r.algorithm, r.sampling_size * 128 // 1024) for r in paper.runs
    }
    for run in cpu.runs:  # the physics tasks on MuJoCo C, one thread per run
        options = dict(run.task_options)
        if run.task == "arm-v0":
            assert options == {}, run
        else:
            assert (options["backend"], options["threads"]) == ("mujoco", 1), run
    study = experiments.expand(experiments.load_config(REPO / "configs" / "parameters.yaml"))
    # per task and size: ME-sampling 4 values, Deep-Grid 3, DG-sampling 3; AS and PAS with
    # D = 1, 2, 4 are defined for S > 1024 D: 2 + 2 + 1 sizes each
    assert len(study.runs) == 4 * 5 * ((4 + 3 + 3) * 4 + 2 * (2 + 2 + 1))
    labels = {r.label for r in study.runs}
    assert "deep-grid-sampling[depth=32,num_samples=64]" in labels
    assert "archive-sampling[depth=4]" in labels
    extract = experiments.expand(experiments.load_config(REPO / "configs" / "extract-qd.yaml"))
    assert len(extract.runs) == 6 * 3 and not extract.skipped  # S = 4096 > C D for AS and PAS
    assert {r.algorithm for r in extract.runs} >= {"extract-map-elites", "map-elites-low-spread"}
    tradeoff = experiments.expand(experiments.load_config(REPO / "configs" / "tradeoff.yaml"))
    # 9 tasks x (11 labels at S = 4096 + 8 at 1024, the AS variants being undefined there) x 10
    # seeds, less the 5 (4096) and 3 (1024) labels that take a preference on the 3 tasks
    # declaring none (no trade-off, Sphere, Rastrigin)
    no_preference = {"direct-no-trade-off-v0", "sphere-v0", "rastrigin-v0"}
    assert {t for t in uqd_envs.list_tasks() if uqd_envs.get_spec(t).preference is None} >= (
        no_preference
    )
    assert len(tradeoff.runs) == (9 * (11 + 8) - 3 * (5 + 3)) * 10
    undefined = {(s[2], s[1]) for s in tradeoff.skipped if s[0] not in no_preference}
    assert undefined == {
        (1024, f"archive-sampling-{rule}") for rule in ("reprod", "weighted", "delta")
    }
    assert {r.label for r in tradeoff.runs} >= {"mome-r", "mome-r-fit", "mome-r-reprod"}
    assert {r.label for r in tradeoff.runs if r.task == "sphere-v0"} == {
        "map-elites",
        "map-elites-sampling",
        "map-elites-sampling-reprod",
        "archive-sampling-reprod",
        "mome-r-fit",
        "mome-r-reprod",
    }
    smoke = experiments.expand(experiments.load_config(REPO / "configs" / "tradeoff-smoke.yaml"))
    assert len(smoke.runs) == 9 * 11 - 3 * 5
    assert {(r.task, r.label) for r in smoke.runs} == {(r.task, r.label) for r in tradeoff.runs}


def test_a_sweep_skips_an_algorithm_that_needs_a_preference_the_task_lacks(tmp_path):
    (tmp_path / "a.yaml").write_text(
        "sampling_sizes: [64]\ntasks: {arm-v0: {generations: 1}, arm-two-var-v0: "
        "{generations: 1}}\nalgorithms: [map-elites-weighted, "
        "{name: map-elites-weighted, label: own, params: {preference: [1.0, 0.1]}}]\n"
    )
    sweep = experiments.expand(experiments.load_config(tmp_path / "a.yaml"))
    assert sorted((r.task, r.label) for r in sweep.runs) == [
        ("arm-two-var-v0", "map-elites-weighted"),
        ("arm-two-var-v0", "own"),
        ("arm-v0", "own"),
    ]
    assert [s[0] for s in sweep.skipped] == ["arm-v0"]
    assert (
        "map-elites-weighted needs a preference, which arm-v0 does not declare"
        in (sweep.skipped[0][3])
    )


def test_toml_and_yaml_configs_expand_alike(tmp_path):
    (tmp_path / "a.toml").write_text(
        'replications = 2\nsampling_sizes = [64]\n[tasks."arm-v0"]\ngenerations = 3\n'
        '[[algorithms]]\nname = "deep-grid"\ngrid = {depth = [2, 4]}\n'
    )
    (tmp_path / "a.yaml").write_text(
        "replications: 2\nsampling_sizes: [64]\ntasks: {arm-v0: {generations: 3}}\n"
        "algorithms: [{name: deep-grid, grid: {depth: [2, 4]}}]\n"
    )
    toml = experiments.expand(experiments.load_config(tmp_path / "a.toml"))
    yaml = experiments.expand(experiments.load_config(tmp_path / "a.yaml"))
    assert toml.runs == yaml.runs
    assert [(r.label, r.seed) for r in toml.runs] == [
        ("deep-grid[depth=2]", 0),
        ("deep-grid[depth=2]", 1),
        ("deep-grid[depth=4]", 0),
        ("deep-grid[depth=4]", 1),
    ]


@pytest.mark.parametrize(
    ("config", "match"),
    [
        ({"tasks": {"arm-v0": {"generations": 1}}, "algorithms": ["map-elite"]}, "map-elites"),
        ({"tasks": {"arm-v9": {"generations": 1}}, "algorithms": ["map-elites"]}, "arm-v9"),
        ({"tasks": {"arm-v0": {}}, "algorithms": ["map-elites"]}, "'generations' is set neither"),
        (
            {"tasks": {"arm-v0": {"generations": 1}}, "algorithms": [], "x": 1},
            r"unknown keys \['x'\]",
        ),
        (  # a misspelt option is refused before any run, each of which would fail on it
            {
                "tasks": {"arm-v0": {"generations": 1, "options": {"num_joint": 3}}},
                "algorithms": ["map-elites"],
            },
            r"task 'arm-v0': unknown options \['num_joint'\]; accepted: \['noise', 'num_joints'\]",
        ),
        (
            {
                "tasks": {"arm-v0": {"generations": 1, "options": [3]}},
                "algorithms": ["map-elites"],
            },
            "'options' must map option names to values",
        ),
        (
            {
                "tasks": {"arm-v0": {"generations": 1}},
                "algorithms": [{"name": "deep-grid", "grid": {"depth": 3}}],
            },
            "must be a non-empty list",
        ),
    ],
)
def test_bad_configs_are_refused_with_the_entry_named(config, match):
    with pytest.raises(ValueError, match=match):
        experiments.expand(config)


def test_config_suffix_is_checked(tmp_path):
    (tmp_path / "grid.json").write_text("{}")
    with pytest.raises(ValueError, match=r"\.yaml, \.yml or \.toml"):
        experiments.load_config(tmp_path / "grid.json")


# -- checkpoints -------------------------------------------------------------------------------


def _same_outcome(a, b):
    for name in ("generation", "evaluations", "qd_score", "corrected_qd_score", "qd_score_loss"):
        assert [getattr(r, name) for r in a.rows] == [getattr(r, name) for r in b.rows], name
    left, right = experiments.result_arrays(a), experiments.result_arrays(b)
    assert left.keys() == right.keys()
    for name in left:
        np.testing.assert_array_equal(left[name], right[name], err_msg=name)


@pytest.mark.parametrize("name", per_algorithm())
def test_a_run_resumed_from_a_stored_checkpoint_equals_the_uninterrupted_run(name, tmp_path):
    # at the sizes of the algorithm's runs in test_algorithms.py: its programs are compiled once
    spec = tiny_spec(name, task=task_for(name), **SMALL_RUN)
    checkpoints = []
    whole = experiments.run_spec(spec, on_log=checkpoints.append)
    assert [c.generation for c in checkpoints] == [r.generation for r in whole.rows]
    store = RunStore(tmp_path, spec.run_id)
    store.write_spec(spec)
    store.save_checkpoint(checkpoints[1])  # generation 2
    restored = store.load_checkpoint(experiments.state_template(spec))
    assert restored.generation == 2 and restored.rows == checkpoints[1].rows
    jax.tree_util.tree_map(np.testing.assert_array_equal, restored.state, checkpoints[1].state)
    resumed = experiments.run_spec(spec, resume=restored)
    _same_outcome(whole, resumed)
    assert resumed.rows[:2] == whole.rows[:2]  # the stored rows, times included


@pytest.mark.parametrize("name", ["map-elites", "deep-grid-sampling"])
def test_a_staged_run_resumes_from_a_stored_checkpoint(name, tmp_path):
    # the staged loop (the physics tasks' default), on the Arm: compiled stages restart from a
    # restored state and carry on exactly as the uninterrupted run
    spec = tiny_spec(name)
    checkpoints = []
    whole = experiments.run_spec(spec, on_log=checkpoints.append, fused=False)
    store = RunStore(tmp_path, spec.run_id)
    store.write_spec(spec)
    store.save_checkpoint(checkpoints[1])
    restored = store.load_checkpoint(experiments.state_template(spec))
    _same_outcome(whole, experiments.run_spec(spec, resume=restored, fused=False))


def test_a_checkpoint_of_another_algorithm_is_refused(tmp_path):
    spec = tiny_spec("map-elites")
    checkpoints = []
    experiments.run_spec(dataclasses.replace(spec, generations=2), on_log=checkpoints.append)
    store = RunStore(tmp_path, "x")
    store.save_checkpoint(checkpoints[-1])
    deep = tiny_spec("deep-grid", params={"depth": 4})
    with pytest.raises(ValueError, match="checkpoint state array"):
        store.load_checkpoint(experiments.state_template(deep))


def test_store_writes_leave_no_temporary_files_and_refuse_another_spec(tmp_path):
    spec = tiny_spec(generations=2)
    experiments.execute_run(spec, tmp_path)
    store = RunStore(tmp_path, spec.run_id)
    assert store.status == "finished"
    assert sorted(p.name for p in store.path.iterdir()) == [
        "result.json",
        "result.npz",
        "rows.parquet",
        "spec.json",
    ]
    assert experiments.execute_run(spec, tmp_path) == "skipped"
    with pytest.raises(ValueError, match="holds another run's spec"):
        store.write_spec(dataclasses.replace(spec, seed=7))


def test_a_failing_run_is_recorded_and_the_sweep_carries_on(tmp_path):
    good = tiny_spec(generations=2)
    bad = tiny_spec(generations=2, task="walker-v0", task_options={"episode_length": -3})
    outcome = experiments.run_sweep([bad, good], tmp_path)
    assert outcome.outcomes == {bad.run_id: "failed", good.run_id: "finished"}
    assert not outcome.ok and "episode_length" in outcome.errors[bad.run_id]
    assert "episode_length" in (tmp_path / "runs" / bad.run_id / "error.txt").read_text()
    index = {r["run_id"]: r for r in experiments.ResultStore(tmp_path).index()}
    assert index[bad.run_id]["status"] == "failed"
    assert index[good.run_id]["status"] == "finished"
    assert index[good.run_id]["last_generation"] == 2


def _jax_setting(name, value):
    """Sets JAX's option ``name`` to ``value`` for a fixture's test, then restores it."""
    previous = getattr(jax.config, name)
    jax.config.update(name, value)
    yield
    jax.config.update(name, previous)


@pytest.fixture
def every_compilation_cached():
    """Caches every compilation, however short, so that each program leaves a cache file."""
    yield from _jax_setting("jax_persistent_cache_min_compile_time_secs", 0.0)


def test_the_compilation_cache_setting_is_restored(tmp_path, every_compilation_cached):
    jax.jit(lambda x: x + 1.0)(1.0)  # this process has compiled: JAX has decided on a cache
    before = jax.config.jax_compilation_cache_dir
    with experiments.compilation_cache(tmp_path):
        assert jax.config.jax_compilation_cache_dir == str(tmp_path)
        jax.jit(lambda x: x * 3.0)(1.0)
    assert jax.config.jax_compilation_cache_dir == before
    written = sorted(p.name for p in tmp_path.iterdir())
    assert written, "a program compiled inside the context is cached in its directory"
    jax.jit(lambda x: x * 5.0)(1.0)  # compiled after the context: cached nowhere
    assert sorted(p.name for p in tmp_path.iterdir()) == written
    with pytest.raises(TypeError, match="cache must be a bool or a directory, got int"):
        experiments.run_sweep([], tmp_path, cache=3)


def test_run_sweep_rejects_bad_executors(tmp_path):
    with pytest.raises(ValueError, match="executor must be one of"):
        experiments.run_sweep([], tmp_path, executor="slurm")
    with pytest.raises(ValueError, match="workers must be a positive int"):
        experiments.run_sweep([], tmp_path, workers=0)


# -- killing a real sweep ----------------------------------------------------------------------

KILL_CONFIG = """
name: kill
seeds: [0, 1, 2]
sampling_sizes: [256]
log_every: 1
num_reevals: 4
num_cells: 32
tasks:
  arm-v0: {generations: 40}
algorithms: [map-elites]
"""


def _statuses(root):
    return [RunStore(root, p.name).status for p in sorted((root / "runs").glob("*"))]


def test_a_killed_sweep_resumes_without_duplicate_or_lost_rows(tmp_path):
    config = tmp_path / "kill.yaml"
    config.write_text(KILL_CONFIG)
    root = tmp_path / "store"
    command = [sys.executable, "-m", "uqd_algos.cli", "sweep", str(config), "--out", str(root)]
    process = subprocess.Popen(
        command, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True
    )
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and process.poll() is None:
            statuses = _statuses(root) if (root / "runs").exists() else []
            if "finished" in statuses and "partial" in statuses:
                break
            time.sleep(0.01)
        assert process.poll() is None, "the sweep ended before it could be killed mid-run"
        os.killpg(process.pid, signal.SIGKILL)
        process.wait(timeout=30)
    finally:
        if process.poll() is None:
            os.killpg(process.pid, signal.SIGKILL)
    killed = _statuses(root)
    assert "partial" in killed and killed.count("finished") >= 1

    sweep = experiments.expand(experiments.load_config(config))
    outcome = experiments.run_sweep(sweep, root)
    assert outcome.ok
    assert sorted(outcome.outcomes.values()).count("resumed") == 1
    assert set(outcome.outcomes.values()) <= {"skipped", "resumed", "finished"}
    resumed = next(i for i, o in outcome.outcomes.items() if o == "resumed")
    for spec in sweep.runs:
        rows = RunStore(root, spec.run_id).read_rows()
        assert rows["generation"].tolist() == list(range(41)), spec.run_id
    # the resumed run is the run that was never interrupted, bar the clock
    spec = next(s for s in sweep.runs if s.run_id == resumed)
    reference = tmp_path / "reference"
    experiments.execute_run(spec, reference)
    left, right = RunStore(root, resumed), RunStore(reference, resumed)
    a, b = left.read_rows(), right.read_rows()
    for name in a:
        if name not in ("time_s", "wall_s"):
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    c, d = left.read_result(), right.read_result()
    for name in c:
        np.testing.assert_array_equal(c[name], d[name], err_msg=name)
    assert experiments.run_sweep(sweep, root).outcomes == dict.fromkeys(
        (s.run_id for s in sweep.runs), "skipped"
    )
    index = experiments.ResultStore(root).index()
    assert [r["status"] for r in index] == ["finished"] * 3
    # the uqd executable names a damaged file in one line (it showed Python's file, line and
    # code) and redoes its run
    damaged = left.path / "result.npz"
    _halve(damaged)
    redo = subprocess.run(command, capture_output=True, text=True, check=False)
    assert redo.returncode == 0, redo.stderr
    said = [line for line in redo.stderr.splitlines() if "DamagedFileWarning" in line]
    assert said == [
        f"uqd: DamagedFileWarning: {damaged} is unreadable (BadZipFile: File is not a zip "
        f"file); run {resumed} runs again"
    ], redo.stderr
    assert not re.search(r"\.py:\d+: ", redo.stderr), redo.stderr  # no warning shown as Python's
    for name, values in right.read_result().items():
        np.testing.assert_array_equal(left.read_result()[name], values, err_msg=name)


# -- executors ---------------------------------------------------------------------------------


def _results(root, specs):
    return [RunStore(root, s.run_id).read_result()["corrected_fitness"] for s in specs]


@pytest.fixture
def no_configured_compilation_cache():
    """JAX configured without a cache directory (the suite's shared one set aside)."""
    yield from _jax_setting("jax_compilation_cache_dir", None)


def test_a_sweep_uses_the_configured_jax_cache_or_else_the_stores(
    tmp_path, no_configured_compilation_cache
):
    store_cache = str(tmp_path / "store" / "compilation-cache")
    assert experiments.default_compilation_cache(tmp_path / "store") == store_cache
    jax.config.update("jax_compilation_cache_dir", str(tmp_path / "mine"))
    assert experiments.default_compilation_cache(tmp_path / "store") == str(tmp_path / "mine")


def test_a_local_process_pool_gives_the_in_process_results(
    tmp_path, monkeypatch, no_configured_compilation_cache
):
    specs = [tiny_spec(generations=2, seed=s) for s in (0, 1)]
    before = jax.config.jax_compilation_cache_dir
    assert experiments.run_sweep(specs, tmp_path / "one", cache=False).ok
    assert not (tmp_path / "one" / "compilation-cache").exists()
    # the spawned workers read this at import: cache even the Arm's sub-second compilations
    monkeypatch.setenv("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
    assert experiments.run_sweep(specs, tmp_path / "two", workers=2).ok
    assert any((tmp_path / "two" / "compilation-cache").iterdir())
    assert jax.config.jax_compilation_cache_dir == before
    for a, b in zip(
        _results(tmp_path / "one", specs), _results(tmp_path / "two", specs), strict=True
    ):
        np.testing.assert_array_equal(a, b)


@pytest.mark.xdist_group("ray")
def test_ray_gives_the_in_process_results(tmp_path, monkeypatch):
    ray = pytest.importorskip("ray", reason="Ray is the optional 'ray' extra")
    specs = [tiny_spec(generations=2, seed=s) for s in (0, 1)]
    assert experiments.run_sweep(specs, tmp_path / "one").ok
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    assert not ray.is_initialized()
    try:  # the sweep starts its own local Ray instance (LOCAL_RAY)
        assert experiments.run_sweep(specs, tmp_path / "ray", executor="ray").ok
        assert ray.is_initialized()
        if Path("/proc/net/tcp").exists():
            # every server of the instance (GCS, raylet, workers, agents, this driver's own)
            # listens on loopback only: nothing outside the machine can reach it
            from uqd_algos.experiments import watchdog

            listening = _listening_sockets({os.getpid(), *watchdog.descendants(os.getpid())})
            assert len(listening) >= 3, listening  # at least the GCS, the raylet, a worker
            assert all(address.is_loopback for _, address, _ in listening), listening
    finally:
        ray.shutdown()
    # its workers ran the runs at this process's priority, not at Ray's default niceness 15
    for spec in specs:
        result = json.loads(
            (RunStore(tmp_path / "ray", spec.run_id).path / "result.json").read_text()
        )
        assert result["niceness"] == os.nice(0), spec.run_id
    for a, b in zip(
        _results(tmp_path / "one", specs), _results(tmp_path / "ray", specs), strict=True
    ):
        np.testing.assert_array_equal(a, b)


# -- a store survives damage, other sweeps and bad names ---------------------------------------


_HOLD_THE_LOCK = """
import sys
from uqd_algos.experiments.store import StoreLock
with StoreLock(sys.argv[1]):
    print("held", flush=True)
    sys.stdin.read()
"""


_LOCK_BUT_WRITE_NOTHING = """
import fcntl, os, sys
handle = os.open(sys.argv[1], os.O_CREAT | os.O_RDWR, 0o644)
fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
print("held", flush=True)
sys.stdin.read()
"""


@contextlib.contextmanager
def _held_by_another_process(script, lock):
    """A process running ``script`` on ``lock`` until the block ends, once it says "held"."""
    holder = subprocess.Popen(
        [sys.executable, "-c", script, str(lock)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
    )
    try:
        assert holder.stdout.readline() == "held\n"
        yield holder
    finally:
        holder.communicate("")


def test_a_second_sweep_on_a_store_in_use_is_refused_and_a_stale_lock_taken_over(tmp_path):
    import socket

    store = experiments.ResultStore(tmp_path)
    in_use = pytest.raises(experiments.StoreInUseError, match=f"in use by process {os.getpid()}")
    with store.lock(), in_use:
        experiments.run_sweep([tiny_spec(generations=0)], tmp_path)
    assert not (tmp_path / ".lock").exists()  # released on exit
    # a live process holds it
    with (
        _held_by_another_process(_HOLD_THE_LOCK, tmp_path / ".lock") as holder,
        pytest.raises(experiments.StoreInUseError, match=f"process {holder.pid} on "),
    ):
        experiments.run_sweep([tiny_spec(generations=0)], tmp_path)
    # a holder that has locked the file but not yet written its name (the instant at which a
    # second process took an empty lock file for a stale one, and both held it)
    with _held_by_another_process(_LOCK_BUT_WRITE_NOTHING, tmp_path / ".lock"):
        assert (tmp_path / ".lock").read_text() == ""
        with pytest.raises(experiments.StoreInUseError, match="in use by another process"):
            experiments.run_sweep([tiny_spec(generations=0)], tmp_path)
    # the lock file of a process that died holding it (a killed sweep), or one damaged by hand,
    # is taken over: no live process holds it
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], **_TEXT)
    for text in (f"{socket.gethostname()} {dead.stdout.strip()}\n", "", "garbage"):
        (tmp_path / ".lock").write_text(text)
        assert experiments.run_sweep([tiny_spec(generations=0)], tmp_path).ok
        assert not (tmp_path / ".lock").exists()


def test_a_lock_file_the_user_may_not_write_is_locked_read_only(tmp_path, monkeypatch):
    import errno
    import fcntl

    # another user's lock file on a shared store (tests run as root, which may write anything:
    # the refusal is made here)
    lock = tmp_path / ".lock"
    lock.write_text("otherhost 12345\n")
    real_open = os.open

    def no_write(path, flags, *mode):
        if os.fspath(path) == os.fspath(lock) and flags & (os.O_RDWR | os.O_WRONLY):
            raise PermissionError(errno.EACCES, "Permission denied", os.fspath(path))
        return real_open(path, flags, *mode)

    monkeypatch.setattr(os, "open", no_write)
    with experiments.ResultStore(tmp_path).lock():  # it was a PermissionError
        assert lock.read_text() == "otherhost 12345\n"  # the name stays the last holder's
        with pytest.raises(experiments.StoreInUseError, match="in use by process 12345"):
            experiments.ResultStore(tmp_path).lock().__enter__()
    assert not lock.exists()
    # a file system without flock is a one-line refusal, not a traceback to resume from
    monkeypatch.setattr(os, "open", real_open)

    def unsupported(fd, operation):
        raise OSError(errno.ENOLCK, "No locks available")

    monkeypatch.setattr(fcntl, "flock", unsupported)
    with pytest.raises(experiments.StoreInUseError, match="does not support flock"):
        experiments.ResultStore(tmp_path).lock().__enter__()


_RACE_FOR_THE_STORE = """
import contextlib, os, sys, time
from uqd_algos import experiments
from uqd_algos.experiments import ResultStore, StoreInUseError
root, trials = sys.argv[1], int(sys.argv[2])
inside = os.path.join(root, "inside")
locked = ResultStore.lock

@contextlib.contextmanager
def lock_alone(store):  # the sweep's own lock, and a check that nobody else is inside
    with locked(store):
        marker = os.open(inside, os.O_CREAT | os.O_EXCL | os.O_WRONLY)  # FileExistsError: two
        time.sleep(0.02)
        os.close(marker)
        os.unlink(inside)
        yield

ResultStore.lock = lock_alone
print("ready", flush=True)
start = float(sys.stdin.readline())
held = 0
for trial in range(trials):
    at = start + 0.2 * trial
    time.sleep(max(0.0, at - time.time() - 0.02))
    while time.time() < at:  # spin the last moments: every sweep at one instant
        pass
    try:
        experiments.run_sweep([], root)
        held += 1
    except StoreInUseError:
        pass
print(held)
"""


def test_sweeps_started_at_the_same_instant_take_the_lock_one_at_a_time(tmp_path):
    # a job array starting several sweeps on one store: at most one holds the lock at a time
    # (before, a second process read the holder's still-empty lock file as stale and removed
    # it: 4 processes both held it in 6 of 40 trials)
    processes, trials = 4, 30
    racers = [
        subprocess.Popen(
            [sys.executable, "-c", _RACE_FOR_THE_STORE, str(tmp_path), str(trials)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        for _ in range(processes)
    ]
    for racer in racers:  # every interpreter has started
        assert racer.stdout.readline() == "ready\n", racer.stderr.read()
    start = f"{time.time() + 0.5}\n"
    for racer in racers:  # all of them before any is waited for
        racer.stdin.write(start)
        racer.stdin.close()
    outputs = [(racer.stdout.read(), racer.stderr.read()) for racer in racers]
    for racer, (_, err) in zip(racers, outputs, strict=True):
        assert racer.wait(timeout=120) == 0, err  # a FileExistsError: two holders at once
    # a process that woke late may take the lock after the trial's holder left: that is fine
    assert sum(int(out) for out, _ in outputs) >= trials // 2
    assert not (tmp_path / ".lock").exists() and not (tmp_path / "inside").exists()


_TEXT = dict(capture_output=True, text=True, check=True)


def test_the_cli_says_which_process_holds_the_store(tmp_path, capsys):
    from uqd_algos.cli import main

    config = tmp_path / "one.yaml"
    config.write_text(
        "sampling_sizes: [64]\nnum_cells: 8\nnum_reevals: 2\n"
        "tasks: {arm-v0: {generations: 0}}\nalgorithms: [map-elites]\n"
    )
    with experiments.ResultStore(tmp_path / "store").lock():
        assert main(["sweep", str(config), "--out", str(tmp_path / "store")]) == 1
    assert f"is in use by process {os.getpid()}" in capsys.readouterr().err


def test_the_sweep_counts_a_redone_damaged_run_once(tmp_path, capsys):
    from uqd_algos.cli import main

    config = tmp_path / "two.yaml"
    config.write_text(
        "sampling_sizes: [64]\nnum_cells: 8\nnum_reevals: 2\nreplications: 2\n"
        "tasks: {arm-v0: {generations: 0}}\nalgorithms: [map-elites]\n"
    )
    store = tmp_path / "store"
    assert main(["sweep", str(config), "--out", str(store)]) == 0
    damaged = next((store / "runs").iterdir()) / "result.npz"
    damaged.write_bytes(b"damaged")
    capsys.readouterr()
    with pytest.warns(experiments.DamagedFileWarning, match="runs again"):
        assert main(["sweep", str(config), "--out", str(store)]) == 0
    out = capsys.readouterr().out
    # it read "[3/2] finished": the damaged run was counted as finished, then again
    assert "(1 already finished)" in out and f"[2/2] finished: {damaged.parent.name}" in out


def test_a_store_refuses_a_sweep_of_another_config(tmp_path):
    config = {
        "name": "a",
        "sampling_sizes": [64],
        "num_cells": 8,
        "num_reevals": 2,
        "tasks": {"arm-v0": {"generations": 0}},
        "algorithms": ["map-elites"],
    }
    assert experiments.run_sweep(experiments.expand(config), tmp_path).ok
    assert experiments.run_sweep(experiments.expand(config), tmp_path).ok  # the same: resumes
    other = {**config, "num_reevals": 4}
    with pytest.raises(ValueError, match=r"another sweep config \(it differs in \['num_reevals'\]"):
        experiments.run_sweep(experiments.expand(other), tmp_path)


def _assert_each_named(caught, *paths):
    messages = " ".join(str(w.message) for w in caught)
    for path in paths:
        assert str(path) in messages, path


def _halve(path):
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])


def test_damaged_files_are_redone_with_a_warning_naming_them(tmp_path):
    specs = [tiny_spec(generations=2, seed=s) for s in range(9)]
    assert experiments.run_sweep(specs, tmp_path).ok
    reference = {s.run_id: RunStore(tmp_path, s.run_id).read_result() for s in specs}
    runs = [RunStore(tmp_path, s.run_id) for s in specs]
    not_a_zip, bad_json, partial, truncated, bad_rows, bad_spec, no_spec, no_row, not_a_spec = runs
    (no_row.path / "result.json").write_text("[]")  # JSON, but no record
    (not_a_spec.path / "spec.json").write_text("{}")  # JSON, but no spec: it stopped the sweep
    (not_a_zip.path / "result.npz").write_bytes(b"not a zip file")
    (bad_json.path / "result.json").write_text("{truncated")
    # an unfinished run with a truncated checkpoint (a zip without its directory) and rows file
    (partial.path / "result.json").unlink()
    (partial.path / "checkpoint.npz").write_bytes((partial.path / "result.npz").read_bytes())
    _halve(partial.path / "checkpoint.npz")
    (partial.path / "rows.parquet").write_bytes(b"PAR1 garbage")
    _halve(truncated.path / "result.npz")  # a zipfile.BadZipFile: it crashed the sweep
    _halve(bad_rows.path / "rows.parquet")  # of a finished run: it was never repaired
    (bad_spec.path / "spec.json").write_bytes(b"\xff\xfe\x00 not UTF-8")  # it stopped the sweep
    (no_spec.path / "spec.json").unlink()
    (partial.path / ".rows.parquet.abc.tmp").write_bytes(b"left by a killed write")
    (tmp_path / ".index.csv.xyz.tmp").write_bytes(b"left by a killed write")
    with pytest.warns(experiments.DamagedFileWarning) as caught:
        outcome = experiments.run_sweep(specs, tmp_path)
    assert outcome.ok, outcome.errors
    redone = {not_a_zip, bad_json, partial, truncated, bad_rows, no_row}
    assert outcome.outcomes == {
        run.run_id: "finished" if run in redone else "skipped" for run in runs
    }
    _assert_each_named(
        caught,
        not_a_zip.path / "result.npz",
        bad_json.path / "result.json",
        partial.path / "checkpoint.npz",
        partial.path / "rows.parquet",
        truncated.path / "result.npz",
        bad_rows.path / "rows.parquet",
        bad_spec.path / "spec.json",
        no_spec.path / "spec.json",
        no_row.path / "result.json",
        not_a_spec.path / "spec.json",
    )
    for spec, run in zip(specs, runs, strict=True):  # redone exactly, specs rewritten
        assert run.read_spec() == spec
        assert run.read_rows()["generation"].tolist() == [0, 2]
        for name, values in run.read_result().items():
            np.testing.assert_array_equal(values, reference[spec.run_id][name], err_msg=name)
    index = {r["run_id"]: r for r in experiments.ResultStore(tmp_path).index()}
    assert {r["status"] for r in index.values()} == {"finished"} and len(index) == len(specs)
    assert not list(tmp_path.rglob("*.tmp"))
    # and a sweep of a clean store warns of nothing
    with warnings.catch_warnings():
        warnings.simplefilter("error", experiments.DamagedFileWarning)
        assert set(experiments.run_sweep(specs, tmp_path).outcomes.values()) == {"skipped"}


def _flip_a_byte_of(path, array):
    import zipfile

    with zipfile.ZipFile(path) as archive:
        info = archive.getinfo(f"{array}.npy")
    data = bytearray(path.read_bytes())
    data[info.header_offset + len(info.FileHeader()) + info.compress_size // 2] ^= 0xFF
    path.write_bytes(bytes(data))


def test_a_flipped_bit_in_a_result_is_found_where_it_is_read(tmp_path):
    spec = tiny_spec(generations=0)
    assert experiments.run_sweep([spec], tmp_path).ok
    run = RunStore(tmp_path, spec.run_id)
    result = run.path / "result.npz"
    intact = result.read_bytes()
    # in an array a report reads: the sweep finds it (each one read checks its CRC)
    _flip_a_byte_of(result, "corrected_fitness")
    with pytest.warns(experiments.DamagedFileWarning, match="Bad CRC-32 for file"):
        assert not run.check_finished(repair=False)
    # in the cell store's slots, the largest arrays, which a sweep only checks to be whole:
    # read_result names the file
    result.write_bytes(intact)
    _flip_a_byte_of(result, "store_genotypes")
    assert run.check_finished(repair=False)
    with pytest.raises(ValueError, match=f"{result} is unreadable .*BadZipFile.*run the sweep"):
        run.read_result()


def test_a_checkpoint_of_another_version_restarts_its_run_with_a_warning(tmp_path):
    spec = tiny_spec("map-elites", generations=2)
    checkpoints = []
    whole = experiments.run_spec(spec, on_log=checkpoints.append)
    store = RunStore(tmp_path, spec.run_id)
    store.write_spec(spec)
    store.save_checkpoint(checkpoints[0])
    with np.load(store.path / "checkpoint.npz") as data:  # an array of another shape
        arrays = {name: data[name] for name in data.files}
    keys = set(arrays["state_key_leaves"].tolist())
    leaf = next(i for i in range(int(arrays["state_leaves"])) if i not in keys)
    arrays[f"state/{leaf}"] = np.concatenate([arrays[f"state/{leaf}"].ravel()] * 2)
    np.savez(store.path / "checkpoint.npz", **arrays)
    with pytest.warns(experiments.RestartWarning, match="restarts from generation 0"):
        assert experiments.execute_run(spec, tmp_path) == "finished"  # not failed, every retry
    for name, values in experiments.result_arrays(whole).items():
        np.testing.assert_array_equal(store.read_result()[name], values, err_msg=name)


def test_the_report_names_every_damaged_run_it_leaves_out(tmp_path, capsys):
    from uqd_algos.analysis import load_runs
    from uqd_algos.analysis.report import left_out_runs
    from uqd_algos.cli import main

    specs = [tiny_spec(generations=2, seed=s) for s in range(5)]
    assert experiments.run_sweep(specs, tmp_path).ok
    _, truncated, bad_rows, bad_spec, no_spec = (RunStore(tmp_path, s.run_id) for s in specs)
    _halve(truncated.path / "result.npz")  # it crashed the report with zipfile.BadZipFile
    _halve(bad_rows.path / "rows.parquet")
    (bad_spec.path / "spec.json").write_bytes(b"\xff\xfe\x00 not UTF-8")
    (no_spec.path / "spec.json").unlink()  # it was left out without a word
    with pytest.warns(experiments.DamagedFileWarning) as caught:
        runs = load_runs(tmp_path)
    assert [run.spec for run in runs] == [specs[0]]
    _assert_each_named(
        caught,
        truncated.path / "result.npz",
        bad_rows.path / "rows.parquet",
        bad_spec.path / "spec.json",
        no_spec.path / "spec.json",
    )
    assert truncated.finished  # the report reads, it does not repair
    said = left_out_runs(tmp_path)
    assert said.startswith("4 of its 5 runs: 3 damaged (")
    assert f"1 without a spec.json ({no_spec.path}; uqd sweep rewrites it)" in said
    out = tmp_path / "report"
    assert main(["report", str(tmp_path), "--out", str(out)]) == 0
    assert f"Left out: {said}." in (out / "summary.md").read_text()
    assert said in capsys.readouterr().err


def test_store_files_get_the_usual_permissions(tmp_path):
    old = os.umask(0o022)
    try:
        spec = tiny_spec(generations=2)
        assert experiments.run_sweep([spec], tmp_path).ok
    finally:
        os.umask(old)
    run = RunStore(tmp_path, spec.run_id).path
    for path in [run / name for name in ("spec.json", "result.json", "result.npz")] + [
        tmp_path / "index.csv"
    ]:
        assert oct(path.stat().st_mode & 0o777) == oct(0o644), path
    assert oct(run.stat().st_mode & 0o777) == oct(0o755)
    assert not (run / "checkpoint.npz").exists()  # a finished run keeps no checkpoint


def test_run_ids_stay_inside_the_store_whatever_the_fields_say():
    for task, label in (("../../x", ""), ("arm-v0", "../../../etc/passwd"), (".hidden", "a/b")):
        run_id = tiny_spec(task=task, label=label).run_id
        assert "/" not in run_id and not run_id.startswith(".") and run_id not in ("", "..")
        assert Path("store", "runs", run_id).resolve().parent == Path("store", "runs").resolve()


def test_a_killed_driver_takes_its_pool_workers_with_it(tmp_path):
    config = tmp_path / "kill.yaml"
    config.write_text(KILL_CONFIG.replace("generations: 40", "generations: 400"))
    root = tmp_path / "store"
    command = [sys.executable, "-m", "uqd_algos.cli", "sweep", str(config), "--out", str(root)]
    driver = subprocess.Popen(
        [*command, "--workers", "2"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and "partial" not in (
            _statuses(root) if (root / "runs").exists() else []
        ):
            time.sleep(0.05)
        workers = _children(driver.pid)
        assert workers, "the sweep has no worker processes"
        driver.kill()  # SIGKILL: the driver cannot clean up
        driver.wait(timeout=30)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and any(_alive(pid) for pid in workers):
            time.sleep(0.1)
        assert not any(_alive(pid) for pid in workers), "workers outlived their driver"
    finally:
        if driver.poll() is None:
            driver.kill()


@pytest.mark.xdist_group("ray")
def test_a_killed_driver_ends_its_local_ray_instance(tmp_path):
    pytest.importorskip("ray", reason="Ray is the optional 'ray' extra")
    from uqd_algos.experiments import watchdog

    config = tmp_path / "kill.yaml"
    config.write_text(KILL_CONFIG.replace("generations: 40", "generations: 400"))
    root = tmp_path / "store"
    command = [sys.executable, "-m", "uqd_algos.cli", "sweep", str(config), "--out", str(root)]
    environment = {k: v for k, v in os.environ.items() if k != "RAY_ADDRESS"}
    driver = subprocess.Popen(
        [*command, "--executor", "ray"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        env=environment,
    )
    ray_processes: list[int] = []
    try:
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and "partial" not in (
            _statuses(root) if (root / "runs").exists() else []
        ):
            time.sleep(0.05)
        # the instance the driver started: its GCS, raylet and their workers, all below it
        ray_processes = sorted(watchdog.descendants(driver.pid))
        assert len(ray_processes) >= 3, "the sweep started no local Ray instance"
        driver.kill()  # SIGKILL: the driver cannot clean up
        driver.wait(timeout=30)
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and any(_alive(pid) for pid in ray_processes):
            time.sleep(0.2)
        alive = [pid for pid in ray_processes if _alive(pid)]
        assert not alive, f"Ray processes outlived their driver: {_commands(alive)}"
    finally:
        if driver.poll() is None:
            driver.kill()
        for pid in ray_processes:  # whatever the outcome, leave no Ray behind
            if _alive(pid):
                os.kill(pid, signal.SIGKILL)


def _listening_sockets(pids):
    """``(pid, address, port)`` of each TCP socket that a process of ``pids`` listens on."""
    import ipaddress

    owners = {}
    for pid in pids:
        with contextlib.suppress(OSError):  # it exited meanwhile
            for fd in Path(f"/proc/{pid}/fd").iterdir():
                with contextlib.suppress(OSError):
                    target = os.readlink(fd)
                    if target.startswith("socket:["):
                        owners[target[len("socket:[") : -1]] = pid
    found = []
    for table in ("tcp", "tcp6"):
        for line in Path(f"/proc/net/{table}").read_text().splitlines()[1:]:
            fields = line.split()
            (local, port), state, inode = fields[1].split(":"), fields[3], fields[9]
            if state == "0A" and inode in owners:  # 0A: LISTEN
                # the address is printed as 32-bit words in the host's byte order
                raw = bytes.fromhex(local)
                if sys.byteorder == "little":
                    raw = b"".join(raw[i : i + 4][::-1] for i in range(0, len(raw), 4))
                address = ipaddress.ip_address(raw)
                if address.version == 6 and address.ipv4_mapped is not None:
                    address = address.ipv4_mapped
                found.append((owners[inode], address, int(port, 16)))
    return found


def _commands(pids):
    names = []
    for pid in pids:
        with contextlib.suppress(FileNotFoundError):  # it exited meanwhile
            names.append(Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode())
    return names


def _children(pid):
    children = Path(f"/proc/{pid}/task/{pid}/children").read_text().split()
    return [int(child) for child in children]


def _alive(pid):
    try:
        state = Path(f"/proc/{pid}/stat").read_text().split(")")[-1].split()[0]
    except FileNotFoundError:
        return False
    return state != "Z"  # a zombie has exited


_BASE = {"tasks": {"arm-v0": {"generations": 1}}, "algorithms": ["map-elites"]}


@pytest.mark.parametrize(
    ("changes", "match"),
    [
        ({"sampling_sizes": []}, r"'sampling_sizes' must be a non-empty list of ints >= 1"),
        ({"sampling_sizes": 256}, r"'sampling_sizes' must be a non-empty list.*got 256"),
        (
            {"sampling_sizes": ["256"]},
            r"'sampling_sizes' items must be a positive int, got str '256'",
        ),
        ({"sampling_sizes": [0]}, r"'sampling_sizes' items must be a positive int, got 0"),
        ({"replications": 0}, r"'replications' must be a positive int, got 0"),
        ({"replications": -2}, r"'replications' must be a positive int, got -2"),
        ({"replications": "3"}, r"'replications' must be a positive int, got str '3'"),
        ({"seeds": []}, r"'seeds' must be a non-empty list of ints >= 0"),
        ({"seeds": 3}, r"'seeds' must be a non-empty list.*got 3"),
        ({"seeds": [True]}, r"'seeds' items must be an int >= 0, got bool True"),
        ({"tasks": {"arm-v0": {"generations": "10"}}}, r"task 'arm-v0': 'generations' must be"),
        ({"tasks": {"arm-v0": {"generations": 1, "sampling_sizes": []}}}, r"task 'arm-v0'"),
    ],
)
def test_config_values_of_the_wrong_kind_are_refused_by_name(changes, match):
    with pytest.raises(ValueError, match=match):
        experiments.expand({**_BASE, **changes})


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("tasks: {arm-v0: {generations: 1}\n", "is not valid YAML"),
        ("!!python/object/apply:os.system ['echo unsafe']\n", "is not valid YAML"),
    ],
)
def test_malformed_or_unsafe_yaml_is_a_one_line_error_with_exit_status_2(
    text, match, tmp_path, capsys
):
    from uqd_algos.cli import main

    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(ValueError, match=match):
        experiments.load_config(path)
    assert main(["sweep", str(path), "--out", str(tmp_path / "out")]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1 and match in error, error
    (tmp_path / "bad.toml").write_text("replications = [1,\n")
    with pytest.raises(ValueError, match="is not valid TOML"):
        experiments.load_config(tmp_path / "bad.toml")


_DRIVER_KILLED_WHILE_ITS_INSTANCE_STARTS = """
import subprocess, sys, time
from uqd_algos.experiments import watchdog
guard = watchdog.start()
# the instance's first processes: a tree, and the driver is killed before it names them
tree = subprocess.Popen(["sh", "-c", "sleep 60 & wait"])
while not watchdog.children(tree.pid):
    time.sleep(0.01)
time.sleep(0.2)  # the watchdog looks every STARTING_PERIOD_S
print(tree.pid, *watchdog.children(tree.pid), flush=True)
time.sleep(60)
"""


def test_a_driver_killed_while_its_ray_instance_starts_leaves_nothing_behind():
    # the watchdog starts before ray.init: a driver killed in the middle of it (before it could
    # name the instance's processes) used to leave Ray's agents running (4 of 6 kills)
    driver = subprocess.Popen(
        [sys.executable, "-c", _DRIVER_KILLED_WHILE_ITS_INSTANCE_STARTS],
        stdout=subprocess.PIPE,
        text=True,
    )
    pids = []
    try:
        pids = [int(pid) for pid in driver.stdout.readline().split()]
        assert len(pids) == 2, pids  # the shell and its sleep
        driver.kill()
        driver.wait(timeout=30)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and any(_alive(pid) for pid in pids):
            time.sleep(0.05)
        assert not [pid for pid in pids if _alive(pid)], "the instance outlived its driver"
    finally:
        if driver.poll() is None:
            driver.kill()
        for pid in pids:
            with contextlib.suppress(ProcessLookupError):
                os.kill(pid, signal.SIGKILL)


def test_a_ray_instance_that_fails_to_start_is_stopped_and_a_dead_watchdog_told_nothing():
    from uqd_algos.experiments import watchdog

    guard = watchdog.start()
    started = subprocess.Popen(["sleep", "60"])  # what ray.init had started when it raised
    try:
        time.sleep(10 * watchdog.STARTING_PERIOD_S)
        watchdog.stop(guard)  # the sweep's except branch
        assert started.wait(timeout=10) == -signal.SIGKILL and guard.poll() == 0
        # a watchdog that has died takes the roots without a BrokenPipeError
        dead = watchdog.start()
        dead.kill()
        dead.wait()
        watchdog.tell_roots(dead, {started.pid})
    finally:
        started.kill()
        started.wait()


def test_the_watchdog_keeps_to_the_roots_it_is_told_once_the_instance_has_started():
    import threading

    from uqd_algos.experiments import watchdog

    ours = subprocess.Popen(["sleep", "60"])  # the driver's child that is not Ray's
    theirs = subprocess.Popen(["sleep", "60"])
    try:
        read_end, write_end = os.pipe()
        os.write(write_end, f"roots {theirs.pid}\n".encode())
        threading.Timer(0.5, os.close, (write_end,)).start()  # the driver exits
        killed = watchdog.watch(None, stdin_fd=read_end, parent=os.getpid())
        os.close(read_end)
        assert killed == [theirs.pid]
        assert theirs.wait(timeout=10) == -signal.SIGKILL and ours.poll() is None
    finally:
        for process in (ours, theirs):
            process.kill()
            process.wait()


def test_the_ray_watchdog_kills_what_it_watched_once_its_pipe_closes():
    import threading

    from uqd_algos.experiments import watchdog

    # a process tree: a shell and its child
    tree = subprocess.Popen(["sh", "-c", "sleep 60 & wait"], start_new_session=True)
    try:
        deadline = time.monotonic() + 10
        while time.monotonic() < deadline and not watchdog.children(tree.pid):
            time.sleep(0.02)
        (child,) = watchdog.children(tree.pid)
        read_end, write_end = os.pipe()
        threading.Timer(0.5, os.close, (write_end,)).start()  # the "driver" exits
        killed = watchdog.watch({tree.pid}, stdin_fd=read_end, period_s=0.05)
        os.close(read_end)
        assert sorted(killed) == sorted([tree.pid, child])
        assert tree.wait(timeout=10) == -signal.SIGKILL
    finally:
        if tree.poll() is None:
            tree.kill()
    # an instance that ended by itself (ray.shutdown) leaves the watchdog nothing to do
    done = subprocess.Popen(["sleep", "0.2"])
    read_end, write_end = os.pipe()
    try:
        assert watchdog.watch({done.pid}, stdin_fd=read_end, period_s=0.05) == []
    finally:
        os.close(read_end)
        os.close(write_end)
        done.wait()
