"""Algorithms and tasks of other packages: ``uqd_algos.register`` and the entry points."""

import dataclasses
import os
import subprocess
import sys
import textwrap
import warnings
from pathlib import Path

import pytest

import uqd_algos
import uqd_envs
from tests.algos import plugin_package
from uqd_algos.algorithms import MapElitesConfig
from uqd_envs import plugins
from uqd_envs.catalog import register_builtin_tasks
from uqd_envs.registry import Registry

ROOT = Path(__file__).resolve().parents[2]


@dataclasses.dataclass(frozen=True)
class _WideMapElites(MapElitesConfig):
    line_sigma: float = 0.3

    @property
    def name(self) -> str:
        return "wide-map-elites-test"


def test_register_names_a_config_for_make_config_and_refuses_bad_entries():
    config = _WideMapElites()
    uqd_algos.register("wide-map-elites-test", config)
    try:
        assert "wide-map-elites-test" in uqd_algos.list_algorithms()
        assert uqd_algos.make_config("wide-map-elites-test") is config
        assert uqd_algos.make_config("wide-map-elites-test", iso_sigma=0.01).iso_sigma == 0.01
        with pytest.raises(ValueError, match="already registered"):
            uqd_algos.register("wide-map-elites-test", config)
    finally:
        del uqd_algos.ALGORITHMS["wide-map-elites-test"]
    with pytest.raises(ValueError, match=r"config\.name is 'wide-map-elites-test', not"):
        uqd_algos.register("wide", config)
    with pytest.raises(TypeError, match="config must be an algorithm config"):
        uqd_algos.register("nothing", object())
    with pytest.raises(TypeError, match="name must be a str"):
        uqd_algos.register(3, config)
    with pytest.raises(ValueError, match="non-empty name"):
        uqd_algos.register(" wide", config)
    assert "wide-map-elites-test" not in uqd_algos.list_algorithms()


class _EntryPoint:
    """Stands in for an ``importlib.metadata.EntryPoint`` in the registry's loading tests."""

    def __init__(self, name, loaded, package="some-package"):
        self.name, self.value, self._loaded = name, f"{package}.module:object", loaded
        self.dist = type("Dist", (), {"name": package})()

    def load(self):
        if isinstance(self._loaded, BaseException):
            raise self._loaded
        return self._loaded


def test_a_task_plugin_that_fails_is_skipped_with_its_package_named_and_leaves_nothing(
    monkeypatch,
):
    sphere = uqd_envs.registry.entry("sphere-v0")

    def registers_then_fails(registry):
        registry.register(dataclasses.replace(sphere.spec, id="half-done-v0"), sphere.factory)
        raise RuntimeError("halfway")

    def registers(registry):
        registry.register(dataclasses.replace(sphere.spec, id="plugged-v0"), sphere.factory)

    points = [
        _EntryPoint("import-fails", ImportError("no module"), package="pkg-a"),
        _EntryPoint("half", registers_then_fails, package="pkg-b"),
        _EntryPoint("not-callable", 42, package="pkg-c"),
        _EntryPoint("good", registers, package="pkg-d"),
    ]
    monkeypatch.setattr(plugins.importlib.metadata, "entry_points", lambda group: points)
    registry = register_builtin_tasks(Registry(entry_point_group=plugins.TASKS_GROUP))
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        tasks = registry.list_tasks()
    messages = [str(w.message) for w in caught if issubclass(w.category, plugins.PluginWarning)]
    assert len(messages) == 3
    assert "'import-fails'" in messages[0] and "'pkg-a'" in messages[0]
    assert "ImportError: no module" in messages[0]
    assert "'pkg-b'" in messages[1] and "RuntimeError: halfway" in messages[1]
    assert "'pkg-c'" in messages[2] and "callable register_tasks(registry)" in messages[2]
    assert "plugged-v0" in tasks and "half-done-v0" not in tasks  # the failed one is undone
    assert set(tasks) - {"plugged-v0"} == set(uqd_envs.list_tasks())
    assert registry.load_plugins() == []  # loaded once
    # a registry of one's own loads no plugin
    assert "plugged-v0" not in register_builtin_tasks(Registry()).list_tasks()


def test_an_algorithm_plugin_that_fails_is_skipped_and_the_others_load(monkeypatch):
    from uqd_algos import algorithms

    points = [
        _EntryPoint("wide-map-elites-test", _WideMapElites, package="pkg-e"),  # a class
        _EntryPoint("misnamed", _WideMapElites(), package="pkg-f"),
        _EntryPoint("broken", ValueError("bad config"), package="pkg-g"),
    ]
    monkeypatch.setattr(plugins.importlib.metadata, "entry_points", lambda group: points)
    monkeypatch.setattr(algorithms, "_plugins_loaded", False)
    monkeypatch.setattr(algorithms, "ALGORITHMS", dict(algorithms.ALGORITHMS))
    with pytest.warns(plugins.PluginWarning) as caught:
        names = uqd_algos.list_algorithms()
    assert names[-1] == "wide-map-elites-test" and "misnamed" not in names
    messages = [str(w.message) for w in caught]
    assert len(messages) == 2
    assert "'pkg-f'" in messages[0] and "config.name is 'wide-map-elites-test'" in messages[0]
    assert "'pkg-g'" in messages[1] and "ValueError: bad config" in messages[1]
    assert isinstance(uqd_algos.make_config("wide-map-elites-test"), _WideMapElites)


def test_a_plugin_that_calls_sys_exit_is_skipped_by_name_and_an_interrupt_goes_through(
    monkeypatch,
):
    points = [
        _EntryPoint("exits", SystemExit(3), package="pkg-h"),
        _EntryPoint("exits-quietly", SystemExit(), package="pkg-i"),
    ]
    monkeypatch.setattr(plugins.importlib.metadata, "entry_points", lambda group: points)
    registry = register_builtin_tasks(Registry(entry_point_group=plugins.TASKS_GROUP))
    with pytest.warns(plugins.PluginWarning) as caught:
        tasks = registry.list_tasks()
    messages = [str(w.message) for w in caught]
    assert len(messages) == 2
    assert "plugin 'exits'" in messages[0] and "'pkg-h'" in messages[0]
    assert messages[0].endswith("failed to load and is skipped: it called sys.exit(3)")
    assert messages[1].endswith("it called sys.exit(None)") and "'pkg-i'" in messages[1]
    assert set(tasks) == set(uqd_envs.list_tasks())  # the built-in tasks, nothing lost
    interrupted = [_EntryPoint("interrupted", KeyboardInterrupt(), package="pkg-j")]
    monkeypatch.setattr(plugins.importlib.metadata, "entry_points", lambda group: interrupted)
    with pytest.raises(KeyboardInterrupt):
        register_builtin_tasks(Registry(entry_point_group=plugins.TASKS_GROUP)).list_tasks()


SWEEP = """\
name: plugins
replications: 1
sampling_sizes: [64]
log_every: 2
num_reevals: 4
num_cells: 16
tasks:
  shifted-sphere-v0: {generations: 2}
algorithms: [wide-map-elites, pyribs-cma-me, qdax-map-elites, map-elites]
"""


def test_an_installed_package_adds_a_task_and_algorithms_that_a_sweep_names(tmp_path):
    """The example plugin (examples/plugin) is pip-installed into a directory of its own; the
    commands run with it on their path, the sweep in two worker processes."""
    pytest.importorskip("ribs", reason="the example plugin needs pyribs, the 'adapters' extra")
    pytest.importorskip("qdax", reason="the example plugin needs QDax, the 'adapters' extra")
    wheel, package = plugin_package.build_wheel(tmp_path)
    site = tmp_path / "site"
    pip = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--no-index"]
    subprocess.run(
        [*pip, "--disable-pip-version-check", "--target", str(site), str(wheel)], check=True
    )
    (tmp_path / "plugins.yaml").write_text(SWEEP)
    script = textwrap.dedent(
        """
        from uqd_algos.cli import main
        for argv in (["tasks"], ["algorithms"],
                     ["sweep", "plugins.yaml", "--out", "store", "--workers", "2", "--quiet"],
                     ["report", "store", "--out", "report"]):
            print("=== " + argv[0], flush=True)
            status = main(argv)
            print("=== status", status, flush=True)
        """
    )
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(site), str(ROOT)]), "COLUMNS": "200"}
    done = subprocess.run(
        [sys.executable, "-c", script], cwd=tmp_path, env=env, capture_output=True, text=True
    )
    assert done.returncode == 0, done.stderr[-3000:]
    sections = done.stdout.split("=== ")  # '', command, status, command, status...
    assert sections[2::2] == ["status 0\n"] * 4, done.stdout[-3000:]
    tasks, algorithms, sweep = sections[1], sections[3], sections[5]
    assert "shifted-sphere-v0" in tasks
    for name in ("wide-map-elites", "pyribs-cma-me", "qdax-map-elites"):
        assert name in algorithms, algorithms
    assert "4/4] finished" in sweep, sweep
    # the package's broken plugin is named, and nothing else broke
    assert "uqdbench plugin 'broken'" in done.stderr and f"{package!r}" in done.stderr
    assert "ImportError: the example's broken module" in done.stderr
    # the report ranks the four: one row each, places 1-4 (ties would share one)
    rows = [
        line.split(" | ")
        for line in (tmp_path / "report" / "summary.md").read_text().splitlines()
        if line.startswith("| shifted-sphere-v0 |")
    ]
    assert sorted(row[2] for row in rows) == sorted(
        ["wide-map-elites", "pyribs-cma-me", "qdax-map-elites", "map-elites"]
    )
    assert sorted(int(row[-1].rstrip(" |")) for row in rows) == [1, 2, 3, 4]
