"""Frames of the agent's own episodes, for the discriminator baselines (GAIL, VICE, AIRL, Rank2Reward).

GCR needs only the final frames of *failed* episodes (:class:`~gcr.reward.negatives.NegativeBuffer`);
an adversarial reward needs the agent's state distribution: every frame of every episode,
successes included, and for AIRL consecutive pairs (s, s′). The buffer is the same fixed-size
ring, oldest out first, with each frame linked to its successor within an episode.
"""

from __future__ import annotations

import numpy as np

from gcr.errors import GcrError
from gcr.reward.negatives import NegativeBuffer


class AgentFrameBuffer(NegativeBuffer):
    """Whole episodes (uint8 frames in order); ``sample`` draws frames, ``sample_pairs`` transitions."""

    what = "agent-frame"
    empty_hint = "no agent episode has arrived yet (offline: pass failed episodes as agent frames)"

    def add_episode(self, frames: np.ndarray, success: bool = False) -> int:
        """Store every frame of an episode, whatever its outcome. Returns frames added."""
        return self.add_frames(np.asarray(frames), consecutive=True)

    def num_pairs(self) -> int:
        with self._lock:
            return int(self._linked[: self._size].sum()) if self._size < self.capacity else int(self._linked.sum())

    def sample_pairs(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """n transitions (s, s′) of one episode each, uniformly with replacement (copies)."""
        with self._lock:
            starts = np.flatnonzero(self._linked[: self._size] if self._size < self.capacity else self._linked)
            if len(starts) == 0:
                raise GcrError(
                    "the agent-frame buffer holds no consecutive frames yet: AIRL's discriminator needs "
                    "whole agent episodes (at least two frames each)"
                )
            i = starts[rng.integers(0, len(starts), n)]
            return self._frames[i].copy(), self._frames[(i + 1) % self.capacity].copy()
