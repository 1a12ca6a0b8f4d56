"""The ``uqd`` command line, run in-process and as an installed script."""

import argparse
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from uqd_algos.cli import main


def test_tasks_and_algorithms_list_the_registries(capsys):
    assert main(["tasks"]) == 0
    out = capsys.readouterr().out
    assert "arm-v0" in out and "arm-fitprop-desc-v0" in out
    assert "…" not in out  # no id or noise model cut short
    # a task whose uncertainty is in its simulation (the Walker's reset noise) says so
    rows = {line.split()[1]: line for line in out.splitlines() if line.startswith("│")}
    assert "NoNoise + random sim" in rows["walker-v0"], rows["walker-v0"]
    assert "random sim" not in rows["walker-deterministic-v0"], rows["walker-deterministic-v0"]
    assert main(["algorithms", "--sampling-size", "1024"]) == 0
    out = capsys.readouterr().out
    assert "parallel-adaptive-sampling" in out and "undefined" in out and "2049" in out


def test_run_writes_rows_and_archives(tmp_path, capsys):
    out = tmp_path / "run"
    code = main(
        [
            "run",
            "--algorithm",
            "map-elites",
            "--sampling-size",
            "128",
            "--generations",
            "4",
            "--log-every",
            "2",
            "--num-reevals",
            "8",
            "--num-cells",
            "32",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0
    assert "corrected" in capsys.readouterr().out
    rows = pq.read_table(out / "rows.parquet").to_pydict()
    assert rows["generation"] == [0, 2, 4]
    assert (out / "rows.csv").read_text().splitlines()[0].startswith("generation,evaluations")
    with np.load(out / "archives.npz", allow_pickle=False) as archives:
        assert archives["centroids"].shape == (32, 2)
        assert archives["corrected_fitness"].shape == (32,)
        assert archives["store_genotypes"].shape == (32, 1, 8)
    meta = json.loads((out / "run.json").read_text())
    assert meta["algorithm"] == "map-elites" and meta["final"]["generation"] == 4
    assert meta["devices"] == ["cpu:0"]  # this process: one CPU device
    assert meta["backend"] == "jax"
    # it is the sweep's run of the same spec: same key, same shared CVT geometry
    from uqd_algos import experiments

    spec = experiments.RunSpec(
        task="arm-v0",
        algorithm="map-elites",
        sampling_size=128,
        generations=4,
        seed=0,
        log_every=2,
        num_reevals=8,
        num_cells=32,
    )
    swept = experiments.run_spec(spec)
    with np.load(out / "archives.npz", allow_pickle=False) as archives:
        np.testing.assert_array_equal(archives["store_genotypes"], swept.store.genotypes)
        np.testing.assert_array_equal(archives["centroids"], swept.centroids)


def test_run_reports_bad_arguments_with_exit_status_2(tmp_path, capsys):
    code = main(
        [
            "run",
            "--algorithm",
            "archive-sampling",
            "--sampling-size",
            "1024",
            "--out",
            str(tmp_path / "x"),
            "--quiet",
        ]
    )
    assert code == 2
    assert "smallest valid sampling_size is 2049" in capsys.readouterr().err
    assert main(["run", "--algorithm", "nope", "--out", str(tmp_path / "y"), "--quiet"]) == 2
    assert "unknown algorithm 'nope'" in capsys.readouterr().err
    out = str(tmp_path / "z")
    assert main(["run", "--algorithm", "map-elites", "--cpu-devices", "0", "--out", out]) == 2
    assert "--cpu-devices must be a positive int, got 0" in capsys.readouterr().err
    # more devices than usable cores speed nothing up: refused before anything runs
    argv = ["run", "--algorithm", "map-elites", "--cpu-devices", "1000", "--out", out]
    argv += ["--sampling-size", "8", "--generations", "0", "--num-cells", "8", "--quiet"]
    argv += ["--num-reevals", "2"]  # (small, should it run)
    assert main(argv) == 2
    error = capsys.readouterr().err.strip()
    cores = len(os.sched_getaffinity(0))
    assert error == (
        f"uqd run: error: --cpu-devices must be at most the {cores} CPU core(s) this process "
        "may use, got 1000"
    )
    assert not Path(out).exists()
    with pytest.raises(SystemExit):
        main(["run"])  # --algorithm is required: argparse exits


def test_demo_at_small_scale(tmp_path, capsys):
    out = tmp_path / "demo"
    code = main(
        [
            "demo",
            "--sampling-size",
            "256",
            "--generations",
            "2",
            "--log-every",
            "2",
            "--num-reevals",
            "8",
            "--num-cells",
            "64",
            "--out",
            str(out),
            "--quiet",
        ]
    )
    assert code == 0
    printed = capsys.readouterr().out
    for name in ("map-elites", "deep-grid-sampling", "archive-sampling", "adaptive-sampling"):
        assert name in printed
    # the noisy Arm declares no preference: the algorithms that take one are left out, saying so
    for name in ("map-elites-weighted", "map-elites-delta"):
        assert f"skipped {name}: it needs a preference, which arm-v0 does not declare" in printed
        assert not (out / name).exists()
    assert (out / "map-elites-sampling-reprod" / "rows.parquet").exists()
    assert (out / "corrected_archives.png").stat().st_size > 10_000
    assert (out / "map-elites" / "rows.parquet").exists()


SCRIPT = Path(sys.executable).with_name("uqd")


@pytest.mark.skipif(not SCRIPT.exists(), reason="the package is not installed with its scripts")
def test_installed_script():
    done = subprocess.run([str(SCRIPT), "tasks"], capture_output=True, text=True, check=False)
    assert done.returncode == 0 and "arm-v0" in done.stdout


@pytest.mark.parametrize(
    ("argv", "message"),
    [
        (["run", "--algorithm", "map-elites", "--seed", "-1"], "--seed: expected an int in"),
        (["run", "--algorithm", "map-elites", "--seed", str(2**32)], "--seed: expected an int in"),
        (["run", "--algorithm", "map-elites", "--num-cells", "0"], "--num-cells: expected a pos"),
        (["demo", "--sampling-size", "0"], "--sampling-size: expected a positive int, got 0"),
        (["run", "--algorithm", "map-elites", "--generations", "x"], "--generations: expected"),
        (["run", "--algorithm", "map-elites", "--task-option", "nonsense"], "expected KEY=VALUE"),
        (["reeval-study", "--m-values", "0"], "--m-values: expected a positive int, got 0"),
    ],
)
def test_out_of_range_flags_exit_with_status_2_and_a_one_line_error(argv, message, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(argv)
    assert exit_info.value.code == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert message in error, error


def test_every_flag_of_every_command_has_a_help_line_with_its_default():
    from uqd_algos.cli.parser import build_parser

    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    assert set(commands.choices) == {
        "tasks",
        "algorithms",
        "run",
        "sweep",
        "report",
        "reeval-study",
        "score",
        "demo",
    }
    for name, sub in commands.choices.items():
        text = sub.format_help()
        for action in sub._actions:
            if isinstance(action, argparse._HelpAction):
                continue
            assert action.help, (name, action.dest)
            if action.option_strings and not action.required:
                # the formatter appends every optional flag's default
                assert "%(default)" in sub.formatter_class(name)._get_help_string(action), (
                    name,
                    action.dest,
                )
        assert "default: " in text, name


def test_task_options_reach_the_task_and_its_run_json(tmp_path, capsys):
    out = tmp_path / "walker"
    argv = ["run", "--algorithm", "map-elites", "--task", "walker-v0", "--quiet"]
    argv += ["--task-option", "backend=mujoco", "--task-option", "episode_length=3"]
    argv += ["--sampling-size", "16", "--generations", "1", "--num-reevals", "2"]
    argv += ["--num-cells", "8", "--log-every", "1", "--out", str(out)]
    assert main(argv) == 0, capsys.readouterr().err
    meta = json.loads((out / "run.json").read_text())
    assert meta["task"] == "walker-v0" and meta["backend"] == "mujoco"
    assert meta["task_options"] == {"backend": "mujoco", "episode_length": 3, "threads": None}
    # the task validates its options with its usual errors
    argv[argv.index("backend=mujoco")] = "backend=bullet"
    argv[argv.index(str(out))] = str(tmp_path / "bullet")
    assert main(argv) == 2
    assert "backend must be one of ('brax', 'mujoco'), got 'bullet'" in capsys.readouterr().err


def test_run_checks_its_out_directory_before_running(tmp_path, capsys, monkeypatch):
    from uqd_algos import runner

    calls = []
    monkeypatch.setattr(runner, "run", lambda *a, **k: calls.append(a))  # must not be reached
    existing = tmp_path / "a-file"
    existing.write_text("x")
    for out, message in (
        (existing, "exists and is not a directory"),
        (existing / "below", "is not a writable directory"),
    ):
        assert main(["run", "--algorithm", "map-elites", "--out", str(out), "--quiet"]) == 2
        error = capsys.readouterr().err.strip()
        assert len(error.splitlines()) == 1 and message in error and str(out) in error, error
    assert calls == []


def test_run_refuses_an_out_that_holds_a_run_unless_told_to_overwrite(
    tmp_path, capsys, monkeypatch
):
    out = tmp_path / "out"
    argv = ["run", "--algorithm", "map-elites", "--sampling-size", "64", "--generations", "1"]
    argv += ["--num-reevals", "2", "--num-cells", "8", "--out", str(out), "--quiet"]
    assert main(argv) == 0
    first = (out / "run.json").read_text()
    capsys.readouterr()
    # another seed into the same directory: refused, and the first run's files are untouched
    assert main([*argv, "--seed", "1"]) == 2
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1, error
    assert f"--out {out} already holds a run" in error and "--overwrite" in error, error
    assert (out / "run.json").read_text() == first
    # --overwrite replaces it; with its progress bar asked for, but off a terminal (a pipe, a
    # log): no bar, and none of the empty lines a transient bar leaves there
    for name in ("FORCE_COLOR", "TTY_COMPATIBLE", "TTY_INTERACTIVE"):  # (rich's overrides)
        monkeypatch.delenv(name, raising=False)
    assert main([*[a for a in argv if a != "--quiet"], "--seed", "1", "--overwrite"]) == 0
    assert (out / "run.json").read_text() != first
    printed = capsys.readouterr().out
    assert printed.startswith("map-elites on arm-v0") and "\n\n" not in printed, printed
    # an empty existing directory (or one with other files) is no run
    (tmp_path / "empty").mkdir()
    argv[argv.index(str(out))] = str(tmp_path / "empty")
    assert main(argv) == 0


def test_an_unreadable_out_is_left_to_the_writability_check(tmp_path, monkeypatch):
    from uqd_algos.cli.outputs import refuse_to_replace
    from uqd_algos.experiments.store import RUN_FILES

    real_exists = Path.exists

    def exists(path, **kwargs):  # as stat() in a directory without search permission
        if path.name in RUN_FILES:
            raise PermissionError(13, "Permission denied", str(path))
        return real_exists(path, **kwargs)

    monkeypatch.setattr(Path, "exists", exists)
    refuse_to_replace("--out", tmp_path)  # no PermissionError: nothing found


def test_a_run_whose_write_fails_keeps_its_results_and_says_where(tmp_path, capsys, monkeypatch):
    from uqd_algos.cli import run as cli_run

    real_write = cli_run.write_run
    failures = []

    def failing_once(result, out):
        if not failures:
            failures.append(out)
            raise OSError(28, "No space left on device")
        return real_write(result, out)

    monkeypatch.setattr(cli_run, "write_run", failing_once)
    argv = ["run", "--algorithm", "map-elites", "--sampling-size", "64", "--generations", "1"]
    argv += ["--num-reevals", "2", "--num-cells", "8", "--out", str(tmp_path / "out"), "--quiet"]
    assert main(argv) == 1
    error = capsys.readouterr().err
    assert "No space left on device" in error and "they are in " in error
    fallback = Path(error.rsplit("they are in ", 1)[1].strip())
    try:
        assert json.loads((fallback / "run.json").read_text())["final"]["generation"] == 1
    finally:
        import shutil

        shutil.rmtree(fallback)


TINY_SWEEP = """\
name: tiny
replications: 1
sampling_sizes: [32]
log_every: 2
num_reevals: 2
num_cells: 8
tasks:
  arm-v0: {generations: 2}
algorithms: [map-elites]
"""


def _one_line_error(capsys) -> str:
    error = capsys.readouterr().err.strip()
    assert len(error.splitlines()) == 1, error
    return error


def test_sweep_and_report_refuse_an_out_on_a_file_with_one_line_and_status_2(tmp_path, capsys):
    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_SWEEP)
    a_file = tmp_path / "a-file"
    a_file.write_text("x")
    for out, message in (
        (a_file, f"--out {a_file} exists and is not a directory"),
        (a_file / "below", f"--out {a_file / 'below'} is not a writable directory (Not a dir"),
    ):
        assert main(["sweep", str(config), "--out", str(out), "--no-compilation-cache"]) == 2
        error = _one_line_error(capsys)
        assert error.startswith("uqd sweep: error: ") and message in error, error
        assert main(["report", str(tmp_path), "--out", str(out)]) == 2
        error = _one_line_error(capsys)
        assert error.startswith("uqd report: error: ") and message in error, error
    assert a_file.read_text() == "x"
    # a directory without runs: refused, and no empty report directory is left behind
    assert main(["report", str(tmp_path), "--out", str(tmp_path / "report")]) == 2
    assert "no runs in" in _one_line_error(capsys)
    assert not (tmp_path / "report").exists()


def test_a_sweep_stopped_by_a_full_disk_says_so_in_one_line_and_resumes(
    tmp_path, capsys, monkeypatch
):
    from uqd_algos.experiments import ResultStore

    config = tmp_path / "tiny.yaml"
    config.write_text(TINY_SWEEP)
    store = tmp_path / "store"
    argv = ["sweep", str(config), "--out", str(store), "--no-compilation-cache"]
    real = ResultStore.write_index
    calls = []

    def full_after_the_run(self, records=None):  # the disk fills as the run is recorded
        calls.append(1)
        if len(calls) == 2:
            raise OSError(28, "No space left on device", str(store / "index.csv"))
        return real(self, records)

    monkeypatch.setattr(ResultStore, "write_index", full_after_the_run)
    assert main(argv) == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert error.startswith("uqd sweep: error: [Errno 28] No space left on device: "), error
    assert "run the same command again to resume" in error
    monkeypatch.setattr(ResultStore, "write_index", real)
    assert main(argv) == 0  # the run had finished: kept, and not run again
    printed = capsys.readouterr().out
    assert "1 runs (1 already finished)" in printed and "finished:" not in printed, printed
    assert main(["report", str(store), "--out", str(tmp_path / "report")]) == 0


def _small_run(out) -> list[str]:
    argv = ["run", "--algorithm", "map-elites", "--sampling-size", "32", "--generations", "4"]
    return [*argv, "--log-every", "2", "--num-reevals", "2", "--num-cells", "8", "--out", str(out)]


def _without_times(rows: dict) -> dict:
    return {k: v for k, v in rows.items() if k not in ("time_s", "wall_s")}


def test_an_interrupted_run_keeps_its_rows_and_the_same_command_resumes_it_bit_for_bit(
    tmp_path, capsys, monkeypatch
):

    whole, out = tmp_path / "whole", tmp_path / "out"
    assert main([*_small_run(whole), "--quiet"]) == 0
    # --quiet hides the bar, not the progress: a line per log point on stderr
    lines = capsys.readouterr().err.splitlines()
    progress = [line.split(":")[1] for line in lines]
    assert progress == [" generation 0/4", " generation 2/4", " generation 4/4"], lines
    assert lines[0].startswith("uqd run: generation 0/4: 32 evaluations, ")
    assert "corrected" in lines[0]
    assert not (whole / "checkpoint.npz").exists()  # a finished run keeps no checkpoint

    from uqd_algos.experiments import store

    write_csv = store.write_csv

    def interrupted_after_generation_two(path, fields, records):  # Ctrl-C after a log point
        write_csv(path, fields, records)  # its last file
        if Path(path).name == "rows.csv" and records[-1]["generation"] == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(store, "write_csv", interrupted_after_generation_two)
    assert main([*_small_run(out), "--quiet"]) == 130
    error = capsys.readouterr().err
    assert "Traceback" not in error and error.splitlines()[-1] == (
        f"uqd run: interrupted: the rows of 2 log point(s), to generation 2, are in {out} "
        "(rows.parquet, rows.csv); run the same command again to resume from generation 2"
    ), error
    assert pq.read_table(out / "rows.parquet").to_pydict()["generation"] == [0, 2]
    assert [line.split(",")[0] for line in (out / "rows.csv").read_text().splitlines()] == [
        "generation",
        "0",
        "2",
    ]
    assert not (out / "run.json").exists()
    monkeypatch.setattr(store, "write_csv", write_csv)
    # other arguments do not resume it: refused in one line, the checkpoint kept
    assert main([*_small_run(out), "--seed", "1", "--quiet"]) == 2
    error = capsys.readouterr().err.strip()
    assert error == (
        f"uqd run: error: --out {out} holds an interrupted run of other arguments (seed 0 "
        "(given 1)): give its arguments to resume it, or pass --overwrite to start a new run there"
    )
    # the same command resumes it from generation 2, to the uninterrupted run's results
    assert main([*_small_run(out), "--quiet"]) == 0
    error = capsys.readouterr().err.splitlines()
    assert error[0] == f"uqd run: resuming {out} from its checkpoint at generation 2/4"
    assert [line.split(":")[1] for line in error[1:]] == [" generation 4/4"]
    assert not (out / "checkpoint.npz").exists()
    rows, expected = (pq.read_table(d / "rows.parquet").to_pydict() for d in (out, whole))
    assert rows["generation"] == [0, 2, 4] and _without_times(rows) == _without_times(expected)
    with np.load(out / "archives.npz") as resumed, np.load(whole / "archives.npz") as uncut:
        assert sorted(resumed.files) == sorted(uncut.files)
        for name in uncut.files:
            np.testing.assert_array_equal(resumed[name], uncut[name], err_msg=name)
    final, uncut_final = (json.loads((d / "run.json").read_text())["final"] for d in (out, whole))
    assert _without_times(final) == _without_times(uncut_final)
    # a finished run is refused again; --overwrite starts afresh, here with another seed
    assert main([*_small_run(out), "--quiet"]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert main([*_small_run(out), "--seed", "1", "--overwrite", "--quiet"]) == 0
    assert json.loads((out / "spec.json").read_text())["seed"] == 1


def test_a_run_stopped_by_sigterm_exits_with_one_line_and_keeps_its_rows(tmp_path):
    import signal
    import time

    out = tmp_path / "out"
    argv = _small_run(out)
    argv[argv.index("--generations") + 1] = "100000"  # long: it is stopped after a log point
    argv[argv.index("--log-every") + 1] = "1"
    process = subprocess.Popen(  # as the uqd executable runs
        [sys.executable, "-m", "uqd_algos.cli", *argv, "--quiet", "--cpu-devices", "1"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120  # (the first log point comes in seconds)
        while not (out / "checkpoint.npz").exists() and process.poll() is None:
            assert time.monotonic() < deadline, "no checkpoint after its first log point"
            time.sleep(0.1)
        process.send_signal(signal.SIGTERM)
        _, error = process.communicate(timeout=120)
    finally:
        process.kill()
    assert process.returncode == 143, error
    assert "Traceback" not in error, error
    last = error.strip().splitlines()[-1]
    assert last.startswith("uqd run: interrupted: the rows of ") and "to resume from" in last
    generations = pq.read_table(out / "rows.parquet").to_pydict()["generation"]
    assert generations == list(range(len(generations))) and len(generations) >= 1
    assert f"to generation {generations[-1]}, are in {out}" in last


def test_a_run_stopped_by_a_full_disk_says_in_one_line_what_it_kept_and_resumes(
    tmp_path, capsys, monkeypatch
):
    from uqd_algos.experiments import RunStore

    out = tmp_path / "out"
    save = RunStore.save_checkpoint

    def full_at_generation_two(self, checkpoint):
        if checkpoint.generation == 2:
            raise OSError(28, "No space left on device")
        save(self, checkpoint)

    monkeypatch.setattr(RunStore, "save_checkpoint", full_at_generation_two)
    assert main([*_small_run(out), "--quiet"]) == 2
    error = capsys.readouterr().err.splitlines()[-1]
    assert error == (
        "uqd run: error: [Errno 28] No space left on device (the rows of 1 log point(s), to "
        f"generation 0, are in {out} (rows.parquet, rows.csv); run the same command again to "
        "resume from generation 0)"
    )
    with (out / "rows.csv").open() as handle:  # not ahead of the checkpoint it names
        assert [row["generation"] for row in csv.DictReader(handle)] == ["0"]
    monkeypatch.setattr(RunStore, "save_checkpoint", save)
    assert main([*_small_run(out), "--quiet"]) == 0
    assert "resuming" in capsys.readouterr().err
    assert pq.read_table(out / "rows.parquet").to_pydict()["generation"] == [0, 2, 4]


def test_a_name_of_the_old_cli_module_says_where_it_went():
    import uqd_algos.cli

    with pytest.raises(AttributeError, match="archive_heatmaps"):
        uqd_algos.cli.plot_corrected_archives  # noqa: B018
    with pytest.raises(AttributeError, match="no attribute 'nothing'"):
        uqd_algos.cli.nothing  # noqa: B018
