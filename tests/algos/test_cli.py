"""The ``uqd`` command line, run in-process and as an installed script."""

import json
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
    assert (out / "corrected_archives.png").stat().st_size > 10_000
    assert (out / "map-elites" / "rows.parquet").exists()


SCRIPT = Path(sys.executable).with_name("uqd")


@pytest.mark.skipif(not SCRIPT.exists(), reason="the package is not installed with its scripts")
def test_installed_script():
    done = subprocess.run([str(SCRIPT), "tasks"], capture_output=True, text=True, check=False)
    assert done.returncode == 0 and "arm-v0" in done.stdout
