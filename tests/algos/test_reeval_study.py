"""The re-evaluation-count study of Appendix B (``uqd reeval-study``)."""

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from uqd_algos.analysis.reeval_study import reeval_study
from uqd_algos.cli import main

SMALL = {"replications": 1, "sampling_size": 128, "generations": 3, "num_cells": 32}


def test_errors_are_exactly_zero_on_a_deterministic_task():
    study = reeval_study("arm-deterministic-v0", m_values=(4, 64), m_max=256, **SMALL)
    assert study.solutions > 0
    for statistic in ("mean", "median"):
        assert study.fitness_errors[statistic].shape == (2, study.solutions)
    # the median of identical samples is the sample; a float32 mean of them is within rounding
    assert np.all(study.fitness_errors["median"] == 0)
    assert np.all(study.descriptor_errors["median"] == 0)
    assert np.all(study.fitness_errors["mean"] < 1e-6)
    assert np.all(study.descriptor_errors["mean"] < 1e-6)


def test_errors_shrink_like_one_over_root_m_on_the_noisy_arm(tmp_path, capsys, monkeypatch):
    argv = [
        "reeval-study",
        "--task",
        "arm-v0",
        "--replications",
        "1",
        "--sampling-size",
        "128",
        "--generations",
        "3",
        "--num-cells",
        "32",
        "--m-values",
        "4",
        "1024",
        "--m-max",
        "4096",
        "--out",
        str(tmp_path),
    ]
    assert main(argv) == 0
    written = (tmp_path / "reeval_study.json").read_text()
    rows = json.loads(written)["rows"]
    assert (tmp_path / "reeval_study.png").read_bytes()[:4] == b"\x89PNG"
    for statistic in ("mean", "median"):
        for quantity in ("fitness", "descriptor"):
            errors = {
                r["M"]: r["median_error"]
                for r in rows
                if r["statistic"] == statistic and r["quantity"] == quantity
            }
            # sqrt(1024 / 4) = 16 in expectation; 4 leaves room for the finite ground truth
            assert errors[1024] * 4 < errors[4], (statistic, quantity, errors)

    # a second study into the same --out is refused before it starts (the first is kept)...
    capsys.readouterr()
    assert main(argv) == 2
    error = capsys.readouterr().err
    assert f"--out {tmp_path} already holds a re-evaluation study (reeval_study.csv" in error
    assert "--overwrite" in error
    assert (tmp_path / "reeval_study.json").read_text() == written
    # ...and one that cannot write its files leaves them in a temporary directory
    from uqd_algos.analysis import reeval_study as study_module  # (the command imports it)

    real_write = study_module.write_reeval_study

    def failing_once(study, out):
        if Path(out) == tmp_path:
            raise OSError(28, "No space left on device")
        return real_write(study, out)

    monkeypatch.setattr(study_module, "write_reeval_study", failing_once)
    assert main([*argv, "--overwrite"]) == 1
    error = capsys.readouterr().err
    assert "No space left on device" in error and "they are in " in error
    fallback = Path(error.rsplit("they are in ", 1)[1].strip())
    try:
        assert json.loads((fallback / "reeval_study.json").read_text())["rows"] == rows
    finally:
        shutil.rmtree(fallback)


def test_bad_study_arguments_are_refused():
    with pytest.raises(ValueError, match="at most m_max=64"):
        reeval_study("arm-v0", m_values=(16, 128), m_max=64, **SMALL)
    with pytest.raises(ValueError, match="replications must be a positive int"):
        reeval_study("arm-v0", **{**SMALL, "replications": 0})
