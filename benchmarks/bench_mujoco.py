"""MuJoCo-backend throughput against a plain Gymnasium loop and raw MuJoCo stepping.

Figures (whole seconds and rates, never asserted), per task (Walker, Ant, Hexapod), batch (64,
256) and thread count (1, 2):

* ``backend``: episodes per second of ``uqd_envs.make(task, backend="mujoco", threads=T)``
  (closed loop: one ``mujoco.batch`` step of the running simulations per control step, on
  ``T`` threads, the batched numpy MLP in between).
* ``raw``: the backend's own batch steps (the same initial states, the same simulations and
  controls at every step, recorded) replayed back to back on a ``mujoco.batch.Batch`` of ``T``
  threads: the same physics work with nothing between the steps but writing the recorded
  controls, the limit of this machine for that work.
* ``gymnasium``: a plain loop over ``gymnasium.make("Uncertain...-v0")`` episodes, one
  ``env.step`` per individual per step (single thread), with the same policies.

The three run in interleaved rounds (one of each per round), and "backend / raw" and "backend /
Gymnasium" are the medians of the per-round ratios, so that the machine's drift falls on all
three alike. Targets of the issue: backend at least 80% of raw, and at least 5x the Gymnasium
loop.

Usage::

    python benchmarks/bench_mujoco.py [--out benchmarks/results] [--episode-length 100]
        [--batches 64 256] [--threads 1 2] [--repeats 10] [--quick]

Writes ``bench_mujoco.json`` and ``bench_mujoco.md`` into ``--out``.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import jax
import mujoco
import mujoco.batch
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import gymnasium
from _common import machine, time_interleaved, write_results

import uqd_envs
from uqd_envs.backends import mujoco as mujoco_backend
from uqd_envs.gymnasium.envs import episode_seeds
from uqd_envs.tasks.ant import ANT_POLICY
from uqd_envs.tasks.hexapod import hexapod_targets
from uqd_envs.tasks.walker import WALKER_POLICY

TASKS = {
    "walker-v0": ("UncertainWalker-v0", WALKER_POLICY),
    "ant-v0": ("UncertainAnt-v0", ANT_POLICY),
    "hexapod-v0": ("UncertainHexapodDeterministic-v0", None),
}


def bench_cell(task_id, batch, threads, length, repeats):
    """Times the backend, the raw replay of its physics and the Gymnasium loop in rounds.

    Each round runs the three once, in turn. The Gymnasium loop runs ``min(batch, 32)``
    episodes (it is slow), the first policies and keys of the batch.

    Returns:
        The three timing records and, per round, the backend's rate over the raw rate and over
        the Gymnasium loop's rate (the paired ratios, robust to the machine's drift).
    """
    env_id, policy = TASKS[task_id]
    task = uqd_envs.make(task_id, episode_length=length, backend="mujoco", threads=threads)
    params = task.init_params(jax.random.key(0), batch)
    keys = jax.random.split(jax.random.key(1), batch)
    gym_batch = min(batch, 32)
    gym = gymnasium_loop(task_id, env_id, policy, gym_batch, length)
    replay = raw_replay(task, params, keys, threads)
    timings = time_interleaved(
        {"backend": lambda: task.evaluate(params, keys), "raw": replay, "gymnasium": gym},
        repeats=repeats,
    )
    rounds = zip(*(timings[name]["times"] for name in ("backend", "raw", "gymnasium")), strict=True)
    of_raw, of_gym = [], []
    for ours, raw, loop in rounds:
        of_raw.append(raw / ours)
        of_gym.append((batch / ours) / (gym_batch / loop))
    return timings, gym_batch, of_raw, of_gym


def raw_replay(task, params, keys, threads):
    """The backend's own physics steps (same states, same controls), to replay back to back.

    The simulator's calls are recorded during one backend evaluation; the replay loads the
    same initial states into a bare ``mujoco.batch.Batch`` and runs the same steps (the same
    simulations, the recorded controls), with no Python between them but the control writes.
    """
    loads: list[np.ndarray] = []
    steps: list[tuple[np.ndarray | None, np.ndarray, int]] = []
    models = []  # the task's own compiled model, replayed as it is
    simulator_class = mujoco_backend.BatchSimulator
    load, step = simulator_class.load, simulator_class.step

    def recording_load(self, states, rows=None):
        models[:] = [self.model]
        if rows is None:
            loads.append(np.array(states, np.float64))
        return load(self, states, rows)

    def recording_step(self, controls, substeps, rows=None):
        copied = None if rows is None else rows.copy()
        steps.append((copied, np.array(controls, np.float64), substeps))
        return step(self, controls, substeps, rows)

    simulator_class.load, simulator_class.step = recording_load, recording_step
    try:
        task.evaluate(params, keys)
    finally:
        simulator_class.load, simulator_class.step = load, step
    (model,) = models
    (states,) = loads  # one episode batch
    batch = mujoco.batch.Batch(model, nsim=len(states), nthread=threads)
    ctrl, size = batch.bind("ctrl"), states.shape[1]
    # loaded as the simulator loads: a reset state row written under the initial states
    batch.reset(stage=mujoco.mjtStage.mjSTAGE_NONE)
    reset_row = batch.state[0].copy()

    def replay():
        batch.state[:] = reset_row
        batch.state[:, :size] = states
        for rows, controls, substeps in steps:
            if rows is None:
                ctrl[:] = controls
            else:
                ctrl[rows] = controls
            batch.step(rows, nstep=substeps)

    return replay  # the batch and its threads go with it


def gymnasium_loop(task_id, env_id, policy, batch, length):
    """A plain loop over ``batch`` episodes of the Gymnasium environment, as a callable."""
    task = uqd_envs.make(task_id, episode_length=length, backend="mujoco", threads=1)
    params = np.asarray(task.init_params(jax.random.key(0), batch))
    seeds = episode_seeds(jax.random.split(jax.random.key(1), batch))
    env = gymnasium.make(env_id, episode_length=length)
    if policy is None:  # the open-loop Hexapod: its target table
        tables = np.asarray(hexapod_targets(params), np.float64)
        actors = [lambda t, _, i=i: tables[i, (2 * t) % 100] for i in range(batch)]
    else:
        nets = [policy.batch_on_host(params[i : i + 1]) for i in range(batch)]
        actors = [lambda _, obs, net=net: net(obs[None])[0] for net in nets]

    def loop():
        for actor, seed in zip(actors, seeds, strict=True):
            obs, _ = env.reset(seed=seed)
            for t in range(length):
                obs, _, terminated, truncated, _ = env.step(actor(t, obs))
                if terminated or truncated:
                    break

    return loop


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path(__file__).parent / "results")
    parser.add_argument("--episode-length", type=int, default=100)
    parser.add_argument("--batches", type=int, nargs="+", default=[64, 256])
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--tasks", nargs="+", choices=list(TASKS), default=list(TASKS))
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--quick", action="store_true", help="tiny settings (smoke test)")
    args = parser.parse_args(argv)
    if args.quick:
        args.episode_length, args.batches, args.threads, args.repeats = 5, [4], [1], 1
    results, rows = [], []
    for task_id in args.tasks:
        for batch in args.batches:
            for threads in args.threads:
                timings, gym_batch, of_raw, of_gym = bench_cell(
                    task_id, batch, threads, args.episode_length, args.repeats
                )
                ours, raw, gym = (timings[n] for n in ("backend", "raw", "gymnasium"))
                record = {
                    "task": task_id,
                    "batch": batch,
                    "threads": threads,
                    "episode_length": args.episode_length,
                    "backend": ours,
                    "raw": raw,
                    "gymnasium": gym,
                    "backend_episodes_per_s": batch / ours["median_s"],
                    "raw_episodes_per_s": batch / raw["median_s"],
                    "gymnasium_episodes_per_s": gym_batch / gym["median_s"],
                    "gymnasium_episodes_timed": gym_batch,
                    # the medians of the paired per-round ratios (the rates are medians of each)
                    "fraction_of_raw_per_round": of_raw,
                    "fraction_of_raw": statistics.median(of_raw),
                    "speedup_vs_gymnasium_per_round": of_gym,
                    "speedup_vs_gymnasium": statistics.median(of_gym),
                }
                gym_rate = record["gymnasium_episodes_per_s"]
                results.append(record)
                rows.append(
                    [
                        task_id,
                        batch,
                        threads,
                        f"{record['backend_episodes_per_s']:.1f}",
                        f"{record['raw_episodes_per_s']:.1f}",
                        f"{100 * record['fraction_of_raw']:.0f}%",
                        f"{gym_rate:.1f}",
                        f"{record['speedup_vs_gymnasium']:.1f}x",
                    ]
                )
                print(" | ".join(map(str, rows[-1])), flush=True)
    payload = {"machine": machine(), "settings": vars(args) | {"out": str(args.out)}}
    payload["results"] = results
    headers = [
        "task",
        "batch",
        "threads",
        "backend episodes/s",
        "raw rollout episodes/s",
        "backend / raw",
        "Gymnasium loop episodes/s",
        "backend / Gymnasium",
    ]
    paths = write_results(args.out, "bench_mujoco", payload, headers, rows)
    print("wrote", *paths)
    return payload


if __name__ == "__main__":
    main()
