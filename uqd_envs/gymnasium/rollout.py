"""A task's genotype as the policy of its Gymnasium environment, and one episode of it.

:func:`genotype_policy` gives the controller a task runs for a genotype, as a function of the
environment's observations: the MLP of the Walker, the Ant and the closed-loop Hexapod (in
float32, as the backends compute it), the open-loop Hexapod's periodic targets (from the step
count), and for a one-step task (the Arm, the synthetic tasks) the genotype itself, which is
that environment's action. :func:`rollout` runs one episode of a genotype in an environment
and returns the fitness and descriptor of its final info. With the seed
:func:`uqd_envs.gymnasium.envs.episode_seeds` gives for a key, that is the MuJoCo backend's
evaluation of the genotype with that key (the outcome noise of the noisy Arm and Hexapod
aside, which the environment draws from its own generator).

Example::

    env = gymnasium.make("UncertainWalker-v0")
    fitness, descriptor = uqd_envs.rollout(env, genotype, seed=0)
"""

from __future__ import annotations

import functools
from collections.abc import Callable
from typing import Any

import numpy as np

from uqd_envs import validation

__all__ = ["genotype_policy", "rollout"]

Policy = Callable[..., np.ndarray]


def _env_task_id(env: Any) -> str | None:
    """The task of a uqdbench Gymnasium environment (single or vector, wrapped or not)."""
    task_id = getattr(getattr(env, "unwrapped", None), "task_id", None)
    return task_id if isinstance(task_id, str) else None


def _task_spec(task: Any):
    from uqd_envs import default_registry
    from uqd_envs.spec import TaskSpec
    from uqd_envs.task import Task

    if isinstance(task, Task):
        return task.spec
    if isinstance(task, TaskSpec):
        return task
    if isinstance(task, str):
        return default_registry.get_spec(task)
    task_id = _env_task_id(task)
    if task_id is not None:
        return default_registry.get_spec(task_id)
    raise TypeError(
        "task must be a task id, a Task, a TaskSpec or a uqdbench Gymnasium environment, got "
        f"{type(task).__name__}"
    )


def _mlp_policy(layout, scale, genotypes: np.ndarray) -> Policy:
    """The MLP of ``layout`` for genotypes ``(B, G)``, outputs scaled by ``scale`` (or not)."""
    act = layout.batch_on_host(genotypes, scale)
    expected = (len(genotypes), layout.layer_sizes[0])

    def policy(observations, step=0):
        if np.shape(observations) != expected:
            raise ValueError(
                f"observations must have {expected[1]} values per genotype, shape "
                f"{expected}, got shape {np.shape(observations)}"
            )
        return act(observations)

    return policy


def _open_loop_hexapod_policy(genotypes: np.ndarray) -> Policy:
    """The open-loop Hexapod's targets of genotypes ``(B, 36)``, by control step."""
    import jax.numpy as jnp

    from uqd_envs.tasks import hexapod

    # the MuJoCo backend's targets (float64 of its compiled float32 table)
    table = np.asarray(hexapod._host_targets(jnp.asarray(genotypes, jnp.float32)), np.float64)
    per_step = round(hexapod.CONTROL_DT * hexapod.PERIOD_SAMPLES)

    def policy(observations, step=0):
        return table[:, (np.asarray(step) * per_step) % hexapod.PERIOD_SAMPLES]

    return policy


def _controller(factory: Any) -> Callable[[np.ndarray], Policy] | None:
    """From genotypes ``(B, G)`` to ``policy(observations (B, O), step) -> actions (B, A)``.

    The controller of a physics task's definition (its factory): its MLP policy, or the
    open-loop Hexapod's targets; ``None`` for a factory of another kind.
    """
    from uqd_envs.tasks import hexapod
    from uqd_envs.tasks._physics import PhysicsTask

    if not isinstance(factory, PhysicsTask):
        return None
    if factory.policy is not None:
        return functools.partial(_mlp_policy, factory.policy, factory.action_scale)
    return _open_loop_hexapod_policy if factory is hexapod.HEXAPOD else None


def genotype_policy(task: Any, genotypes: Any) -> Policy:
    """The policy a task runs for a genotype, or for a batch of them.

    Args:
        task: A task id, :class:`uqd_envs.Task`, :class:`uqd_envs.TaskSpec` or a uqdbench
            Gymnasium environment (``gymnasium.make`` or ``make_vec``, wrapped or not).
        genotypes: One genotype ``(G,)`` or a batch ``(B, G)`` (float, no NaN).

    Returns:
        ``policy(observations, step=0) -> actions``: for one genotype, an observation
        ``(O,)`` to an action ``(A,)``; for a batch, ``(B, O)`` to ``(B, A)`` (row ``i`` is
        genotype ``i``'s). ``step`` is the control step of the episode (an int, or ``(B,)``
        ints), which only the open-loop Hexapod reads; the closed-loop policies ignore it, and
        a one-step task's policy returns its genotypes whatever it is given.

    Raises:
        TypeError: For a task of another type, or non-float genotypes.
        ValueError: For an unknown task, genotypes of the wrong size or with NaN or inf, or a task
            with episodes whose controller uqdbench does not know (a plugin's); the policy of
            an MLP raises it for observations of another shape.
    """
    from uqd_envs import default_registry

    spec = _task_spec(task)
    single = np.ndim(genotypes) == 1
    batch = np.asarray(genotypes)[None] if single else genotypes
    batch = np.asarray(validation.as_genotypes("genotypes", batch, spec.genotype_size))
    if spec.episode_length is None:  # a one-step task: the genotype is the action

        def build(genotypes):
            return lambda observations=None, step=0: genotypes.copy()

    else:
        factory = default_registry.registry.entry(spec.id).factory
        build = _controller(factory)
        if build is None:
            raise ValueError(
                f"task: {spec.id!r} has episodes, and uqdbench does not know the controller of "
                f"its factory {getattr(factory, '__name__', factory)!r}"
            )
    policy = build(batch)
    if not single:
        return policy
    return lambda observation=None, step=0: policy(
        None if observation is None else np.asarray(observation)[None], step
    )[0]


def rollout(env: Any, genotype: Any, seed: int | None) -> tuple[float, np.ndarray]:
    """One episode of a genotype in a uqdbench Gymnasium environment.

    Args:
        env: ``gymnasium.make(...)`` of a uqdbench environment (wrappers are fine if they keep
            the episode's end and its info, as ``RenderCollection`` or ``RecordVideo``).
        genotype: ``(G,)`` a genotype of the environment's task.
        seed: The ``reset`` seed (``None``: the environment's generator goes on).

    Returns:
        The episode's ``fitness`` and ``descriptor (d,)``, from the final step's info (NaN for
        an episode whose simulation blew up, as the backends' outcome of an invalid individual).

    Raises:
        TypeError: If ``env`` is not a uqdbench single environment.
        RuntimeError: If the episode ended without the QD-info (a wrapper cut it short).
    """
    task_id = _env_task_id(env)
    if task_id is None or not hasattr(env, "step") or hasattr(env, "num_envs"):
        raise TypeError(
            f"env must be a uqdbench environment (gymnasium.make('Uncertain...-v0')), got "
            f"{type(env).__name__}"
        )
    if np.ndim(genotype) != 1:
        raise ValueError(f"genotype must be one genotype (G,), got shape {np.shape(genotype)}")
    policy = genotype_policy(task_id, genotype)
    observation, _ = env.reset(seed=seed)
    step = 0
    while True:
        observation, _, terminated, truncated, info = env.step(policy(observation, step))
        step += 1
        if terminated or truncated:
            if "fitness" not in info:
                raise RuntimeError(
                    f"the episode ended at step {step} without its fitness in info: a wrapper "
                    "(TimeLimit?) ended it before the environment did; set episode_length instead"
                )
            return float(info["fitness"]), np.asarray(info["descriptor"])
