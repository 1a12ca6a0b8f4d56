"""Moved to :mod:`uqd_envs.gymnasium.envs`; this module re-exports it."""

from uqd_envs.gymnasium.envs import *  # noqa: F403
from uqd_envs.gymnasium.envs import __all__  # noqa: F401
