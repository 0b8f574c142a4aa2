"""The process placement's reward learner: the in-process :class:`~gcr.runtime.loops.RewardLoop` behind a stream.

The loop does the method (pre-training on the videos, GCR / VIP / baseline steps, the negative and
agent-frame buffers, ``vip-online``'s new videos, publishing, NaN recovery); this role adds what
processes need:

* what the actor sends (failed episodes' final frames, every frame for a baseline, successes as
  videos, its env steps at each episode end) is pulled from the actor's own log
  (:mod:`gcr.messaging.stream_log`) and handed to the loop;
* steps are paced by the reported env steps (``reward_model.steps_per_env_step``), so a lock-step
  run's reward steps follow its env steps rather than the machine's load, or else at most
  ``reward_model.max_steps_per_s``;
* each published checkpoint is saved, then broadcast (version = training step), so a restarted
  learner never publishes a version number twice; every ``reward_model.negatives_snapshot_s`` the
  buffers are saved with how far into the actor's log they go, and a restart pulls again from
  there: kill -9 loses no negative and adds none twice.
"""

from __future__ import annotations

import json
import time

import numpy as np

from gcr.checkpoint_io import CheckpointDir, read_json, write_json
from gcr.errors import GcrError
from gcr.messaging.pubsub import Publisher
from gcr.messaging.stream_log import LogReceiver
from gcr.runtime.loops.reward import RewardLoop
from gcr.runtime.roles.common import RateMeter, RoleBase


def model_message(model) -> dict:
    """A checkpoint as raw arrays + the JSON that the model's ``save`` writes beside them."""
    tensors = {k: v.detach().cpu().contiguous().numpy() for k, v in model.state_dict().items()}
    return {"tensors": tensors, "meta": json.dumps(model.meta())}


class RewardLearner(RoleBase):
    """The process placement's reward learner: the in-process :class:`~gcr.runtime.loops.RewardLoop` (trainer,
    buffers, online videos, publishing, NaN recovery), fed by what it pulls from the actor's log. Its model is
    checkpointed at every publish, its buffers every ``negatives_snapshot_s``."""

    def __init__(self, ctx, run_dir, addresses=None):
        super().__init__(ctx, "reward_learner", run_dir, addresses)
        self.set_status(phase="loading videos")
        self.rejected = 0  # stream items refused (wrong frame shape ...), logged
        self.state_path = self.state_dir / "state.json"
        self.checkpoints = CheckpointDir(self.state_dir, required=("reward_latest.safetensors", "optim_latest.json"))
        state, latest = read_json(self.state_path), self.checkpoints.latest()
        self.resumed = state is not None and latest is not None
        self.progress: dict = {}
        self.env_steps = 0  # the actor's env steps at its last reported episode end
        self.ckpt_index = 0
        if self.resumed:
            self._restore(state, latest)
        else:
            self.loop = RewardLoop.create(self.cfg, self.state_dir / "staging")
        self.pub = Publisher(
            self.address("reward_checkpoints", bind=True), "reward_checkpoints", transport=self.transport
        )
        self.rx = LogReceiver(
            self.address("negatives", bind=True),
            transport=self.transport,
            name="negatives",
            maxsize=256,
            credit=8,  # an item is a whole episode's frames (lift at 84 px: 8.5 MB): few in flight at once
            resume=self.progress,
        )
        self.meter = RateMeter()
        self.publishes = 0

    def _restore(self, state: dict, latest) -> None:
        self.loop = RewardLoop.load(self.cfg, latest, data=self.state_dir)
        self.ckpt_index = CheckpointDir.index(latest)
        self.progress = {k: (v[0], int(v[1])) for k, v in state["progress"].items()}
        self.env_steps = state.get("env_steps", 0)
        self.log.info("resumed at reward step %d with %d negatives", self.model_step, len(self.loop.negatives))

    @property
    def model_step(self) -> int:
        return self.loop.model.step

    # --- what the actor sends ----------------------------------------------------------------------
    def _add(self, kind: str, body: dict) -> None:
        try:
            if kind == "env_steps":
                self.env_steps = max(self.env_steps, int(body["env_steps"]))
            elif kind == "negatives":
                self.loop.add_negatives(np.asarray(body["frames"]))
            elif kind == "agent_frames":
                self.loop.add_agent_frames(np.asarray(body["frames"]))
            elif kind == "video":
                self.loop.add_video(np.asarray(body["frames"]), f"online:{body.get('episode')}")
        except GcrError as e:  # e.g. frames of another size: refuse this item, keep the run
            self.rejected += 1
            self.log.error("refused a %s item from the actor (%d so far): %s", kind, self.rejected, e)

    def ingest(self, timeout: float = 0.0) -> int:
        items = self.rx.recv_many(64, timeout=timeout)
        for d in items:
            self._add(d.kind, d.body)
            self.progress[d.sender] = (d.log, d.seq)
        return len(items)

    # --- saving and publishing ----------------------------------------------------------------------
    def snapshot_negatives(self) -> None:
        """The buffers with how far into the actor's log they go; then the actor may delete that much."""
        progress = dict(self.progress)
        self.loop.save_data(self.state_dir)
        write_json(
            self.state_path,
            {
                "progress": progress,
                "step": self.model_step,
                "negatives_in": self.loop.negatives_in,
                "agent_frames_in": self.loop.agent_frames_in,
                "env_steps": self.env_steps,
                "online_from": self.loop.online_from,
                "time": time.time(),
            },
        )
        self.rx.keep(progress)

    def publish(self) -> None:
        self.loop.publish()
        self._broadcast()

    def _broadcast(self) -> None:
        """Checkpoint what the loop published, then broadcast it (version = training step), so a restarted
        learner never publishes a version number twice."""
        self.ckpt_index += 1
        self.loop.trainer.out = self.checkpoints.write(self.ckpt_index, self.loop.save_model)
        version = self.loop.predictor.version
        if version > self.pub.version:
            self.pub.publish(model_message(self.loop.predictor.model), version=version, copy=False)
            self.publishes += 1

    # --- the loop --------------------------------------------------------------------------------
    def pretrain(self) -> None:
        steps, t0 = self.cfg.reward_model.pretrain_steps, time.monotonic()

        def on_step(step: int) -> None:
            self.ingest()
            if step % 10 == 0:
                took, losses = time.monotonic() - t0, self.loop.losses()
                self.set_status(phase="pretraining", step=step, pretrain_steps=steps, pretrain_s=took, **losses)

        self.loop.pretrain(on_step=on_step, should_stop=self.ctx.should_stop)

    def run(self) -> int:
        r, loop = self.cfg.reward_model, self.loop
        online = self.cfg.trains_reward_online
        try:
            if not self.resumed:
                self.pretrain()
            loop.go_online()  # RL starts (Rank2Reward's ranking stays as pre-trained); publishes
            self._broadcast()
            if not self.resumed:
                self.snapshot_negatives()  # the seeded negatives and the stream position, before any step
            last_snap = last_status = next_step_at = time.monotonic()
            paced = r.steps_per_env_step is not None
            while not self.ctx.should_stop():
                now = time.monotonic()
                trained = False
                if online and now >= next_step_at and (not paced or self.paced_steps_left() > 0):
                    before = loop.predictor.version
                    trained = loop.train_step()
                    if r.max_steps_per_s and not paced:
                        next_step_at = max(next_step_at + 1.0 / r.max_steps_per_s, now)
                    if loop.predictor.version != before:  # the loop published: checkpoint it, then broadcast
                        self._broadcast()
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
            self.close(self.pub, self.rx)
        return 0

    def paced_steps_left(self) -> int | None:
        """Reward steps the reported env steps still allow (``reward_model.steps_per_env_step``; None: unpaced)."""
        if self.cfg.reward_model.steps_per_env_step is None:
            return None
        return self.loop.steps_due(self.env_steps)

    def _update_status(self, now: float) -> None:
        rx, loop = self.rx.stats(), self.loop
        self.set_status(
            **loop.stats(),
            phase="training" if self.cfg.trains_reward_online else "frozen",
            publishes=self.publishes,
            steps_per_s=self.meter.rate(self.model_step, now),
            negatives_in=loop.negatives_in,
            negatives_total=loop.negatives.total_added,
            online_videos=len(loop.online_videos),
            agent_frames_in=loop.agent_frames_in,
            rejected=self.rejected,
            disc_skipped_empty=getattr(loop.trainer, "skipped_empty", 0),
            rx_delivered=rx["delivered"],
            rx_duplicates=rx["duplicates"],
            nan_restarts=loop.nan_restarts,
            env_steps=self.env_steps,
            online_from=loop.online_from,
            paced_steps_left=self.paced_steps_left(),
        )


def run(ctx, run_dir: str, addresses: dict | None = None) -> int:
    return RewardLearner(ctx, run_dir, addresses).run()
