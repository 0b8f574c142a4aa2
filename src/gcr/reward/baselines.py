"""The paper's reward baselines from passive videos: Rank2Reward, GAIL, VICE and AIRL (Section VI).

Each learns from the same successful videos as GCR (no actions) and from frames of the agent's
own episodes (:class:`~gcr.reward.agent_frames.AgentFrameBuffer`), and labels every frame; the RL
learner composes a transition's reward from the labels of s and s′ (:mod:`gcr.reward.shaping`)
in the absolute form prior inverse-RL work uses, R' = 10·R + c·r(s′) (c = ``irl_reward_scale``,
1 by default: the rewards are log-odds, already on the scale of a few units).

    r2r   rank(s): the later of two frames of one successful video ranks higher (BCE);
          D(s): video frames against half video frames, half agent frames;
          r(s) = log σ(rank(s)) + λ·(log D(s) − log(1 − D(s))),  λ = 1
    gail  D(s): video frames against agent frames;  r(s) = log D(s) − log(1 − D(s))
    vice  D(s): goal frames (the last 1 − α of successful videos) against agent frames;
          r(s) = log p(goal | s) = log D(s)
    airl  f(s, s′) = g(s) + γ·h(s′) − h(s),  D(s, s′) = σ(f(s, s′)):
          video transitions against agent transitions;  r(s, s′) = f(s, s′); a frame's labels are (g, h)

AIRL is the state-only form *without* log π(a|s): passive videos have no actions, so π cannot be
evaluated on the positive transitions, and a log π on the agent's side alone would no longer
give AIRL's density ratio. D = σ(f) is then a transition classifier whose logit f estimates
log p_video(s, s′) − log p_agent(s, s′), and g + shaping h keeps AIRL's disentangled form.

Training, as Rank2Reward's public code: mixup (inputs and labels of a pooled batch mixed with
λ ~ Beta(1, 1); here on the preprocessed images), Gaussian "state noise" (std 0.01) on the
features the heads see, lr 1e-4, batch by backbone (256 R3M frozen, 128 LIV frozen, 32 / 16
fine-tuned). Rank2Reward's ranking learns from the videos only, so in a run it is trained
before RL and then kept (``rank_online``); until its discriminator has seen agent frames its
reward is the ranking term alone. Log-probabilities use log σ, so nothing is clipped.
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import asdict, dataclass, replace

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from gcr import __version__
from gcr.errors import GcrError
from gcr.reward.encoders import build_encoder, encoder_from_spec
from gcr.reward.model import CheckpointFiles, RewardModelConfig, frames_fit

__all__ = [
    "BASELINES",
    "FORMAT",
    "BaselineConfig",
    "BaselineRewardModel",
    "airl_f",
    "bce_with_mixup",
    "paper_batch_size",
]

BASELINES = ("r2r", "gail", "vice", "airl")
FORMAT = "gcr-irl-1"
LR_BASELINE = 1e-4  # the paper's Rank2Reward (+ GAIL, VICE, AIRL) table


@dataclass(frozen=True)
class BaselineConfig:
    """The baselines' settings, with the paper's values (its hyper-parameter table)."""

    method: str = "gail"
    #: Rank2Reward's λ: weight of the discriminator's log-odds in its reward.
    lam: float = 1.0
    mixup: bool = True  # paper
    mixup_alpha: float = 1.0  # mixing weight ~ Beta(alpha, alpha)
    #: Std of the Gaussian noise on the heads' input features (paper: state noise on; R2R's 0.01).
    state_noise: float = 0.01
    #: AIRL's shaping discount γ in f = g(s) + γ·h(s′) − h(s): the RL agent's (paper 0.96).
    gamma: float = 0.96
    hidden: int = 256
    #: Train the heads only, on a frozen (pretrained) encoder: the paper ran R2R on R3M and LIV
    #: backbones, frozen and fine-tuned.
    freeze_encoder: bool = False
    #: None: the paper's batch for the backbone (:func:`paper_batch_size`).
    batch_size: int | None = None
    #: Rank2Reward: keep training the ranking during RL (its public code trains it before RL only).
    rank_online: bool = False

    def __post_init__(self):
        if self.method not in BASELINES:
            raise GcrError(f"unknown baseline {self.method!r}; choose from {', '.join(BASELINES)}")
        if self.mixup_alpha <= 0 or self.state_noise < 0 or self.hidden < 1:
            raise GcrError(
                f"baseline settings out of range: mixup_alpha {self.mixup_alpha} (> 0), state_noise "
                f"{self.state_noise} (>= 0), hidden {self.hidden} (>= 1)"
            )
        if not 0.0 < self.gamma <= 1.0:
            raise GcrError(f"AIRL's gamma must be in (0, 1], got {self.gamma}")

    @property
    def label_dim(self) -> int:
        """Label channels per frame: (g, h) for AIRL, the reward r(s) for the others."""
        return 2 if self.method == "airl" else 1


def paper_batch_size(encoder: str, frozen: bool) -> int:
    """The paper's baseline batch: 256 (R3M frozen), 128 (LIV frozen), 32 (fine-tuned), 16 (LIV fine-tuned)."""
    clip = encoder.startswith("clip")
    if frozen:
        return 128 if clip else 256
    return 16 if clip else 32


# --- losses ------------------------------------------------------------------------------------


def bce_with_mixup(
    logits_of, inputs: list[torch.Tensor], targets: torch.Tensor, mix: tuple[float, torch.Tensor] | None
):
    """Binary cross-entropy of ``logits_of(*inputs)`` against ``targets``; with ``mix = (λ, perm)``
    the inputs and the targets are mixed with their permutation: λ·BCE(y) + (1 − λ)·BCE(y[perm])."""
    if mix is None:
        return F.binary_cross_entropy_with_logits(logits_of(*inputs), targets), targets
    lam, perm = mix
    mixed = [lam * x + (1.0 - lam) * x[perm] for x in inputs]
    logits = logits_of(*mixed)
    loss = lam * F.binary_cross_entropy_with_logits(logits, targets) + (1.0 - lam) * F.binary_cross_entropy_with_logits(
        logits, targets[perm]
    )
    return loss, lam * targets + (1.0 - lam) * targets[perm]


def airl_f(g_s: torch.Tensor, h_s: torch.Tensor, h_next: torch.Tensor, gamma: float) -> torch.Tensor:
    """AIRL's f(s, s′) = g(s) + γ·h(s′) − h(s)."""
    return g_s + gamma * h_next - h_s


# --- the model ---------------------------------------------------------------------------------


def _head(dim: int, hidden: int) -> nn.Sequential:
    return nn.Sequential(nn.Linear(dim, hidden), nn.ReLU(), nn.Linear(hidden, hidden), nn.ReLU(), nn.Linear(hidden, 1))


class BaselineRewardModel(CheckpointFiles, nn.Module):
    """Encoder(s) + heads of one baseline; :meth:`labels` gives the per-frame labels the learner composes.

    Rank2Reward has a ranking network and a discriminator, each with its own encoder (as in its
    public code): the discriminator's online updates leave the ranking untouched. The others
    have one encoder and one head (AIRL two: g and h).
    """

    FORMAT = FORMAT
    KIND = "gcr baseline reward"

    def __init__(
        self,
        config: RewardModelConfig = RewardModelConfig(),  # noqa: B008  (frozen: safe to share)
        baseline: BaselineConfig = BaselineConfig(),
        encoder: nn.Module | None = None,
        rank_encoder: nn.Module | None = None,
    ):
        super().__init__()
        if encoder is not None:
            config = replace(config, encoder=encoder.name, embed_dim=encoder.embed_dim)
        self.config, self.baseline = config, baseline
        self.encoder = (
            encoder if encoder is not None else build_encoder(config.encoder, config.embed_dim, config.image_size)
        )
        dim, hidden = self.encoder.embed_dim, baseline.hidden
        if baseline.method == "airl":
            self.g_head, self.h_head = _head(dim, hidden), _head(dim, hidden)
        else:
            self.disc_head = _head(dim, hidden)
        if baseline.method == "r2r":
            if rank_encoder is None:  # a loaded backbone is copied; from scratch, its own initialisation
                rank_encoder = (
                    copy.deepcopy(encoder)
                    if encoder is not None
                    else build_encoder(config.encoder, config.embed_dim, config.image_size)
                )
            self.rank_encoder = rank_encoder
            self.rank_head = _head(dim, hidden)
        if baseline.freeze_encoder:
            for enc in self._encoders():
                enc.requires_grad_(False)
        self.step = 0
        self.disc_steps = 0  # discriminator updates so far (R2R's reward is rank-only before the first)

    label_dim = property(lambda self: self.baseline.label_dim)

    def _encoders(self):
        return [self.encoder] + ([self.rank_encoder] if self.baseline.method == "r2r" else [])

    def train(self, mode: bool = True):
        super().train(mode)
        if self.baseline.freeze_encoder:  # a frozen backbone keeps its BatchNorm statistics
            for enc in self._encoders():
                enc.eval()
        return self

    def accepts(self, frame_shape: tuple[int, ...]) -> bool:
        return frames_fit(self.encoder, self.config.image_size, frame_shape)

    def preprocess(self, frames) -> torch.Tensor:
        """uint8 (B, H, W, 3) frames → the encoders' float input (both encoders share preprocessing)."""
        shape = tuple(np.shape(frames))
        if len(shape) != 4 or not self.accepts(shape[1:]):
            size = self.config.image_size
            raise GcrError(
                f"reward model {self.config.encoder!r} takes uint8 frames of shape (B, {size}, {size}, 3), "
                f"got {shape}; resize the frames (e.g. collect with --image-size {size})"
            )
        return self.encoder.preprocess(frames, device=next(self.parameters()).device)

    def features(self, x: torch.Tensor, encoder: nn.Module | None = None, generator: torch.Generator | None = None):
        """φ(x) the heads see; with a ``generator`` (training), plus Gaussian state noise."""
        encoder = encoder or self.encoder
        if self.baseline.freeze_encoder:
            with torch.no_grad():
                f = encoder(x).float()
        else:
            f = encoder(x).float()
        if generator is not None and self.baseline.state_noise > 0:
            f = f + self.baseline.state_noise * torch.randn(f.shape, generator=generator).to(f.device)
        return f

    # --- logits ------------------------------------------------------------------------------
    def disc_logits(self, x, generator=None) -> torch.Tensor:
        return self.disc_head(self.features(x, generator=generator)).squeeze(-1)

    def rank_logits(self, x, generator=None) -> torch.Tensor:
        return self.rank_head(self.features(x, self.rank_encoder, generator)).squeeze(-1)

    def airl_logits(self, x, x_next, generator=None) -> torch.Tensor:
        """f(s, s′) for preprocessed frames s, s′ (one encoder pass over both)."""
        f = self.features(torch.cat([x, x_next]), generator=generator)
        gh = torch.cat([self.g_head(f), self.h_head(f)], dim=1)
        n = len(x)
        return airl_f(gh[:n, 0], gh[:n, 1], gh[n:, 1], self.baseline.gamma)

    # --- labels --------------------------------------------------------------------------------
    @torch.no_grad()
    def labels(self, frames, batch: int = 256) -> np.ndarray:
        """Per-frame labels, float32: r(s) (N,) for r2r / gail / vice, (g(s), h(s)) (N, 2) for AIRL."""
        was_training = self.training
        self.eval()
        out = [self._frame_labels(self.preprocess(frames[i : i + batch])) for i in range(0, len(frames), batch)]
        self.train(was_training)
        if not out:
            return np.zeros((0,) if self.label_dim == 1 else (0, 2), np.float32)
        return torch.cat(out).cpu().numpy().astype(np.float32)

    def _frame_labels(self, x: torch.Tensor) -> torch.Tensor:
        m = self.baseline.method
        if m == "airl":
            f = self.features(x)
            return torch.cat([self.g_head(f), self.h_head(f)], dim=1)
        if m == "r2r":
            r = F.logsigmoid(self.rank_logits(x))
            return r + self.baseline.lam * self.disc_logits(x) if self.disc_steps > 0 else r
        d = self.disc_logits(x)
        return d if m == "gail" else F.logsigmoid(d)

    def score_curve(self, frames) -> np.ndarray:
        """The reward along an episode: r(s_t) per frame, or AIRL's f(s_t, s_{t+1}) per transition."""
        lab = self.labels(frames)
        if self.label_dim == 1:
            return lab
        return lab[:-1, 0] + self.baseline.gamma * lab[1:, 1] - lab[:-1, 1]

    # --- checkpoints ---------------------------------------------------------------------------
    def meta(self) -> dict:
        pre = getattr(self.encoder, "preprocess", None)
        return {
            "format": FORMAT,
            "gcr_version": __version__,
            "config": asdict(self.config),
            "baseline": asdict(self.baseline),
            "step": self.step,
            "disc_steps": self.disc_steps,
            "preprocess": asdict(pre) if pre is not None else None,
            "encoder_spec": self.encoder.spec(),
        }

    @classmethod
    def from_parts(cls, meta: dict, state: dict[str, torch.Tensor], where: str = "checkpoint") -> BaselineRewardModel:
        known = {f.name for f in dataclasses.fields(BaselineConfig)}
        baseline = BaselineConfig(**{k: v for k, v in meta["baseline"].items() if k in known})
        spec, pre = meta["encoder_spec"], meta.get("preprocess")
        encoder = encoder_from_spec(spec, pre)
        rank = encoder_from_spec(spec, pre) if baseline.method == "r2r" else None
        model = cls(RewardModelConfig(**meta["config"]), baseline, encoder=encoder, rank_encoder=rank)
        missing, unexpected = model.load_state_dict(dict(state), strict=False)
        if missing or unexpected:
            raise GcrError(
                f"{where}: weights do not match a {baseline.method} model on {spec.get('kind')!r}: "
                f"missing {missing[:10]}, unexpected {unexpected[:10]}"
            )
        model.step, model.disc_steps = int(meta.get("step", 0)), int(meta.get("disc_steps", 0))
        return model.eval()
