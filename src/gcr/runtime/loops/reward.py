"""The reward learner and the reward predictor as step loops.

:class:`RewardLoop` fine-tunes the reward model (GCR, its ablations, or a baseline: one trainer
from :func:`gcr.reward.train.make_trainer`) on the passive videos plus what the agent's finished
episodes give it: the final frames of failures (GCR's negatives), every frame (the baselines'
agent frames) or successes as new videos (``vip-online``). Every ``publish_every`` steps it
publishes a frozen copy, a :class:`PhiPredictor` whose ``version`` is the training step: the
labeller asks it for Φ and the staleness bound counts those versions.
"""

from __future__ import annotations

import copy
import logging
from pathlib import Path

import numpy as np

from gcr.checkpoint_io import atomic_path, read_json, write_json
from gcr.errors import GcrError
from gcr.reward.negatives import tail_indices

log = logging.getLogger(__name__)

#: Reward steps per env step in-process when ``reward_model.steps_per_env_step`` is unset: what the
#: CPU preset's wall-clock cap (2 steps/s) gave the committed lock-step cells (0.17-0.25).
DEFAULT_STEPS_PER_ENV_STEP = 0.2


class PhiPredictor:
    """A published reward checkpoint: labels frames with it (Φ, or a baseline's per-frame reward)."""

    def __init__(self, model, version: int):
        import torch

        # fp32 in the default layout, whatever the trainer uses (bf16 training keeps convs channels_last):
        # a published copy labels alike whether it was copied live or loaded from its file.
        self.model, self.version = model.to(memory_format=torch.contiguous_format), int(version)
        self.model.eval()

    def label(self, frames: np.ndarray) -> np.ndarray:
        import torch

        with torch.inference_mode():
            return self.model.labels(np.ascontiguousarray(frames), batch=256)


def resize_videos(videos, size: int):
    """The videos' frames at the run's image size (in place)."""
    from gcr.data.video import resize_frames

    for v in videos:
        v.frames = resize_frames(v.frames, size)
    return videos


class RewardLoop:
    """One run's reward learner: trainer, negative / agent-frame buffers, online videos, publishing."""

    def __init__(self, cfg, trainer, videos, negatives, agent_frames):
        self.cfg, self.trainer, self.videos = cfg, trainer, videos
        self.negatives, self.agent_frames = negatives, agent_frames
        self.model = trainer.model
        self.online_videos: list = []
        self.online = cfg.trains_reward_online
        ratio = cfg.reward_model.steps_per_env_step
        self.steps_per_env_step = DEFAULT_STEPS_PER_ENV_STEP if ratio is None else float(ratio)
        self.online_from: int | None = None
        self.pace_from = cfg.reward_model.pace_from
        self.online_env_step: int | None = None  # the env step of the first paced call once online
        self.negatives_in = self.agent_frames_in = 0
        self.nan_restarts = 0
        self.ema: dict[str, float] = {}
        self.predictor: PhiPredictor | None = None
        self._good: tuple[dict, dict] | None = None  # weights + optimizer at the last publish (NaN recovery)

    # --- building ------------------------------------------------------------------------------
    @staticmethod
    def parts(cfg):
        """The run's videos (at its image size) and empty negative / agent-frame buffers."""
        from gcr.reward.agent_frames import AgentFrameBuffer
        from gcr.reward.negatives import NegativeBuffer
        from gcr.reward.sampling import load_videos

        r, size = cfg.reward_model, cfg.env.image_size
        paths = cfg.reward_videos()
        videos = resize_videos(load_videos(paths, camera=cfg.env.reward_camera), size) if paths else []
        negatives = NegativeBuffer(r.negative_capacity, (size, size, 3), r.alpha)
        agent_frames = AgentFrameBuffer(r.agent_frames_capacity, (size, size, 3), r.alpha) if cfg.is_baseline else None
        return videos, negatives, agent_frames

    @classmethod
    def create(cls, cfg, staging: Path, parts=None) -> RewardLoop:
        """From ``reward_model.init`` or a fresh model; failed episodes in the video files seed the buffers.
        ``parts``: :meth:`parts` already made by the caller."""
        from gcr.reward.methods import load_reward_model, make_trainer

        r = cfg.reward_model
        videos, negatives, agent_frames = parts or cls.parts(cfg)
        model = load_reward_model(r.init) if r.init else None
        if model is not None and (getattr(model, "baseline", None) is None) == cfg.is_baseline:
            raise GcrError(
                f"reward_model.init {r.init} is a {type(model).__name__} checkpoint, which reward "
                f"{cfg.reward!r} cannot fine-tune; pass a checkpoint trained for {cfg.reward}"
            )
        if not videos:
            raise GcrError("the reward learner needs passive videos (--videos) to fine-tune on")
        trainer = make_trainer(
            cfg.reward_train_config(), videos, staging, negatives=negatives, agent_frames=agent_frames, model=model
        )
        for v in videos:
            if v.success:
                continue
            if cfg.sends_negatives or cfg.reward_settings.contrastive != "none":
                negatives.add_episode(v.frames, False)
            if agent_frames is not None:
                agent_frames.add_episode(v.frames)
        return cls(cfg, trainer, videos, negatives, agent_frames)

    # --- pre-training and the online phase -----------------------------------------------------
    def pretrain(self, on_step=None, should_stop=None) -> None:
        """``reward_model.pretrain_steps`` steps on the videos (none with ``reward_model.init``); ``on_step(step)``
        after each, and an early end once ``should_stop()`` says so (the process role asked to stop)."""
        if self.cfg.reward_model.init:
            return
        problem = self.trainer.missing_data()
        if problem:
            log.warning("no pre-training: %s; the discriminator starts with the first agent episode", problem)
            return
        while self.model.step < self.cfg.reward_model.pretrain_steps and not (should_stop and should_stop()):
            self.train_step()
            if on_step is not None:
                on_step(self.model.step)

    def go_online(self) -> None:
        """RL starts: Rank2Reward's ranking stays as pre-trained; the first checkpoint is published."""
        self.trainer.online = True
        if self.online_from is None:
            self.online_from = self.model.step
        self.publish()

    def steps_due(self, env_steps: int) -> int:
        """Reward steps the env steps so far allow (``steps_per_env_step``), 0 for a frozen reward.

        With ``pace_from`` "online" the env steps count from the first call after :meth:`go_online` (RL's
        first window), so the warm-up's env steps are not owed at once; with "start", from env step 0."""
        if not self.online:
            return 0
        if self.pace_from == "online":
            if self.online_env_step is None:
                self.online_env_step = int(env_steps)
            env_steps -= self.online_env_step
        return max(0, (self.online_from or 0) + int(self.steps_per_env_step * env_steps) - self.model.step)

    def train_step(self) -> bool:
        try:
            row = self.trainer.step()
        except FloatingPointError:
            self.nan_restarts += 1
            log.error("reward loss became NaN/inf at step %d; back to the last published checkpoint", self.model.step)
            if self._good is not None:
                self.model.load_state_dict(self._good[0])
                self.trainer.opt.load_state_dict(self._good[1])
            self.model.step += 1  # the pace goes on: a step that cannot be taken is not retried forever
            return False
        if row.get("skipped"):  # a baseline without agent frames yet
            return False
        for k, v in row.items():
            if k != "step":
                self.ema[k] = v if k not in self.ema else 0.9 * self.ema[k] + 0.1 * v
        if self.online_from is not None and self.model.step % max(1, self.cfg.reward_model.publish_every) == 0:
            self.publish()
        return True

    def publish(self) -> None:
        """Refresh the goal embedding and freeze a copy as the predictor (version = training step)."""
        self.trainer.refresh()
        version = max(1, self.model.step)
        if self.predictor is not None and self.predictor.version >= version:
            return
        self.predictor = PhiPredictor(copy.deepcopy(self.model), version)
        self.model.train()
        self._good = (copy.deepcopy(self.model.state_dict()), copy.deepcopy(self.trainer.opt.state_dict()))

    def add_episode(self, frames: np.ndarray | None, success: bool, episode: int) -> None:
        """What a finished agent episode gives the reward learner."""
        if frames is None:
            return
        cfg = self.cfg
        if self.agent_frames is not None:
            self.add_agent_frames(frames)
        if not success and cfg.sends_negatives:
            self.add_negatives(frames[tail_indices(len(frames), self.negatives.alpha)])
        elif success and cfg.sends_videos:
            self.add_video(frames, f"online:{episode}")

    # The three things an episode gives, one by one: the process placement's actor sends them so.
    def add_negatives(self, tail: np.ndarray) -> None:
        """A failed episode's final frames (its tail, ``reward_model.alpha``) as negatives."""
        self.negatives_in += self.negatives.add_frames(tail)

    def add_agent_frames(self, frames: np.ndarray) -> None:
        """Every frame of an agent episode, for a discriminator baseline (ignored by GCR / VIP)."""
        if self.agent_frames is not None:
            self.agent_frames_in += self.agent_frames.add_episode(frames)

    def add_video(self, frames: np.ndarray, name: str) -> None:
        """A successful episode as one more video (``vip-online``); the newest ``reward_model.online_videos``."""
        from gcr.reward.sampling import Video, VideoSampler

        self.online_videos.append(Video(np.array(frames), True, self.cfg.reward_model.target_embodiment, name))
        del self.online_videos[: -max(1, self.cfg.reward_model.online_videos)]
        old = self.trainer.sampler
        new = VideoSampler(self.videos + self.online_videos, old.target, old.alpha)
        new.rng = old.rng
        self.trainer.sampler = new

    # --- checkpoints ---------------------------------------------------------------------------
    # Two parts, because the process placement saves them at different paces: the model (small) at
    # every publish, the buffers (up to GBs of frames) every ``reward_model.negatives_snapshot_s``.
    def save(self, folder: Path) -> None:
        self.save_data(folder)
        self.save_model(folder)

    def save_model(self, folder: Path) -> None:
        """Model, optimizer and sampler (the trainer's files), the schedule's counters, the published copy."""
        folder.mkdir(parents=True, exist_ok=True)
        self.trainer.out = folder
        self.trainer.save("latest")
        pv = self.predictor.version if self.predictor is not None else None
        write_json(
            folder / "reward_loop.json",
            {
                "online_from": self.online_from,
                "online_env_step": self.online_env_step,
                "nan_restarts": self.nan_restarts,
                "ema": self.ema,
                "predictor_version": pv,
            },
        )
        if self.predictor is not None and pv != self.model.step:  # the published copy differs from the live model
            self.predictor.model.save(folder / "published")

    def save_data(self, folder: Path) -> None:
        """What the agent's episodes gave: negatives, agent frames, online videos, and their counts."""
        folder.mkdir(parents=True, exist_ok=True)
        self.negatives.save(folder / "negatives.safetensors")
        if self.agent_frames is not None:
            self.agent_frames.save(folder / "agent_frames.safetensors")
        if self.online_videos:
            with atomic_path(folder / "online_videos.npz") as tmp:
                np.savez(tmp, **{v.name.replace(":", "_"): v.frames for v in self.online_videos})
        write_json(
            folder / "reward_data.json",
            {
                "negatives_in": self.negatives_in,
                "agent_frames_in": self.agent_frames_in,
                "online_videos": [v.name for v in self.online_videos],
            },
        )

    @classmethod
    def load(cls, cfg, folder: Path, data: Path | None = None) -> RewardLoop:
        """The loop as saved: the model part from ``folder``, the data part from ``data`` (default: ``folder``)."""
        from gcr.reward.methods import load_reward_model, make_trainer

        data = folder if data is None else data
        videos, negatives, agent_frames, online, st = cls._load_data(cfg, data)
        trainer = make_trainer(
            cfg.reward_train_config(), videos + online, folder, negatives=negatives, agent_frames=agent_frames
        )
        trainer.resume("latest")
        self = cls(cfg, trainer, videos, negatives, agent_frames)
        self.online_videos = online
        self.negatives_in, self.agent_frames_in = st["negatives_in"], st["agent_frames_in"]
        m = read_json(folder / "reward_loop.json", {"online_from": None, "nan_restarts": 0, "ema": {}})
        self.online_from, self.nan_restarts, self.ema = m["online_from"], m["nan_restarts"], m["ema"]
        self.online_env_step = m.get("online_env_step")
        trainer.online = self.online_from is not None
        pv = m.get("predictor_version")
        if pv is not None:
            published = folder / "published.safetensors"
            model = load_reward_model(str(published)) if published.exists() else copy.deepcopy(self.model)
            self.predictor = PhiPredictor(model, pv)
            self.model.train()
            self._good = (copy.deepcopy(self.model.state_dict()), copy.deepcopy(self.trainer.opt.state_dict()))
        return self

    @classmethod
    def _load_data(cls, cfg, folder: Path):
        """Videos, buffers, online videos and counts saved by :meth:`save_data`: empty buffers where none were
        saved yet (also checkpoints from before ``reward_data.json``, whose counts are in ``reward_loop.json``)."""
        from gcr.reward.agent_frames import AgentFrameBuffer
        from gcr.reward.negatives import NegativeBuffer
        from gcr.reward.sampling import Video

        videos, negatives, agent_frames = cls.parts(cfg)
        if (folder / "negatives.safetensors").exists():
            negatives = NegativeBuffer.load(folder / "negatives.safetensors")
        if agent_frames is not None and (folder / "agent_frames.safetensors").exists():
            agent_frames = AgentFrameBuffer.load(folder / "agent_frames.safetensors")
        st = read_json(folder / "reward_data.json") or read_json(
            folder / "reward_loop.json", {"negatives_in": 0, "agent_frames_in": 0, "online_videos": []}
        )
        online = []
        if st["online_videos"]:
            with np.load(folder / "online_videos.npz") as z:
                for name in st["online_videos"]:
                    frames = z[name.replace(":", "_")]
                    online.append(Video(frames, True, cfg.reward_model.target_embodiment, name))
        return videos, negatives, agent_frames, online, st

    # --- what it reports -----------------------------------------------------------------------
    def losses(self) -> dict:
        """The losses' moving averages as scalars (``loss_KEY``)."""
        return {f"loss_{k.replace('/', '_')}": v for k, v in self.ema.items()}

    def stats(self) -> dict:
        return {
            "step": self.model.step,
            "version": self.predictor.version if self.predictor is not None else None,
            "negatives": len(self.negatives),
            "agent_frames": len(self.agent_frames) if self.agent_frames is not None else None,
            **self.losses(),
        }
