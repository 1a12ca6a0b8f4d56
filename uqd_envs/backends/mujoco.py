"""The MuJoCo backend: batched host-side episodes on MuJoCo C, with no JAX compilation.

The batch advances one control step at a time: a :class:`mujoco.batch.Batch` holds every
individual's simulation and steps the running ones ``substeps`` physics steps on a pool of
threads that includes the calling one (with the GIL released), and the controller (a batched
numpy MLP, or the Hexapod's target table) computes the next controls of the whole batch
between two calls. There is never a Python call per individual per step. Individuals whose
episode has terminated are no longer simulated (their later steps are masked anyway). The
per-step rewards and descriptors are computed for many buffered steps at once, since numpy's
per-call cost would otherwise outweigh the work on small batches.

Each simulation runs as one ``MjData`` stepped by ``mj_step`` would: MuJoCo's batch is
bit-identical to such a loop at any thread count, so the Gymnasium environments, which step
their one simulation with the same :class:`BatchSimulator`, reproduce the backend exactly.

Conventions shared with the Brax backend (:mod:`uqd_envs.backends.brax`): the fitness is the sum
of the per-step rewards of the steps before the first termination, every later step is masked,
and a state descriptor is read at (or averaged over) the unmasked steps.

Solver: the models keep Brax's integration settings for the MJX pipeline (timestep, solver,
integrator, disabled features), but MuJoCo's default iteration limits (100 solver iterations,
50 line-search steps), so each physics step reaches a converged constraint solution; MuJoCo's
automatic reset on a diverging state is disabled, so a blow-up shows as NaN and the task scores
it as invalid. (MuJoCo still reports it: a warning on stderr, appended to ``MUJOCO_LOG.TXT`` in
the working directory.)
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import mujoco.batch
import numpy as np

from uqd_envs import validation
from uqd_envs.backends._episode_scores import EpisodeScores

__all__ = [
    "BatchSimulator",
    "EpisodeResult",
    "configure_model",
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


# the components of the full physics state, in the order of mjSTATE_INTEGRATION: the first
# columns of a batch's state rows when the model has no plugin or plastic state
_LEADING_STATE = (
    mujoco.mjtState.mjSTATE_TIME
    | mujoco.mjtState.mjSTATE_QPOS
    | mujoco.mjtState.mjSTATE_QVEL
    | mujoco.mjtState.mjSTATE_ACT
    | mujoco.mjtState.mjSTATE_HISTORY
)


SENSORS_ON_THE_CALLING_THREAD = 16
"""Up to this many rows, :meth:`BatchSimulator.sensors` runs on the calling thread.

Measured on the Walker (64 simulations, 2 threads), the sensors of 3 reset rows: 50-130 us through
the batch's forward pass between steps (12-40 us when it runs back to back), about 6 us through
one ``MjData``; about 25 us less per vector step in all.
"""


class BatchSimulator:
    """Many simulations of one model, stepped together on a pool of threads.

    A thin layer over :class:`mujoco.batch.Batch`: :meth:`load` starts a batch of simulations
    from full physics states, and :meth:`step` advances all of them, or the rows given, under
    controls held for ``substeps`` physics steps, returning their new states and sensors.
    States are MuJoCo's full physics states (``mjSTATE_FULLPHYSICS``: time, ``qpos``, ``qvel``,
    ...); everything else a simulation carries from one step to the next (the solver's warm
    start, applied forces) is kept in the batch, as in an ``MjData``.

    Args:
        model: A compiled MuJoCo model (see :func:`configure_model`), without plugin or plastic
            state.
        threads: Threads, the calling one included; ``None`` uses every CPU. One thread steps on
            the calling thread.

    A simulator is not thread-safe: use one per Python thread.
    """

    def __init__(self, model: mujoco.MjModel, threads: int | None = None) -> None:
        if threads is None:
            threads = os.cpu_count() or 1
        if isinstance(threads, bool) or not isinstance(threads, int) or threads < 1:
            raise ValueError(f"threads must be a positive int, got {threads!r}")
        self.model = model
        self.threads = threads
        full = mujoco.mjtState.mjSTATE_FULLPHYSICS
        self.state_size = mujoco.mj_stateSize(model, full)
        leading = mujoco.mj_stateSize(model, _LEADING_STATE)
        if leading != self.state_size:
            raise ValueError(
                "model must have no plugin or plastic state: its full physics state holds "
                f"{self.state_size - leading} values beyond time, qpos, qvel, act and history"
            )
        self.qpos, self.qvel = state_slices(model)
        data = mujoco.MjData(model)  # the reset state, which initial states start from
        self._reset_state = np.empty(self.state_size)
        mujoco.mj_getState(model, data, self._reset_state, full)
        # the forward stages that sensors() runs: up to the last one a sensor needs
        stages = [int(mujoco.mjtStage.mjSTAGE_POS), *map(int, model.sensor_needstage)]
        self._sensor_stage = max(stages)
        self._sensor_data: mujoco.MjData | None = None  # (see _sensors_here)
        self._sensor_stage_functions = {
            int(mujoco.mjtStage.mjSTAGE_POS): (mujoco.mj_fwdPosition, mujoco.mj_sensorPos),
            int(mujoco.mjtStage.mjSTAGE_VEL): (
                mujoco.mj_fwdPosition,
                mujoco.mj_sensorPos,
                mujoco.mj_fwdVelocity,
                mujoco.mj_sensorVel,
            ),
            int(mujoco.mjtStage.mjSTAGE_ACC): (mujoco.mj_forward,),
        }[self._sensor_stage]
        self._batch: mujoco.batch.Batch | None = None
        self._ctrl = self._sensordata = None  # live views of the batch's controls and sensors

    def close(self) -> None:
        """Frees the loaded batch and its threads."""
        self._batch = self._ctrl = self._sensordata = None  # the views keep the batch alive
        self._sensor_data = None

    @property
    def size(self) -> int:
        """The number of simulations loaded (0 before :meth:`load`)."""
        return 0 if self._batch is None else self._batch.nsim

    def initial_states(self, qpos: np.ndarray, qvel: np.ndarray) -> np.ndarray:
        """Full physics states ``(B, state_size)`` from ``qpos (B, nq)`` and ``qvel (B, nv)``.

        Everything else in the state (time, actuator activations, ...) is the model's reset
        value, as after ``mj_resetData``.
        """
        qpos, qvel = np.asarray(qpos, np.float64), np.asarray(qvel, np.float64)
        batch = len(qpos)
        if qpos.shape != (batch, self.model.nq) or qvel.shape != (batch, self.model.nv):
            raise ValueError(
                f"qpos must be (B, {self.model.nq}) and qvel (B, {self.model.nv}); got "
                f"{qpos.shape} and {qvel.shape}"
            )
        states = np.empty((batch, self.state_size))
        states[:] = self._reset_state
        states[:, self.qpos] = qpos
        states[:, self.qvel] = qvel
        return states

    def load(self, states: np.ndarray, rows: np.ndarray | None = None) -> None:
        """Starts simulations from full physics states ``(n, state_size)``.

        Each starts as an ``MjData`` after ``mj_resetData`` and ``mj_setState``: no controls,
        no applied forces, a zero warm start.

        Args:
            states: The states.
            rows: ``None`` loads a new batch of ``n`` simulations; ``(n,)`` sorted, distinct
                int32 indices restart those simulations of the loaded batch.
        """
        states = np.asarray(states, np.float64)
        count = len(states) if rows is None else len(rows)
        if states.shape != (count, self.state_size) or count == 0:
            raise ValueError(
                f"states must be (B, {self.state_size}) with B >= 1 (one per row), got shape "
                f"{states.shape}"
            )
        if rows is None and self.size != count:  # a batch of the last size is reused
            self._batch = mujoco.batch.Batch(self.model, nsim=count, nthread=self.threads)
            self._ctrl = self._batch.bind("ctrl")
            self._sensordata = self._batch.bind("sensordata")
            # a simulation is its state row: writing a reset row is mj_resetData, without
            # running it for every simulation of every load
            self._batch.reset([0], stage=mujoco.mjtStage.mjSTAGE_NONE)
            self._reset_row = self._batch.state[0].copy()
        if self._batch is None:
            raise RuntimeError("load() a batch before restarting rows of it")
        state = self._batch.state
        if rows is None:
            state[:] = self._reset_row
            state[:, : self.state_size] = states
        else:
            state[rows] = self._reset_row
            state[rows, : self.state_size] = states

    def step(
        self, controls: np.ndarray, substeps: int, rows: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray]:
        """Advances the loaded simulations ``substeps`` physics steps under constant controls.

        Args:
            controls: ``(n, nu)`` controls held for the whole control step.
            substeps: Physics steps.
            rows: ``(n,)`` sorted, distinct int32 indices of the simulations to step; ``None``
                steps all of them. The others keep their state.

        Returns:
            The ``n`` new states ``(n, state_size)`` and the sensor data ``(n, nsensordata)``
            of the last physics step. As MuJoCo's ``xpos`` and contacts after ``mj_step`` (and
            Brax's link poses on the ``mjx`` pipeline), sensors are evaluated at the start of
            that physics step, before its integration.
        """
        if self._batch is None:
            raise RuntimeError("load() the simulations before step()")
        count = self.size if rows is None else len(rows)
        if np.shape(controls) != (count, self.model.nu):
            raise ValueError(
                f"controls must be ({count}, {self.model.nu}), got {np.shape(controls)}"
            )
        if rows is None:
            self._ctrl[:] = controls
        else:
            self._ctrl[rows] = controls
        self._batch.step(rows, nstep=substeps)
        return self._rows(rows)

    def sensors(self, rows: np.ndarray | None = None) -> np.ndarray:
        """Sensor data ``(n, nsensordata)`` at the current states of the rows (all by default).

        Computed by MuJoCo's forward stages up to the last one the model's sensors need
        (``sensor_needstage``: the position stage for position sensors, the whole of
        ``mj_forward`` for acceleration ones), which leave the simulations' states (warm start
        included) as they were.
        """
        if self._batch is None:
            raise RuntimeError("load() the simulations before sensors()")
        if rows is not None and len(rows) <= SENSORS_ON_THE_CALLING_THREAD:
            return self._sensors_here(rows)
        self._batch.forward(rows, stage=self._sensor_stage)
        return self._sensordata.copy() if rows is None else self._sensordata[rows]

    def _sensors_here(self, rows: np.ndarray) -> np.ndarray:
        """:meth:`sensors` of a few rows on this thread, through one ``MjData``.

        The same stages on the same states as the batch's forward pass, so the same values, without
        waking its thread pool for a handful of simulations (a vector environment's resets).
        """
        model = self.model
        if self._sensor_data is None:
            self._sensor_data = mujoco.MjData(model)
        data, state = self._sensor_data, self._batch.state
        full = mujoco.mjtState.mjSTATE_FULLPHYSICS
        sensors = np.empty((len(rows), model.nsensordata))
        for j, row in enumerate(rows):
            mujoco.mj_setState(model, data, state[row, : self.state_size], full)
            for stage in self._sensor_stage_functions:
                stage(model, data)
            sensors[j] = data.sensordata
        return sensors

    def _rows(self, rows) -> tuple[np.ndarray, np.ndarray]:
        """Copies of the rows' states and sensors (all rows for ``None``)."""
        if rows is None:
            return self._batch.state[:, : self.state_size].copy(), self._sensordata.copy()
        return self._batch.state[rows, : self.state_size], self._sensordata[rows]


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


# buffered steps' rows scored at once: bounds the buffer's memory (a Walker row holds its
# states before and after, controls and sensors: ~0.4 KB, so ~7 MB in all)
SCORE_EVERY_ROWS = 16384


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
        simulator: The batch simulator; the episodes replace whatever it had loaded.
        states: ``(B, state_size)`` initial states.
        episode_length: Control steps.
        substeps: Physics steps per control step.
        controller: ``(step, states (n, S), rows (n,)) -> controls (n, nu)`` for the rows
            ``rows`` (int32) of the batch that are still running. ``rows`` is the same array object
            from one step to the next until a row stops, so a controller may cache by it.
        reward_fn: ``(states_before, states_after, controls) -> (n,)`` per-step rewards.
        done_fn: ``states_after -> (n,)`` booleans: the episode terminates at this step.
        descriptor_fn: ``(states (n, S), sensors (n, m)) -> (n, d)`` the state descriptor;
            the sensors are those of each control step's last physics step (see
            :meth:`BatchSimulator.step`).
        average_descriptor: Average the state descriptor over the unmasked steps (zero if none)
            instead of keeping the last unmasked one.

    The three scoring functions must be row-wise (each output row depends on its input rows
    only): ``done_fn`` runs at every step, but ``reward_fn`` and ``descriptor_fn`` run on many
    steps' rows at once (see ``SCORE_EVERY_ROWS``).

    Returns:
        The fitness and descriptors; both are NaN for an individual whose state turned NaN or
        infinite, or whose controller returned a non-finite control, at any step.
    """
    current = np.array(states, np.float64)  # the running rows' states (the caller's are kept)
    batch = len(current)
    if current.ndim != 2 or batch == 0:
        raise ValueError(f"states must be (B, state_size) with B >= 1, got shape {current.shape}")
    episode_length = validation.check_int("episode_length", episode_length)
    simulator.load(current)
    initial = current  # for the episodes that end at once
    rows = np.arange(batch, dtype=np.int32)  # the running simulations; a new array when one stops
    blew_up = np.zeros(batch, dtype=bool)
    scores = EpisodeScores(
        batch, reward_fn, descriptor_fn, average_descriptor, score_every=SCORE_EVERY_ROWS
    )
    nu = simulator.model.nu
    for step in range(episode_length):
        # only the running episodes are simulated and scored: a terminated or blown-up one is
        # masked from here on anyway, so its state is frozen (the Brax backend steps it, masked)
        if not len(rows):
            break
        controls, finite_controls = _controls(controller, step, current, rows, nu)
        # while every simulation runs (rows only shrink), the simulator steps them all
        after, sensors = simulator.step(controls, substeps, None if len(rows) == batch else rows)
        done = np.asarray(done_fn(after), bool)
        if done.shape != rows.shape:
            raise ValueError(f"done_fn must return ({len(rows)},), got {done.shape}")
        if finite_controls is None and math.isfinite(after.sum()) and not done.any():
            # the usual step: nobody stops, nothing to gather
            scores.add(rows, current, after, controls, sensors)
            current = after
            continue
        keeps = _running_after(after, done, finite_controls, rows, blew_up)
        before, rows, current = current[keeps], rows[keeps], after[keeps]
        scores.add(rows, before, current, controls[keeps], sensors[keeps])
    return _result(simulator, scores, initial, blew_up, descriptor_fn, average_descriptor)


def _controls(controller, step: int, current, rows, nu: int):
    """The controller's ``(n, nu)`` controls of the running rows, and which were finite.

    MuJoCo replaces a non-finite control by zero (with a warning); on Brax it makes the state
    NaN: here, as there, the individual is invalid (and is stepped with zeros). The second value
    is ``None`` when every control is finite (the usual case, checked by one reduction: a sum is
    finite only if every term is), else the rows' ``(n,)`` finiteness.
    """
    controls = np.asarray(controller(step, current, rows))
    if controls.shape != (len(rows), nu):
        raise ValueError(f"the controller must return ({len(rows)}, {nu}), got {controls.shape}")
    finite_controls = None
    if not math.isfinite(controls.sum()):
        finite_controls = np.isfinite(controls).all(axis=1)
        controls = np.where(finite_controls[:, None], controls, 0.0)
    return controls, finite_controls


def _running_after(after, done, finite_controls, rows, blew_up: np.ndarray) -> np.ndarray:
    """Which of the stepped rows go on after a step in which some may stop: bool ``(n,)``.

    A row stops where its episode terminates (that step is masked, as on the Brax backend) or
    its state or control is not finite; the latter rows are marked in ``blew_up (B,)``.
    """
    finite = np.isfinite(after).all(axis=1)
    if finite_controls is not None:
        finite &= finite_controls
    blew_up[rows[~finite]] = True
    return finite & ~done


def _result(
    simulator: BatchSimulator,
    scores: EpisodeScores,
    initial: np.ndarray,
    blew_up: np.ndarray,
    descriptor_fn,
    average_descriptor: bool,
) -> EpisodeResult:
    """The episodes' outcome once they have all stopped (see :func:`run_episodes`)."""
    scores.score()
    # the last descriptor of an episode that ended at once (no step counted) is its initial
    # state's; an average over no step is zero and needs none
    unscored = np.flatnonzero(~scores.scored)
    if len(unscored) and not average_descriptor:
        unscored, states0 = unscored.astype(np.int32), initial[unscored]
        simulator.load(states0, unscored)  # back to their initial states
        scores.set_descriptor(unscored, descriptor_fn(states0, simulator.sensors(unscored)))
    # as on the Brax backend, a state that ever turns NaN or inf makes the individual invalid
    total = np.where(blew_up, np.nan, scores.total)
    return EpisodeResult(total, np.where(blew_up[:, None], np.nan, scores.descriptor()))
