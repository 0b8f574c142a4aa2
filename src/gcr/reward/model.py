"""The state-similarity reward model: S(s, g) = cos(φ(s), φ(g)) and Φ = (S + 1) / 2.

A checkpoint is a safetensors file of weights (encoder and goal embedding) plus a JSON file of
everything needed to rebuild it (encoder name and sizes, preprocessing, goal mode, training
step), so loading one needs no code from the run that wrote it.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, replace
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from gcr import __version__
from gcr.checkpoint_io import write_safetensors_and_json
from gcr.errors import GcrError
from gcr.reward.encoders import build_encoder, encoder_from_spec

GOAL_MODES = ("mean", "max", "single")


@dataclass(frozen=True)
class RewardModelConfig:
    encoder: str = "small_conv"
    embed_dim: int = 128
    image_size: int = 84
    #: How the goal frames become a goal: the normalised mean embedding (default), the max
    #: similarity over all goal frames, or one goal image.
    goal_mode: str = "mean"
    camera: str = "front"

    def __post_init__(self):
        if self.goal_mode not in GOAL_MODES:
            raise GcrError(f"unknown goal mode {self.goal_mode!r}; choose from {list(GOAL_MODES)}")


def frames_fit(encoder, image_size: int, frame_shape: tuple[int, ...]) -> bool:
    """Encoders that resize (pretrained backbones) take any size; the others their trained size."""
    if len(frame_shape) != 3 or frame_shape[-1] != 3:
        return False
    if getattr(encoder.preprocess, "resize", None) is not None:
        return True
    return tuple(frame_shape[:2]) == (image_size,) * 2


class CheckpointFiles:
    """``save`` / ``load`` shared by the reward models: weights as safetensors, ``meta()`` as JSON beside them.

    A subclass names its ``FORMAT`` and ``KIND`` (for messages) and gives ``meta`` and ``from_parts``.
    """

    FORMAT = ""
    KIND = "gcr reward"

    def save(self, path: str | os.PathLike, extra: dict | None = None) -> Path:
        """Write ``path`` (.safetensors) and ``path`` with .json; both atomically."""
        tensors = {k: v.detach().contiguous().cpu() for k, v in self.state_dict().items()}
        return write_safetensors_and_json(path, tensors, {**self.meta(), **(extra or {})})

    @classmethod
    def load(cls, path: str | os.PathLike):
        meta, state, path = read_checkpoint_files(path)
        if meta.get("format") != cls.FORMAT:
            raise GcrError(f"{path.with_suffix('.json')}: not a {cls.KIND} checkpoint (format {meta.get('format')!r})")
        return cls.from_parts(meta, state, str(path))


class RewardModel(CheckpointFiles, torch.nn.Module):
    FORMAT = "gcr-reward-1"

    def __init__(self, config: RewardModelConfig = RewardModelConfig(), encoder: torch.nn.Module | None = None):
        super().__init__()
        if encoder is not None:  # e.g. a VIP/LIV backbone: the config follows what was loaded
            config = replace(config, encoder=encoder.name, embed_dim=encoder.embed_dim)
        self.config = config
        self.encoder = (
            encoder
            if encoder is not None
            else build_encoder(config.encoder, embed_dim=config.embed_dim, image_size=config.image_size)
        )
        self.register_buffer("goals", torch.zeros(0, self.encoder.embed_dim))
        self.step = 0

    # --- embeddings ------------------------------------------------------------------------
    def accepts(self, frame_shape: tuple[int, ...]) -> bool:
        return frames_fit(self.encoder, self.config.image_size, frame_shape)

    def embed(self, frames) -> torch.Tensor:
        """Unit-norm embeddings (B, D) of uint8 (B, H, W, 3) frames."""
        shape = tuple(np.shape(frames))
        size = self.config.image_size
        if len(shape) != 4 or not self.accepts(shape[1:]):
            raise GcrError(
                f"reward model {self.config.encoder!r} takes uint8 frames of shape (B, {size}, {size}, 3), "
                f"got {shape}; resize the frames (e.g. collect with --image-size {size})"
            )
        return F.normalize(self.encoder.embed(frames).float(), dim=-1)

    @torch.no_grad()
    def set_goals(self, frames, batch: int = 256) -> None:
        """Goal frames from successful target-embodiment demos (their last few frames)."""
        if len(frames) == 0:
            raise GcrError("no goal frames: the reward needs successful demonstrations of the target robot")
        was_training = self.training
        self.eval()
        emb = torch.cat([self.embed(frames[i : i + batch]) for i in range(0, len(frames), batch)])
        self.train(was_training)
        if self.config.goal_mode == "mean":
            emb = F.normalize(emb.mean(0, keepdim=True), dim=-1)
        elif self.config.goal_mode == "single":
            emb = emb[-1:]
        self.goals = emb

    def similarity_to_goal(self, emb: torch.Tensor) -> torch.Tensor:
        if self.goals.numel() == 0:
            raise GcrError("the reward model has no goal yet; call set_goals() with successful demo frames")
        return (emb @ self.goals.T).max(dim=1).values

    @torch.no_grad()
    def potential(self, frames, batch: int = 256) -> np.ndarray:
        """Φ(s) ∈ [0, 1] for uint8 frames, as float32 NumPy (what the predictor sends)."""
        self.eval()
        out = [
            (self.similarity_to_goal(self.embed(frames[i : i + batch])) + 1) / 2 for i in range(0, len(frames), batch)
        ]
        return torch.cat(out).cpu().numpy().astype(np.float32)

    # --- what the predictor sends -------------------------------------------------------------
    #: Label channels per frame: Φ alone (the baselines' AIRL labels two).
    label_dim = 1

    def labels(self, frames, batch: int = 256) -> np.ndarray:
        """The per-frame label the learner composes rewards from: Φ(s)."""
        return self.potential(frames, batch)

    def score_curve(self, frames) -> np.ndarray:
        """Φ along an episode (what ``gcr reward inspect`` plots and ranks final frames by)."""
        return self.potential(frames)

    # --- checkpoints -----------------------------------------------------------------------
    def meta(self) -> dict:
        """The JSON beside the weights: everything needed to rebuild the model."""
        pre = getattr(self.encoder, "preprocess", None)
        return {
            "format": FORMAT,
            "gcr_version": __version__,
            "config": asdict(self.config),
            "step": self.step,
            "preprocess": asdict(pre) if pre is not None else None,
            "encoder_spec": self.encoder.spec(),
        }

    @classmethod
    def from_parts(cls, meta: dict, state: dict[str, torch.Tensor], where: str = "checkpoint") -> RewardModel:
        config = RewardModelConfig(**meta["config"])
        encoder = None
        if meta.get("encoder_spec"):
            encoder = encoder_from_spec(meta["encoder_spec"], meta.get("preprocess"))
        model = cls(config, encoder=encoder)
        state = dict(state)
        model.goals = state.pop("goals")
        missing, unexpected = model.load_state_dict({**state, "goals": model.goals}, strict=False)
        if missing or unexpected:
            raise GcrError(
                f"{where}: weights do not match encoder {meta['config']['encoder']!r}: "
                f"missing {missing[:10]}, unexpected {unexpected[:10]}"
            )
        model.step = int(meta.get("step", 0))
        return model.eval()


FORMAT = RewardModel.FORMAT


def read_checkpoint_files(path: str | os.PathLike) -> tuple[dict, dict[str, torch.Tensor], Path]:
    """(JSON metadata, tensors, path) of a reward checkpoint: a .safetensors file with a .json beside it."""
    from safetensors.torch import load_file

    path = Path(path).with_suffix(".safetensors")
    meta_path = path.with_suffix(".json")
    for p in (path, meta_path):
        if not p.exists():
            raise GcrError(f"{p}: missing; a reward checkpoint is a .safetensors file with a .json beside it")
    try:
        meta = json.loads(meta_path.read_text())
        state = load_file(str(path))
    except Exception as e:  # corrupt JSON or safetensors
        raise GcrError(f"{path}: unreadable reward checkpoint ({e}); use another checkpoint") from e
    return meta, state, path
