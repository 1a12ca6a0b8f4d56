"""uqd_envs: uncertain Quality-Diversity tasks and the metrics that score any QD archive.

Quick use::

    import jax, uqd_envs

    task = uqd_envs.make("arm-v0")
    params = task.init_params(jax.random.key(0), 128)          # (128, 8) float32
    keys = jax.random.split(jax.random.key(1), 128)            # one key per individual
    fitness, descriptor = task.evaluate(params, keys)          # (128,), (128, 2)

Public surface: :func:`make`, :func:`list_tasks`, :func:`register`, :func:`get_spec`,
:class:`Task`, :class:`TaskSpec`, :class:`Registry`, and the submodules :mod:`archive`,
:mod:`compiled` (a long-lived process's compiled programs), :mod:`metrics`, :mod:`noise`,
:mod:`policies`, :mod:`sharding` (every core of a CPU) and :mod:`testing`. The default
registry is :mod:`uqd_envs.default_registry` (``registry`` is its :class:`Registry`); the
Gymnasium environments are :mod:`uqd_envs.gymnasium`.
"""

import os
import sys

if sys.platform.startswith("linux") and not os.environ.get("DISPLAY"):
    # headless rgb_array rendering of the Gymnasium environments (read when mujoco is imported)
    os.environ.setdefault("MUJOCO_GL", "egl")

from uqd_envs import archive, compiled, metrics, noise, plugins, policies, sharding

# the old module uqd_envs.rollout, loaded before the name is bound to the function below:
# loading it later would rebind uqd_envs.rollout to the module
from uqd_envs import rollout as _rollout_module  # noqa: F401
from uqd_envs.default_registry import get_spec, list_tasks, make, register, registry
from uqd_envs.gymnasium import register_gymnasium_envs
from uqd_envs.gymnasium.rollout import genotype_policy, rollout
from uqd_envs.registry import Registry, TaskFactory
from uqd_envs.spec import TaskSpec
from uqd_envs.task import GroundTruth, Task

__all__ = [
    "Registry",
    "GroundTruth",
    "Task",
    "TaskFactory",
    "TaskSpec",
    "archive",
    "compiled",
    "genotype_policy",
    "get_spec",
    "list_tasks",
    "make",
    "metrics",
    "noise",
    "plugins",
    "policies",
    "register",
    "registry",
    "rollout",
    "sharding",
]

__version__ = "0.1.0"

register_gymnasium_envs()
