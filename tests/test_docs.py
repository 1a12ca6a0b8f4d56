"""Every ``python`` and ``bash`` snippet of ``docs/`` runs; the task catalogue is the registry's.

Each page's snippets run in order in one fresh directory (python snippets share one namespace,
bash snippets run with this interpreter's ``uqd`` first on ``PATH``), with the repository's
``configs/`` copied in. ``text`` blocks are commands for a cluster of several machines and are
not run.
"""

import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

import uqd_algos
import uqd_envs
from tests.algos.registry import PYRIBS_GROUP
from uqd_envs.catalog import register_builtin_tasks
from uqd_envs.registry import Registry

ROOT = Path(__file__).resolve().parents[1]
DOCS = sorted((ROOT / "docs").glob("*.md"))
FENCE = re.compile(r"^```(\w+)\n(.*?)^```", re.S | re.M)


def snippets(path):
    return [(lang, code) for lang, code in FENCE.findall(path.read_text())]


def test_the_docs_have_the_promised_pages():
    names = {p.name for p in DOCS}
    assert {
        "getting-started.md",
        "tasks.md",
        "metrics.md",
        "tutorial-pyribs.md",
        "plugins.md",
        "ray.md",
        "gymnasium.md",
        "architecture.md",
    } <= names
    for path in DOCS:
        languages = {lang for lang, _ in snippets(path)}
        assert languages <= {"python", "bash", "text"}, (path.name, languages)


def test_the_architecture_page_names_modules_that_exist():
    text = (ROOT / "docs" / "architecture.md").read_text()
    paths = set(re.findall(r"`(uqd_(?:envs|algos)/[\w/]*\w(?:\.py)?)`", text))
    assert len(paths) > 20, paths
    missing = sorted(p for p in paths if not (ROOT / p).exists())
    assert not missing, f"docs/architecture.md names modules that do not exist: {missing}"
    # each package's modules of the tables, relative to their package
    for package in ("uqd_envs", "uqd_algos"):
        section = text.split(f"### `{package}`")[1].split("###")[0].split("## ")[0]
        for row in re.findall(r"^\| (.+?) \|", section, flags=re.M)[2:]:
            for name in re.findall(r"`([\w/]+)`", row):
                module = ROOT / package / name.rstrip("/")
                assert module.with_suffix(".py").exists() or module.is_dir(), (package, name)


def test_the_task_catalogue_is_generated_from_the_registry(capsys):
    from uqd_algos.cli import main

    assert main(["tasks", "--markdown"]) == 0
    assert capsys.readouterr().out == uqd_envs.registry.catalogue_markdown()
    # the built-in tasks only: an installed plugin's tasks are not ours to document
    builtin = register_builtin_tasks(Registry()).catalogue_markdown()
    assert (ROOT / "docs" / "tasks.md").read_text() == builtin, (
        "docs/tasks.md is stale: regenerate it with `uqd tasks --markdown > docs/tasks.md`"
    )
    for task_id in uqd_envs.list_tasks():
        assert f"`{task_id}`" in (ROOT / "docs" / "tasks.md").read_text()


# the Ray page starts (and stops) a Ray cluster: never beside the other Ray test; the pyribs
# tutorial runs pyribs's CMA-ES, which numba compiles once per process
GROUPS = {"ray.md": "ray", "tutorial-pyribs.md": PYRIBS_GROUP}


@pytest.mark.parametrize(
    "page",
    [
        pytest.param(p.name, marks=pytest.mark.xdist_group(GROUPS[p.name]))
        if p.name in GROUPS
        else p.name
        for p in DOCS
        if any(lang in ("python", "bash") for lang, _ in snippets(p))
    ],
)
def test_every_snippet_of_a_page_runs(page, tmp_path, monkeypatch, request):
    if page == "tutorial-pyribs.md":
        pytest.importorskip("ribs", reason="the tutorial needs pyribs, the 'adapters' extra")
    if page == "ray.md":
        pytest.importorskip("ray", reason="the Ray page needs Ray, the 'ray' extra")
    shutil.copytree(ROOT / "configs", tmp_path / "configs")
    monkeypatch.chdir(tmp_path)
    env = {**os.environ, "PATH": f"{Path(sys.executable).parent}{os.pathsep}{os.environ['PATH']}"}
    namespace = {"__name__": "__docs__"}
    # a page may register tasks and algorithms (plugins.md, tutorial-pyribs.md): only for itself
    monkeypatch.setattr(uqd_envs.registry, "_registered", dict(uqd_envs.registry._registered))
    algorithms = dict(uqd_algos.ALGORITHMS)
    request.addfinalizer(
        lambda: uqd_algos.ALGORITHMS.clear() or uqd_algos.ALGORITHMS.update(algorithms)
    )
    ran = 0
    for number, (lang, code) in enumerate(snippets(ROOT / "docs" / page)):
        if lang == "python":
            exec(compile(code, f"{page}[{number}]", "exec"), namespace)
        elif lang == "bash":
            done = subprocess.run(
                ["bash", "-euo", "pipefail", "-c", code],
                env=env,
                capture_output=True,
                text=True,
                timeout=900,
            )
            assert done.returncode == 0, f"{page}[{number}]:\n{done.stdout}\n{done.stderr}"
            # JAX's warning when a process that imported it forks: a snippet shows no such risk
            assert "os.fork() was called" not in done.stderr, f"{page}[{number}]:\n{done.stderr}"
        else:
            continue
        ran += 1
    assert ran > 0


def _python_snippets(page):
    return [code for lang, code in snippets(ROOT / "docs" / page) if lang == "python"]


def _bash_snippets(page):
    return [code for lang, code in snippets(ROOT / "docs" / page) if lang == "bash"]


def test_the_gymnasium_page_shows_return_against_fitness_rescaling_and_spawn():
    code = "\n".join(_python_snippets("gymnasium.md"))
    # an RL library's return (RecordEpisodeStatistics) against info["fitness"], asserted
    assert "RecordEpisodeStatistics" in code
    assert 'info["fitness"] == sum(rewards[:-1])' in code
    # RescaleAction on a Hexapod and on the Arm, whose spaces are not [-1, 1]
    assert "RescaleAction(" in code and "UncertainHexapod-v0" in code and "UncertainArm-v0" in code
    # an async vector environment started by spawn, in a bash snippet that the page test runs
    assert any(
        'vector_kwargs={"context": "spawn"}' in c and 'vectorization_mode="async"' in c
        for c in _bash_snippets("gymnasium.md")
    )


def test_the_action_spaces_are_the_ones_the_gymnasium_page_rescales():
    import gymnasium
    import numpy as np
    from gymnasium.wrappers import RescaleAction

    def normalised(space):
        return bool((space.low == -1).all() and (space.high == 1).all())

    for env_id in ("UncertainWalker-v0", "UncertainAnt-v0"):
        assert normalised(gymnasium.make(env_id, disable_env_checker=True).action_space), env_id
    for env_id in ("UncertainHexapod-v0", "UncertainHexapodClosedLoop-v0", "UncertainArm-v0"):
        raw = gymnasium.make(env_id, disable_env_checker=True)
        assert not normalised(raw.action_space), env_id
        env = RescaleAction(raw, np.float32(-1), np.float32(1))
        assert normalised(env.action_space), env_id
        env.close()


def test_the_metrics_page_scores_rs_over_a_pool_of_two_runs():
    code = "\n".join(_python_snippets("metrics.md"))
    text = (ROOT / "docs" / "metrics.md").read_text()
    # its RS printed [0.] over one run without a word (a pool of one run always scores 0)
    assert "reproducibility_score(pool)" in code and "[dispersion.descriptor," in code
    assert "a pool of one run" in text and "scores 0" in text


@pytest.mark.parametrize("path", DOCS, ids=lambda p: p.name)
def test_no_snippet_leaves_a_file_open(path):
    # a reader copies the snippet: every open() is a with statement's (tutorial-pyribs.md's
    # print(open(...).read()) left two files to the garbage collector)
    import ast

    for number, (lang, code) in enumerate(snippets(path)):
        if lang != "python":
            continue
        tree = ast.parse(code)
        managed = {
            id(item.context_expr)
            for node in ast.walk(tree)
            if isinstance(node, ast.With)
            for item in node.items
        }
        for node in ast.walk(tree):
            if isinstance(node, ast.Call) and getattr(node.func, "id", None) == "open":
                assert id(node) in managed, f"{path.name}[{number}] line {node.lineno}: open()"


@pytest.mark.xdist_group(PYRIBS_GROUP)
def test_the_pyribs_tutorial_scheduler_repeats_its_run(request):
    # its CVTArchive had no seed: an emitter's restart drew its elite from the OS's entropy,
    # so the tutorial's CMA-ME runs (and the numbers its text quotes) changed from run to run
    pytest.importorskip("ribs", reason="the tutorial needs pyribs, the 'adapters' extra")
    import jax
    import numpy as np

    from uqd_algos import external
    from uqd_envs import archive

    algorithms = dict(uqd_algos.ALGORITHMS)
    request.addfinalizer(
        lambda: uqd_algos.ALGORITHMS.clear() or uqd_algos.ALGORITHMS.update(algorithms)
    )
    namespace = {"__name__": "__docs__"}
    exec(_python_snippets("tutorial-pyribs.md")[0], namespace)  # defines cma_me
    task = uqd_envs.make("arm-v0")
    bounds = task.spec.descriptor_bounds
    centroids = np.asarray(archive.cvt_centroids(jax.random.key(0), 64, descriptor_bounds=bounds))
    asked = []
    for _ in range(2):
        problem = external.HostProblem(
            spec=task.spec, centroids=centroids, seed=0, batch_size=256, sampling_size=256
        )
        scheduler = namespace["cma_me"](problem)
        key = jax.random.key(1)
        for _generation in range(10):  # an emitter restarts at generation 7
            solutions = scheduler.ask().astype(np.float32)
            key, evaluation_key = jax.random.split(key)
            fitness, descriptors = task.evaluate(
                solutions, jax.random.split(evaluation_key, len(solutions))
            )
            scheduler.tell(np.asarray(fitness), np.asarray(descriptors))
        asked.append(solutions)
    np.testing.assert_array_equal(asked[0], asked[1])
