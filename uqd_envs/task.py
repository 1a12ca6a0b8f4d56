"""The task protocol: :class:`Task`, a declared spec plus a batched, pure ``evaluate``.

``task.evaluate(params, keys) -> (fitness, descriptor)``:

* ``params``: float32 ``(B, G)`` flat genotypes;
* ``keys``: one PRNG key per individual, typed ``(B,)`` or raw uint32 ``(B, 2)``;
* ``fitness``: float32 ``(B,)``, maximised; ``descriptor``: float32 ``(B, d)``.

``keys[i]`` alone fixes every random draw of individual ``i``: the parameter-noise, simulation
and outcome-noise keys are ``fold_in(keys[i], 0)``, ``fold_in(keys[i], 1)`` and
``fold_in(keys[i], 2)`` (each derived only when the task needs it; ``keys[i]`` itself never
draws). The same ``(params[i], keys[i])`` therefore gives the same sample whatever the batch
around it: bit for bit, except on the Brax physics tasks, whose float32 rounding XLA compiles
differently by batch size (within ``spec.batch_invariance_rtol``/``atol`` on short episodes;
docs/methodology.md: Batch invariance).

**Staged evaluation.** A task with a simulated episode (and a host-simulated task) evaluates in
three compiled stages (:meth:`Task.simulation_inputs`, :attr:`Task.simulate_stage`,
:meth:`Task.apply_outcome_noise`) around one simulation program per batch size that every caller
shares; any other task as one fused program (see :mod:`uqd_envs.evaluation`).

**Genotypes outside the bounds.** Every evaluation clips each gene to ``spec.genotype_bounds``
first, on every task and backend: the genotype outside the bounds evaluates exactly as the
clipped one (the noise models, the simulation and the outcome noise all see the clipped genes).
Variation operators (Gaussian mutation, iso+line) may step beyond the bounds, and the
algorithms do not clip, so a refusal would end their runs; left unclipped, a policy's genes of
``1e30`` overflowed a physics simulation (whose backends then disagreed). A genotype inside the
bounds is unchanged, bit for bit. Parameter noise acts on the clipped genotype and may take it
beyond the bounds, as it may an interior one.

**Invalid simulations.** An individual whose simulated (or noisy) fitness or descriptor is NaN or
infinite gets fitness ``-inf`` and the centre of the descriptor box as its descriptor. Archives
treat ``-inf`` as "dead" and never insert it; the other individuals of the batch are unaffected.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from types import MappingProxyType
from typing import Any

import jax
import jax.numpy as jnp

from uqd_envs import evaluation, sharding, validation
from uqd_envs.outcomes import GroundTruth, checked_outcome
from uqd_envs.spec import TaskSpec
from uqd_envs.streams import OUTCOME_STREAM, PARAMS_STREAM, SIMULATION_STREAM, subkeys

__all__ = [
    "GroundTruth",
    "Task",
    "SimulateFn",
    "InitFn",
    "subkeys",
    "PARAMS_STREAM",
    "SIMULATION_STREAM",
    "OUTCOME_STREAM",
]

SimulateFn = Callable[[jax.Array, jax.Array | None], tuple[jax.Array, jax.Array]]
"""``(params (B, G), keys (B,) or None) -> (fitness (B,), descriptor (B, d))``, noiseless."""

InitFn = Callable[[jax.Array, int], jax.Array]
"""``(key, n) -> (n, G)`` initial genotypes."""


def _remade_task(task_id: str, overrides: dict[str, Any], spec: TaskSpec) -> Task:
    """The unpickled :class:`Task`: ``uqd_envs.make(task_id, **overrides)``, of spec ``spec``."""
    from uqd_envs import default_registry

    try:
        task = default_registry.make(task_id, **overrides)
    except ValueError as error:
        raise ValueError(
            f"cannot unpickle task {task_id!r}: {error} (a task registered at runtime must be "
            "registered in the process that unpickles it too)"
        ) from None
    if task.spec != spec:
        raise ValueError(
            f"cannot unpickle task {task_id!r}: this process's registry makes it with "
            "another spec (another version of the package or plugin?)"
        )
    return task


class Task:
    """An uncertain QD task: a :class:`TaskSpec` and its batched evaluation.

    Tasks are made by :func:`uqd_envs.make`; construct one directly only to wrap a new simulator.

    Args:
        spec: The declared metadata.
        simulate: The noiseless, batched simulator ``(params (B, G), keys (B,)) -> (fitness (B,),
            descriptor (B, d))``. ``keys`` are the per-individual simulation keys, or ``None``
            when ``spec.deterministic_simulation`` (the simulator must then ignore them). It must
            be traceable by JAX when ``spec.jittable``.
        init_fn: Optional ``(key, n) -> (n, G)`` initial-population sampler; by default
            ``spec.init_sampler == "uniform"`` draws uniformly in ``spec.init_bounds``.
        options: The options the task was made with (recorded for provenance).
        shards_on_cpu: Whether a batch may be sharded over several CPU devices (see
            :mod:`uqd_envs.sharding`); ``False`` for simulators that several CPU devices cannot
            run side by side.

    Raises:
        TypeError: If ``spec`` is not a :class:`TaskSpec` or ``simulate`` is not callable.
        ValueError: If the noise model does not fit the spec's sizes, or the spec asks for an
            initial sampler that needs ``init_fn``.
    """

    def __init__(
        self,
        spec: TaskSpec,
        simulate: SimulateFn,
        *,
        init_fn: InitFn | None = None,
        options: Mapping[str, Any] | None = None,
        shards_on_cpu: bool = True,
    ) -> None:
        if not isinstance(spec, TaskSpec):
            raise TypeError(f"spec must be a TaskSpec, got {type(spec).__name__}")
        if not callable(simulate):
            raise TypeError(f"simulate must be callable, got {type(simulate).__name__}")
        spec.noise.validate_for(
            genotype_size=spec.genotype_size, descriptor_size=spec.descriptor_size
        )
        if init_fn is None and spec.init_sampler not in ("uniform", "half-normal"):
            raise ValueError(
                f"spec.init_sampler={spec.init_sampler!r} needs an init_fn; only 'uniform' and "
                "'half-normal' have a default sampler"
            )
        self._spec = spec
        self._simulate = simulate
        self._init_fn = init_fn
        self._options = MappingProxyType(dict(options or {}))
        self._made_as: tuple[str, dict[str, Any]] | None = None  # (id, overrides) of make
        self._num_traces = 0
        self._shards_on_cpu = bool(shards_on_cpu)
        low, high = (jnp.asarray(side, jnp.float32) for side in spec.descriptor_bounds)
        self._descriptor_centre = (low + high) / 2
        self._stages_evaluation = not spec.jittable or spec.episode_length is not None
        self._jitted_evaluate = None
        self._ground_truth = None
        self._simulate_stage = simulate
        if not self._stages_evaluation:
            self._jitted_evaluate = jax.jit(self._traced_evaluate)
        elif spec.jittable:
            self._simulate_stage = jax.jit(self._traced_simulate)
        # the JAX around a staged simulation is compiled too: op by op, the key derivation and
        # the outcome half would cost milliseconds per call
        self._inputs_stage = jax.jit(self.simulation_inputs) if self._stages_evaluation else None
        self._outcome_stage = jax.jit(self.apply_outcome_noise) if self._stages_evaluation else None

    # -- metadata -------------------------------------------------------------------------------

    @property
    def spec(self) -> TaskSpec:
        """The declared metadata of the task."""
        return self._spec

    @property
    def id(self) -> str:
        """The versioned task id."""
        return self._spec.id

    @property
    def options(self) -> Mapping[str, Any]:
        """The (read-only) options the task was made with."""
        return self._options

    @property
    def shards_on_cpu(self) -> bool:
        """Whether a batch is sharded over several CPU devices (see :mod:`uqd_envs.sharding`)."""
        return self._shards_on_cpu

    @property
    def num_traces(self) -> int:
        """How many times the jitted evaluation has been traced (one per input shape).

        For a staged task (see :attr:`stages_evaluation`) this counts the traces of its
        simulation.
        """
        return self._num_traces

    @property
    def stages_evaluation(self) -> bool:
        """Whether :meth:`evaluate` runs in three stages around a shared simulation program.

        True for tasks with a simulated episode and for host-simulated tasks (see the module
        docstring).
        """
        return self._stages_evaluation

    def __reduce__(self):
        """Pickles as the registry call that makes the task again: its id and options.

        A task holds compiled programs and, on a host backend, live simulators, neither of
        which travels; a worker (a ``multiprocessing`` pool, a Ray task) that unpickles one
        gets ``uqd_envs.make(id, **options)`` of its own process, checked to have the pickled
        spec, and compiles afresh.

        Raises:
            pickle.PicklingError: For a task built by its constructor rather than by
                ``uqd_envs.make``: no other process could make it again.
        """
        import pickle

        if self._made_as is None:
            raise pickle.PicklingError(
                f"{self!r} was built by Task(...), not by uqd_envs.make, so no other process "
                "can make it again: register it (uqd_envs.register, or a plugin) and make it"
            )
        task_id, overrides = self._made_as
        return (_remade_task, (task_id, overrides, self._spec))

    def __repr__(self) -> str:
        options = ", ".join(f"{k}={v!r}" for k, v in self._options.items())
        return f"Task({self.id!r}{', ' + options if options else ''})"

    # -- evaluation -----------------------------------------------------------------------------

    def evaluate(self, params: Any, keys: Any) -> tuple[jax.Array, jax.Array]:
        """Evaluates a batch once, with one key per individual.

        Args:
            params: ``(B, G)`` floating-point genotypes (converted to float32), clipped to
                ``spec.genotype_bounds`` before they are evaluated (see the module docstring).
            keys: ``(B,)`` typed PRNG keys or ``(B, 2)`` raw uint32 key data.

        Returns:
            ``fitness`` float32 ``(B,)`` and ``descriptor`` float32 ``(B, d)``. Invalid
            simulations give fitness ``-inf`` and the box centre (see the module docstring).
            With several local devices the batch is sharded across them (see
            :mod:`uqd_envs.sharding`), and so are the outputs.

        Raises:
            TypeError: If ``params`` is not floating-point or ``keys`` are not PRNG keys.
            ValueError: If ``params`` is not ``(B, G)``, holds NaN or inf (also one that a float64
                gene beyond float32's range becomes), or the number of keys is not ``B``; or
                if the simulator returns outcomes of other shapes than ``(B,)`` and ``(B, d)``.
        """
        params = validation.as_genotypes("params", params, self._spec.genotype_size)
        keys = validation.as_keys("keys", keys, params.shape[0], count_name="params.shape[0]")
        return self._evaluate_checked(params, keys)

    def _evaluate_checked(self, params: jax.Array, keys: jax.Array) -> tuple[jax.Array, jax.Array]:
        """:meth:`evaluate` of inputs already checked (float32 ``(B, G)``, typed ``(B,)`` keys).

        For :mod:`uqd_envs.metrics`, whose per-chunk inputs are built from checked archives: the
        finiteness check would copy every chunk's genotypes to the host.
        """
        if self._spec.jittable:
            params, keys = sharding.shard_batch(params, keys, on_cpu=self._shards_on_cpu)
        if self._jitted_evaluate is not None:
            return self._jitted_evaluate(params, keys)
        simulated, simulation_keys, outcome_keys = self._inputs_stage(params, keys)
        fitness, descriptor = self._simulate_stage(simulated, simulation_keys)
        return self._outcome_stage(outcome_keys, params, fitness, descriptor)

    def compiled_evaluation(self, rows: int, key: Any) -> tuple[Callable, float]:
        """The compiled, masked, keyed evaluation of requests of ``rows`` rows, and its seconds.

        ``evaluate(genotypes (R, G), mask (R,), key) -> (fitness (R,), descriptors (R, d))``, with
        ``key`` split into one key per row and fitness ``-inf`` on padding rows; ``key`` here is
        an example (its shape and dtype). See :func:`uqd_envs.evaluation.compiled_evaluation`.

        Raises:
            TypeError: If ``rows`` is not an integer.
            ValueError: If ``rows`` is negative.
        """
        rows = validation.check_int("rows", rows, minimum=0)
        return evaluation.compiled_evaluation(self, rows, key)

    @property
    def evaluate_fn(self) -> Callable[[jax.Array, jax.Array], tuple[jax.Array, jax.Array]]:
        """The pure evaluation ``(params (B, G), keys (B,)) -> (fitness, descriptor)``.

        It does no input checking, so it can be traced inside ``jit``/``vmap``/``scan`` by
        algorithms and metrics (it clips the genotypes to ``spec.genotype_bounds``, as
        :meth:`evaluate` does). Prefer :meth:`evaluate` everywhere else.
        """
        return self._traced_evaluate

    @property
    def simulate_fn(self) -> SimulateFn:
        """The noiseless batched simulator: no clipping, no noise model, no invalid-value rule."""
        return self._simulate

    @property
    def simulate_stage(self) -> SimulateFn:
        """The simulator as a staged :meth:`evaluate` runs it (see :attr:`stages_evaluation`).

        For a jittable task, :attr:`simulate_fn` jitted once for the task: one compiled program
        per input shape, which every caller of this property shares (compile it ahead with
        ``simulate_stage.lower(...).compile()``, and JAX's calls reuse the program). For a
        host-simulated task, :attr:`simulate_fn` itself.
        """
        return self._simulate_stage

    def _traced_simulate(self, params: jax.Array, keys: jax.Array | None):
        self._num_traces += 1
        return self._simulate(params, keys)

    def _traced_evaluate(self, params: jax.Array, keys: jax.Array) -> tuple[jax.Array, jax.Array]:
        if not self._stages_evaluation:  # counted by the simulation of a staged task
            self._num_traces += 1
        params = self.clip_params(params)
        simulated, simulation_keys, outcome_keys = self.simulation_inputs(params, keys)
        fitness, descriptor = self._simulate(simulated, simulation_keys)
        return self.apply_outcome_noise(outcome_keys, params, fitness, descriptor)

    def simulation_inputs(
        self, params: jax.Array, keys: jax.Array
    ) -> tuple[jax.Array, jax.Array | None, jax.Array | None]:
        """The first half of :meth:`evaluate`: what the simulator is given, and the outcome keys.

        Pure and traceable: the first of the three stages of a staged evaluation
        (``simulation_inputs``, then :attr:`simulate_stage`, then :meth:`apply_outcome_noise`).

        Args:
            params: ``(B, G)`` genotypes, clipped here to ``spec.genotype_bounds`` (see the
                module docstring).
            keys: ``(B,)`` typed keys, one per individual.

        Returns:
            The simulated genotypes ``(B, G)``: the clipped ones, perturbed when the noise model
            perturbs parameters, the simulation keys ``(B,)`` and the outcome keys ``(B,)``; each
            key array is ``None`` where the spec draws nothing from it (deterministic simulation,
            deterministic outcome noise).
        """
        noise = self._spec.noise
        simulated = params = self.clip_params(params)
        if noise.perturbs_params:
            simulated = jax.vmap(noise.perturb_params)(subkeys(keys, PARAMS_STREAM), params)
        simulation_keys = None
        if not self._spec.deterministic_simulation:
            simulation_keys = subkeys(keys, SIMULATION_STREAM)
        outcome_keys = None if noise.is_deterministic else subkeys(keys, OUTCOME_STREAM)
        return simulated, simulation_keys, outcome_keys

    def apply_outcome_noise(
        self,
        outcome_keys: jax.Array | None,
        params: jax.Array,
        fitness: jax.Array,
        descriptor: jax.Array,
    ) -> tuple[jax.Array, jax.Array]:
        """Applies the declared outcome noise and the invalid-value rule to simulated outcomes.

        This is the second half of :meth:`evaluate`, exposed so that re-evaluation can simulate
        once and redraw only the outcome noise when ``spec.has_outcome_only_noise``.

        Args:
            outcome_keys: ``(B,)`` typed keys, ``subkeys(keys, OUTCOME_STREAM)``; ignored (and
                may be ``None``) when the noise model is deterministic.
            params: ``(B, G)`` unperturbed genotypes (clipped here to ``spec.genotype_bounds``).
            fitness: ``(B,)`` noiseless fitness.
            descriptor: ``(B, d)`` noiseless descriptor.

        Returns:
            The noisy float32 ``(fitness (B,), descriptor (B, d))``.

        Raises:
            ValueError: If ``fitness`` is not ``(B,)`` or ``descriptor`` not ``(B, d)`` (a
                simulator's output of another shape is refused, never broadcast).
        """
        fitness, descriptor = checked_outcome(self._spec, params.shape[0], fitness, descriptor)
        params = self.clip_params(params)
        valid = jnp.isfinite(fitness) & jnp.all(jnp.isfinite(descriptor), axis=-1)
        noise = self._spec.noise
        if not noise.is_deterministic:
            fitness, descriptor = jax.vmap(noise.perturb_outcome)(
                outcome_keys, params, fitness, descriptor
            )
            valid &= jnp.isfinite(fitness) & jnp.all(jnp.isfinite(descriptor), axis=-1)
        fitness = jnp.where(valid, fitness, -jnp.inf).astype(jnp.float32)
        descriptor = jnp.where(valid[:, None], descriptor, self._descriptor_centre)
        return fitness, descriptor.astype(jnp.float32)

    def ground_truth(self, params: Any) -> GroundTruth:
        """The expected outcome of each genotype and its spread, without sampling.

        The simulator's noiseless outcome passed through the noise model's declared mean and
        spread (:meth:`~uqd_envs.noise.NoiseModel.true_outcome`). An invalid simulation gives
        fitness ``-inf``, the box centre and zero spreads, as :meth:`evaluate` does.

        Args:
            params: ``(B, G)`` floating-point genotypes.

        Returns:
            A :class:`GroundTruth` of ``(B,)`` and ``(B, d)`` float32 arrays.

        Raises:
            ValueError: If the task has no ground truth (``spec.has_ground_truth`` is false:
                a stochastic simulation, parameter noise, or a noise model without a declared
                spread), or for the bad inputs :meth:`evaluate` refuses.
        """
        if not self._spec.has_ground_truth:
            raise ValueError(
                f"task {self._spec.id!r} has no ground truth: it needs a deterministic "
                "simulation and outcome noise with a declared mean and spread "
                f"(noise {type(self._spec.noise).__name__}, deterministic_simulation="
                f"{self._spec.deterministic_simulation})"
            )
        params = validation.as_genotypes("params", params, self._spec.genotype_size)
        if self._ground_truth is None:
            self._ground_truth = (
                jax.jit(self._true_outcome) if self._spec.jittable else self._true_outcome
            )
        return GroundTruth(*self._ground_truth(params))

    def _true_outcome(self, params: jax.Array) -> tuple[jax.Array, ...]:
        params = self.clip_params(params)
        fitness, descriptor = checked_outcome(
            self._spec, params.shape[0], *self._simulate(params, None)
        )
        valid = jnp.isfinite(fitness) & jnp.all(jnp.isfinite(descriptor), axis=-1)
        truth = jax.vmap(self._spec.noise.true_outcome)(params, fitness, descriptor)
        fitness, descriptor, fitness_std, descriptor_std = (
            jnp.asarray(x, jnp.float32) for x in truth
        )
        return (
            jnp.where(valid, fitness, -jnp.inf),
            jnp.where(valid[:, None], descriptor, self._descriptor_centre),
            jnp.where(valid, fitness_std, 0.0),
            jnp.where(valid[:, None], descriptor_std, 0.0),
        )

    # -- populations ----------------------------------------------------------------------------

    def init_params(self, key: Any, n: int) -> jax.Array:
        """Draws the initial population declared by ``spec.init_sampler``.

        Args:
            key: A single PRNG key.
            n: Population size.

        Returns:
            float32 ``(n, G)`` genotypes.
        """
        key = validation.as_key("key", key)
        n = validation.check_int("n", n)
        if self._init_fn is not None:
            return jnp.asarray(self._init_fn(key, n), jnp.float32)
        low, high = self._spec.init_bounds
        shape = (n, self._spec.genotype_size)
        if self._spec.init_sampler == "half-normal":
            draws = jnp.abs(self._spec.init_std * jax.random.normal(key, shape, jnp.float32))
            return jnp.clip(draws, low, high)
        return jax.random.uniform(key, shape, jnp.float32, minval=low, maxval=high)

    def random_params(self, key: Any, n: int) -> jax.Array:
        """Draws ``n`` genotypes uniformly in ``spec.genotype_bounds`` (the random emitter).

        Args:
            key: A single PRNG key.
            n: Number of genotypes.

        Returns:
            float32 ``(n, G)`` genotypes.
        """
        key = validation.as_key("key", key)
        n = validation.check_int("n", n)
        low, high = self._spec.genotype_bounds
        return jax.random.uniform(
            key, (n, self._spec.genotype_size), jnp.float32, minval=low, maxval=high
        )

    def clip_params(self, params: jax.Array) -> jax.Array:
        """Clips genotypes to ``spec.genotype_bounds`` (pure, traceable).

        Every evaluation does this first (see the module docstring): ``evaluate(p, k)`` equals
        ``evaluate(clip_params(p), k)``.
        """
        low, high = self._spec.genotype_bounds
        return jnp.clip(params, low, high)
