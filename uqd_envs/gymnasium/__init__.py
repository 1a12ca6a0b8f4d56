"""The Gymnasium layer: the tasks as Gymnasium environments, registered on ``import uqd_envs``.

- :mod:`uqd_envs.gymnasium.envs`: the single environments (``gymnasium.make("UncertainAnt-v0")``),
  their ids (:data:`ENV_IDS`) and the QD-info convention.
- :mod:`uqd_envs.gymnasium.vector`: their native vector environments (``gymnasium.make_vec``).
- :mod:`uqd_envs.gymnasium.episode_batches` and :mod:`uqd_envs.gymnasium.physics_batches`: the
  batches of episodes behind both, which read their tasks' definitions (task ids, episode
  lengths, reset and outcome noise).
- :mod:`uqd_envs.gymnasium.rollout`: a genotype as its environment's policy
  (``genotype_policy``) and one episode of it (``rollout``), which :mod:`uqd_envs` exports.

This package is ``uqd_envs.gymnasium``; the Gymnasium library stays ``gymnasium`` (every import
is absolute). The old modules ``uqd_envs.gymnasium_envs``, ``uqd_envs.gymnasium_vector``,
``uqd_envs.episode_batches`` and ``uqd_envs.rollout`` re-export what moved here.
"""

from uqd_envs.gymnasium.envs import ENV_IDS, episode_seeds, register_gymnasium_envs

__all__ = ["ENV_IDS", "episode_seeds", "register_gymnasium_envs"]
