"""The online negative buffer: final frames of the agent's failed episodes (paper Section V-A).

GCR pushes goal embeddings away from states that *look* done but are not: the last frames of
episodes with zero return. The buffer keeps a fixed number of frames, oldest out first, so the
reward model always adapts to the agent's recent mistakes.
"""

from __future__ import annotations

import json
import os
import threading
from pathlib import Path

import numpy as np

from gcr.checkpoint_io import atomic_path
from gcr.errors import GcrError


def tail_indices(length: int, alpha: float = 0.95) -> np.ndarray:
    """Frames after the first ``alpha`` of an episode (its last 1 − alpha), at least one."""
    if length <= 0:
        return np.zeros(0, dtype=np.int64)
    start = min(int(np.floor(alpha * length)), length - 1)
    return np.arange(start, length)


class NegativeBuffer:
    """Fixed-capacity ring of uint8 frames; every method may be called from several threads."""

    what = "negative"
    empty_hint = "no failed episode has been added yet"

    def __init__(self, capacity: int = 20_000, frame_shape: tuple[int, int, int] = (84, 84, 3), alpha: float = 0.95):
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        if not 0.0 <= alpha < 1.0:
            raise ValueError(f"alpha must be in [0, 1), got {alpha}")
        self.capacity, self.frame_shape, self.alpha = capacity, tuple(frame_shape), alpha
        self._frames = np.zeros((capacity, *frame_shape), dtype=np.uint8)
        #: slot i's successor (slot i + 1) holds the next frame of the same episode (for pairs)
        self._linked = np.zeros(capacity, dtype=bool)
        self._next = 0  # slot the next frame goes to
        self._size = 0
        self._added = 0  # frames ever added (for logging how fast negatives arrive)
        self._lock = threading.Lock()

    def __len__(self) -> int:
        return self._size

    @property
    def total_added(self) -> int:
        return self._added

    def add_episode(self, frames: np.ndarray, success: bool) -> int:
        """Store the tail of a *failed* episode; successful ones add nothing. Returns frames added."""
        if success:
            return 0
        return self.add_frames(np.asarray(frames)[tail_indices(len(frames), self.alpha)])

    def add_frames(self, frames: np.ndarray, consecutive: bool = False) -> int:
        """Append frames, oldest first; ``consecutive``: they are one episode's frames in order."""
        frames = np.asarray(frames)
        if frames.dtype != np.uint8 or frames.ndim != 4 or frames.shape[1:] != self.frame_shape:
            raise GcrError(
                f"{self.what} frames must be uint8 {('N', *self.frame_shape)}, got {frames.dtype} {frames.shape}; "
                "resize them to the reward camera's image size"
            )
        n = offered = len(frames)
        if n > self.capacity:  # only the newest fit
            frames, n = frames[-self.capacity :], self.capacity
        with self._lock:
            idx = (self._next + np.arange(n)) % self.capacity
            self._frames[idx] = frames
            self._linked[idx] = consecutive
            if n:
                self._linked[idx[-1]] = False  # the ring writes in order: the last frame's successor is older
            self._next = int((self._next + n) % self.capacity)
            self._size = min(self.capacity, self._size + n)
            self._added += offered
        return n

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """n frames drawn uniformly with replacement (copies, safe to use while others add)."""
        with self._lock:
            if self._size == 0:
                raise GcrError(f"the {self.what} buffer is empty: {self.empty_hint}")
            return self._frames[rng.integers(0, self._size, n)].copy()

    def ordered(self) -> np.ndarray:
        """All frames, oldest first."""
        with self._lock:
            if self._size < self.capacity:
                return self._frames[: self._size].copy()
            return np.concatenate([self._frames[self._next :], self._frames[: self._next]])

    def save(self, path: str | os.PathLike) -> None:
        """Write a safetensors file (frames oldest first + settings); written atomically."""
        from safetensors.numpy import save_file

        path = Path(path)
        meta = {
            "capacity": self.capacity,
            "frame_shape": list(self.frame_shape),
            "alpha": self.alpha,
            "total_added": self._added,
            "next": self._next,
            "format": "gcr-negatives-1",
        }
        with self._lock:
            order = (
                (self._next + np.arange(self._size)) % self.capacity
                if self._size == self.capacity
                else np.arange(self._size)
            )
            tensors = {"frames": np.ascontiguousarray(self._frames[order]), "linked": self._linked[order].copy()}
        with atomic_path(path) as tmp:
            save_file(tensors, str(tmp), metadata={"gcr": json.dumps(meta)})

    @classmethod
    def load(cls, path: str | os.PathLike) -> NegativeBuffer:
        from safetensors import safe_open

        path = Path(path)
        if not path.exists():
            raise GcrError(f"{path}: no such negative-buffer file")
        try:
            with safe_open(str(path), framework="numpy") as f:
                meta = json.loads((f.metadata() or {})["gcr"])
                frames = f.get_tensor("frames")
                linked = f.get_tensor("linked") if "linked" in f.keys() else np.zeros(len(frames), bool)
        except Exception as e:  # safetensors raises several types for a bad file
            raise GcrError(
                f"{path}: not a gcr negative-buffer file ({e}); pass a file written by NegativeBuffer.save"
            ) from e
        buf = cls(meta["capacity"], tuple(meta["frame_shape"]), meta["alpha"])
        buf.add_frames(frames)
        buf._linked[: len(linked)] = linked  # loaded oldest first into slots 0..n-1
        k = int(meta.get("next", 0))
        if buf._size == buf.capacity and k:  # a full ring: back to its slots, so a resumed run samples alike
            buf._frames, buf._linked = np.roll(buf._frames, k, axis=0), np.roll(buf._linked, k)
            buf._next = k
        buf._added = int(meta["total_added"])
        return buf
