"""Other libraries' algorithms under our runner: pyribs schedulers and QDax algorithms.

The protocol is defined in docs/methodology.md, "Other libraries' algorithms".

A foreign QD algorithm runs exactly like ours (docs/tutorial-pyribs.md): :func:`uqd_algos.run`
(and so ``uqd run``, ``uqd sweep`` and ``uqd report``) gives it the same per-generation
sampling-size budget, one key per evaluation, the same log points with the corrected metrics
over the same CVT cells, and the same store and report entries. Only the algorithm's own
``ask``/``tell`` is someone else's::

    import numpy as np
    import ribs
    import uqd_algos
    from uqd_algos import external

    def cma_me(problem):                                  # a HostProblem -> a Scheduler
        spec = problem.spec
        archive = ribs.archives.CVTArchive(solution_dim=spec.genotype_size,
                                           centroids=problem.centroids,
                                           ranges=list(zip(*spec.descriptor_bounds)),
                                           seed=problem.seed)
        emitters = [ribs.emitters.EvolutionStrategyEmitter(
            archive, x0=np.full(spec.genotype_size, 0.5), sigma0=0.1,
            batch_size=problem.batch_size, seed=problem.seed)]
        return ribs.schedulers.Scheduler(archive, emitters)

    uqd_algos.register("pyribs-cma-me", external.pyribs_algorithm("pyribs-cma-me", cma_me))

How a run goes (:func:`uqd_algos.run`): the runner draws the run's centroids and its initial
population (``batch_size`` solutions uniform in the task's initial bounds, as for our
algorithms), evaluates it and hands it to the optimizer's :meth:`~HostOptimizer.initialise`;
each generation then asks, evaluates the rows with one key each (at most ``S`` of them: more is
a :class:`~uqd_algos.BudgetExceededError`) and tells. The log points score the optimizer's
archive, which must use the run's centroids, like ours.

Checkpoints: a QDax algorithm's state is a pytree of arrays, saved and restored like ours, so a
killed sweep resumes it. A pyribs scheduler is a graph of Python objects that only a pickle
could save; its runs restart from generation 0 when resumed, with a warning saying so.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import Any, Protocol, runtime_checkable

import jax
import numpy as np

from uqd_algos.core import Budget, check_int, check_sampling_size_int
from uqd_envs.adapters import ArchiveArrays, from_pyribs, from_qdax
from uqd_envs.spec import TaskSpec

__all__ = [
    "ExternalConfig",
    "config_record",
    "HostOptimizer",
    "HostProblem",
    "pyribs_algorithm",
    "qdax_algorithm",
]


@dataclasses.dataclass(frozen=True, kw_only=True)
class HostProblem:
    """What an external algorithm's factory is given.

    Attributes:
        spec: The task's declared spec (genotype size and bounds, descriptor box...).
        centroids: float32 ``(C, d)``: the run's CVT centroids, which the algorithm's archive
            must use (the corrected metrics are computed over them, as for every algorithm).
        seed: An integer seed drawn from the run's key, for the library's own generators.
        batch_size: Evaluations the algorithm may ask for per generation (at most ``S``).
        sampling_size: ``S``.
    """

    spec: TaskSpec
    centroids: np.ndarray
    seed: int
    batch_size: int
    sampling_size: int


@runtime_checkable
class HostOptimizer(Protocol):
    """A foreign algorithm, as the runner drives it (host-side, numpy arrays).

    ``state``/``load_state`` are optional: an optimizer without them is not resumable.
    """

    def initialise(self, genotypes: np.ndarray, fitness: np.ndarray, descriptors: np.ndarray):
        """Takes the evaluated initial population: ``(B0, G)``, ``(B0,)``, ``(B0, d)``."""
        ...

    def ask(self) -> np.ndarray:
        """The genotypes to evaluate this generation, float ``(n, G)``, ``n <= S``."""
        ...

    def tell(self, genotypes: np.ndarray, fitness: np.ndarray, descriptors: np.ndarray):
        """Takes the outcomes of the genotypes of the last :meth:`ask`, in its order."""
        ...

    def archive(self) -> ArchiveArrays:
        """The optimizer's archive, one row per centroid of the :class:`HostProblem`."""
        ...


@dataclasses.dataclass(frozen=True, eq=False)
class ExternalConfig:
    """An external algorithm's static configuration: a name and a factory of optimizers.

    Register it with :func:`uqd_algos.register` to name it in ``uqd`` commands and sweep
    configs (a sweep's workers need it registered in their own processes: use an entry point,
    see ``docs/plugins.md``).

    Attributes:
        name: The registry name.
        make_optimizer: ``(HostProblem) -> HostOptimizer``.
        batch_size: Evaluations per generation, the initial population's size too; ``None``
            takes the whole sampling size ``S``.
        library: The library it comes from (``"pyribs"``, ``"qdax"``...), for the records.
        resumable: Whether the optimizer's ``state`` can be saved in a checkpoint.
    """

    name: str
    make_optimizer: Callable[[HostProblem], HostOptimizer]
    batch_size: int | None = None
    library: str = ""
    resumable: bool = False

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise TypeError(f"name must be a non-empty str, got {self.name!r}")
        if not callable(self.make_optimizer):
            raise TypeError(
                f"make_optimizer must be callable, got {type(self.make_optimizer).__name__}"
            )
        check_int("batch_size", self.batch_size, optional=True)

    def budget(self, sampling_size: int, num_cells: int = 1024) -> Budget:
        """``B`` offspring per generation (``batch_size``, or ``S``), one evaluation each.

        Raises:
            ValueError: If ``batch_size > S``.
        """
        sampling_size = check_sampling_size_int(sampling_size, minimum=1)
        batch = sampling_size if self.batch_size is None else self.batch_size
        if batch > sampling_size:
            raise ValueError(
                f"{self.name} is undefined for sampling_size={sampling_size}: it evaluates "
                f"batch_size={batch} solutions per generation; the smallest valid "
                f"sampling_size is {batch}"
            )
        return Budget(
            sampling_size=sampling_size,
            batch_size=batch,
            init_batch_size=batch,
            evaluations_per_generation=batch,
            request_size=batch,
        )


def _check_centroids(name: str, arrays: ArchiveArrays, problem: HostProblem) -> ArchiveArrays:
    if arrays.centroids.shape != problem.centroids.shape or not np.allclose(
        arrays.centroids, problem.centroids, atol=1e-6
    ):
        raise ValueError(
            f"{name}: the algorithm's archive must be built on the run's centroids "
            f"(HostProblem.centroids, {problem.centroids.shape}), got centroids of shape "
            f"{arrays.centroids.shape} that differ"
        )
    return arrays


class _PyribsOptimizer:
    """A pyribs ``Scheduler`` as a :class:`HostOptimizer`."""

    def __init__(self, name: str, scheduler: Any, problem: HostProblem) -> None:
        for attribute in ("ask", "tell", "archive"):
            if not hasattr(scheduler, attribute):
                raise TypeError(
                    f"{name}: the factory must return a ribs.schedulers.Scheduler (with ask, "
                    f"tell and archive), got {type(scheduler).__name__}"
                )
        self._name, self._scheduler, self._problem = name, scheduler, problem

    def initialise(self, genotypes, fitness, descriptors) -> None:
        # straight into the archive: pyribs' emitters start from their own x0 and the archive
        self._scheduler.archive.add(genotypes, fitness, descriptors)

    def ask(self) -> np.ndarray:
        return np.asarray(self._scheduler.ask(), np.float32)  # (the runner checks its shape)

    def tell(self, genotypes, fitness, descriptors) -> None:
        self._scheduler.tell(fitness, descriptors)

    def archive(self) -> ArchiveArrays:
        return _check_centroids(self._name, from_pyribs(self._scheduler.archive), self._problem)


def pyribs_algorithm(
    name: str,
    make_scheduler: Callable[[HostProblem], Any],
    *,
    batch_size: int | None = None,
) -> ExternalConfig:
    """A pyribs algorithm (a ``ribs.schedulers.Scheduler``) for our runner.

    Args:
        name: Its registry name.
        make_scheduler: ``(HostProblem) -> Scheduler``, whose archive is a ``CVTArchive`` on
            ``problem.centroids`` and whose emitters ask for ``problem.batch_size`` solutions
            in all per generation (pyribs maximises, as we do).
        batch_size: Evaluations per generation; ``None`` takes the sampling size.

    Returns:
        Its config, to :func:`uqd_algos.register` or give to :func:`uqd_algos.run`. Not
        resumable: a resumed run restarts from generation 0.
    """

    def make_optimizer(problem: HostProblem) -> _PyribsOptimizer:
        return _PyribsOptimizer(name, make_scheduler(problem), problem)

    return ExternalConfig(name, make_optimizer, batch_size=batch_size, library="pyribs")


class _QDaxOptimizer:
    """A QDax ``MAPElites`` (or ``MELS``, ``num_samples > 1``) as a :class:`HostOptimizer`.

    The algorithm's ``ask`` and ``tell`` are jitted; its keys come from the problem's seed, one
    per generation. ``MELS`` evaluates each offspring ``num_samples`` times: :meth:`ask` repeats
    each genotype that many times, and :meth:`tell` folds the samples back into
    ``(B, num_samples)``.
    """

    def __init__(self, name: str, emitter: Any, problem: HostProblem, num_samples: int) -> None:
        from qdax.core.map_elites import MAPElites
        from qdax.core.mels import MELS

        def no_metrics(repertoire):
            return {}

        if num_samples == 1:
            algorithm = MAPElites(None, emitter, no_metrics)
        else:
            algorithm = MELS(None, emitter, no_metrics, num_samples=num_samples)
        self._name, self._problem, self._samples = name, problem, num_samples
        self._algorithm = algorithm
        self._ask = jax.jit(algorithm.ask)
        self._tell = jax.jit(algorithm.tell)
        self._key = jax.random.key(problem.seed)
        self._state = None  # (repertoire, emitter_state, generation)
        self._pending = None

    def _fold(self, genotypes, fitness, descriptors):
        if self._samples == 1:
            return genotypes, fitness, descriptors
        n = self._samples
        return (
            genotypes[::n],
            fitness.reshape(-1, n),
            descriptors.reshape(-1, n, descriptors.shape[-1]),
        )

    def initialise(self, genotypes, fitness, descriptors) -> None:
        if self._samples > 1:  # MELS' repertoire wants samples: the initial ones are single
            fitness, descriptors = fitness[:, None], descriptors[:, None]
        repertoire, emitter_state, _ = self._algorithm.init_ask_tell(
            genotypes=jax.numpy.asarray(genotypes),
            fitnesses=jax.numpy.asarray(fitness),
            descriptors=jax.numpy.asarray(descriptors),
            centroids=jax.numpy.asarray(self._problem.centroids),
            key=jax.random.fold_in(self._key, 0),
        )
        self._state = (repertoire, emitter_state, np.int64(0))

    def ask(self) -> np.ndarray:
        repertoire, emitter_state, generation = self._state
        key = jax.random.fold_in(self._key, int(generation) + 1)
        genotypes, self._pending = self._ask(repertoire, emitter_state, key)
        rows = np.asarray(genotypes, np.float32)
        return np.repeat(rows, self._samples, axis=0) if self._samples > 1 else rows

    def tell(self, genotypes, fitness, descriptors) -> None:
        repertoire, emitter_state, generation = self._state
        genotypes, fitness, descriptors = self._fold(genotypes, fitness, descriptors)
        repertoire, emitter_state, _ = self._tell(
            genotypes=jax.numpy.asarray(genotypes),
            fitnesses=jax.numpy.asarray(fitness),
            descriptors=jax.numpy.asarray(descriptors),
            repertoire=repertoire,
            emitter_state=emitter_state,
            extra_info=self._pending,
        )
        self._state = (repertoire, emitter_state, np.int64(generation + 1))

    def archive(self) -> ArchiveArrays:
        return _check_centroids(self._name, from_qdax(self._state[0]), self._problem)

    def state(self) -> Any:
        return self._state

    def load_state(self, state: Any) -> None:
        self._state = state


def qdax_algorithm(
    name: str,
    make_emitter: Callable[[HostProblem], Any],
    *,
    num_samples: int = 1,
    batch_size: int | None = None,
) -> ExternalConfig:
    """A QDax algorithm for our runner: ``MAPElites`` with an emitter, or ``MELS``.

    Args:
        name: Its registry name.
        make_emitter: ``(HostProblem) -> qdax Emitter`` emitting ``problem.batch_size //
            num_samples`` offspring per generation (for example a ``MixingEmitter``).
        num_samples: 1 for ``MAPElites``; ``N > 1`` for ``MELS`` (MAP-Elites Low-Spread), which
            evaluates each offspring ``N`` times.
        batch_size: Evaluations per generation; ``None`` takes the sampling size.

    Returns:
        Its config (resumable: QDax's state is a pytree of arrays).
    """
    num_samples = check_int("num_samples", num_samples)

    def make_optimizer(problem: HostProblem) -> _QDaxOptimizer:
        return _QDaxOptimizer(name, make_emitter(problem), problem, num_samples)

    return ExternalConfig(
        name, make_optimizer, batch_size=batch_size, library="qdax", resumable=True
    )


def config_record(config: Any) -> dict[str, Any]:
    """A config's parameters for the records (``run.json``, ``uqd algorithms``).

    Our configs give their fields; an external one its library, batch size and resumability
    (its factory is code, not a parameter).
    """
    if isinstance(config, ExternalConfig):
        return {
            "library": config.library,
            "batch_size": config.batch_size,
            "resumable": config.resumable,
        }
    return dataclasses.asdict(config) if dataclasses.is_dataclass(config) else {}
