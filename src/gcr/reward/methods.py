"""The reward methods gcr trains, in one registry: GCR (and its ablations, which are GCR with other
loss settings) and the paper's four baselines.

Each entry names its trainer, its model class and the checkpoint format that model writes, so
that making a trainer and loading any reward checkpoint go through one table. Which ``--reward``
choice trains which method with which settings is :data:`gcr.config.REWARD_SETTINGS`.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

from gcr.errors import GcrError
from gcr.reward.baseline_trainer import BaselineTrainer
from gcr.reward.baselines import BASELINES, BaselineRewardModel
from gcr.reward.model import RewardModel, read_checkpoint_files
from gcr.reward.negatives import NegativeBuffer
from gcr.reward.sampling import Video
from gcr.reward.train import METHODS as TRAIN_METHODS
from gcr.reward.train import RewardTrainConfig, RewardTrainer


@dataclass(frozen=True)
class RewardMethod:
    name: str
    summary: str
    trainer: type[RewardTrainer]
    model: type
    #: What the method learns from besides the videos: "negatives" (GCR's failed-episode final
    #: frames, a NegativeBuffer) or "agent_frames" (every frame of the agent's episodes).
    contrast: str

    @property
    def format(self) -> str:
        return self.model.FORMAT


METHODS: dict[str, RewardMethod] = {
    "gcr": RewardMethod(
        "gcr",
        "VIP's temporal loss + the goal-contrastive term (SC / IC), or VIP alone",
        RewardTrainer,
        RewardModel,
        "negatives",
    ),
    "r2r": RewardMethod(
        "r2r",
        "Rank2Reward: a ranking of video frames + a discriminator",
        BaselineTrainer,
        BaselineRewardModel,
        "agent_frames",
    ),
    "gail": RewardMethod(
        "gail", "GAIL: video frames against agent frames", BaselineTrainer, BaselineRewardModel, "agent_frames"
    ),
    "vice": RewardMethod(
        "vice", "VICE: goal frames against agent frames", BaselineTrainer, BaselineRewardModel, "agent_frames"
    ),
    "airl": RewardMethod(
        "airl",
        "AIRL (state-only): video transitions against agent transitions",
        BaselineTrainer,
        BaselineRewardModel,
        "agent_frames",
    ),
}
assert tuple(METHODS) == TRAIN_METHODS == ("gcr", *BASELINES)


def method(name: str) -> RewardMethod:
    if name not in METHODS:
        raise GcrError(f"unknown reward method {name!r}; choose from {', '.join(METHODS)}")
    return METHODS[name]


def make_trainer(
    cfg: RewardTrainConfig,
    videos: list[Video],
    out_dir,
    negatives: NegativeBuffer | None = None,
    agent_frames=None,
    model=None,
) -> RewardTrainer:
    """The trainer of ``cfg.method``: GCR / VIP on negatives, or a baseline on agent frames."""
    m = method(cfg.method)
    contrast = negatives if m.contrast == "negatives" else agent_frames
    return m.trainer(cfg, videos, contrast, out_dir, model)


def reward_model_from_parts(meta: dict, state: dict, where: str = "checkpoint"):
    """A GCR/VIP :class:`RewardModel` or a baseline's model, whichever the metadata's format names."""
    fmt = meta.get("format")
    models = {m.format: m.model for m in METHODS.values()}
    if fmt not in models:
        raise GcrError(f"{where}: not a gcr reward checkpoint (format {fmt!r}; expected one of {', '.join(models)})")
    return models[fmt].from_parts(meta, state, where)


def load_reward_model(path: str | os.PathLike):
    """Load any reward checkpoint gcr writes (GCR, VIP, or a baseline's: Rank2Reward, GAIL, VICE, AIRL)."""
    meta, state, path = read_checkpoint_files(path)
    return reward_model_from_parts(meta, state, str(path))
