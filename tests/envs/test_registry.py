import dataclasses
import math
import pickle

import jax
import numpy as np
import pytest

import uqd_envs
from uqd_envs import noise
from uqd_envs.catalog import ARM_SPECS, PHYSICS_SPECS, SYNTHETIC_SPECS, register_builtin_tasks
from uqd_envs.registry import Registry
from uqd_envs.spec import TaskSpec
from uqd_envs.task import Task
from uqd_envs.tasks.arm import make_arm

ARM_IDS = [
    "arm-v0",
    "arm-deterministic-v0",
    "arm-gaussian-fit-v0",
    "arm-gaussian-desc-v0",
    "arm-multimodal-fit-v0",
    "arm-multimodal-desc-v0",
    "arm-selected-joints-v0",
    "arm-bivariance-desc-v0",
    "arm-fitprop-desc-v0",
]


def test_builtin_ids_are_registered_and_sorted():
    tasks = uqd_envs.list_tasks()
    assert set(ARM_IDS) <= set(tasks)
    assert list(tasks) == sorted(tasks)
    assert len(tasks) == len(set(tasks))


@pytest.mark.parametrize("task_id", uqd_envs.list_tasks())
def test_make_gives_the_declared_spec(task_id):
    task = uqd_envs.make(task_id)
    assert task.spec == uqd_envs.get_spec(task_id)
    assert task.id == task_id
    assert task.options == {}


def test_fresh_registry_matches_default():
    fresh = register_builtin_tasks(Registry())
    assert fresh.list_tasks() == uqd_envs.list_tasks()
    assert len(fresh) == len(ARM_SPECS) + len(SYNTHETIC_SPECS) + len(PHYSICS_SPECS)
    assert "arm-v0" in fresh and "arm-v9" not in fresh
    assert list(fresh) == list(fresh.list_tasks())


def test_unknown_id_suggests_close_matches():
    with pytest.raises(ValueError, match=r"unknown task_id 'arm-v1'.*did you mean.*'arm-v0'"):
        uqd_envs.make("arm-v1")
    with pytest.raises(ValueError, match="unknown task_id 'zebra'"):
        uqd_envs.make("zebra")
    with pytest.raises(TypeError, match="task_id must be a str"):
        uqd_envs.make(3)


def test_bad_override_names_the_argument():
    with pytest.raises(ValueError, match=r"unknown overrides \['joints'\].*accepted.*num_joints"):
        uqd_envs.make("arm-v0", joints=4)
    with pytest.raises(ValueError, match="num_joints must be at least 2"):
        uqd_envs.make("arm-v0", num_joints=1)
    with pytest.raises(TypeError, match="num_joints must be a positive int"):
        uqd_envs.make("arm-v0", num_joints=2.5)
    with pytest.raises(TypeError, match=r"noise must be a uqd_envs\.noise\.NoiseModel"):
        uqd_envs.make("arm-v0", noise=0.1)


def test_overrides_change_the_spec_and_are_recorded():
    quiet = noise.AdditiveGaussian(fitness_std=0.0, descriptor_std=0.05)
    task = uqd_envs.make("arm-v0", num_joints=12, noise=quiet)
    assert task.spec.genotype_size == 12
    assert task.spec.noise == quiet
    assert dict(task.options) == {"num_joints": 12, "noise": quiet}
    assert "num_joints=12" in repr(task)
    fitness, descriptor = task.evaluate(
        task.init_params(jax.random.key(0), 3), jax.random.split(jax.random.key(1), 3)
    )
    assert fitness.shape == (3,) and descriptor.shape == (3, 2)


def test_register_rejects_duplicates_and_bad_entries():
    registry = Registry()
    spec = ARM_SPECS[0]
    registry.register(spec, make_arm)
    with pytest.raises(ValueError, match="already registered"):
        registry.register(spec, make_arm)
    with pytest.raises(TypeError, match="spec must be a TaskSpec"):
        registry.register({"id": "x-v0"}, make_arm)
    with pytest.raises(TypeError, match="factory must be callable"):
        registry.register(dataclasses.replace(spec, id="other-v0"), "make_arm")
    with pytest.raises(ValueError, match=r"options \['bogus'\] are not keywords"):
        registry.register(dataclasses.replace(spec, id="other-v1"), make_arm, bogus=1)


def test_registered_default_options_are_used_and_overridable():
    registry = Registry()
    registry.register(dataclasses.replace(ARM_SPECS[1], id="arm-long-v0"), make_arm, num_joints=20)
    assert registry.make("arm-long-v0").spec.genotype_size == 20
    assert registry.make("arm-long-v0", num_joints=3).spec.genotype_size == 3


def test_a_jittable_task_made_again_is_the_same_object_and_a_host_task_is_not():
    registry = Registry()
    registry.register(dataclasses.replace(ARM_SPECS[1], id="arm-shared-v0"), make_arm)
    task = registry.make("arm-shared-v0")
    assert registry.make("arm-shared-v0") is task  # its compiled programs are shared
    three_joints = registry.make("arm-shared-v0", num_joints=3)
    assert three_joints is not task
    assert registry.make("arm-shared-v0", num_joints=3) is three_joints
    host = Registry()
    host.register(dataclasses.replace(ARM_SPECS[1], id="arm-host-v0"), _host_arm)
    assert not host.make("arm-host-v0").spec.jittable
    assert host.make("arm-host-v0") is not host.make("arm-host-v0")
    # a task registered again under the same id is built with its new factory
    registry.unregister("arm-shared-v0")
    registry.register(dataclasses.replace(ARM_SPECS[1], id="arm-shared-v0"), make_arm)
    assert registry.make("arm-shared-v0") is not task
    # only the most recent makes are kept
    registry.max_shared_tasks = 2
    first = registry.make("arm-shared-v0", num_joints=4)
    registry.make("arm-shared-v0", num_joints=5)
    registry.make("arm-shared-v0", num_joints=6)
    assert registry.make("arm-shared-v0", num_joints=4) is not first


def test_an_option_given_its_default_value_makes_the_task_that_leaving_it_out_makes():
    registry = Registry()
    registry.register(dataclasses.replace(ARM_SPECS[1], id="arm-defaults-v0"), make_arm)
    registry.register(dataclasses.replace(ARM_SPECS[1], id="arm-long-v0"), make_arm, num_joints=20)
    assert registry.entry("arm-defaults-v0").option_defaults == {"num_joints": None, "noise": None}
    assert registry.entry("arm-long-v0").option_defaults == {"num_joints": 20, "noise": None}
    task = registry.make("arm-defaults-v0")
    assert registry.make("arm-defaults-v0", num_joints=None) is task
    assert registry.make("arm-long-v0", num_joints=20) is registry.make("arm-long-v0")
    # an equal value of another type is another option: refused, not handed the task of 3
    three = registry.make("arm-defaults-v0", num_joints=3)
    assert registry.make("arm-defaults-v0", num_joints=np.int64(3)) is not three
    with pytest.raises(TypeError, match="num_joints"):
        registry.make("arm-defaults-v0", num_joints=3.0)


def _host_arm(spec, **options):
    jitted = make_arm(spec, **options)
    return Task(dataclasses.replace(jitted.spec, jittable=False), jitted.simulate_fn)


def test_module_level_register_uses_the_default_registry():
    spec = dataclasses.replace(ARM_SPECS[1], id="arm-registered-by-a-test-v0")
    uqd_envs.register(spec, make_arm)
    try:
        assert "arm-registered-by-a-test-v0" in uqd_envs.list_tasks()
    finally:
        uqd_envs.registry.unregister(spec.id)
    assert "arm-registered-by-a-test-v0" not in uqd_envs.list_tasks()


def _spec(**changes):
    base = dict(
        id="toy-v0",
        genotype_size=3,
        genotype_bounds=(0, 1),
        init_bounds=(0, 1),
        descriptor_size=2,
        descriptor_bounds=((0, 0), (1, 1)),
        fitness_bounds=(-1, 0),
        qd_offset=1,
        noise=noise.NoNoise(),
    )
    base.update(changes)
    return TaskSpec(**base)


def test_spec_normalises_and_derives():
    spec = _spec(id="toy-thing-v12")
    assert spec.name == "toy-thing" and spec.version == 12
    assert spec.genotype_bounds == (0.0, 1.0)
    assert spec.descriptor_bounds == ((0.0, 0.0), (1.0, 1.0))
    assert spec.is_deterministic and spec.has_outcome_only_noise
    assert not _spec(noise=noise.AdditiveGaussian(0.1, 0.1)).is_deterministic
    assert not _spec(noise=noise.SelectedParameterGaussian((0,), 0.1)).has_outcome_only_noise
    assert not _spec(deterministic_simulation=False).has_outcome_only_noise
    hash(spec)  # frozen and hashable: usable as a static jit argument


@pytest.mark.parametrize(
    ("changes", "error", "match"),
    [
        ({"id": "Arm"}, ValueError, "id must look like"),
        ({"id": "arm-v"}, ValueError, "id must look like"),
        ({"id": "x-v0\n"}, ValueError, "id must look like"),  # `$` admitted the newline
        ({"genotype_size": 0}, ValueError, "genotype_size must be a positive int"),
        ({"descriptor_size": True}, ValueError, "descriptor_size must be a positive int"),
        ({"genotype_bounds": (1, 0)}, ValueError, "genotype_bounds must satisfy"),
        ({"init_bounds": 3}, TypeError, "init_bounds must be a pair"),
        ({"descriptor_bounds": ((0,), (1,))}, ValueError, "2 values per side"),
        ({"descriptor_bounds": ((0, 1), (1, 1))}, ValueError, "low < high"),
        ({"qd_offset": float("inf")}, ValueError, "qd_offset must be finite"),
        # fitness -1 + offset 0.5 < 0: a filled cell would lower the QD-Score
        ({"qd_offset": 0.5}, ValueError, r"qd_offset must be at least -fitness_bounds\[0\] = 1"),
        ({"init_bounds": (-0.5, 1)}, ValueError, r"init_bounds must lie inside genotype_bounds"),
        ({"init_bounds": (0, 2)}, ValueError, r"init_bounds must lie inside genotype_bounds"),
        ({"noise": "gaussian"}, TypeError, "noise must be a uqd_envs.noise.NoiseModel"),
        ({"init_sampler": "normal"}, ValueError, "init_sampler must be"),
        ({"backends": ()}, ValueError, "backends must be a non-empty tuple"),
    ],
)
def test_spec_rejects_bad_fields(changes, error, match):
    with pytest.raises(error, match=match):
        _spec(**changes)


def test_every_registered_spec_passes_the_checks_again_at_every_episode_length():
    # the specs were built at import; rebuilt here, the offset and init-bounds checks included
    # (the Walker's fitness bounds are infinite: no offset can promise a non-negative cell)
    for task_id in uqd_envs.list_tasks():
        spec = uqd_envs.get_spec(task_id)
        assert dataclasses.replace(spec) == spec
        if spec.episode_length is not None:
            made = uqd_envs.make(task_id, episode_length=100_000)  # the longest: the offset
            assert made.spec.episode_length == 100_000
    assert _spec(qd_offset=1.0, fitness_bounds=(-1, 0)).qd_offset == 1.0  # the least offset
    assert _spec(fitness_bounds=(-math.inf, 0), qd_offset=0).qd_offset == 0.0


def test_a_physics_episode_length_beyond_the_declared_maximum_is_refused():
    # 10**9 was accepted: the Walker's Brax rollout keeps a float32 per step and individual
    with pytest.raises(ValueError, match=r"episode_length must be at most 100_000 control steps"):
        uqd_envs.make("walker-v0", episode_length=10**9)
    with pytest.raises(ValueError, match=r"at most 100_000 control steps, got 100_001"):
        uqd_envs.make("hexapod-v0", episode_length=100_001, backend="mujoco")


def test_a_made_task_pickles_as_the_make_that_makes_it_again_and_a_built_one_refuses():
    # a worker (a multiprocessing pool, a Ray task) gets the task of its own uqd_envs.make
    arm = uqd_envs.make("arm-v0", num_joints=4)
    assert pickle.loads(pickle.dumps(arm)) is arm  # in this process: its shared task
    host = uqd_envs.make("walker-deterministic-v0", backend="mujoco", episode_length=3)
    again = pickle.loads(pickle.dumps(host))  # a host task owns its simulators: a new one
    assert again is not host and again.spec == host.spec and again.options == host.options
    params = host.init_params(jax.random.key(0), 2)
    keys = jax.random.split(jax.random.key(1), 2)
    np.testing.assert_array_equal(
        host.evaluate(params, jax.random.clone(keys))[0], again.evaluate(params, keys)[0]
    )
    built = Task(uqd_envs.get_spec("arm-v0"), arm.simulate_fn)
    with pytest.raises(pickle.PicklingError, match=r"built by Task\(...\), not by uqd_envs.make"):
        pickle.dumps(built)
    # unpickled where the default registry does not know the id, or makes another spec
    elsewhere = Registry()
    elsewhere.register(dataclasses.replace(ARM_SPECS[1], id="arm-elsewhere-v0"), make_arm)
    elsewhere.register(dataclasses.replace(ARM_SPECS[0], qd_offset=7.0), make_arm)
    with pytest.raises(ValueError, match="cannot unpickle task 'arm-elsewhere-v0': unknown"):
        pickle.loads(pickle.dumps(elsewhere.make("arm-elsewhere-v0")))
    with pytest.raises(ValueError, match=r"cannot unpickle task 'arm-v0': .* another spec"):
        pickle.loads(pickle.dumps(elsewhere.make("arm-v0")))
