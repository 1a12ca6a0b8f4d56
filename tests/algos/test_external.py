"""Other libraries' algorithms under our runner, against the real packages (pyribs, QDax)."""

import functools
import textwrap
import warnings

import jax
import numpy as np
import pytest

import uqd_algos
from tests.algos.registry import PYRIBS_GROUP
from uqd_algos import external
from uqd_algos.experiments import RestartWarning, RunSpec, RunStore, execute_run
from uqd_envs.adapters import ArchiveArrays

ribs = pytest.importorskip("ribs", reason="pyribs is in the test extra ('.[adapters]')")
qdax = pytest.importorskip("qdax", reason="QDax is in the test extra ('.[adapters]')")

# in one worker with the pyribs tutorial (tests/test_docs.py), which runs pyribs's CMA-ES too
pytestmark = pytest.mark.xdist_group(PYRIBS_GROUP)

SIZE, CELLS = 64, 32
SETTINGS = dict(log_every=2, num_reevals=4, num_cells=CELLS, progress=False)


def cma_me(problem: external.HostProblem, emitters: int = 2, oversize: int = 1):
    """pyribs CMA-ME on the run's centroids: ``emitters`` evolution strategies."""
    from ribs.archives import CVTArchive
    from ribs.emitters import EvolutionStrategyEmitter
    from ribs.schedulers import Scheduler

    spec = problem.spec
    archive = CVTArchive(
        solution_dim=spec.genotype_size,
        centroids=problem.centroids,
        ranges=list(zip(*spec.descriptor_bounds, strict=True)),
    )
    batch = oversize * problem.batch_size // emitters
    return Scheduler(
        archive,
        [
            EvolutionStrategyEmitter(
                archive,
                x0=np.full(spec.genotype_size, 0.5),
                sigma0=0.1,
                bounds=[spec.genotype_bounds] * spec.genotype_size,
                batch_size=batch,
                seed=problem.seed + i,
            )
            for i in range(emitters)
        ],
    )


def isoline_emitter(problem: external.HostProblem, num_samples: int = 1):
    """QDax's Iso+LineDD emitter (the paper's MAP-Elites variation)."""
    from qdax.core.emitters.mutation_operators import isoline_variation
    from qdax.core.emitters.standard_emitters import MixingEmitter

    return MixingEmitter(
        mutation_fn=None,
        variation_fn=functools.partial(isoline_variation, iso_sigma=0.005, line_sigma=0.05),
        variation_percentage=1.0,
        batch_size=problem.batch_size // num_samples,
    )


PYRIBS = external.pyribs_algorithm("pyribs-cma-me", cma_me)
QDAX = external.qdax_algorithm("qdax-map-elites", isoline_emitter)


def _columns(result):
    return {k: np.asarray(v) for k, v in result.columns().items() if k not in ("time_s", "wall_s")}


@pytest.mark.parametrize("config", [PYRIBS, QDAX], ids=["pyribs", "qdax"])
def test_an_external_algorithm_runs_under_the_budget_with_corrected_metrics(config):
    result = uqd_algos.run(config, "arm-v0", SIZE, 4, jax.random.key(0), **SETTINGS)
    assert [row.generation for row in result.rows] == [0, 2, 4]
    # the initial population, then S evaluations per generation, one key each
    assert result.columns()["evaluations"].tolist() == [SIZE, 3 * SIZE, 5 * SIZE]
    assert result.algorithm == config.name and result.archive.fitness.shape == (CELLS,)
    final = result.final
    assert 0 < final.coverage <= 1 and 0 < final.corrected_coverage <= final.coverage + 1e-6
    assert final.qd_score > 0 and np.isfinite(final.corrected_qd_score)
    # the noisy Arm: one evaluation per solution overstates the archive (paper section 3)
    assert final.qd_score_loss > 0
    again = uqd_algos.run(config, "arm-v0", SIZE, 4, jax.random.key(0), **SETTINGS)
    for name, values in _columns(result).items():
        np.testing.assert_array_equal(values, _columns(again)[name], err_msg=name)
    other = uqd_algos.run(config, "arm-v0", SIZE, 4, jax.random.key(1), **SETTINGS)
    assert other.final.qd_score != final.qd_score


def test_qdax_mels_evaluates_each_offspring_num_samples_times():
    config = external.qdax_algorithm(
        "qdax-mels", functools.partial(isoline_emitter, num_samples=4), num_samples=4
    )
    result = uqd_algos.run(config, "arm-v0", SIZE, 2, jax.random.key(0), **SETTINGS)
    assert result.columns()["evaluations"].tolist() == [SIZE, 3 * SIZE]  # 16 offspring x 4
    assert result.final.coverage > 0


def test_an_external_algorithm_that_asks_beyond_the_sampling_size_is_stopped():
    greedy = external.pyribs_algorithm("greedy", functools.partial(cma_me, oversize=2))
    with pytest.raises(uqd_algos.BudgetExceededError, match=r"greedy: generation 1 asked for 128"):
        uqd_algos.run(greedy, "arm-v0", SIZE, 2, jax.random.key(0), **SETTINGS)
    fixed = external.pyribs_algorithm("fixed", cma_me, batch_size=128)
    with pytest.raises(ValueError, match=r"undefined for sampling_size=64.*smallest valid"):
        uqd_algos.run(fixed, "arm-v0", SIZE, 2, jax.random.key(0), **SETTINGS)


def test_an_external_archive_on_other_cells_is_refused():
    def own_cells(problem):
        return cma_me(
            external.HostProblem(
                spec=problem.spec,
                centroids=problem.centroids[::-1].copy(),
                seed=problem.seed,
                batch_size=64,
                sampling_size=64,
            )
        )

    config = external.pyribs_algorithm("own-cells", own_cells)
    with pytest.raises(ValueError, match="own-cells: the algorithm's archive must be built on"):
        uqd_algos.run(config, "arm-v0", SIZE, 2, jax.random.key(0), **SETTINGS)
    with pytest.raises(TypeError, match="make_optimizer must be callable"):
        external.ExternalConfig("x", make_optimizer=None)
    nothing = external.ExternalConfig("nothing", make_optimizer=lambda problem: object())
    with pytest.raises(TypeError, match="nothing: make_optimizer must return an optimizer"):
        uqd_algos.run(nothing, "arm-v0", SIZE, 2, jax.random.key(0), **SETTINGS)


class _KilledError(Exception):
    pass


def _spec(algorithm: str) -> RunSpec:
    return RunSpec(
        task="arm-v0",
        algorithm=algorithm,
        sampling_size=SIZE,
        seed=0,
        generations=4,
        log_every=2,
        num_reevals=4,
        num_cells=CELLS,
    )


@pytest.mark.parametrize("config", [PYRIBS, QDAX], ids=["pyribs", "qdax"])
def test_a_killed_run_resumes_a_qdax_state_and_restarts_a_pyribs_one(config, tmp_path, monkeypatch):
    monkeypatch.setitem(uqd_algos.ALGORITHMS, config.name, config)  # registered for the test
    spec = _spec(config.name)
    execute_run(spec, tmp_path / "whole")
    whole = RunStore(tmp_path / "whole", spec.run_id).read_rows()

    original = RunStore.save_checkpoint

    def killed_after_generation_two(self, checkpoint):
        original(self, checkpoint)
        if checkpoint.generation == 2:
            raise _KilledError

    monkeypatch.setattr(RunStore, "save_checkpoint", killed_after_generation_two)
    with pytest.raises(_KilledError):
        execute_run(spec, tmp_path / "killed")
    monkeypatch.setattr(RunStore, "save_checkpoint", original)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        outcome = execute_run(spec, tmp_path / "killed")
    restarts = [w for w in caught if issubclass(w.category, RestartWarning)]
    if config.resumable:
        assert outcome == "resumed" and not restarts
    else:
        assert outcome == "finished" and len(restarts) == 1
        assert "pyribs algorithm 'pyribs-cma-me' keeps no checkpointable state" in str(
            restarts[0].message
        )
    rows = RunStore(tmp_path / "killed", spec.run_id).read_rows()
    for name in whole:
        if name not in ("time_s", "wall_s"):
            np.testing.assert_array_equal(rows[name], whole[name], err_msg=name)


def test_the_module_docstring_example_runs_as_written(monkeypatch):
    doc = external.__doc__
    start = doc.index("    import numpy as np")  # the example imports what it uses
    example = textwrap.dedent(doc[start : doc.index("How a run goes")])
    registered = {}
    monkeypatch.setattr(
        uqd_algos, "register", lambda name, config: registered.update({name: config})
    )
    exec(compile(example, "uqd_algos.external docstring", "exec"), {})
    config = registered["pyribs-cma-me"]
    result = uqd_algos.run(config, "arm-v0", SIZE, 2, jax.random.key(0), **SETTINGS)
    assert result.algorithm == "pyribs-cma-me" and result.final.coverage > 0


class _NaNAsker:
    """An optimizer that asks for NaN (and float32-overflowing) genes at its first ask."""

    def __init__(self, problem):
        self.problem = problem

    def initialise(self, genotypes, fitness, descriptors):
        pass

    def ask(self):
        genotypes = np.full((self.problem.batch_size, self.problem.spec.genotype_size), 0.5)
        genotypes[3, 0] = np.nan
        genotypes[7, 1] = 1e300  # inf as float32
        return genotypes

    def tell(self, genotypes, fitness, descriptors):
        pass

    def archive(self):  # empty: the log point of generation 0 scores it
        cells, spec = self.problem.centroids.shape[0], self.problem.spec
        return ArchiveArrays(
            np.zeros((cells, spec.genotype_size), np.float32),
            np.full(cells, -np.inf, np.float32),
            np.full((cells, spec.descriptor_size), np.nan, np.float32),
            np.zeros(cells, bool),
            self.problem.centroids,
        )


def test_an_external_algorithm_that_asks_for_nan_genotypes_is_refused():
    config = external.ExternalConfig("nan-asker", make_optimizer=_NaNAsker)
    with pytest.raises(
        ValueError,
        match=r"nan-asker: ask\(\) at generation 1 returned genotypes "
        r"with NaN or inf .* in rows \[3, 7\] \(2 of 64\)",
    ):
        uqd_algos.run(config, "arm-v0", SIZE, 2, jax.random.key(0), **SETTINGS)
