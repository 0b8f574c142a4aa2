"""Batches for the GCR losses from passive videos (no actions needed).

VIP/LIV sampling (per sample, from one video of T frames): an initial index s ~ U[0, T−2), a goal
e from the video's last (1 − alpha) (the paper's "goals are sampled from the last few frames"),
t ~ U[s, e) and t+1 = min(t + 1, e). Goal pairs (g, g′) come from two *different* successful
videos. Cross-embodiment: videos of the target embodiment are oversampled to parity with all
others together; the goals the reward uses at run time come from the target embodiment only.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from gcr.errors import GcrError
from gcr.reward.negatives import tail_indices

log = logging.getLogger(__name__)


@dataclass
class Video:
    frames: np.ndarray  # (T, H, W, 3) uint8
    success: bool
    embodiment: str
    name: str = ""


def load_videos(paths: Iterable[str], camera: str = "front") -> list[Video]:
    """All episodes of gcr/robomimic datasets as in-memory videos (reward datasets are small)."""
    from gcr.data.hdf5 import Dataset

    videos, lost = [], []
    for path in paths:
        with Dataset(path) as ds:
            for ep in ds:
                if camera not in ep.cameras:
                    raise GcrError(
                        f"{path}: episode {ep.name} has no camera {camera!r} (it has {ep.cameras}); "
                        "pass --camera with one it has"
                    )
                steps = ep.step_success
                if ep.success and steps is not None and len(steps) and not steps[-1]:
                    lost.append(f"{path}:{ep.name}")
                videos.append(Video(ep.frames(camera), bool(ep.success), ep.embodiment, f"{path}:{ep.name}"))
    if lost:
        # Goals come from a video's last frames: these show the task undone (a dropped object).
        log.warning(
            "%d successful video(s) no longer succeed at their last step, so their goal frames show a "
            "failure: %s%s. Re-collect or trim them after their last successful step.",
            len(lost),
            ", ".join(lost[:5]),
            " …" if len(lost) > 5 else "",
        )
    return videos


class VideoSampler:
    """Draws VIP tuples and goal pairs from the successful videos; returns uint8 frames."""

    def __init__(
        self, videos: list[Video], target_embodiment: str = "panda", alpha: float = 0.95, seed: int | None = None
    ):
        self.videos = [v for v in videos if v.success and len(v.frames) >= 2]
        if not self.videos:
            raise GcrError(
                "no successful video with at least 2 frames: the reward model learns what success looks "
                "like from successful demonstrations; add some (e.g. `gcr collect --expert N`) or label "
                "imported videos with --success"
            )
        shapes = {v.frames.shape[1:] for v in self.videos}
        if len(shapes) > 1:
            raise GcrError(f"videos have different frame sizes {sorted(shapes)}; import them with one --size")
        self.alpha, self.target = alpha, target_embodiment
        self.rng = np.random.default_rng(seed)
        is_target = np.array([v.embodiment == target_embodiment for v in self.videos])
        if is_target.all() or not is_target.any():
            w = np.ones(len(self.videos))
        else:  # parity: the target group weighs as much as all other embodiments together
            w = np.where(is_target, 0.5 / is_target.sum(), 0.5 / (~is_target).sum())
        self.weights = w / w.sum()
        self.lengths = np.array([len(v.frames) for v in self.videos])

    def _videos(self, n: int) -> np.ndarray:
        return self.rng.choice(len(self.videos), size=n, p=self.weights)

    def _goal_index(self, vid: int) -> int:
        tail = tail_indices(int(self.lengths[vid]), self.alpha)
        return int(self.rng.choice(tail))

    def sample_vip(self, batch: int) -> dict[str, np.ndarray]:
        """Frames ``init``, ``goal``, ``t``, ``t1`` (each (B, H, W, 3)) for :func:`vip_loss`."""
        out = {k: [] for k in ("init", "goal", "t", "t1")}
        for vid in self._videos(batch):
            frames, T = self.videos[vid].frames, int(self.lengths[vid])
            e = self._goal_index(vid)
            s = int(self.rng.integers(0, max(1, min(e, T - 2))))
            t = int(self.rng.integers(s, max(s + 1, e)))
            for key, idx in (("init", s), ("goal", e), ("t", t), ("t1", min(t + 1, e))):
                out[key].append(frames[idx])
        return {k: np.stack(v) for k, v in out.items()}

    def sample_goal_pairs(self, batch: int) -> tuple[np.ndarray, np.ndarray]:
        """(g, g′): goal frames of two different successful videos (any embodiments)."""
        if len(self.videos) < 2:
            raise GcrError("the positive goal term needs at least two successful videos; add another demo")
        g, g_pos = [], []
        for vid in self._videos(batch):
            other = int(self.rng.choice(len(self.videos) - 1, p=_renorm(self.weights, vid)))
            other += other >= vid
            g.append(self.videos[vid].frames[self._goal_index(vid)])
            g_pos.append(self.videos[other].frames[self._goal_index(other)])
        return np.stack(g), np.stack(g_pos)

    # --- the baselines' batches (gcr.reward.baselines) -------------------------------------------
    def sample_frames(self, batch: int) -> np.ndarray:
        """Frames drawn uniformly from the successful videos (GAIL's and Rank2Reward's positives)."""
        vids = self._videos(batch)
        return np.stack([self.videos[v].frames[int(self.rng.integers(0, self.lengths[v]))] for v in vids])

    def sample_goals(self, batch: int) -> np.ndarray:
        """Goal frames (the last 1 − alpha of each video): VICE's positives."""
        return np.stack([self.videos[v].frames[self._goal_index(v)] for v in self._videos(batch)])

    def sample_rank_pairs(self, batch: int) -> tuple[np.ndarray, np.ndarray]:
        """(earlier, later): two different frames of one video, for Rank2Reward's ranking loss."""
        early, late = [], []
        for v in self._videos(batch):
            i, j = self.rng.choice(int(self.lengths[v]), size=2, replace=False)
            i, j = min(i, j), max(i, j)
            early.append(self.videos[v].frames[i])
            late.append(self.videos[v].frames[j])
        return np.stack(early), np.stack(late)

    def sample_transitions(self, batch: int) -> tuple[np.ndarray, np.ndarray]:
        """(s_t, s_{t+1}) of the successful videos: AIRL's positive transitions."""
        s, s1 = [], []
        for v in self._videos(batch):
            t = int(self.rng.integers(0, self.lengths[v] - 1))
            s.append(self.videos[v].frames[t])
            s1.append(self.videos[v].frames[t + 1])
        return np.stack(s), np.stack(s1)

    def goal_frames(self, embodiment: str | None = None) -> np.ndarray:
        """Every goal frame (last 1 − alpha) of the successful videos of one embodiment (default: target)."""
        emb = embodiment or self.target
        frames = [v.frames[tail_indices(len(v.frames), self.alpha)] for v in self.videos if v.embodiment == emb]
        if not frames:
            raise GcrError(
                f"no successful {emb!r} video to take reward goals from (embodiments here: "
                f"{sorted({v.embodiment for v in self.videos})}); goals must come from the target robot"
            )
        return np.concatenate(frames)


def _renorm(weights: np.ndarray, skip: int) -> np.ndarray:
    w = np.delete(weights, skip)
    return w / w.sum()
