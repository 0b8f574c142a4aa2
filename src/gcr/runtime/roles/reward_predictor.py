"""The reward predictor: Φ(frame) with the newest reward checkpoint, for the learner's frames.

With a baseline reward the label is the baseline's per-frame reward (AIRL: its g and h).

It subscribes to the reward learner's checkpoints (latest value: a late or restarted predictor
gets the current model at once), takes frame requests from the learner, and answers with Φ
and the checkpoint version used. It holds no state worth saving: a restarted predictor picks
up the newest checkpoint and the learner re-asks for whatever was not answered (requests and
answers travel at most once). Status: frames labelled, milliseconds per frame, the checkpoint
in use and its age.
"""

from __future__ import annotations

import time

import numpy as np

from gcr.messaging.pipe import PipeReceiver, PipeSender
from gcr.messaging.pubsub import Subscriber
from gcr.runtime.loops.reward import PhiPredictor
from gcr.runtime.roles.common import RoleBase


def model_from_message(body: dict):
    """Rebuild a RewardModel from a published checkpoint: tensors (raw arrays) + its JSON metadata."""
    import json

    import torch

    from gcr.reward.methods import reward_model_from_parts

    meta = json.loads(body["meta"])
    state = {k: torch.tensor(np.asarray(v)) for k, v in body["tensors"].items()}
    return reward_model_from_parts(meta, state, "published reward checkpoint")


class RewardPredictor(RoleBase):
    def __init__(self, ctx, run_dir, addresses=None):
        super().__init__(ctx, "reward_predictor", run_dir, addresses)
        self.sub = Subscriber(
            self.address("reward_checkpoints"), "reward_checkpoints", transport=self.transport, peer="reward learner"
        )
        # Both ways at most once (gcr.messaging.pipe): the learner asks again for what does not come back.
        self.rx = PipeReceiver(self.address("reward_frames", bind=True), transport=self.transport, name="reward-frames")
        self.tx = PipeSender(self.address("reward_values"), transport=self.transport, peer="RL learner", hwm=256)
        self.predictor = None  # the in-process placement's PhiPredictor, for the newest checkpoint
        self.update = None
        self.frames = 0
        self.compute_s = 0.0
        self.loads = 0
        self.ages: list[float] = []

    def poll_checkpoint(self) -> None:
        upd = self.sub.poll_latest()
        if upd is None:
            return
        t0 = time.perf_counter()
        self.predictor = PhiPredictor(model_from_message(upd.body), upd.version)
        self.update = upd
        self.loads += 1
        self.log.info("reward checkpoint %d loaded in %.2f s", upd.version, time.perf_counter() - t0)

    @property
    def version(self) -> int:
        return self.predictor.version if self.predictor is not None else -1

    def run(self) -> int:
        self.set_status(phase="waiting for a reward checkpoint")
        last_status = 0.0
        try:
            while not self.ctx.should_stop():
                self.poll_checkpoint()
                now = time.monotonic()
                if now - last_status > 0.5:
                    self._update_status()
                    last_status = now
                if self.predictor is None:
                    self.ctx.wait(0.05)
                    continue
                items = self.rx.recv_many(4, timeout=0.05)
                for d in items:
                    frames = np.array(d.body["frames"])  # writable: torch warns on read-only frames
                    t0 = time.perf_counter()
                    phi = self.predictor.label(frames)
                    self.compute_s += time.perf_counter() - t0
                    self.frames += len(frames)
                    age = time.monotonic() - self.update.received_at
                    self.ages.append(age)
                    del self.ages[:-200]
                    self.tx.send(
                        {
                            "buf": d.body["buf"],
                            "ids": d.body["ids"],
                            "phi": phi,
                            "version": self.version,
                            "sent_at": d.body.get("sent_at", time.time()),
                            "ckpt_age_s": age,
                        },
                        kind="phi",
                    )
        finally:
            self._update_status()
            self.close(self.sub, self.rx, self.tx)
        return 0

    def _update_status(self) -> None:
        upd = self.update
        self.set_status(
            phase="labelling" if self.predictor is not None else "waiting for a reward checkpoint",
            version=self.version,
            checkpoints_loaded=self.loads,
            frames=self.frames,
            ms_per_frame=1000 * self.compute_s / self.frames if self.frames else None,
            checkpoint_age_s=(time.monotonic() - upd.received_at) if upd else None,
            checkpoint_age_at_label_s=float(np.mean(self.ages)) if self.ages else None,
            checkpoints_skipped=self.sub.counters["skipped"],
            dropped=self.tx.counters["dropped"],
        )


def run(ctx, run_dir: str, addresses: dict | None = None) -> int:
    return RewardPredictor(ctx, run_dir, addresses).run()
