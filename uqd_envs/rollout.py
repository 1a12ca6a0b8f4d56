"""Moved to :mod:`uqd_envs.gymnasium.rollout`; this module re-exports it.

(``uqd_envs.rollout`` the attribute is the function :func:`uqd_envs.gymnasium.rollout.rollout`.)
"""

from uqd_envs.gymnasium.rollout import genotype_policy, rollout

__all__ = ["genotype_policy", "rollout"]
