"""Moved to :mod:`uqd_envs.gymnasium.vector`; this module re-exports it."""

from uqd_envs.gymnasium.vector import *  # noqa: F403
from uqd_envs.gymnasium.vector import __all__  # noqa: F401
