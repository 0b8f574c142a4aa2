"""The baselines' training step (Rank2Reward, GAIL, VICE, AIRL) on :class:`RewardTrainer`'s loop and checkpoints.

The models, losses and settings are in :mod:`gcr.reward.baselines`; this is how one optimiser step
samples videos and the agent's frames for each of them.
"""

from __future__ import annotations

import numpy as np
import torch

from gcr.errors import GcrError
from gcr.reward.baselines import BaselineConfig, BaselineRewardModel, bce_with_mixup, paper_batch_size
from gcr.reward.checkpoints import load_pretrained
from gcr.reward.train import RewardTrainer


class BaselineTrainer(RewardTrainer):
    """One optimiser step of a baseline per :meth:`step`, with RewardTrainer's checkpoints and loop.

    ``agent_frames`` may be empty at first (a run's start): the discriminator then waits, counted
    in ``skipped_empty``, and Rank2Reward trains its ranking alone.
    """

    def __init__(self, cfg, videos, agent_frames, out_dir, model: BaselineRewardModel | None = None):
        self.bcfg: BaselineConfig = cfg.baseline
        self.agent_frames = agent_frames
        super().__init__(cfg, videos, None, out_dir, model)
        self.batch = self.bcfg.batch_size or paper_batch_size(self.model.config.encoder, self.bcfg.freeze_encoder)
        self.mix_rng = np.random.default_rng(cfg.seed + 3)
        self.online = False  # set by the reward learner once RL starts (R2R's ranking is then kept)
        self.skipped_empty = 0

    def build_model(self) -> BaselineRewardModel:
        cfg = self.cfg
        encoder = None
        if cfg.pretrained:
            name = cfg.model.encoder if cfg.model.encoder != "small_conv" else None
            encoder = load_pretrained(name, cfg.pretrained, cfg.pretrained_kind)
        elif self.bcfg.freeze_encoder:
            raise GcrError(
                "a frozen encoder needs pretrained weights (--pretrained FILE): a frozen random encoder "
                "gives the discriminator random features"
            )
        return BaselineRewardModel(cfg.model, self.bcfg, encoder=encoder)

    def _rngs(self) -> dict[str, np.random.Generator]:
        return {**super()._rngs(), "mix_rng": self.mix_rng}

    def refresh(self) -> None:
        """Nothing to refresh before a checkpoint: the baselines have no goal embedding."""

    @property
    def trains_ranking(self) -> bool:
        return self.bcfg.method == "r2r" and (not self.online or self.bcfg.rank_online)

    def _mix(self, n: int):
        if not self.bcfg.mixup:
            return None
        return float(self.mix_rng.beta(self.bcfg.mixup_alpha, self.bcfg.mixup_alpha)), torch.randperm(
            n, generator=self.gen
        )

    def _labels(self, n_pos: int, n_neg: int) -> torch.Tensor:
        return torch.cat([torch.ones(n_pos), torch.zeros(n_neg)])

    def step(self) -> dict[str, float]:
        m, b, model = self.bcfg.method, self.batch, self.model
        self.model.train()
        losses, stats = [], {}
        if self.trains_ranking:
            early, late = self.sampler.sample_rank_pairs(b)
            x = model.preprocess(np.concatenate([early, late]))
            later = torch.cat([torch.zeros(b), torch.ones(b)])  # target 1: the later frame of the pair
            loss, _ = bce_with_mixup(lambda x: model.rank_logits(x, self.gen), [x], later, self._mix(2 * b))
            losses.append(loss)
            stats["r2r/rank"] = loss
        if len(self.agent_frames or ()) == 0:
            self.skipped_empty += 1
        else:
            agent = self.agent_frames
            if m == "airl":
                pos, pos1 = self.sampler.sample_transitions(b)
                neg, neg1 = agent.sample_pairs(b, self.neg_rng)
                x = model.preprocess(np.concatenate([pos, neg]))
                x1 = model.preprocess(np.concatenate([pos1, neg1]))
                logits_of, inputs = (lambda x, x1: model.airl_logits(x, x1, self.gen)), [x, x1]
            else:
                pos = self.sampler.sample_goals(b) if m == "vice" else self.sampler.sample_frames(b)
                if m == "r2r":  # negatives: half video frames, half the agent's
                    neg = np.concatenate([self.sampler.sample_frames(b // 2), agent.sample(b - b // 2, self.neg_rng)])
                else:
                    neg = agent.sample(b, self.neg_rng)
                logits_of, inputs = (
                    (lambda x: model.disc_logits(x, self.gen)),
                    [model.preprocess(np.concatenate([pos, neg]))],
                )
            loss, _ = bce_with_mixup(logits_of, inputs, self._labels(b, b), self._mix(2 * b))
            losses.append(loss)
            stats["disc/loss"] = loss
        if not losses:
            return {"step": model.step, "skipped": 1.0}
        total = sum(losses)
        if not torch.isfinite(total):
            raise FloatingPointError
        self.opt.zero_grad(set_to_none=True)
        total.backward()
        self.opt.step()
        model.step += 1
        if "disc/loss" in stats:
            model.disc_steps += 1
        return {"step": model.step, "loss": float(total.detach()), **{k: float(v.detach()) for k, v in stats.items()}}

    def missing_data(self) -> str | None:
        if self.bcfg.method != "r2r" and len(self.agent_frames or ()) == 0:
            return (
                f"{self.bcfg.method} learns from agent frames and has none: pass failed episodes as agent "
                "frames (--negatives FILE with near-misses or random episodes)"
            )
        return None
