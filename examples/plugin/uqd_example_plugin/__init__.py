"""An example uqdbench plugin (docs/plugins.md): one task and three algorithms.

- ``shifted-sphere-v0``: a noisy 4-gene Sphere centred on 0.5, a task of one's own;
- ``wide-map-elites``: our MAP-Elites with a wider line mutation, under a name of its own;
- ``pyribs-cma-me``: pyribs' CMA-ME (two evolution strategies with improvement ranking);
- ``qdax-map-elites``: QDax's MAP-Elites with its Iso+LineDD emitter.

``pip install examples/plugin`` makes all four known to ``uqd tasks``, ``uqd algorithms``,
sweep configs and the workers of a sweep.
"""

import dataclasses
import functools

import jax.numpy as jnp
import numpy as np

from uqd_algos import external
from uqd_algos.algorithms import MapElitesConfig
from uqd_envs import Task, TaskSpec
from uqd_envs.noise import AdditiveGaussian

SHIFTED_SPHERE = TaskSpec(
    id="shifted-sphere-v0",
    genotype_size=4,
    genotype_bounds=(0.0, 1.0),
    init_bounds=(0.0, 1.0),
    descriptor_size=2,
    descriptor_bounds=((0.0, 0.0), (1.0, 1.0)),
    fitness_bounds=(-1.0, 0.0),
    qd_offset=1.0,
    noise=AdditiveGaussian(fitness_std=0.05, descriptor_std=0.01),
    description="noisy Sphere centred on 0.5 in 4 genes, d = (g_0, g_1) (an example plugin)",
)


def _simulate(params, keys):
    """Noiseless outcomes ``(B,)`` and ``(B, 2)``; the spec's noise model adds the noise."""
    return -jnp.sum((params - 0.5) ** 2, axis=-1), params[:, :2]


def make_shifted_sphere(spec):
    return Task(spec, _simulate)


def register_tasks(registry):
    """The ``uqdbench.tasks`` entry point: registers this package's tasks."""
    registry.register(SHIFTED_SPHERE, make_shifted_sphere)


@dataclasses.dataclass(frozen=True)
class WideMapElitesConfig(MapElitesConfig):
    """Our MAP-Elites with a line mutation four times wider."""

    line_sigma: float = 0.2

    @property
    def name(self):
        """The registry name."""
        return "wide-map-elites"


def cma_me(problem):
    """CMA-ME of pyribs on the run's centroids, ``problem.batch_size`` solutions per generation."""
    from ribs.archives import CVTArchive
    from ribs.emitters import EvolutionStrategyEmitter
    from ribs.schedulers import Scheduler

    spec = problem.spec
    archive = CVTArchive(
        solution_dim=spec.genotype_size,
        centroids=problem.centroids,
        ranges=list(zip(*spec.descriptor_bounds, strict=True)),
        seed=problem.seed,  # it draws the elites an emitter restarts from: seeded, runs repeat
    )
    emitters = [
        EvolutionStrategyEmitter(
            archive,
            x0=np.full(spec.genotype_size, 0.5),
            sigma0=0.1,
            bounds=[spec.genotype_bounds] * spec.genotype_size,
            batch_size=problem.batch_size // 2,
            seed=problem.seed + i,
        )
        for i in range(2)
    ]
    return Scheduler(archive, emitters)


def isoline_emitter(problem):
    """QDax's Iso+LineDD emitter with the paper's parameters."""
    from qdax.core.emitters.mutation_operators import isoline_variation
    from qdax.core.emitters.standard_emitters import MixingEmitter

    return MixingEmitter(
        mutation_fn=None,
        variation_fn=functools.partial(isoline_variation, iso_sigma=0.005, line_sigma=0.05),
        variation_percentage=1.0,
        batch_size=problem.batch_size,
    )


PYRIBS_CMA_ME = external.pyribs_algorithm("pyribs-cma-me", cma_me)
QDAX_MAP_ELITES = external.qdax_algorithm("qdax-map-elites", isoline_emitter)
