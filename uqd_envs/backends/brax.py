"""The Brax backend: one jitted ``lax.scan`` over an episode, vmapped over the batch.

:func:`rollout` runs a closed-loop MLP policy in a Brax environment for a fixed number of control
steps. The terminating step and every step after it are masked: the fitness is the sum of the
per-step rewards of the steps before the episode terminated, and the state-based descriptor is
read at the last of those steps. (QDax's scoring masks one step later, counting the terminating
step's reward: docs/methodology.md lists the difference.) The environment's own ``reset(key)``
draws the reset noise from the individual's simulation key.

:func:`load_system` and :func:`rollout_open_loop` do the same for our own MJCF models driven by
an open-loop controller (the Hexapod), straight on a Brax pipeline without an environment class.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import io
import os
import warnings
from collections.abc import Callable
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from uqd_envs.policies import MLPPolicy

__all__ = [
    "LAPACK_PIPELINES",
    "PIPELINES",
    "load_system",
    "make_env",
    "pipeline_module",
    "rollout",
    "rollout_open_loop",
    "rollout_system",
    "shards_on_cpu",
]

PIPELINES = ("spring", "mjx", "positional", "generalized")

# the pipelines whose physics calls batched LAPACK kernels: several CPU devices cannot run them
# side by side with jaxlib 0.10.2 (see uqd_envs.sharding), so their tasks do not shard over CPUs
LAPACK_PIPELINES = ("mjx", "generalized")


def shards_on_cpu(pipeline: str) -> bool:
    """Whether a task on this pipeline may shard its batch over CPU devices (``Task``)."""
    return pipeline not in LAPACK_PIPELINES


# MJX's default solver (100 iterations, 50 line-search steps) is far too slow for batched
# rollouts; Brax's own Ant limits it so, and our models are stable with it.
MJX_SOLVER_LIMITS = {"opt.iterations": 1, "opt.ls_iterations": 4}


@contextlib.contextmanager
def _quiet():
    with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # brax prints optional-backend notices and a banner
        yield


class _UniformSolmix:
    """An ``MjModel`` seen with a uniform ``geom_solmix`` (see :func:`_brax_mjcf`)."""

    def __init__(self, model) -> None:
        self._model = model

    def __getattr__(self, name: str):
        if name == "geom_solmix":
            return np.ones(self._model.ngeom)
        return getattr(self._model, name)


def _brax_mjcf():
    """``brax.io.mjcf``, made to accept the models of MuJoCo 4.1 and later.

    MuJoCo 4.1 dropped ``MjModel.geom_solmix``; Brax 0.14's ``validate_model`` still reads it, to
    refuse a model whose geoms mix their solver parameters unevenly, and so fails on every model
    (an ``AttributeError`` for the Ant, the Walker and the Hexapod alike). Where the field is
    gone there is nothing uneven to refuse, and the check reads a uniform one; with an older
    MuJoCo Brax's own check runs unchanged. Brax's other checks always run.
    """
    from brax.io import mjcf

    original = mjcf.validate_model
    if not getattr(original, "uqd_accepts_missing_solmix", False):

        def validate_model(model) -> None:
            if not hasattr(model, "geom_solmix"):
                model = _UniformSolmix(model)
            return original(model)

        validate_model.uqd_accepts_missing_solmix = True
        mjcf.validate_model = validate_model
    return mjcf


def _check_pipeline(pipeline: str) -> None:
    if pipeline not in PIPELINES:
        raise ValueError(f"pipeline must be one of {PIPELINES}, got {pipeline!r}")


def pipeline_module(pipeline: str):
    """The ``brax.<pipeline>.pipeline`` module, with its ``init`` and ``step`` functions.

    Raises:
        ValueError: If ``pipeline`` is not one of :data:`PIPELINES`.
    """
    _check_pipeline(pipeline)
    with _quiet():
        return importlib.import_module(f"brax.{pipeline}.pipeline")


def load_system(
    path: str | os.PathLike, pipeline: str, *, edit_model: Callable[[Any], None] | None = None
):
    """A Brax ``System`` from one of our MJCF files.

    Our models declare solver settings that suit MJX (the Hexapod: 4 iterations, 8 line-search
    steps), so they are kept as they are on every pipeline.

    Args:
        path: The MJCF file.
        pipeline: The Brax pipeline the system is for.
        edit_model: Changes the compiled ``MjModel`` in place before Brax reads it (the
            closed-loop Hexapod's actuator force limits), as the MuJoCo backend changes its own.

    Raises:
        ValueError: If ``pipeline`` is not one of :data:`PIPELINES`.
    """
    _check_pipeline(pipeline)
    with _quiet():
        mjcf = _brax_mjcf()
        model = mjcf.load_mjmodel(os.fspath(path))
        if edit_model is not None:
            edit_model(model)
        return mjcf.load_model(model)


def make_env(name: str, pipeline: str, **kwargs: Any):
    """A Brax environment from the models that ship with ``brax`` (imported lazily, quietly).

    With ``pipeline="mjx"`` the solver is limited to :data:`MJX_SOLVER_LIMITS`, as Brax's Ant
    does, whatever the environment.

    Raises:
        ValueError: If ``pipeline`` is not one of :data:`PIPELINES`.
    """
    _check_pipeline(pipeline)
    with _quiet():
        from brax import envs

        _brax_mjcf()  # (the environments load their models through it)
        env = envs.get_environment(name, backend=pipeline, **kwargs)
    if pipeline == "mjx":  # Brax limits the solver of some environments only (the Ant's)
        env.sys = env.sys.tree_replace(MJX_SOLVER_LIMITS)
    return env


def rollout(
    env,
    policy: MLPPolicy,
    params: jax.Array,
    keys: jax.Array,
    *,
    episode_length: int,
    reward_fn: Callable[[Any, Any], jax.Array],
    descriptor_fn: Callable[[Any], jax.Array],
    done_fn: Callable[[Any], jax.Array] | None = None,
    average_descriptor: bool = False,
) -> tuple[jax.Array, jax.Array]:
    """Episodes of a batch of policies.

    Quantities of the root body are best read from the generalized coordinates
    ``state.pipeline_state.q``: with the ``mjx`` pipeline, Brax's link poses ``x`` are MuJoCo's
    kinematics from before the last physics substep (MuJoCo's own convention for ``xpos`` and
    contacts after ``mj_step``), while ``q`` is the state after it.

    Args:
        env: A Brax ``PipelineEnv``.
        policy: The genotype layout.
        params: float32 ``(B, G)``.
        keys: ``(B,)`` typed reset keys.
        episode_length: Control steps.
        reward_fn: ``(previous state, state) -> ()`` the per-step reward of the task.
        descriptor_fn: ``state -> (d,)`` the per-step state descriptor.
        done_fn: ``state -> ()`` 1.0 where the episode terminates; default ``state.done``.
        average_descriptor: ``False``: the descriptor is the state descriptor of the last
            unmasked step (the reset state's if the first step terminates). ``True``: its mean
            over the unmasked steps (zero if there are none), as for foot-contact fractions.

    Returns:
        ``fitness (B,)`` and ``descriptor (B, d)`` (NaN when the physics blew up; the task turns
        those into invalid individuals).
    """
    episode = _Episode(
        env, policy, episode_length, reward_fn, descriptor_fn, done_fn, average_descriptor
    )
    return jax.vmap(functools.partial(_episode, episode))(params, keys)


class _Episode(NamedTuple):
    """What every episode of one :func:`rollout` shares (its arguments)."""

    env: Any
    policy: MLPPolicy
    length: int
    reward_fn: Callable[[Any, Any], jax.Array]
    descriptor_fn: Callable[[Any], jax.Array]
    done_fn: Callable[[Any], jax.Array] | None
    average_descriptor: bool


def _episode_step(episode: _Episode, layers, carry, _):
    """One control step: ``(state, alive, total reward, descriptor)``, and ``alive``."""
    previous, alive, total, descriptor = carry
    state = episode.env.step(previous, episode.policy.apply_layers(layers, previous.obs))
    done = state.done if episode.done_fn is None else episode.done_fn(state)
    alive = alive * (1.0 - done)
    total = total + alive * episode.reward_fn(previous, state)
    value = episode.descriptor_fn(state)
    if episode.average_descriptor:  # the sum over the unmasked steps
        descriptor = descriptor + alive * value
    else:  # the value at the last unmasked step
        descriptor = jnp.where(alive > 0, value, descriptor)
    return (state, alive, total, descriptor), alive


def _episode(episode: _Episode, genotype, key):
    """One individual's episode: ``(fitness, descriptor)``."""
    state = episode.env.reset(key)
    layers = episode.policy.unflatten(genotype)  # once per episode, not once per step
    first = episode.descriptor_fn(state)
    start_descriptor = jnp.zeros_like(first) if episode.average_descriptor else first
    start = (state, jnp.float32(1.0), jnp.float32(0.0), start_descriptor)
    step = functools.partial(_episode_step, episode, layers)
    (_, _, total, descriptor), alive = jax.lax.scan(step, start, None, length=episode.length)
    if episode.average_descriptor:
        return total, descriptor / jnp.maximum(alive.sum(), 1.0)
    return total, descriptor


def rollout_system(
    system,
    pipeline: str,
    controls: jax.Array,
    keys: jax.Array | None,
    *,
    episode_length: int,
    substeps: int,
    reset_fn: Callable[[jax.Array | None], tuple[jax.Array, jax.Array]],
    controller: Callable[[Any, Any, jax.Array], jax.Array],
    reward_fn: Callable[[Any], jax.Array],
    descriptor_fn: Callable[[Any], jax.Array],
) -> tuple[jax.Array, jax.Array]:
    """Episodes of a batch of controllers on one of our systems, without an early end.

    At control step ``s`` individual ``i`` sends ``controller(controls[i], state, s)`` to the
    actuators for ``substeps`` physics steps.

    Args:
        system: A Brax ``System`` (see :func:`load_system`).
        pipeline: The Brax pipeline that steps it.
        controls: ``(B, ...)`` what the controller reads of each individual (a table of
            targets, MLP layers).
        keys: ``(B,)`` typed reset keys, or ``None`` where the reset draws nothing.
        episode_length: Control steps.
        substeps: Physics steps per control step.
        reset_fn: ``key -> (q, qd)`` the initial generalized coordinates and velocities.
        controller: ``(individual's controls, pipeline_state, step index) -> (A,)`` actions.
        reward_fn: ``pipeline_state -> ()`` the per-step reward.
        descriptor_fn: ``pipeline_state -> (d,)`` the quantity whose final value is the
            descriptor.

    Returns:
        ``fitness (B,)`` (the sum of the rewards) and ``descriptor (B, d)``; NaN where the physics
        blew up.
    """
    pipe = pipeline_module(pipeline)

    def episode(individual, key):
        state = pipe.init(system, *reset_fn(key))

        def step(carry, index):
            state, total = carry
            action = controller(individual, state, index)
            state = jax.lax.fori_loop(0, substeps, lambda _, s: pipe.step(system, s, action), state)
            return (state, total + reward_fn(state)), None

        (state, total), _ = jax.lax.scan(
            step, (state, jnp.float32(0.0)), jnp.arange(episode_length)
        )
        return total, descriptor_fn(state)

    if keys is None:
        return jax.vmap(lambda individual: episode(individual, None))(controls)
    return jax.vmap(episode)(controls, keys)


def rollout_open_loop(
    system,
    pipeline: str,
    targets: jax.Array,
    *,
    episode_length: int,
    substeps: int,
    samples_per_step: int,
    reward_fn: Callable[[Any], jax.Array],
    descriptor_fn: Callable[[Any], jax.Array],
) -> tuple[jax.Array, jax.Array]:
    """Episodes of a batch of periodic open-loop controllers from the system's initial state.

    At control step ``s`` every individual sends the actuator targets
    ``targets[i, (s * samples_per_step) % P]`` for ``substeps`` physics steps (see
    :func:`rollout_system`).

    Args:
        system: The ``System``, as for :func:`rollout_system`.
        pipeline: Its pipeline, as for :func:`rollout_system`.
        targets: float32 ``(B, P, A)``: one period of ``P`` samples of the ``A`` actuator
            controls, per individual.
        episode_length: As for :func:`rollout_system`.
        substeps: As for :func:`rollout_system`.
        samples_per_step: How many samples of the period one control step advances.
        reward_fn: As for :func:`rollout_system`.
        descriptor_fn: As for :func:`rollout_system`.

    Returns:
        As :func:`rollout_system`: ``fitness (B,)`` and ``descriptor (B, d)``.
    """
    period = targets.shape[1]
    return rollout_system(
        system,
        pipeline,
        targets,
        None,
        episode_length=episode_length,
        substeps=substeps,
        reset_fn=lambda _: (system.init_q, jnp.zeros(system.qd_size())),
        controller=lambda table, _, index: table[(index * samples_per_step) % period],
        reward_fn=reward_fn,
        descriptor_fn=descriptor_fn,
    )
