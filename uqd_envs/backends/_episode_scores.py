"""The MuJoCo backend's episode scores: per-step rewards and descriptors, buffered and summed.

See :func:`uqd_envs.backends.mujoco.run_episodes`.
"""

from __future__ import annotations

import numpy as np

__all__ = ["EpisodeScores"]


class EpisodeScores:
    """The per-step rewards and descriptors of the running rows, scored in batches of steps.

    The steps' states, controls and sensors are buffered as they come (references, no copies)
    and the row-wise ``reward_fn`` and ``descriptor_fn`` run once on every buffered step at
    once: for the small batches that remain when episodes terminate, the per-call cost of numpy
    would otherwise outweigh the work. Each row's sums are taken in step order, as one step at
    a time would take them.

    Args:
        batch: Rows of the batch.
        reward_fn: As for :func:`~uqd_envs.backends.mujoco.run_episodes`.
        descriptor_fn: As for :func:`~uqd_envs.backends.mujoco.run_episodes`.
        average: Average the descriptors over the scored steps (zero where there are none);
            otherwise keep each row's last one (NaN where there is none, until
            :meth:`set_descriptor`).
        score_every: Buffered rows that are scored at once.
    """

    def __init__(
        self, batch: int, reward_fn, descriptor_fn, average: bool, *, score_every: int
    ) -> None:
        self.reward_fn, self.descriptor_fn = reward_fn, descriptor_fn
        self._score_every = score_every
        self.total = np.zeros(batch)
        self._average = bool(average)
        # the last descriptors, or the descriptor sums, (B, d) (allocated when d is known)
        self._descriptor = None
        self._count = np.zeros(batch, dtype=np.int64)  # scored steps per row
        self._steps: list[tuple[np.ndarray, ...]] = []
        self._buffered = 0

    @property
    def scored(self) -> np.ndarray:
        """``(B,)`` booleans: the rows with at least one scored step."""
        return self._count > 0

    def _descriptors(self, size: int) -> np.ndarray:
        if self._descriptor is None:
            fill = 0.0 if self._average else np.nan
            self._descriptor = np.full((len(self.total), size), fill)
        return self._descriptor

    def add(self, rows, before, after, controls, sensors) -> None:
        """Buffers one step of the rows ``rows`` (in the order of the other arrays)."""
        self._steps.append((rows, before, after, controls, sensors))
        self._buffered += len(rows)
        if self._buffered >= self._score_every:
            self.score()

    def score(self) -> None:
        """Scores the buffered steps and adds them to the rows' sums."""
        if not self._steps:
            return
        steps = zip(*self._steps, strict=True)
        rows, before, after, controls, sensors = (np.concatenate(x) for x in steps)
        self._steps, self._buffered = [], 0
        controls = controls.astype(np.float64, copy=False)  # as the controller gave them
        reward = np.asarray(self.reward_fn(before, after, controls), np.float64)
        descriptor = np.asarray(self.descriptor_fn(after, sensors), np.float64)
        batch = len(self.total)
        # old + values, per row and in order: bincount adds in the order of its input
        index = np.concatenate([np.arange(batch), rows])

        def sums(old, values):
            return np.bincount(index, np.concatenate([old, values]), minlength=batch)

        self.total = sums(self.total, reward)
        self._count += np.bincount(rows, minlength=batch)
        descriptors = self._descriptors(descriptor.shape[1])
        if self._average:
            for j in range(descriptor.shape[1]):
                descriptors[:, j] = sums(descriptors[:, j], descriptor[:, j])
        else:  # each row's last scored step: its first occurrence in the reversed order
            reached, first_reversed = np.unique(rows[::-1], return_index=True)
            descriptors[reached] = descriptor[len(rows) - 1 - first_reversed]

    def set_descriptor(self, rows: np.ndarray, descriptor: np.ndarray) -> None:
        """Sets the last descriptors ``(n, d)`` of the rows ``rows`` (which have none)."""
        descriptor = np.asarray(descriptor, np.float64)
        self._descriptors(descriptor.shape[1])[rows] = descriptor

    def descriptor(self) -> np.ndarray:
        """``(B, d)``: the last descriptors, or their means, of what has been scored."""
        if not self._average:
            return self._descriptor
        return self._descriptor / np.maximum(self._count, 1)[:, None]
