"""Project-level checks: packaging rules, the README's commands and snippets, the benchmarks run."""

import importlib.metadata
import importlib.util
import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest

from tests.envs.tasks import physics_group

ROOT = Path(__file__).resolve().parents[1]


def test_dependencies_have_lower_bounds_only():
    # a lower bound each, and at most the exclusion of single broken releases (!=): no cap
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    requirements = list(project["dependencies"])
    for extra in project["optional-dependencies"].values():
        requirements += extra
    for requirement in requirements:
        assert re.fullmatch(r"[A-Za-z0-9_.\-\[\]]+>=[0-9][0-9.]*(,!=[0-9][0-9.]*)*", requirement), (
            requirement
        )
    names = {re.split(r"[>=\[]", r)[0] for r in project["dependencies"]}
    assert {
        "jax",
        "numpy",
        "scipy",
        "brax",
        "mujoco",
        "gymnasium",
        "matplotlib",
        "pyarrow",
    } <= names
    assert project["requires-python"] == ">=3.11"
    assert "qdax" not in names  # benchmark extra only


def _quickstart_commands():
    text = (ROOT / "README.md").read_text()
    section = text.split("## Quickstart", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```bash\n(.*?)\n```", section, flags=re.S)


def test_readme_quickstart_has_exactly_two_commands():
    commands = _quickstart_commands()
    assert len(commands) == 2
    assert all("\n" not in c for c in commands)
    main, tests = commands
    assert "pip install ." in main and main.endswith("uqd demo")
    assert "'.[dev," in tests and "pytest" in tests


def test_ci_runs_the_readme_test_command_as_written():
    script = ROOT / ".ci" / "run"
    extracted = subprocess.run(
        ["awk", re.search(r"awk '(.*?)' README.md", script.read_text()).group(1), "README.md"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=True,
    ).stdout.strip()
    assert extracted == _quickstart_commands()[1]


def test_readme_python_snippets_run(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)  # whatever a snippet saves goes here, not into the checkout
    text = (ROOT / "README.md").read_text()
    namespace: dict = {}
    snippets = re.findall(r"```python\n(.*?)\n```", text, flags=re.S)
    # the pyribs snippet is run, and its files scored, by tests/algos/test_score.py (on fewer
    # k-means samples than pyribs' default, which take about 17 s on 2 cores)
    pyribs = [snippet for snippet in snippets if "CVTArchive(" in snippet]
    assert len(pyribs) == 1
    snippets.remove(pyribs[0])
    assert len(snippets) >= 2
    for snippet in snippets:
        exec(compile(snippet, "README.md", "exec"), namespace)
    assert namespace["fitness"].shape == (256,)
    assert float(namespace["loss"]) > 0  # the noisy Arm loses QD-Score when corrected
    assert namespace["result"].final.generation == 20


def test_public_surface_is_declared():
    import inspect

    import uqd_envs
    import uqd_envs.metrics

    for module in (uqd_envs, uqd_envs.metrics, uqd_envs.archive, uqd_envs.noise):
        for name in module.__all__:
            member = getattr(module, name)
            if inspect.isfunction(member) or inspect.isclass(member) or inspect.ismodule(member):
                assert member.__doc__, f"{module.__name__}.{name} has no docstring"


def _benchmark(name: str):
    """The module of ``benchmarks/<name>.py`` (its folder on ``sys.path`` while it imports)."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "benchmarks" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(ROOT / "benchmarks"))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(ROOT / "benchmarks"))
    return module


def test_benchmark_script_runs_at_smoke_scale(tmp_path):
    payload = _benchmark("bench_arm").main(["--smoke", "--out", str(tmp_path)])
    assert (tmp_path / "bench_arm.json").exists() and (tmp_path / "bench_arm.md").exists()
    assert payload["throughput"][0]["uqd_jit_evals_per_s"] > 0
    assert payload["corrected_archive"]["uqd_s"] > 0
    assert {m["chunked"] for m in payload["reevaluation_memory"]} == {True, False}


def test_uqd_algos_is_installed_alongside():
    import uqd_algos

    assert uqd_algos.__doc__


def test_algorithm_benchmark_runs_at_smoke_scale(tmp_path):
    payload = _benchmark("bench_algorithms").main(
        [
            "--out",
            str(tmp_path),
            "--sizes",
            "64",
            "--generations",
            "2",
            "--repeats",
            "1",
            "--algorithms",
            "map-elites",
            "deep-grid",
        ]
    )
    assert [r["algorithm"] for r in payload["algorithms"]] == ["map-elites", "deep-grid"]
    assert all(r["ms_per_generation"] > 0 for r in payload["algorithms"])
    assert (tmp_path / "bench_algorithms.md").exists()


def test_mels_comparison_runs_at_smoke_scale(tmp_path):
    pytest.importorskip("qdax", reason="QDax is the 'adapters' extra")
    smoke = {"--seeds": 2, "--generations": 2, "--sampling-size": 128, "--num-samples": 4}
    smoke |= {"--num-cells": 32, "--num-reevals": 4, "--ties": "last", "--out": tmp_path}
    payload = _benchmark("compare_mels").main(
        [str(part) for item in smoke.items() for part in item]
    )
    assert set(payload["runs"]) == {"uqd_algos[last]", "qdax"}  # one of our two tie rules
    for runs in payload["runs"].values():
        assert len(runs) == 2
        assert all(run["coverage"] > 0 and run["mean_spread"] > 0 for run in runs)
    assert 0 <= payload["comparison"]["corrected_qd_score [last]"]["p_value"] <= 1
    assert (tmp_path / "compare_mels.md").exists()


# in the Hexapod's worker: its quick run is the size of the Hexapod's runner test (a batch of 16,
# 10 steps), whose compiled episode it reuses
@pytest.mark.xdist_group(physics_group("hexapod-v0"))
def test_physics_benchmark_runs_at_smoke_scale(tmp_path):
    payload = _benchmark("bench_physics").main(
        ["--quick", "--no-qdax", "--tasks", "hexapod-v0", "--out", str(tmp_path)]
    )
    (record,) = payload["results"]
    assert (record["task"], record["pipeline"], record["batch"]) == ("hexapod-v0", "spring", 16)
    assert record["uqd_episodes_per_s"] > 0 and record["qdax"] is None
    assert (tmp_path / "bench_physics.json").exists() and (tmp_path / "bench_physics.md").exists()


# in the Walker's worker: its quick runs are the sizes of the Walker's runner test (batches of 16,
# 10 steps), whose compiled programs they reuse
@pytest.mark.xdist_group(physics_group("walker-v0"))
def test_backend_benchmark_runs_at_smoke_scale(tmp_path):
    payload = _benchmark("bench_backends").main(
        ["--quick", "--tasks", "walker-v0", "--algorithms", "map-elites", "--out", str(tmp_path)]
    )
    records = payload["results"]
    assert [r["backend"] for r in records] == ["brax-spring", "mujoco-1", "mujoco-2"]
    for record in records:
        for point in ("first", "evolved"):
            assert record[point]["s_per_generation"] > 0
            assert record[point]["evaluations"] == [16]  # MAP-Elites: S per generation
    assert (tmp_path / "bench_backends.md").exists()


def test_mujoco_benchmark_runs_at_smoke_scale(tmp_path):
    payload = _benchmark("bench_mujoco").main(
        ["--quick", "--tasks", "ant-v0", "--out", str(tmp_path)]
    )
    (record,) = payload["results"]
    assert (record["task"], record["batch"], record["threads"]) == ("ant-v0", 4, 1)
    assert record["backend_episodes_per_s"] > 0 and record["raw_episodes_per_s"] > 0
    assert record["gymnasium_episodes_per_s"] > 0
    assert (tmp_path / "bench_mujoco.md").exists()


def test_gym_vector_benchmark_runs_at_smoke_scale(tmp_path):
    payload = _benchmark("bench_gym_vector").main(["--quick", "--out", str(tmp_path)])
    (record,) = payload["results"]
    assert (record["env"], record["num_envs"], record["threads"]) == ("UncertainAnt-v0", 4, 1)
    assert all(rate > 0 for rate in record["steps_per_s"].values())  # async included
    assert payload["settings"]["async_worker_mb"] > 0
    per_step = record["per_step_us"]
    assert all(per_step[part] > 0 for part in ("native_c", "raw_c", "python"))
    assert per_step["native_c"] + per_step["python"] == pytest.approx(per_step["native"], rel=0.2)
    assert (tmp_path / "bench_gym_vector.md").exists()


def test_import_benchmark_runs_at_smoke_scale(tmp_path):
    payload = _benchmark("bench_import").main(
        ["--repeats", "2", "--modules", "numpy", "json", "--out", str(tmp_path)]
    )
    numpy_record, json_record = payload["results"]
    assert (numpy_record["module"], json_record["module"]) == ("numpy", "json")
    assert len(numpy_record["times"]) == 2 and payload["settings"]["interpreter_s"] > 0
    # a fresh import of NumPy costs more than one of the standard library's json
    assert min(numpy_record["times"]) > min(json_record["times"])
    assert payload["import_versions"]["numpy"] == importlib.metadata.version("numpy")
    assert (tmp_path / "bench_import.json").exists() and (tmp_path / "bench_import.md").exists()
    with pytest.raises(SystemExit):
        _benchmark("bench_import").main(["--repeats", "0", "--out", str(tmp_path)])


def test_cvt_benchmark_runs_at_smoke_scale(tmp_path):
    smoke = ["--repeats", "1", "--cells", "8", "--dims", "2", "3", "--num-samples", "500"]
    payload = _benchmark("bench_cvt").main([*smoke, "--out", str(tmp_path)])
    assert [(r["cells"], r["dims"]) for r in payload["results"]] == [(8, 2), (8, 3)]
    assert all(r["uqd_s"] > 0 and r["uqd"]["repeats"] == 1 for r in payload["results"])
    assert (tmp_path / "bench_cvt.json").exists() and (tmp_path / "bench_cvt.md").exists()
