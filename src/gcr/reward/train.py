"""Pre-train / fine-tune the GCR reward model on passive videos plus failed-episode negatives.

One step: a VIP batch (o_0, g, o_t, o_{t+1}) from successful videos, goal pairs (g, g′) from two
different successful videos, and negatives from the negative buffer, embedded in one forward
pass. Periodic checkpoints (model, optimizer, sampler state) let ``resume`` continue exactly
where a run stopped; a NaN loss stops the run, names the step and keeps the last good checkpoint.
"""

from __future__ import annotations

import csv
import json
import os
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from gcr.checkpoint_io import load_optimizer, optimizer_tensors, write_safetensors_and_json
from gcr.errors import GcrError
from gcr.reward.baselines import BASELINES, LR_BASELINE, BaselineConfig
from gcr.reward.checkpoints import load_pretrained
from gcr.reward.encoders import bf16_autocast, channels_last
from gcr.reward.losses import GCRLossConfig, gcr_loss
from gcr.reward.model import RewardModel, RewardModelConfig
from gcr.reward.negatives import NegativeBuffer
from gcr.reward.sampling import Video, VideoSampler

#: The paper's learning rate is for a pretrained backbone; an encoder trained from scratch on a
#: few demos needs a far larger one to move at all in a CPU-sized budget. 3e-4 made GCR (SC)
#: oscillate on pick_cube (held-out AUC 0.62 at 150 and 0.60 at 300 steps); at 1e-4 it reaches
#: 0.98 at 600 steps (benchmarks/results/reward_quality_pick_cube.md).
LR_PRETRAINED = 1e-6
LR_SCRATCH = 1e-4
METHODS = ("gcr", *BASELINES)  # the trainers of gcr.reward.methods


@dataclass
class RewardTrainConfig:
    model: RewardModelConfig = field(default_factory=RewardModelConfig)
    loss: GCRLossConfig = field(default_factory=GCRLossConfig)
    steps: int = 2000
    batch_size: int = 32  # paper
    weight_decay: float = 1e-3  # paper
    lr: float | None = None  # None: LR_PRETRAINED with a pretrained backbone, else LR_SCRATCH
    #: A VIP / LIV / R3M / torchvision file to start the encoder from (``model.encoder`` None or
    #: the architecture it holds); sets the paper's fine-tuning lr unless ``lr`` is given.
    pretrained: str | None = None
    pretrained_kind: str | None = None  # vip / liv / r3m / torchvision; None detects it
    checkpoint_every: int = 250
    log_every: int = 10
    target_embodiment: str = "panda"
    alpha: float = 0.95  # goals (and negatives) from the last 5% of a video
    #: Random-shift augmentation (DrQ's: pad by this many edge pixels, crop back) on every frame
    #: of a step; 0 (default) turns it off. In our pick_cube pilots a 2–4 px shift made a small
    #: conv trained from scratch collapse to one embedding, so it is opt-in.
    augment_shift: int = 0
    seed: int = 0
    threads: int = 1
    #: "gcr": the GCR / VIP losses of ``loss``; or a baseline (r2r, gail, vice, airl) whose settings
    #: are ``baseline`` (:mod:`gcr.reward.baselines`).
    method: str = "gcr"
    baseline: BaselineConfig = field(default_factory=BaselineConfig)
    #: bf16 autocast + channels_last for the training passes (GCR / VIP); None: where the hardware has bf16
    #: units (:func:`gcr.agents.speed.resolve_bf16`). Labelling stays fp32.
    bf16: bool | None = None

    def __post_init__(self):
        if self.method not in METHODS:
            raise GcrError(f"unknown reward method {self.method!r}; choose from {', '.join(METHODS)}")
        if self.method != "gcr" and self.baseline.method != self.method:
            self.baseline = replace(self.baseline, method=self.method)

    @property
    def learning_rate(self) -> float:
        if self.lr is not None:
            return self.lr
        if self.method != "gcr":
            return LR_BASELINE  # the paper's 1e-4 for the baselines, pretrained backbone or not
        return LR_PRETRAINED if self.pretrained else LR_SCRATCH


class RewardTrainer:
    """GCR / VIP training; :class:`gcr.reward.baseline_trainer.BaselineTrainer` reuses its loop and checkpoints."""

    def __init__(
        self,
        cfg: RewardTrainConfig,
        videos: list[Video],
        negatives: NegativeBuffer | None,
        out_dir: str | os.PathLike,
        model: RewardModel | None = None,
    ):
        torch.set_num_threads(max(1, cfg.threads))
        torch.manual_seed(cfg.seed)
        self.cfg, self.out = cfg, Path(out_dir)
        self.sampler = VideoSampler(videos, cfg.target_embodiment, cfg.alpha, seed=cfg.seed)
        self.model = model or self.build_model()
        frame_shape = self.sampler.videos[0].frames.shape[1:]
        size = cfg.model.image_size
        if not self.model.accepts(frame_shape):
            raise GcrError(
                f"videos are {frame_shape[0]}x{frame_shape[1]} but the encoder is set for {size}x{size}; "
                f"pass --image-size {frame_shape[0]} or re-import the videos with --size {size}"
            )
        self.negatives = negatives
        self.bf16 = self._resolve_bf16()
        if self.bf16:
            channels_last(self.model.encoder)  # 2-4x faster conv training with bf16 on CPU
        trainable = [p for p in self.model.parameters() if p.requires_grad]
        self.opt = torch.optim.AdamW(trainable, lr=cfg.learning_rate, weight_decay=cfg.weight_decay)
        self.gen = torch.Generator().manual_seed(cfg.seed)
        self.neg_rng = np.random.default_rng(cfg.seed + 1)
        self.aug_rng = np.random.default_rng(cfg.seed + 2)
        self.history: list[dict] = []

    def _resolve_bf16(self) -> bool:
        """bf16 for GCR / VIP steps where it is fast (or asked for); a baseline's own step stays fp32."""
        from gcr.agents.speed import resolve_bf16

        return self.cfg.method == "gcr" and resolve_bf16(self.cfg.bf16, torch.device("cpu"))

    def build_model(self) -> RewardModel:
        cfg = self.cfg
        if cfg.pretrained:
            name = cfg.model.encoder if cfg.model.encoder != "small_conv" else None
            return RewardModel(cfg.model, encoder=load_pretrained(name, cfg.pretrained, cfg.pretrained_kind))
        return RewardModel(cfg.model)

    def refresh(self) -> None:
        """Before a checkpoint: the goal embedding from the current encoder."""
        self.model.set_goals(self.sampler.goal_frames())

    def missing_data(self) -> str | None:
        """Why :meth:`train` cannot take a step (None: it can)."""
        return None

    # --- one step --------------------------------------------------------------------------
    def step(self) -> dict[str, float]:
        b = self.cfg.batch_size
        vip = self.sampler.sample_vip(b)
        parts = [vip["init"], vip["goal"], vip["t"], vip["t1"]]
        use_pairs = self.cfg.loss.contrastive != "none" and len(self.sampler.videos) >= 2
        if use_pairs:
            parts += list(self.sampler.sample_goal_pairs(b))
        n_neg = 0
        if use_pairs and self.negatives is not None and len(self.negatives):
            parts.append(self.negatives.sample(b, self.neg_rng))
            n_neg = b
        self.model.train()
        frames = np.concatenate(parts)
        if self.cfg.augment_shift:
            frames = self.augment(frames)
        with bf16_autocast(self.bf16):
            emb = self.model.embed(frames)  # fp32 and unit-norm out of it; the loss runs in fp32
        chunks = list(torch.split(emb, b))
        e0, eg, et, et1 = chunks[:4]
        g, g_pos = (chunks[4], chunks[5]) if use_pairs else (None, None)
        # Every goal against all B negatives of the step, (B, K, D): InfoNCE needs several negatives
        # per goal (with one, its log-mean-exp is the SC term exactly), and SC's mean over them is
        # the same expectation with less variance.
        g_neg = chunks[6].unsqueeze(0).expand(b, -1, -1) if n_neg else None
        loss, stats = gcr_loss(e0, eg, et, et1, g, g_pos, g_neg, self.cfg.loss, self.gen)
        if not torch.isfinite(loss):
            raise FloatingPointError
        self.opt.zero_grad(set_to_none=True)
        loss.backward()
        self.opt.step()
        self.model.step += 1
        return {"step": self.model.step, "loss": float(loss.detach()), **{k: float(v) for k, v in stats.items()}}

    def augment(self, frames: np.ndarray) -> np.ndarray:
        """DrQ's random shift (:func:`gcr.agents.networks.random_shift`) with offsets from ``aug_rng``,
        drawn as earlier runs drew them (rows, then columns), so a resumed or repeated run shifts alike."""
        from gcr.agents.networks import random_shift

        pad = self.cfg.augment_shift
        offsets = self.aug_rng.integers(0, 2 * pad + 1, size=(2, len(frames))).T
        return random_shift(
            torch.from_numpy(frames), pad, shift=torch.from_numpy(np.ascontiguousarray(offsets))
        ).numpy()

    # --- checkpoints -----------------------------------------------------------------------
    def _rngs(self) -> dict[str, np.random.Generator]:
        """The NumPy generators a checkpoint restores, so a resumed run draws what it would have."""
        return {"sampler_rng": self.sampler.rng, "neg_rng": self.neg_rng, "aug_rng": self.aug_rng}

    def save(self, name: str = "latest") -> Path:
        ckpt = self.model.save(self.out / f"reward_{name}", extra={"train": _jsonable(asdict(self.cfg))})
        tensors, meta = optimizer_tensors(self.opt)
        for key, rng in self._rngs().items():
            meta[key] = rng.bit_generator.state
        meta["torch_gen"] = self.gen.get_state().tolist()
        write_safetensors_and_json(self.out / f"optim_{name}", tensors or {"_empty": torch.zeros(0)}, meta)
        return ckpt

    def resume(self, name: str = "latest") -> None:
        from safetensors.torch import load_file

        path = self.out / f"reward_{name}.safetensors"
        if not path.exists():
            raise GcrError(f"nothing to resume in {self.out}: {path.name} not found; start without --resume")
        loaded = type(self.model).load(path)
        if hasattr(loaded, "goals"):
            self.model.goals = loaded.goals  # goals first: their size varies
        self.model.load_state_dict(loaded.state_dict())
        self.model.step = loaded.step
        if hasattr(loaded, "disc_steps"):
            self.model.disc_steps = loaded.disc_steps
        meta = json.loads((self.out / f"optim_{name}.json").read_text())
        tensors = {k: v for k, v in load_file(str(self.out / f"optim_{name}.safetensors")).items() if k != "_empty"}
        load_optimizer(self.opt, tensors, meta)
        for key, rng in self._rngs().items():
            if key in meta:
                rng.bit_generator.state = meta[key]
        self.gen.set_state(torch.tensor(meta["torch_gen"], dtype=torch.uint8))
        hist = self.out / "reward_history.csv"
        if hist.exists():
            with open(hist) as f:
                self.history = [
                    {k: float(v) for k, v in row.items()}
                    for row in csv.DictReader(f)
                    if float(row["step"]) <= self.model.step
                ]

    # --- the loop --------------------------------------------------------------------------
    def train(self, progress: bool = True) -> dict:
        self.out.mkdir(parents=True, exist_ok=True)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=self.cfg.steps, initial=self.model.step, desc="reward", unit="step")
        t0, start = time.time(), self.model.step
        problem = self.missing_data()
        if problem:
            raise GcrError(problem)
        try:
            while self.model.step < self.cfg.steps:
                try:
                    row = self.step()
                except FloatingPointError:
                    self._finish()
                    raise GcrError(
                        f"the reward loss became NaN/inf at step {self.model.step + 1}; stopped. The last good "
                        f"checkpoint is {self.out / 'reward_latest.safetensors'}; lower --lr and --resume"
                    ) from None
                if row["step"] % self.cfg.log_every == 0 or row["step"] == self.cfg.steps:
                    self.history.append(row)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(loss=f"{row['loss']:.3f}")
                if row["step"] % self.cfg.checkpoint_every == 0:
                    self._goals_and_save()
        finally:
            if bar is not None:
                bar.close()
        self._goals_and_save()
        self._finish()
        steps = self.model.step - start
        return {
            "steps": steps,
            "seconds": time.time() - t0,
            "final_loss": self.history[-1]["loss"] if self.history else None,
            "checkpoint": str(self.out / "reward_latest.safetensors"),
        }

    def _goals_and_save(self) -> None:
        self.refresh()
        self.save("latest")

    def _finish(self) -> None:
        if not self.history:
            return
        keys = sorted({k for row in self.history for k in row}, key=lambda k: (k != "step", k))
        with open(self.out / "reward_history.csv", "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=keys)
            w.writeheader()
            w.writerows(self.history)
        plot_history(self.history, self.out / "reward_loss.png")


def plot_history(history: list[dict], path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 3.5), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    steps = [r["step"] for r in history]
    for key in ("loss", "vip/td", "gcr/sc", "gcr/ic", "gcr/pos_sim", "gcr/neg_sim", "r2r/rank", "disc/loss"):
        if any(key in r for r in history):
            ax.plot(steps, [r.get(key, np.nan) for r in history], label=key)
    ax.set_xlabel("step")
    ax.set_title("reward model training")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(path)


def _jsonable(d):
    return json.loads(json.dumps(d, default=str))
