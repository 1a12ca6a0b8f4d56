"""The one place where the built-in tasks are declared and registered.

| id | noise (docs/methodology.md: Arm noise variants) |
|---|---|
| ``arm-v0`` | ``f += 0.01 N(0,1)``, ``d += 0.01 N(0,I)`` (the paper's Arm) |
| ``arm-deterministic-v0`` | none |
| ``arm-gaussian-fit-v0`` | ``f += 0.1 N(0,1)`` |
| ``arm-gaussian-desc-v0`` | ``d += 0.03 N(0,I)`` |
| ``arm-multimodal-fit-v0`` | ``f += N(0, 0.01^2)`` w.p. 0.85, else ``f += N(-1, 0.01^2)`` |
| ``arm-multimodal-desc-v0`` | ``d += N(0, 0.01^2 I)`` w.p. 0.85, else ``d += N(1, 0.01^2 I)`` |
| ``arm-selected-joints-v0`` | ``x_6 += 0.1 N(0,1)`` before scoring; ``f := 0`` |
| ``arm-bivariance-desc-v0`` | ``d += N(0, s^2 I)``, ``s`` by the sign of ``prod x``; ``f := 0`` |
| ``arm-fitprop-desc-v0`` | ``d += N(0, s^2 I)``, ``s = -0.2 clip(f, -0.5, 0)``; ``f := 0`` |
| ``arm-two-var-v0`` | ``d += N(0, s^2 I)``, ``s`` 0.01 or 0.1 by the sign of ``prod(x - 0.5)`` |
| ``direct-*-v0`` | the five direct mappings (docs/methodology.md: Synthetic tasks) |
| ``sphere-v0``, ``rastrigin-v0`` | ``f += 0.05 N(0,1)``, ``d += 0.01 N(0,I)`` |
| ``hexapod-v0`` | ``f += 0.05 N(0,1)``, ``d += 0.05 N(0,I)``; deterministic simulation |
| ``hexapod-deterministic-v0`` | none |
| ``hexapod-closed-loop-v0`` | reset joint angles ``q += U(+-0.05)`` rad |
| ``hexapod-closed-loop-deterministic-v0`` | none |
| ``walker-v0`` | reset ``q += U(+-0.005)``, ``qd = U(+-0.005)`` |
| ``walker-deterministic-v0`` | none |
| ``ant-v0`` | reset ``q += U(+-0.1)``, ``qd = 0.1 N(0,1)`` |
| ``ant-deterministic-v0`` | none |

``arm-gaussian-fit-v0`` to ``arm-fitprop-desc-v0`` are the "UQD Benchmark" Arm tasks (arXiv
2304.12454) with the defaults of the authors' ``configs/config.yaml``; ``arm-two-var-v0``, the
direct mappings, Sphere and Rastrigin come from the performance-reproducibility and Extract-QD
papers, and the tasks with a published preference declare it (``TaskSpec.preference``). That
benchmark scores archives without a QD offset; we keep the Arm's ``qd_offset = 1`` for every
variant, so that the QD-Score of a zero-fitness task counts filled cells. The physics tasks
(Hexapod, Walker, Ant) run on the Brax backend; their factories take ``episode_length`` and
``pipeline`` options.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from types import MappingProxyType

from uqd_envs import noise
from uqd_envs.registry import Registry
from uqd_envs.spec import TaskSpec
from uqd_envs.tasks._physics import PhysicsTask
from uqd_envs.tasks.ant import ANT
from uqd_envs.tasks.arm import make_arm
from uqd_envs.tasks.hexapod import HEXAPOD, HEXAPOD_CLOSED_LOOP
from uqd_envs.tasks.synthetic import make_direct_mapping, make_optimisation, optimisation_bounds
from uqd_envs.tasks.walker import WALKER

__all__ = [
    "ARM_SPECS",
    "BUILTIN_SPECS",
    "PHYSICS_SPECS",
    "SYNTHETIC_SPECS",
    "register_builtin_tasks",
]


def _arm_spec(
    task_id: str,
    noise_model: noise.NoiseModel,
    description: str,
    *,
    fitness_bounds: tuple[float, float] = (-0.5, 0.0),
    preference: tuple[float, float] | None = None,
) -> TaskSpec:
    return TaskSpec(
        id=task_id,
        genotype_size=8,
        genotype_bounds=(0.0, 1.0),
        init_bounds=(0.0, 1.0),
        init_sampler="uniform",
        descriptor_size=2,
        descriptor_bounds=((0.0, 0.0), (1.0, 1.0)),
        fitness_bounds=fitness_bounds,
        qd_offset=1.0,
        noise=noise_model,
        deterministic_simulation=True,
        preference=preference,
        backends=("jax",),
        jittable=True,
        description=description,
    )


ARM_SPECS: tuple[TaskSpec, ...] = (
    _arm_spec(
        "arm-v0",
        noise.AdditiveGaussian(fitness_std=0.01, descriptor_std=0.01),
        "8-DoF planar arm, Gaussian noise (std 0.01) on fitness and descriptor (the paper's Arm)",
    ),
    _arm_spec("arm-deterministic-v0", noise.NoNoise(), "8-DoF planar arm without noise"),
    _arm_spec(
        "arm-gaussian-fit-v0",
        noise.AdditiveGaussian(fitness_std=0.1, descriptor_std=0.0),
        "8-DoF arm, Gaussian fitness noise (std 0.1) (UQD benchmark gaussian_fit)",
    ),
    _arm_spec(
        "arm-gaussian-desc-v0",
        noise.AdditiveGaussian(fitness_std=0.0, descriptor_std=0.03),
        "8-DoF arm, Gaussian descriptor noise (std 0.03) (UQD benchmark gaussian_desc)",
    ),
    _arm_spec(
        "arm-multimodal-fit-v0",
        noise.BimodalFitness(p_first=0.85, std_first=0.01, mean_second=-1.0, std_second=0.01),
        "8-DoF arm, bimodal fitness noise (UQD benchmark multi_modal_fit)",
    ),
    _arm_spec(
        "arm-multimodal-desc-v0",
        noise.BimodalDescriptor(
            p_first=0.85, std_first=(0.01, 0.01), mean_second=(1.0, 1.0), std_second=(0.01, 0.01)
        ),
        "8-DoF arm, bimodal descriptor noise (UQD benchmark multi_modal_desc)",
    ),
    _arm_spec(
        "arm-selected-joints-v0",
        noise.SelectedParameterGaussian(indices=(6,), std=0.1, zero_fitness=True),
        "8-DoF arm, Gaussian noise on joint 6 before scoring, zero fitness "
        "(UQD benchmark selected_gaussian_params)",
        fitness_bounds=(0.0, 0.0),
    ),
    _arm_spec(
        "arm-bivariance-desc-v0",
        noise.BiVarianceDescriptor(
            std_nonnegative=(0.01, 0.01), std_negative=(0.01, 0.01), zero_fitness=True
        ),
        "8-DoF arm, descriptor noise with a std set by the sign of the genotype product, zero "
        "fitness (UQD benchmark gaussian_desc_bi_variance)",
        fitness_bounds=(0.0, 0.0),
    ),
    _arm_spec(
        "arm-fitprop-desc-v0",
        noise.FitnessProportionalDescriptor(
            factors=(0.1, 0.1), fitness_range=(-0.5, 0.0), zero_fitness=True
        ),
        "8-DoF arm, descriptor noise growing as the arm fitness falls, zero fitness "
        "(UQD benchmark gaussian_desc_fitprop_variance; the trade-off paper's Continuous-Var)",
        fitness_bounds=(0.0, 0.0),
        preference=(0.0, 0.2),
    ),
    _arm_spec(
        "arm-two-var-v0",
        noise.BiVarianceDescriptor(
            std_nonnegative=(0.01, 0.01), std_negative=(0.1, 0.1), centre=0.5, zero_fitness=True
        ),
        "8-DoF arm, descriptor noise std 0.01 where prod(x - 0.5) >= 0 and 0.1 elsewhere, zero "
        "fitness (the trade-off paper's Two-Var)",
        fitness_bounds=(0.0, 0.0),
        preference=(0.0, 0.2),
    ),
)


def _direct_mapping_spec(
    task_id: str,
    noise_model: noise.NoiseModel,
    description: str,
    *,
    preference: tuple[float, float] | None,
    scale: float = 1.0,
) -> TaskSpec:
    return TaskSpec(
        id=task_id,
        genotype_size=3,
        genotype_bounds=(0.0, 1.0),
        init_bounds=(0.0, 1.0),
        init_sampler="half-normal",
        init_std=0.1,
        descriptor_size=2,
        descriptor_bounds=((0.0, 0.0), (1.0, 1.0)),
        fitness_bounds=(0.0, scale),
        qd_offset=0.0,
        noise=noise_model,
        deterministic_simulation=True,
        preference=preference,
        backends=("jax",),
        jittable=True,
        description=description,
    )


SYNTHETIC_SPECS: tuple[tuple[TaskSpec, object], ...] = (
    (
        _direct_mapping_spec(
            "direct-no-trade-off-v0",
            noise.AdditiveGaussian(fitness_std=0.0, descriptor_std=0.05),
            "direct mapping f = x_2, d = (x_0, x_1); d += 0.05 N(0, I) everywhere (no trade-off)",
            preference=None,
        ),
        make_direct_mapping,
    ),
    (
        _direct_mapping_spec(
            "direct-linear-trade-off-v0",
            noise.FitnessScaledDescriptor(factor=1.0),
            "direct mapping f = 0.2 x_2, d = (x_0, x_1); d += f N(0, I): the fitter, the noisier "
            "(Linear trade-off)",
            preference=(0.02, 0.02),
            scale=0.2,
        ),
        make_direct_mapping,
    ),
    (
        _direct_mapping_spec(
            "direct-avoidable-peak-v0",
            noise.FitnessGatedDescriptor(std=0.05, fitness_range=(0.9, math.inf)),
            "direct mapping f = x_2, d = (x_0, x_1); d += 0.05 N(0, I) where f >= 0.9, a peak "
            "worth avoiding at this preference (Avoidable Peak)",
            preference=(0.2, 0.02),
        ),
        make_direct_mapping,
    ),
    (
        _direct_mapping_spec(
            "direct-unavoidable-peak-v0",
            noise.FitnessGatedDescriptor(std=0.05, fitness_range=(0.9, math.inf)),
            "direct mapping f = x_2, d = (x_0, x_1); d += 0.05 N(0, I) where f >= 0.9, a peak "
            "worth its noise at this preference (Unavoidable Peak)",
            preference=(0.02, 0.02),
        ),
        make_direct_mapping,
    ),
    (
        _direct_mapping_spec(
            "direct-deceptive-v0",
            noise.FitnessGatedDescriptor(std=0.1, fitness_range=(0.6, 0.7)),
            "direct mapping f = x_2, d = (x_0, x_1); d += 0.1 N(0, I) where 0.6 <= f <= 0.7, a "
            "noisy band on the way up (Deceptive)",
            preference=(0.05, 0.05),
        ),
        make_direct_mapping,
    ),
    *(
        (
            TaskSpec(
                id=f"{function}-v0",
                genotype_size=8,
                genotype_bounds=(0.0, 1.0),
                init_bounds=(0.0, 1.0),
                descriptor_size=2,
                descriptor_bounds=((-5.0, -5.0), (5.0, 5.0)),
                noise=noise.AdditiveGaussian(fitness_std=0.05, descriptor_std=0.01),
                deterministic_simulation=True,
                backends=("jax",),
                jittable=True,
                description=f"noisy {function.capitalize()} in 8 dims, x = 10 g - 5, d = "
                "(x_0, x_1); f += 0.05 N(0,1), d += 0.01 N(0,I) (Extract-QD)",
                **optimisation_bounds(function, 8),
            ),
            make_optimisation,
        )
        for function in ("sphere", "rastrigin")
    ),
)


# The Brax physics tasks' batch-invariance tolerances (TaskSpec.batch_invariance_rtol/atol), for
# episodes of up to spec.BATCH_INVARIANCE_STEPS = 20 control steps at XLA's default settings on
# the spring pipeline: about 5-20 times the largest difference measured between an individual
# alone (a batch of one) and at another position of a batch of 16 (among 16 individuals, 2
# cores, on 20 steps; the fitness, then the descriptor): Walker 3.8e-6 (|f| <= 26), 0; Ant
# 8.5e-4 (|f| <= 60), 3.5e-5; Hexapod 2.2e-3 (|f| <= 44), 2.2e-6; closed-loop Hexapod 1.7e-2
# (|f| <= 52), 1.6e-5. Over full episodes the simulations amplify them without bound (Ant,
# 250 steps: 167 and 5.3; see docs/methodology.md: Batch invariance).
_BATCH_INVARIANCE = {
    "walker": {"batch_invariance_rtol": 1e-5, "batch_invariance_atol": 1e-4},
    "ant": {"batch_invariance_rtol": 1e-4, "batch_invariance_atol": 5e-3},
    "hexapod": {"batch_invariance_rtol": 5e-4, "batch_invariance_atol": 1e-2},
    "hexapod-closed-loop": {"batch_invariance_rtol": 2e-3, "batch_invariance_atol": 5e-2},
}


_MLP_GENES = {
    "genotype_bounds": (-5.0, 5.0),
    "init_bounds": (-5.0, 5.0),
    "init_sampler": "mlp-lecun-uniform",
}
"""The genes of the closed-loop MLP policies."""


def _physics_specs(
    task: PhysicsTask,
    descriptions: tuple[str, str],
    *,
    episode_length: int,
    noise_model: noise.NoiseModel | None = None,
    **fields: object,
) -> tuple[tuple[TaskSpec, PhysicsTask], tuple[TaskSpec, PhysicsTask]]:
    """The declared noisy and deterministic variants of a physics task, with their factory.

    ``{name}-v0`` has the outcome noise ``noise_model`` (none by default) and, where the task
    has reset noise, a stochastic simulation; ``{name}-deterministic-v0`` has neither. Both run
    on the Brax spring pipeline by default, for ``episode_length`` control steps (the fitness
    bounds and QD offset follow it: ``task.bounds``), with the task's batch-invariance
    tolerances; ``fields`` are the other spec fields.
    """
    noisy, deterministic = task.task_ids
    common = {
        "descriptor_size": 2,
        "backends": ("brax-spring",),
        "jittable": True,
        **fields,
        **task.bounds(episode_length),
        **_BATCH_INVARIANCE[task.name],
    }
    return (
        (
            TaskSpec(
                id=noisy,
                noise=noise.NoNoise() if noise_model is None else noise_model,
                deterministic_simulation=not task.reset_noise,
                description=descriptions[0],
                **common,
            ),
            task,
        ),
        (
            TaskSpec(
                id=deterministic,
                noise=noise.NoNoise(),
                deterministic_simulation=True,
                description=descriptions[1],
                **common,
            ),
            task,
        ),
    )


PHYSICS_SPECS: tuple[tuple[TaskSpec, PhysicsTask], ...] = (
    *_physics_specs(
        HEXAPOD,
        (
            "Hexapod (our MJCF), 36-gene open-loop controller, accumulated orientation error, "
            "final xy; f, d += 0.05 N(0,1)",
            "Hexapod without noise",
        ),
        noise_model=noise.AdditiveGaussian(fitness_std=0.05, descriptor_std=0.05),
        episode_length=250,
        genotype_size=36,
        genotype_bounds=(0.0, 1.0),
        init_bounds=(0.0, 1.0),
        init_sampler="uniform",
        descriptor_bounds=((-2.0, -2.0), (2.0, 2.0)),
        control_dt=0.02,
        preference=(140.0, 0.14),  # the trade-off paper's
    ),
    *_physics_specs(
        HEXAPOD_CLOSED_LOOP,  # the uncertainty is the simulator's reset noise
        (
            "Hexapod (our MJCF), MLP 48-8-18 scaled to the joint ranges, accumulated "
            "orientation error, final xy; reset noise on the joint angles q += U(+-0.05)",
            "closed-loop Hexapod without reset noise",
        ),
        episode_length=250,
        genotype_size=554,
        **_MLP_GENES,
        descriptor_bounds=((-2.0, -2.0), (2.0, 2.0)),
        control_dt=0.02,
    ),
    *_physics_specs(
        WALKER,  # the uncertainty is the simulator's reset noise
        (
            "Brax Walker2d, MLP 17-8-6, forward velocity + healthy - control cost, "
            "feet-contact fractions; reset noise q += U(+-0.005), qd = U(+-0.005)",
            "Brax Walker2d without reset noise",
        ),
        episode_length=1000,
        genotype_size=198,
        **_MLP_GENES,
        descriptor_bounds=((0.0, 0.0), (1.0, 1.0)),
        control_dt=0.008,
        preference=(260.0, 0.04),  # the trade-off paper's
    ),
    *_physics_specs(
        ANT,  # the uncertainty is the simulator's reset noise
        (
            "Brax Ant, MLP 27-8-8, survival minus control cost, final xy; reset "
            "noise q += U(+-0.1), qd = 0.1 N(0,1)",
            "Brax Ant without reset noise",
        ),
        episode_length=250,
        genotype_size=296,
        **_MLP_GENES,
        descriptor_bounds=((-30.0, -30.0), (30.0, 30.0)),
        control_dt=0.05,
        preference=(220.0, 6.0),  # the trade-off paper's
    ),
)


BUILTIN_SPECS: Mapping[str, TaskSpec] = MappingProxyType(
    {
        spec.id: spec
        for spec in (
            *ARM_SPECS,
            *(spec for spec, _ in SYNTHETIC_SPECS),
            *(spec for spec, _ in PHYSICS_SPECS),
        )
    }
)
"""The declared spec of every built-in task, by id."""


def register_builtin_tasks(registry: Registry) -> Registry:
    """Registers every built-in task in ``registry`` and returns it."""
    for spec in ARM_SPECS:
        registry.register(spec, make_arm)
    for spec, factory in SYNTHETIC_SPECS:
        registry.register(spec, factory)
    for spec, factory in PHYSICS_SPECS:
        registry.register(spec, factory)
    return registry
