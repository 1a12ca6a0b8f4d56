"""Sharding a batch over several local devices changes where rows run, not their results.

This process has one CPU device (JAX fixes the count at its first computation), so the sharded
side runs in a child process with two CPU devices and sends its outputs back as ``.npz``.
"""

import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

import uqd_algos
import uqd_envs
from tests.envs.tasks import SHORT_EPISODE
from uqd_envs import metrics, sharding

ROOT = Path(__file__).resolve().parents[2]

CHILD = textwrap.dedent(
    """
    import sys
    import uqd_envs
    assert uqd_envs.sharding.use_cpu_cores(2) == 2
    import jax, numpy as np, uqd_algos
    from uqd_envs import metrics
    jax.config.update("jax_debug_key_reuse", True)
    sys.path.insert(0, {here!r})
    from test_sharding import cases
    out = {{}}
    for name, (fitness, descriptor) in cases().items():
        devices = len(fitness.sharding.device_set)
        out[name + "/devices"] = np.asarray(devices)
        out[name + "/fitness"] = np.asarray(fitness)
        out[name + "/descriptor"] = np.asarray(descriptor)
    try:
        uqd_envs.sharding.use_cpu_cores(1)
    except RuntimeError as error:
        out["late_error"] = np.asarray(str(error))
    np.savez({path!r}, **out)
    """
)


def cases() -> dict:
    """The computations compared, as ``name -> (fitness, descriptor)``; run in both processes."""
    results = {}
    # the Walker at the conformance check's episode length and batch, whose program this
    # process then shares with it
    arm, walker = uqd_envs.make("arm-v0"), uqd_envs.make("walker-v0", episode_length=SHORT_EPISODE)
    for task, batch in ((arm, 64), (arm, 5), (walker, 16)):
        params = task.init_params(jax.random.key(0), batch)
        keys = jax.random.split(jax.random.key(1), batch)
        results[f"{task.id}/evaluate/{batch}"] = task.evaluate(params, keys)
    # a task that must not shard over CPU devices (the LAPACK-based Brax pipelines)
    unsharded = uqd_envs.Task(arm.spec, arm.simulate_fn, shards_on_cpu=False)
    params = arm.init_params(jax.random.key(0), 64)
    keys = jax.random.split(jax.random.key(1), 64)
    results["unsharded/evaluate/64"] = unsharded.evaluate(params, keys)
    run = uqd_algos.run(
        "map-elites",
        arm,
        64,
        2,
        jax.random.key(2),
        log_every=1,
        num_reevals=8,
        num_cells=32,
        progress=False,
        fused=False,
    )
    results["run/store"] = (run.store.fitness[:, 0], run.store.descriptors[:, 0])
    results["run/corrected"] = (run.corrected.fitness, run.corrected.descriptors)
    archive = run.archive
    reevaluated = metrics.reevaluate(
        arm,
        archive.genotypes,
        key=jax.random.key(3),
        centroids=jnp.asarray(run.centroids),
        occupancy=archive.occupancy,
        num_reevals=16,
    )
    results["reevaluate"] = (reevaluated.fitness, reevaluated.descriptors)
    return results


@pytest.fixture(scope="module")
def two_devices(tmp_path_factory):
    path = tmp_path_factory.mktemp("sharding") / "two.npz"
    here = str(Path(__file__).parent)
    subprocess.run(
        [sys.executable, "-c", CHILD.format(here=here, path=str(path))],
        cwd=ROOT,  # (for the tests package)
        check=True,
        timeout=600,
    )
    with np.load(path) as data:
        return dict(data)


@pytest.mark.xdist_group("test_sharding-two_devices")  # one computation of the fixture
def test_batches_are_sharded_over_both_devices_when_they_divide(two_devices):
    assert two_devices["arm-v0/evaluate/64/devices"] == 2
    assert two_devices["walker-v0/evaluate/16/devices"] == 2
    assert two_devices["arm-v0/evaluate/5/devices"] == 1  # 5 rows: not split, still computed
    assert two_devices["unsharded/evaluate/64/devices"] == 1  # shards_on_cpu=False


def test_the_lapack_pipelines_do_not_shard_over_cpu_devices():
    # jaxlib 0.10.2 stalls two CPU devices running batched LAPACK side by side (uqd_envs.sharding)
    for pipeline in ("spring", "positional", "mjx", "generalized"):
        expected = pipeline in ("spring", "positional")
        for task_id in ("walker-v0", "ant-v0"):
            assert uqd_envs.make(task_id, pipeline=pipeline).shards_on_cpu is expected
        if pipeline in ("spring", "mjx"):
            assert uqd_envs.make("hexapod-v0", pipeline=pipeline).shards_on_cpu is expected
    assert uqd_envs.make("arm-v0").shards_on_cpu
    assert uqd_envs.make("walker-v0", backend="mujoco").shards_on_cpu  # host: never sharded
    x = jnp.ones((4, 3))
    assert sharding.shard_batch(x, on_cpu=False)[0] is x


@pytest.mark.xdist_group("test_sharding-two_devices")  # one computation of the fixture
def test_sharded_results_equal_the_single_device_results(two_devices):
    assert len(jax.devices()) == 1
    for name, (fitness, descriptor) in cases().items():
        # exact for evaluations and the run; re-evaluation statistics to float32 rounding
        tolerance = 0 if "evaluate" in name or name == "run/store" else 1e-6
        np.testing.assert_allclose(two_devices[name + "/fitness"], fitness, rtol=tolerance)
        np.testing.assert_allclose(
            two_devices[name + "/descriptor"], descriptor, rtol=tolerance, atol=tolerance
        )


@pytest.mark.xdist_group("test_sharding-two_devices")  # one computation of the fixture
def test_cpu_devices_are_fixed_once_jax_has_started(two_devices):
    assert "must run before JAX's first computation" in str(two_devices["late_error"])
    assert "2 CPU device(s)" in str(two_devices["late_error"])
    assert sharding.use_cpu_cores(len(jax.devices("cpu"))) == 1  # the current count: a no-op
    with pytest.raises(ValueError, match="count must be a positive int"):
        sharding.use_cpu_cores(0)


def test_one_device_leaves_batches_alone():
    assert sharding.batch_sharding(64) is None
    x = jnp.ones((4, 3))
    assert sharding.shard_batch(x)[0] is x
