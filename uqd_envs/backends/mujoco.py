"""The MuJoCo backend: batched host-side episodes on MuJoCo C, with no JAX compilation.

The batch advances one control step at a time: :func:`mujoco.rollout.rollout` steps every
running individual's simulation ``substeps`` physics steps on a pool of threads (with the GIL
released), and the controller (a batched numpy MLP, or the Hexapod's target table) computes the
next controls of the whole batch between two calls. There is never a Python call per individual
per step. Individuals whose episode has terminated are no longer simulated (their later steps
are masked anyway).

Conventions shared with the Brax backend (:mod:`uqd_envs.backends.brax`): the fitness is the sum
of the per-step rewards of the steps before the first termination, every later step is masked,
and a state descriptor is read at (or averaged over) the unmasked steps.

Solver: the models keep Brax's integration settings for the MJX pipeline (timestep, solver,
integrator, disabled features), but MuJoCo's default iteration limits (100 solver iterations,
50 line-search steps), so each control step reaches a converged constraint solution from a
zero warm start; MuJoCo's automatic reset on a diverging state is disabled, so a blow-up shows
as NaN and the task scores it as invalid. (MuJoCo still reports it: a warning on stderr, appended
to ``MUJOCO_LOG.TXT`` in the working directory.)
"""

from __future__ import annotations

import os
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import mujoco.rollout
import numpy as np

__all__ = [
    "BatchSimulator",
    "EpisodeResult",
    "configure_model",
    "rollout_chunk_size",
    "run_episodes",
    "seeds_from_keys",
    "state_slices",
]

DEFAULT_ITERATIONS = 100
DEFAULT_LS_ITERATIONS = 50


def configure_model(model: mujoco.MjModel, brax_opt=None) -> mujoco.MjModel:
    """Copies Brax's MJX integration settings onto a MuJoCo model (in place) and returns it.

    Args:
        model: The compiled model.
        brax_opt: A Brax ``System.opt`` whose ``timestep``, ``solver``, ``integrator`` and
            ``disableflags`` are copied; ``None`` keeps the model's own.
    """
    if brax_opt is not None:
        model.opt.timestep = float(brax_opt.timestep)
        model.opt.solver = int(brax_opt.solver)
        model.opt.integrator = int(brax_opt.integrator)
        model.opt.disableflags = int(brax_opt.disableflags)
    model.opt.iterations = DEFAULT_ITERATIONS
    model.opt.ls_iterations = DEFAULT_LS_ITERATIONS
    model.opt.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_AUTORESET)
    return model


def state_slices(model: mujoco.MjModel) -> tuple[slice, slice]:
    """Where ``qpos`` and ``qvel`` lie in a full-physics state (time, qpos, qvel, act, ...)."""
    return slice(1, 1 + model.nq), slice(1 + model.nq, 1 + model.nq + model.nv)


def seeds_from_keys(keys) -> np.ndarray:
    """One 64-bit numpy seed per JAX key: the key's two 32-bit words.

    ``np.random.default_rng(seed)`` (the generator Gymnasium's ``reset(seed=seed)`` builds) then
    draws everything random about that individual on the host.

    Args:
        keys: ``(B,)`` typed JAX keys (the individuals' simulation keys).

    Returns:
        ``(B,)`` Python ints in ``[0, 2^64)``.
    """
    import jax

    data = np.asarray(jax.random.key_data(keys)).astype(np.uint64).reshape(len(keys), -1)
    return np.array([int(row[0]) << 32 | int(row[-1]) for row in data], dtype=object)


def rollout_chunk_size(batch: int, threads: int) -> int:
    """Simulations per task of the rollout thread pool: about four tasks per thread."""
    return max(1, -(-batch // (4 * threads)))


class BatchSimulator:
    """Steps a batch of simulations of one model on a pool of threads.

    Args:
        model: A compiled MuJoCo model (see :func:`configure_model`).
        threads: Worker threads; ``None`` uses every CPU. One thread steps on the calling thread.
    """

    def __init__(self, model: mujoco.MjModel, threads: int | None = None) -> None:
        if threads is None:
            threads = os.cpu_count() or 1
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be a positive int, got {threads!r}")
        self.model = model
        self.threads = threads
        self._datas = [mujoco.MjData(model) for _ in range(threads)]
        self._spec = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.state_size = mujoco.mj_stateSize(model, self._spec)
        self.qpos, self.qvel = state_slices(model)
        self._pool = mujoco.rollout.Rollout(nthread=threads if threads > 1 else 0)

    def close(self) -> None:
        """Stops the worker threads."""
        self._pool.close()

    def initial_states(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Full physics states ``(B, state_size)`` from ``qpos (B, nq)`` and ``qvel (B, nv)``."""
        data = mujoco.MjData(self.model)
        states = np.empty((len(qpos), self.state_size))
        for i, (q, v) in enumerate(zip(qpos, qvel, strict=True)):
            mujoco.mj_resetData(self.model, data)
            data.qpos[:], data.qvel[:] = q, v
            mujoco.mj_getState(self.model, data, states[i], self._spec)
        return states

    def step(
        self, states: np.ndarray, controls: np.ndarray, substeps: int
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advances every state ``substeps`` physics steps under constant controls.

        Args:
            states: ``(B, state_size)`` full physics states.
            controls: ``(B, nu)`` controls held for the whole control step.
            substeps: Physics steps.

        Returns:
            The next states ``(B, state_size)`` and the sensor data ``(B, nsensordata)`` of the
            last physics step. As MuJoCo's ``xpos`` and contacts after ``mj_step`` (and Brax's
            link poses on the ``mjx`` pipeline), sensors are evaluated at the start of that
            physics step, before its integration.
        """
        batch = len(states)
        states = np.ascontiguousarray(states, dtype=np.float64)
        control = np.repeat(np.asarray(controls, np.float64)[:, None, :], substeps, axis=1)
        if states.shape != (batch, self.state_size) or control.shape[2] != self.model.nu:
            raise ValueError(
                f"states must be (B, {self.state_size}) and controls (B, {self.model.nu}); got "
                f"{states.shape} and {np.shape(controls)}"
            )
        state = np.empty((batch, substeps, self.state_size))
        sensors = np.empty((batch, substeps, self.model.nsensordata))
        # shapes and dtypes are checked above: skip rollout's own per-call checks and tiling
        self._pool.rollout(
            [self.model] * batch,
            self._datas,
            states,
            control,
            skip_checks=True,
            nstep=substeps,
            state=state,
            sensordata=sensors,
            chunk_size=rollout_chunk_size(batch, self.threads),
        )
        return state[:, -1], sensors[:, -1]

    def sensors(self, states: np.ndarray) -> np.ndarray:
        """Sensor data ``(B, nsensordata)`` at the given states (one throw-away physics step)."""
        zeros = np.zeros((len(states), self.model.nu))
        return self.step(states, zeros, 1)[1]


@dataclass(frozen=True)
class EpisodeResult:
    """The outcome of :func:`run_episodes`.

    Attributes:
        fitness: ``(B,)`` the sum of the unmasked rewards.
        descriptor: ``(B, d)`` the state descriptor of the last unmasked step, or its mean over
            the unmasked steps.
    """

    fitness: np.ndarray
    descriptor: np.ndarray


def run_episodes(
    simulator: BatchSimulator,
    states: np.ndarray,
    *,
    episode_length: int,
    substeps: int,
    controller: Callable[[int, np.ndarray, np.ndarray], np.ndarray],
    reward_fn: Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray],
    done_fn: Callable[[np.ndarray], np.ndarray],
    descriptor_fn: Callable[[np.ndarray, np.ndarray], np.ndarray],
    average_descriptor: bool = False,
) -> EpisodeResult:
    """Closed- or open-loop episodes of a batch, one control step at a time.

    Args:
        simulator: The batch simulator.
        states: ``(B, state_size)`` initial states.
        episode_length: Control steps.
        substeps: Physics steps per control step.
        controller: ``(step, states (n, S), rows (n,)) -> controls (n, nu)`` for the rows
            ``rows`` of the batch that are still running. ``rows`` is the same array object
            from one step to the next until a row stops, so a controller may cache by it.
        reward_fn: ``(states_before, states_after, controls) -> (n,)`` per-step rewards.
        done_fn: ``states_after -> (n,)`` booleans: the episode terminates at this step.
        descriptor_fn: ``(states (n, S), sensors (n, m)) -> (n, d)`` the state descriptor;
            the sensors are those of each control step's last physics step (see
            :meth:`BatchSimulator.step`).
        average_descriptor: Average the state descriptor over the unmasked steps (zero if none)
            instead of keeping the last unmasked one.

    Returns:
        The fitness and descriptors; both are NaN for an individual whose state turned NaN or
        infinite, or whose controller returned a non-finite control, at any step.
    """
    current = np.array(states, np.float64)  # the running rows' states (the caller's are kept)
    batch = len(current)
    rows = np.arange(batch)  # the batch rows of ``current``; a new array only when rows stop
    blew_up = np.zeros(batch, dtype=bool)
    last = np.array(descriptor_fn(current, simulator.sensors(current)), np.float64)
    # per running row, in the order of ``rows``; written into the batch's arrays as rows stop
    running = [np.zeros(batch), last.copy(), np.zeros_like(last), np.zeros(batch)]
    outcome = [np.zeros(batch), last, np.zeros_like(last), np.zeros(batch)]

    def add(values, where=slice(None)):  # this step's reward and descriptor for the kept rows
        reward, descriptor = values
        running[0][where] += reward[where]
        running[1][where] = descriptor[where]
        running[2][where] += descriptor[where]
        running[3][where] += 1

    def stop(which):  # rows that no longer run: their totals into the batch's arrays
        for total, part in zip(outcome, running, strict=True):
            total[rows[which]] = part[which]

    for step in range(episode_length):
        # only the running episodes are simulated and scored: a terminated or blown-up one is
        # masked from here on anyway, so its state is frozen (the Brax backend steps it, masked)
        if not len(rows):
            break
        controls = np.asarray(controller(step, current, rows), np.float64)
        # MuJoCo replaces a non-finite control by zero (with a warning); on Brax it makes the
        # state NaN: here, as there, the individual is invalid (and is stepped with zeros)
        finite_controls = np.isfinite(controls).all(axis=1)
        if not finite_controls.all():
            controls = np.where(finite_controls[:, None], controls, 0.0)
        after, sensors = simulator.step(current, controls, substeps)
        finite = np.isfinite(after).all(axis=1) & finite_controls
        keeps = finite & ~done_fn(after).astype(bool)
        values = reward_fn(current, after, controls), descriptor_fn(after, sensors)
        if keeps.all():  # the usual step: nobody stops, nothing to gather or scatter
            add(values)
            current = after
            continue
        add(values, keeps)
        blew_up[rows[~finite]] = True
        stop(~keeps)
        rows, current = rows[keeps], after[keeps]
        running = [part[keeps] for part in running]
    stop(np.ones(len(rows), dtype=bool))
    total, last, summed, count = outcome
    # as on the Brax backend, a state that ever turns NaN or inf makes the individual invalid
    total = np.where(blew_up, np.nan, total)
    descriptor = summed / np.maximum(count, 1.0)[:, None] if average_descriptor else last
    return EpisodeResult(total, np.where(blew_up[:, None], np.nan, descriptor))
