"""Physics-task throughput on the Brax backend, side by side with QDax where it is installed.

Figures (whole seconds and rates, never asserted):

* Episodes per second of ``task.evaluate`` (keys already split) for the Hexapod, the Walker and
  the Ant, on each Brax pipeline the task supports, at batch 64, 256 and 1024 (``--batches``),
  and the compile time (the first call minus a warm call).
* QDax's ``walker2d_uni`` and ``ant_omni`` scoring functions (``create_brax_scoring_fn`` with
  per-individual reset noise, the same MLPs, episode length and pipeline) under ``jax.jit``.
  QDax 0.5.0 calls ``jnp.clip(a_min=..., a_max=...)`` in its position wrapper, which current jax
  refuses; this script patches that call inside its own process only.

Both sides are compiled first, then timed in alternation (``--repeats`` rounds of one call each),
so a slow phase of the machine falls on both alike. Rates are from the median times; the
speed-up is the median over rounds of the per-round ratio (QDax's time / ours).

Devices: ``--cpu-devices N`` makes JAX's CPU backend N devices (``uqd_envs.sharding``), over
which our ``task.evaluate`` shards its batch; QDax's scoring function is then timed twice: as it
runs by default (on one device) and with its policy parameters sharded by hand over the same
devices ("QDax sharded"), so that the table separates what sharding gives from what the code
gives. The ``mjx`` and ``generalized`` pipelines are not sharded over CPU devices (two CPU devices
stall on their batched LAPACK calls with jaxlib 0.10.2: see ``uqd_envs.sharding``), so there
both sides run on one device and "QDax sharded" is not timed.

Every episode runs its full length here: the benchmark uses random policies, which fall early,
and our rollout, like QDax's, keeps stepping masked states to the end of the scan.

Usage::

    python benchmarks/bench_physics.py [--out benchmarks/results] [--episode-length 100]
        [--batches 64 256 1024] [--pipelines spring mjx positional generalized]
        [--cpu-devices 1] [--quick]

Writes ``bench_physics.json`` and ``bench_physics.md`` into ``--out``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import machine, time_interleaved, write_results

import uqd_envs
from uqd_envs.backends.brax import shards_on_cpu
from uqd_envs.tasks.hexapod import HEXAPOD_PIPELINES

TASKS = {"hexapod-v0": HEXAPOD_PIPELINES, "walker-v0": None, "ant-v0": None}
QDAX_NAMES = {"walker-v0": "walker2d_uni", "ant-v0": "ant_omni"}


def ours_fn(task_id: str, pipeline: str, batch: int, episode_length: int):
    """A call of our ``task.evaluate`` on a batch of initial policies."""
    task = uqd_envs.make(task_id, episode_length=episode_length, pipeline=pipeline)
    params = task.init_params(jax.random.key(0), batch)
    keys = jax.random.split(jax.random.key(1), batch)
    return lambda: task.evaluate(params, keys)


def _patch_qdax_clip() -> None:
    """QDax 0.5.0 passes ``a_min``/``a_max`` to ``jnp.clip``; current jax wants ``min``/``max``."""
    import types

    from qdax.tasks.brax.v2.wrappers import locomotion_wrappers

    def clip(x, a_min=None, a_max=None, **kwargs):
        return jnp.clip(x, kwargs.pop("min", a_min), kwargs.pop("max", a_max), **kwargs)

    shim = types.ModuleType("jnp_with_old_clip")
    shim.__dict__.update({k: getattr(jnp, k) for k in dir(jnp) if not k.startswith("__")})
    shim.clip = clip
    locomotion_wrappers.jnp = shim


def qdax_fn(task_id: str, pipeline: str, batch: int, episode_length: int, shard: bool = False):
    """A call of QDax's jitted scoring function for the same task, batch and episode length.

    ``shard``: place the policy parameters over the local devices along the batch, so that
    ``jit`` partitions QDax's rollout as ``task.evaluate`` partitions ours.
    """
    import qdax.tasks.brax.v2 as environments
    from qdax.core.neuroevolution.networks.networks import MLP
    from qdax.tasks.brax.v2.env_creators import create_brax_scoring_fn

    _patch_qdax_clip()
    name = QDAX_NAMES[task_id]
    env = environments.create(name, episode_length=episode_length, backend=pipeline)
    policy = MLP(
        layer_sizes=(8, env.action_size),
        kernel_init=jax.nn.initializers.lecun_uniform(),
        final_activation=jnp.tanh,
    )
    init_keys = jax.random.split(jax.random.key(0), batch)
    params = jax.vmap(policy.init)(init_keys, jnp.zeros((batch, env.observation_size)))
    scoring = create_brax_scoring_fn(
        env,
        policy,
        environments.descriptor_extractor[name],
        jax.random.key(2),
        episode_length=episode_length,
        deterministic=False,
    )
    scoring = jax.jit(scoring)
    key = jax.random.key(1)
    placement = uqd_envs.sharding.batch_sharding(batch)
    if shard and placement is not None:
        params = jax.device_put(params, placement)
    return lambda: scoring(params, key)[:2]


HEADERS = [
    "task",
    "pipeline",
    "batch",
    "uqd episodes/s",
    "uqd env-steps/s",
    "uqd compile s",
    "QDax episodes/s",
    "speed-up vs QDax",
    "QDax sharded episodes/s",
    "speed-up vs QDax sharded",
]


def write(args, results, rows) -> dict:
    payload = {"machine": machine(), "settings": vars(args) | {"out": str(args.out)}}
    payload["results"] = results
    paths = write_results(args.out, args.name, payload, HEADERS, rows)
    print("wrote", *paths, flush=True)
    return payload


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--episode-length", type=int, default=100)
    parser.add_argument("--batches", type=int, nargs="+", default=[64, 256, 1024])
    parser.add_argument(
        "--pipelines", nargs="+", default=["spring", "mjx", "positional", "generalized"]
    )
    parser.add_argument("--tasks", nargs="+", choices=list(TASKS), default=None)
    parser.add_argument(
        "--repeats", type=int, default=5, help="warm rounds; ours and QDax's alternate"
    )
    parser.add_argument("--no-qdax", action="store_true", help="skip the QDax side")
    parser.add_argument(
        "--qdax-pipelines",
        nargs="+",
        default=None,
        help="pipelines to time QDax on (default: all of --pipelines)",
    )
    parser.add_argument(
        "--cpu-devices", type=int, default=1, help="JAX CPU devices (uqd_envs.sharding)"
    )
    parser.add_argument("--quick", action="store_true", help="tiny settings (smoke test)")
    parser.add_argument("--name", default="bench_physics", help="output file name (no suffix)")
    args = parser.parse_args(argv)
    devices = uqd_envs.sharding.use_cpu_cores(args.cpu_devices)
    if args.quick:  # (the sizes of the tests' runs on every task: batches of 16, 10 steps)
        args.episode_length, args.batches, args.repeats = 10, [16], 1
        args.pipelines = ["spring"]
        args.tasks = args.tasks or ["hexapod-v0", "walker-v0"]
    args.tasks = args.tasks or list(TASKS)
    try:
        import qdax  # noqa: F401

        have_qdax = not args.no_qdax
    except ImportError:
        have_qdax = False

    results, rows = [], []
    for task_id in args.tasks:
        supported = TASKS[task_id]
        for pipeline in args.pipelines:
            if supported is not None and pipeline not in supported:
                continue
            for batch in args.batches:
                started = time.perf_counter()
                fns = {"uqd": ours_fn(task_id, pipeline, batch, args.episode_length)}
                # the LAPACK pipelines do not shard over CPU devices (uqd_envs.sharding)
                shards = shards_on_cpu(pipeline)
                qdax_pipelines = args.qdax_pipelines or args.pipelines
                if have_qdax and task_id in QDAX_NAMES and pipeline in qdax_pipelines:
                    fns["qdax"] = qdax_fn(task_id, pipeline, batch, args.episode_length)
                    if devices > 1 and shards:
                        fns["qdax_sharded"] = qdax_fn(
                            task_id, pipeline, batch, args.episode_length, shard=True
                        )
                timings = time_interleaved(fns, repeats=args.repeats)
                ours = timings["uqd"]
                record = {
                    "task": task_id,
                    "pipeline": pipeline,
                    "batch": batch,
                    "episode_length": args.episode_length,
                    "cpu_devices": devices,
                    "uqd_devices": devices if shards else 1,
                    "uqd": ours,
                    "uqd_episodes_per_s": batch / ours["median_s"],
                    "uqd_compile_s": ours["first_s"] - ours["median_s"],
                }
                cells = []
                for side in ("qdax", "qdax_sharded"):
                    theirs = record[side] = timings.get(side)
                    if theirs is None:
                        cells += ["-", "-"]
                        continue
                    record[f"{side}_episodes_per_s"] = batch / theirs["median_s"]
                    # paired within each round, so that the machine's drift cancels out
                    speedup = "speedup" if side == "qdax" else f"{side}_speedup"
                    record[speedup] = statistics.median(
                        t / o for t, o in zip(theirs["times"], ours["times"], strict=True)
                    )
                    cells += [f"{record[f'{side}_episodes_per_s']:.1f}", f"{record[speedup]:.2f}x"]
                results.append(record)
                rows.append(
                    [
                        task_id,
                        pipeline,
                        batch,
                        f"{record['uqd_episodes_per_s']:.1f}",
                        f"{record['uqd_episodes_per_s'] * args.episode_length / 1000:.1f}k",
                        f"{record['uqd_compile_s']:.1f}",
                        *cells,
                    ]
                )
                print(" | ".join(map(str, rows[-1])), f"({time.perf_counter() - started:.0f} s)")
                write(args, results, rows)  # after every figure: a killed run keeps its figures
    payload = write(args, results, rows)
    return payload


if __name__ == "__main__":
    main()
