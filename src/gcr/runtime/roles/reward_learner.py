"""The reward learner: GCR fine-tuning on passive videos plus the agent's failures; publishes checkpoints.

Start-up: resume its own state when the run folder has it; else start from ``reward_model.init``
(a ``gcr reward train`` checkpoint) or pre-train ``reward_model.pretrain_steps`` steps on the
videos (failed episodes in the video files seed the negative buffer). Then, while the run goes:

* failed episodes' final frames arrive from the actor (reliable stream) and are appended to a
  write-ahead log before they are acknowledged and added to the negative buffer;
* one GCR step at a time (``reward.train.RewardTrainer``), at most
  ``reward_model.max_steps_per_s``, or, with ``reward_model.steps_per_env_step``, as many as the
  env steps reported at the actor's episode ends allow (kind ``env_steps``), so that a lock-step
  run's reward steps follow its env steps rather than the machine's load; every
  ``reward_model.publish_every`` steps the goal embedding is refreshed, the model is
  checkpointed, then published (version = training step), so a restarted learner never
  publishes a version number twice;
* every ``reward_model.negatives_snapshot_s`` the negative buffer is saved with the stream
  progress and the log restarts: kill -9 loses no negative.

``vip-frozen`` publishes once and trains no further; ``vip-online`` trains the VIP loss only,
on the passive videos plus the agent's successful episodes.

The baselines (``r2r``, ``gail``, ``vice``, ``airl``; :mod:`gcr.reward.baselines`) train their
discriminator on the videos against *every* frame of the agent's episodes, which the actor
streams on the same reliable, write-ahead-logged channel (kind ``agent_frames``) into an
:class:`~gcr.reward.agent_frames.AgentFrameBuffer` snapshotted with the negatives. Streaming
rather than reading the learner's replay keeps the learner's loop free of a second consumer and
gives kill -9 of either learner the same guarantee. Failed episodes in the video files seed the
buffer; while it is empty the discriminator waits (counted), and Rank2Reward pre-trains its
ranking alone, which then stays fixed during RL as in its public code.
"""

from __future__ import annotations

import json
import time

import numpy as np

from gcr.checkpoint_io import CheckpointDir, atomic_path, read_json, write_json
from gcr.errors import GcrError
from gcr.messaging.pubsub import Publisher
from gcr.messaging.reliable import ReliableReceiver
from gcr.messaging.wal import WriteAheadLog
from gcr.runtime.loops.reward import RewardLoop
from gcr.runtime.roles.common import RateMeter, RoleBase


def model_message(model) -> dict:
    """A checkpoint as raw arrays + the JSON that the model's ``save`` writes beside them."""
    tensors = {k: v.detach().cpu().contiguous().numpy() for k, v in model.state_dict().items()}
    return {"tensors": tensors, "meta": json.dumps(model.meta())}


class RewardLearner(RoleBase):
    def __init__(self, ctx, run_dir, addresses=None):
        super().__init__(ctx, "reward_learner", run_dir, addresses)
        from gcr.reward.agent_frames import AgentFrameBuffer
        from gcr.reward.methods import make_trainer
        from gcr.reward.negatives import NegativeBuffer

        cfg = self.cfg
        self.rcfg = cfg.reward_train_config()
        self.set_status(phase="loading videos")
        self.videos, self.negatives, self.agent_frames = RewardLoop.parts(cfg)
        self.online_videos: list = []
        self.agent_frames_in = 0
        self.rejected = 0  # stream items refused (wrong frame shape ...), logged
        self.wal = WriteAheadLog(self.state_dir / "wal")
        self.state_path = self.state_dir / "state.json"
        state = read_json(self.state_path)
        self.progress: dict = {}
        self.nan_restarts = 0
        self.history: list[dict] = []
        self.negatives_in = 0
        self.env_steps = 0  # the actor's env steps at its last reported episode end
        self.online_from: int | None = None  # reward step at which RL began (the pace's zero)
        wal_from = 0
        self.ckpt_index = 0
        self.checkpoints = CheckpointDir(self.state_dir, required=("reward_latest.safetensors", "optim_latest.json"))
        latest = self.checkpoints.latest()
        resumed = state is not None and latest is not None
        if resumed:
            if (self.state_dir / "negatives.safetensors").exists() and state.get("negatives_saved"):
                self.negatives = NegativeBuffer.load(self.state_dir / "negatives.safetensors")
            if (
                self.agent_frames is not None
                and (self.state_dir / "agent_frames.safetensors").exists()
                and state.get("negatives_saved")
            ):
                self.agent_frames = AgentFrameBuffer.load(self.state_dir / "agent_frames.safetensors")
            self._load_online_videos()
            self.trainer = make_trainer(
                self.rcfg,
                self.videos + self.online_videos,
                latest,
                negatives=self.negatives,
                agent_frames=self.agent_frames,
            )
            self.trainer.resume("latest")
            self.ckpt_index = CheckpointDir.index(latest)
            self.progress = {k: (v[0], int(v[1])) for k, v in state["progress"].items()}
            self.negatives_in = state.get("negatives_in", 0)
            self.agent_frames_in = state.get("agent_frames_in", 0)
            self.env_steps = state.get("env_steps", 0)
            self.online_from = state.get("online_from")
            wal_from = state["wal_from"]
            for _, _, _, body, kind in self.wal.replay_unseen(wal_from, self.progress):
                self._add(kind, body)
            self.log.info("resumed at reward step %d with %d negatives", self.trainer.model.step, len(self.negatives))
        else:  # a fresh start: the in-process placement's reward learner builds it the same way
            parts = (self.videos, self.negatives, self.agent_frames)
            self.trainer = RewardLoop.create(cfg, self.state_dir / "staging", parts).trainer
        self.model = self.trainer.model
        self.pub = Publisher(
            self.address("reward_checkpoints", bind=True), "reward_checkpoints", transport=self.transport
        )
        self.rx = ReliableReceiver(
            self.address("negatives", bind=True),
            transport=self.transport,
            name="negatives",
            maxsize=256,
            auto_ack=False,
            resume=self.progress,
        )
        self.meter = RateMeter()
        self.ema: dict[str, float] = {}
        self.publishes = 0
        self.resumed = resumed

    # --- negatives / videos ------------------------------------------------------------------
    def _add(self, kind: str, body: dict) -> None:
        try:
            self._add_unchecked(kind, body)
        except GcrError as e:  # e.g. frames of another size: refuse this item, keep the run
            self.rejected += 1
            self.log.error("refused a %s item from the actor (%d so far): %s", kind, self.rejected, e)

    def _add_unchecked(self, kind: str, body: dict) -> None:
        if kind == "env_steps":
            self.env_steps = max(self.env_steps, int(body["env_steps"]))
            return
        frames = np.asarray(body["frames"])
        if kind == "negatives":
            self.negatives.add_frames(frames)
            self.negatives_in += len(frames)
        elif kind == "agent_frames":
            if self.agent_frames is None:
                return  # a run without a baseline reward has no use for them
            self.agent_frames.add_episode(frames)
            self.agent_frames_in += len(frames)
        elif kind == "video":
            from gcr.reward.sampling import Video, VideoSampler

            self.online_videos.append(
                Video(np.array(frames), True, self.cfg.reward_model.target_embodiment, f"online:{body.get('episode')}")
            )
            del self.online_videos[: -max(1, self.cfg.reward_model.online_videos)]
            old = self.trainer.sampler
            new = VideoSampler(self.videos + self.online_videos, old.target, old.alpha)
            new.rng = old.rng
            self.trainer.sampler = new

    def ingest(self, timeout: float = 0.0) -> int:
        items = self.rx.recv_many(64, timeout=timeout)
        if not items:
            return 0
        self.wal.append_deliveries("negatives", items)
        for d in items:
            self._add(d.kind, d.body)
            self.progress[d.sender] = (d.epoch, d.seq)
        self.rx.ack(items)
        return len(items)

    def _load_online_videos(self) -> None:
        from gcr.reward.sampling import Video

        path = self.state_dir / "online_videos.npz"
        if path.exists():
            with np.load(path) as z:
                for k in sorted(z.files, key=lambda s: int(s.split("_")[1])):
                    self.online_videos.append(Video(z[k], True, self.cfg.reward_model.target_embodiment, k))

    def snapshot_negatives(self) -> None:
        wal_from = self.wal.rotate()
        self.negatives.save(self.state_dir / "negatives.safetensors")
        if self.agent_frames is not None:
            self.agent_frames.save(self.state_dir / "agent_frames.safetensors")
        if self.online_videos:
            with atomic_path(self.state_dir / "online_videos.npz") as tmp:
                np.savez(tmp, **{f"video_{i}": v.frames for i, v in enumerate(self.online_videos)})
        self._write_state(wal_from, negatives_saved=True)
        self.wal.prune(wal_from)

    def _write_state(self, wal_from: int, negatives_saved: bool) -> None:
        old = read_json(self.state_path, {})
        write_json(
            self.state_path,
            {
                "progress": self.progress,
                "wal_from": wal_from,
                "step": self.model.step,
                "negatives_saved": negatives_saved or old.get("negatives_saved", False),
                "negatives_in": self.negatives_in,
                "agent_frames_in": self.agent_frames_in,
                "env_steps": self.env_steps,
                "online_from": self.online_from,
                "time": time.time(),
            },
        )

    # --- training --------------------------------------------------------------------------------
    def train_step(self) -> bool:
        try:
            row = self.trainer.step()
        except FloatingPointError:
            self.nan_restarts += 1
            self.log.error(
                "reward loss became NaN/inf at step %d; back to the last checkpoint (%d so far)",
                self.model.step + 1,
                self.nan_restarts,
            )
            latest = self.checkpoints.latest()
            if latest is not None:
                self.trainer.out = latest
                self.trainer.resume("latest")
            return False
        if row.get("skipped"):  # a baseline without agent frames yet: nothing to learn from
            return False
        for k, v in row.items():
            if k != "step":
                self.ema[k] = v if k not in self.ema else 0.9 * self.ema[k] + 0.1 * v
        if row["step"] % 10 == 0:
            self.history.append(row)
        return True

    def publish(self) -> None:
        """Refresh the goal, checkpoint, then broadcast (version = training step)."""
        self.trainer.refresh()
        self.save_checkpoint()
        version = max(1, self.model.step)
        if version > self.pub.version:
            self.pub.publish(model_message(self.model), version=version, copy=False)
            self.publishes += 1

    def save_checkpoint(self) -> None:
        """Model + optimizer + sampler state as a new checkpoint folder (:class:`gcr.checkpoint_io.CheckpointDir`):
        a kill mid-write leaves the previous checkpoint whole."""

        def fill(folder):
            self.trainer.out = folder
            self.trainer.save("latest")

        self.ckpt_index += 1
        self.trainer.out = self.checkpoints.write(self.ckpt_index, fill)

    def pretrain(self) -> None:
        steps = self.cfg.reward_model.pretrain_steps
        problem = self.trainer.missing_data()
        if problem:
            self.log.warning("no pre-training: %s; the discriminator starts with the first agent episode", problem)
            return
        t0 = time.monotonic()
        while self.model.step < steps and not self.ctx.should_stop():
            if not self.train_step():
                self.ingest(timeout=0.05)
            self.ingest()
            if self.model.step % 10 == 0:
                self.set_status(
                    phase="pretraining",
                    step=self.model.step,
                    pretrain_steps=steps,
                    pretrain_s=time.monotonic() - t0,
                    **self._losses(),
                )

    def _losses(self) -> dict:
        return {f"loss_{k.replace('/', '_')}": v for k, v in self.ema.items()}

    def run(self) -> int:
        r = self.cfg.reward_model
        online = self.cfg.trains_reward_online
        try:
            if not self.resumed and not r.init:
                self.pretrain()
            self.trainer.online = True  # RL starts: Rank2Reward's ranking stays as pre-trained
            if self.online_from is None:
                self.online_from = self.model.step
            self.publish()
            if not self.resumed:
                self.snapshot_negatives()  # the seeded negatives and the stream position, before any step
            last_snap = last_status = time.monotonic()
            next_step_at = time.monotonic()
            paced = r.steps_per_env_step is not None
            while not self.ctx.should_stop():
                now = time.monotonic()
                trained = False
                if online and now >= next_step_at and (not paced or self.paced_steps_left() > 0):
                    trained = self.train_step()
                    if r.max_steps_per_s and not paced:
                        next_step_at = max(next_step_at + 1.0 / r.max_steps_per_s, now)
                    if trained and self.model.step % max(1, r.publish_every) == 0:
                        self.publish()
                wait = min(0.05, max(0.0, next_step_at - now)) if online else 0.2
                if online and not trained and now >= next_step_at:
                    wait = 0.05  # nothing to learn from yet, ahead of the env steps, or a NaN restart
                self.ingest(timeout=0.0 if trained else wait)
                if now - last_snap > r.negatives_snapshot_s:
                    self.snapshot_negatives()
                    last_snap = now
                if now - last_status > 0.5:
                    self._update_status(now)
                    last_status = now
            while self.ingest(timeout=0.2):
                pass
            if online:
                self.publish()
            self.snapshot_negatives()
            self._update_status(time.monotonic())
        finally:
            self.wal.close()
            self.close(self.pub, self.rx)
        return 0

    def paced_steps_left(self) -> int | None:
        """Reward steps the reported env steps still allow (``reward_model.steps_per_env_step``; None: unpaced)."""
        ratio = self.cfg.reward_model.steps_per_env_step
        if ratio is None:
            return None
        return (self.online_from or 0) + int(ratio * self.env_steps) - self.model.step

    def _update_status(self, now: float) -> None:
        rx = self.rx.stats()
        self.set_status(
            phase="training" if self.cfg.trains_reward_online else "frozen",
            step=self.model.step,
            version=self.pub.version,
            publishes=self.publishes,
            steps_per_s=self.meter.rate(self.model.step, now),
            negatives=len(self.negatives),
            negatives_in=self.negatives_in,
            negatives_total=self.negatives.total_added,
            online_videos=len(self.online_videos),
            agent_frames=len(self.agent_frames) if self.agent_frames is not None else None,
            agent_frames_in=self.agent_frames_in,
            rejected=self.rejected,
            disc_skipped_empty=getattr(self.trainer, "skipped_empty", 0),
            rx_delivered=rx["delivered"],
            rx_duplicates=rx["duplicates"],
            nan_restarts=self.nan_restarts,
            env_steps=self.env_steps,
            online_from=self.online_from,
            paced_steps_left=self.paced_steps_left(),
            **self._losses(),
        )


def run(ctx, run_dir: str, addresses: dict | None = None) -> int:
    return RewardLearner(ctx, run_dir, addresses).run()
