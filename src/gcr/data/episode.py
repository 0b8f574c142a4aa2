"""The in-memory episode that every producer (experts, video import, the RL actor) hands to the store."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

#: Episode kinds. ``expert``/``near_miss``/``random`` come from scripted policies, ``video`` from
#: imported passive videos, ``agent`` from RL rollouts, ``teleop`` from an operator's device.
EPISODE_KINDS = ("expert", "near_miss", "random", "video", "agent", "teleop", "unknown")


@dataclass
class Episode:
    """One episode of T transitions.

    ``images[cam]``, ``proprio`` and ``privileged`` hold T+1 observations (the last is the
    observation after the final action) for episodes with actions; passive videos have no
    actions and hold exactly their frames. ``step_success[t]`` is the success flag after action t.
    """

    images: dict[str, np.ndarray]
    task: str
    embodiment: str = "panda"
    kind: str = "unknown"
    success: bool = False
    proprio: np.ndarray | None = None
    privileged: np.ndarray | None = None
    actions: np.ndarray | None = None
    rewards: np.ndarray | None = None
    step_success: np.ndarray | None = None
    control_hz: float = 0.0
    meta: dict[str, Any] = field(default_factory=dict)

    @property
    def num_frames(self) -> int:
        if self.images:
            return int(next(iter(self.images.values())).shape[0])
        if self.proprio is not None:
            return int(self.proprio.shape[0])
        return 0

    @property
    def num_steps(self) -> int:
        """Transitions (actions) in the episode; for a passive video, its frame count."""
        if self.actions is not None:
            return int(self.actions.shape[0])
        return self.num_frames

    def validate(self) -> None:
        """Raise ValueError with the offending field when shapes disagree."""
        n = self.num_frames
        for cam, arr in self.images.items():
            if arr.dtype != np.uint8 or arr.ndim != 4 or arr.shape[-1] != 3:
                raise ValueError(f"camera {cam!r}: expected uint8 (N, H, W, 3) frames, got {arr.dtype} {arr.shape}")
            if arr.shape[0] != n:
                raise ValueError(f"camera {cam!r} has {arr.shape[0]} frames, other streams have {n}")
        if self.kind not in EPISODE_KINDS:
            raise ValueError(f"unknown episode kind {self.kind!r}; use one of {EPISODE_KINDS}")
        if self.actions is not None:
            t = self.actions.shape[0]
            if n != t + 1:
                raise ValueError(f"an episode with {t} actions needs {t + 1} observations, got {n}")
            for name in ("rewards", "step_success"):
                arr = getattr(self, name)
                if arr is not None and arr.shape[0] != t:
                    raise ValueError(f"{name} has {arr.shape[0]} entries for {t} actions")
        for name in ("proprio", "privileged"):
            arr = getattr(self, name)
            if arr is not None and arr.shape[0] != n:
                raise ValueError(f"{name} has {arr.shape[0]} rows for {n} observations")
