"""Moved to :mod:`uqd_envs.gymnasium.episode_batches` and :mod:`uqd_envs.gymnasium.physics_batches`.

This module re-exports them.
"""

from uqd_envs.gymnasium.episode_batches import *  # noqa: F403
from uqd_envs.gymnasium.physics_batches import *  # noqa: F403
