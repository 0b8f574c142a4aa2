"""The RL learner: stores transitions exactly once, keeps Φ labels fresh, updates SAC/DrQ/RLPD.

Storage. The learner pulls transitions from the actor's own log (:mod:`gcr.messaging.stream_log`)
and stores them in the replay buffer; a checkpoint (agent, replay buffer, reward-camera frames, Φ
labels, counters, how far into the actor's log it goes) is written every
``learner.checkpoint_every_s`` and on exit, and then the actor may delete what it holds. A
restarted learner (``--rejoin``, or after ``kill -9``) loads the checkpoint and pulls again from
where it goes: nothing is lost and nothing is stored twice.

Φ labels (:class:`gcr.reward.labelling.PhiLabeller`). New frames of the reward camera go to the
reward predictor in requests of ``learner.phi_batch`` frames (at most ``learner.phi_inflight`` in
flight); its answers carry the checkpoint version used. Once all frames are labelled, frames
labelled by older checkpoints are asked again, oldest first. A label more than
``learner.phi_max_lag`` checkpoints behind the newest is discarded (NaN), so
``sample(require_phi=True)`` never uses it: the staleness of any Φ in an update is bounded.
Demonstration frames (RLPD) are labelled the same way. The CSV reports the lag of stored labels
and of the labels actually used.

``--reward oracle`` (a control): each frame is labelled with the task's hand-written Φ of its state
as it is stored (:mod:`gcr.reward.oracle`), as the in-process learner does, so no reward role runs and
no label is ever requested or stale.

Interventions (HIL-SERL). A transition the operator made carries ``intervened: true`` (one
without the key, as every actor sent before, is not intervened); it is stored flagged in the
online buffer, so checkpoints keep the flag, and with ``interventions.to_demos`` RLPD batches
also draw it on their demo side (:class:`gcr.agents.MixedSampler`). ``episodes.csv`` counts
each episode's operator steps (``intervened_steps``, ``intervened_frac``).
"""

from __future__ import annotations

import csv
import math
import time
from concurrent.futures import ThreadPoolExecutor
from concurrent.futures import TimeoutError as FutureTimeout
from pathlib import Path

import numpy as np

from gcr.checkpoint_io import CheckpointDir, atomic_path, read_json, write_json
from gcr.messaging.pipe import PipeReceiver, PipeSender
from gcr.messaging.pubsub import Publisher
from gcr.messaging.stream_log import LogReceiver
from gcr.runtime.roles.common import RateMeter, RoleBase

EPISODE_FIELDS = (
    "env_steps",
    "episode",
    "actor_epoch",
    "return",
    "success",
    "length",
    "policy_version",
    "random_frac",
    "eval",
    "time_s",
    "intervened_steps",
    "intervened_frac",
    "actor_episode",
    "interrupted",
)
#: Columns added after the first runs: an older episodes.csv gains them (0: no operator then; its
#: ``episode`` was the actor's own number; no episode was recorded as interrupted).
_NEW_EPISODE_FIELDS = {"intervened_steps": 0, "intervened_frac": 0, "actor_episode": None, "interrupted": 0}


class Learner(RoleBase):
    """The process placement's learner: the same :class:`~gcr.runtime.loops.LearnerLoop` as in-process (agent,
    replay, labels, RLPD sampler, storing, saving), fed by the actor's stream, with the stream's bookkeeping
    (how far into the actor's log it got, per-incarnation counts, episodes in flight) around it."""

    def __init__(self, ctx, run_dir, addresses=None):
        super().__init__(ctx, "learner", run_dir, addresses)
        cfg = self.cfg
        self.lcfg = cfg.learner
        self.spec = cfg.obs_spec()
        self.checkpoints = CheckpointDir(self.state_dir, required=("state.json",))
        self._restore(self.checkpoints.latest())
        self._log_interventions()
        self.episode_csv = self.run_dir / "episodes.csv"
        self.recent_episodes: list[dict] = []
        self.episode_keys = self._episode_keys()
        self._open_channels()
        self.meter = RateMeter()
        self.store_meter = RateMeter()
        self.last_ckpt_s = 0.0

    # The loop's parts, by the names the rest of this role (and its tests) use.
    agent = property(lambda self: self.loop.agent)
    buffer = property(lambda self: self.loop.buffer)
    labels = property(lambda self: self.loop.labels)
    demos = property(lambda self: self.loop.demos)
    demo_labels = property(lambda self: self.loop.demo_labels)
    sampler = property(lambda self: self.loop.sampler)
    phi = property(lambda self: self.loop.phi)
    last_info = property(lambda self: self.loop.last_info)
    shaped = property(lambda self: self.loop.shaped)
    oracle = property(lambda self: self.loop.oracle)

    @property
    def updates(self) -> int:
        return self.loop.updates

    def _restore(self, latest: Path | None) -> None:
        """The loop and the stream's counters from the latest checkpoint, or fresh ones."""
        from gcr.runtime.loops.learner import LearnerLoop

        cfg, device = self.cfg, self.lcfg.device
        kw = {"phi_timeout_s": self.lcfg.phi_request_timeout_s, "log": self.log}
        self.publishes = 0
        self.progress: dict[str, tuple[str, int]] = {}
        self.stream_counts: dict[str, int] = {}
        self.trackers: dict[str, dict] = {}
        self.ckpt_index = 0
        self.train_time_s = 0.0
        if latest is None:
            self.loop = LearnerLoop.create(cfg, device, sac=cfg.sac_config(), **kw)
            return
        state = read_json(latest / "state.json")
        self.loop = LearnerLoop.load(cfg, latest, device, **kw)
        if not (latest / "learner.json").exists():  # a checkpoint from before the learner shared the loop
            self.loop.updates = state["updates"]
            self.loop.last_nid = dict(state.get("last_nid", {}))
            self.loop.phi.versions = state["versions"]
        self.publishes = state["publishes"]
        self.progress = {k: (v[0], int(v[1])) for k, v in state["progress"].items()}
        self.stream_counts, self.trackers = state["stream_counts"], state["trackers"]
        self.ckpt_index, self.train_time_s = state["ckpt_index"], state.get("train_time_s", 0.0)
        self.log.info(
            "restored checkpoint %s: %d transitions, %d updates", latest.name, self.buffer.total_added, self.updates
        )
        if "wal_from" in state and any((self.state_dir / "wal").glob("*.wal")):
            self.log.warning(
                "this checkpoint was written by a gcr with a write-ahead log: the transitions it logged after the "
                "checkpoint (%s) are not replayed; the actor's log serves everything it sends from now on",
                self.state_dir / "wal",
            )

    def _log_interventions(self) -> None:
        """Say where an operator's interventions are drawn (RLPD's demo side, or the online data only)."""
        cfg = self.cfg
        if cfg.interventions.device is None:
            return
        if self.sampler is None:
            where = f"online data only (agent {cfg.agent} has no demo side)"
        elif cfg.interventions.to_demos:
            where = "drawn on the demo side of every batch as well as with the online data"
        else:
            where = "online data only (interventions.to_demos is off)"
        self.log.info("human interventions (%s): intervened transitions are %s", cfg.interventions.device, where)

    def _open_channels(self) -> None:
        self.rx = LogReceiver(
            self.address("transitions", bind=True),
            transport=self.transport,
            name="transitions",
            maxsize=4096,
            credit=512,
            resume=self.progress,
        )
        self.pub = Publisher(self.address("actor_weights", bind=True), "actor_weights", transport=self.transport)
        self.values_rx = self.frames_tx = None
        if self.shaped and not self.oracle:  # the oracle labels as it stores: no reward predictor to ask
            # At most once: the labeller asks again for what does not come back (gcr.messaging.pipe).
            self.values_rx = PipeReceiver(
                self.address("reward_values", bind=True), transport=self.transport, name="reward-values", hwm=256
            )
            self.frames_tx = PipeSender(
                self.address("reward_frames"), transport=self.transport, peer="reward predictor"
            )

    # --- storing -----------------------------------------------------------------------------------
    def _store(self, sender: str, epoch: str, seq: int, body: dict, log_id: str) -> None:
        stream = f"{sender}/{epoch}"
        if stream not in self.trackers:  # a new actor incarnation: the episode its predecessor left is over
            for old in [k for k in self.trackers if k.split("/", 1)[0] == sender]:
                self._end_episode(old, self.trackers.pop(old), None)
        self.loop.store(body, stream)
        self.progress[sender] = (log_id, seq)
        self.stream_counts[stream] = self.stream_counts.get(stream, 0) + 1
        tr = self.trackers.setdefault(
            stream, {"return": 0.0, "success": False, "length": 0, "random": 0, "episode": int(body["episode"])}
        )
        tr["return"] += float(body["reward"])
        tr["success"] = tr["success"] or bool(body["success"])
        tr["length"] += 1
        tr["random"] += int(bool(body.get("random", False)))
        tr["intervened"] = tr.get("intervened", 0) + int(bool(body.get("intervened", False)))
        if body["terminated"] or body["truncated"]:
            self._end_episode(stream, self.trackers.pop(stream), body)

    def _end_episode(self, stream: str, tr: dict, last: dict | None) -> None:
        """An episodes.csv row, once per episode (a pull after a restart repeats none). ``episode`` runs on across actor
        incarnations; an episode that an actor's death cut short (``last`` None) is recorded as interrupted, so
        every stored step belongs to a row and the rows' ``env_steps`` reach the stored count."""
        epoch = stream.split("/", 1)[1]
        actor_episode = int(last["episode"]) if last is not None else tr.get("episode", -1)
        key = f"{epoch}:{actor_episode}"
        if key in self.episode_keys:
            return
        self.episode_keys.add(key)
        last = last or {}
        self._append_episode(
            {
                "env_steps": self.buffer.total_added,
                "episode": len(self.episode_keys) - 1,
                "actor_epoch": epoch,
                "return": round(tr["return"], 4),
                "success": int(tr["success"]),
                "length": tr["length"],
                "policy_version": int(last.get("policy_version", 0)),
                "random_frac": round(tr["random"] / max(1, tr["length"]), 3),
                "eval": int(bool(last.get("eval", False))),
                "time_s": round(self.train_time_s + time.monotonic() - self.started, 1),
                "intervened_steps": tr.get("intervened", 0),
                "intervened_frac": round(tr.get("intervened", 0) / max(1, tr["length"]), 3),
                "actor_episode": actor_episode,
                "interrupted": int(not last),
            }
        )

    def _episode_keys(self) -> set[str]:
        if not self.episode_csv.exists():
            return set()
        with open(self.episode_csv, newline="") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
            header = reader.fieldnames or []
        if header and tuple(header) != EPISODE_FIELDS and set(header) <= set(EPISODE_FIELDS):
            self._upgrade_episode_csv(rows)
        return {f"{r['actor_epoch']}:{r.get('actor_episode') or r['episode']}" for r in rows}

    def _upgrade_episode_csv(self, rows: list[dict]) -> None:
        """An episodes.csv from before the newer columns gains them (atomically), so rows stay aligned."""
        with atomic_path(self.episode_csv) as tmp, open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=EPISODE_FIELDS)
            w.writeheader()
            for r in rows:
                old = {k: v for k, v in r.items() if k in EPISODE_FIELDS}
                w.writerow({**_NEW_EPISODE_FIELDS, "actor_episode": r.get("episode"), **old})
        self.log.info(
            "episodes.csv: added the columns %s to %d earlier rows", ", ".join(_NEW_EPISODE_FIELDS), len(rows)
        )

    def _append_episode(self, row: dict) -> None:
        new = not self.episode_csv.exists() or self.episode_csv.stat().st_size == 0
        with open(self.episode_csv, "a", newline="") as f:
            w = csv.DictWriter(f, fieldnames=EPISODE_FIELDS)
            if new:
                w.writeheader()
            w.writerow(row)
        self.recent_episodes.append(row)
        del self.recent_episodes[:-30]

    def ingest(self, timeout: float) -> int:
        items = self.rx.recv_many(1024, timeout=timeout)
        for d in items:
            self._store(d.sender, d.epoch, d.seq, d.body, d.log)
        return len(items)

    # --- Φ labels (gcr.reward.labelling) -----------------------------------------------------------
    def apply_values(self) -> None:
        if self.values_rx is not None:
            self.phi.apply(d.body for d in self.values_rx.recv_many(64, timeout=0))

    def request_phi(self) -> None:
        if self.frames_tx is None:
            return
        for req in self.phi.next_requests():
            if not self.frames_tx.send({**req, "sent_at": time.time()}, kind="frames", copy=False):
                self.phi.unsent(req)  # the predictor's queue is full: asked again on a later call

    def phi_stats(self) -> dict:
        return {**self.phi.stats(), "phi_waits": self.loop.phi_waits}

    # --- learning ------------------------------------------------------------------------------------
    def ready(self) -> bool:
        return self.loop.ready()

    def update(self) -> bool:
        """One agent update (:meth:`LearnerLoop.update`) in the updater thread while this one goes on storing
        what the actor sends (and reporting it): the first, compiled update takes 10-30 s, and the stored count
        must not stall meanwhile."""
        return self.loop.update(run=self._in_updater)

    def _in_updater(self, step, batch) -> dict:
        if getattr(self, "_updater", None) is None:
            self._updater = ThreadPoolExecutor(1, thread_name_prefix="gcr-update")
        job = self._updater.submit(step, batch)
        last_status = time.monotonic()
        while True:
            self.ingest(timeout=0.0)  # the agent's update touches only the agent and its own copy of the batch
            try:
                return job.result(timeout=0.005)
            except FutureTimeout:
                if time.monotonic() - last_status > 0.5:
                    self._update_status(time.monotonic())
                    last_status = time.monotonic()

    def publish(self) -> None:
        state = {k: v.numpy() for k, v in self.agent.policy_state_dict().items()}
        self.publishes += 1
        self.pub.publish(
            {"state": state, "env_steps": self.buffer.total_added, "updates": self.updates},
            version=self.publishes,
            copy=False,
        )

    # --- checkpoints -----------------------------------------------------------------------------------
    def checkpoint(self) -> Path:
        t0 = time.monotonic()
        self.ckpt_index += 1
        progress = dict(self.progress)

        def fill(folder: Path) -> None:
            self.loop.save(folder)
            write_json(
                folder / "state.json",
                {
                    "updates": self.updates,
                    "publishes": self.publishes,
                    "progress": progress,
                    "stream_counts": self.stream_counts,
                    "trackers": self.trackers,
                    "ckpt_index": self.ckpt_index,
                    "env_steps": self.buffer.total_added,
                    "train_time_s": self.train_time_s + time.monotonic() - self.started,
                    "time": time.time(),
                },
            )

        final = self.checkpoints.write(self.ckpt_index, fill)
        self.rx.keep(progress)  # the actor may now delete what the checkpoint holds
        self.last_ckpt_s = time.monotonic() - t0
        self.log.info(
            "checkpoint %s: %d transitions, %d updates (%.1f s)",
            final.name,
            self.buffer.total_added,
            self.updates,
            self.last_ckpt_s,
        )
        return final

    # --- the loop ------------------------------------------------------------------------------------------
    def run(self) -> int:
        lcfg = self.lcfg
        self.publish()
        last_pub = last_phi = last_status = time.monotonic()
        last_ckpt = time.monotonic()
        pubs_at = self.updates
        self.set_status(phase="learning")
        try:
            while not self.ctx.should_stop():
                now = time.monotonic()
                can_update = self.ready()
                self.ingest(timeout=0.0 if can_update else 0.05)
                if self.shaped:
                    self.apply_values()
                    if now - last_phi > 0.1:
                        self.request_phi()
                        last_phi = now
                updated = can_update and self.update()
                if not updated and can_update:
                    self.ingest(timeout=0.02)
                if self.updates - pubs_at >= lcfg.weights_every or (
                    now - last_pub > lcfg.weights_every_s and self.updates > pubs_at
                ):
                    self.publish()
                    pubs_at, last_pub = self.updates, now
                if now - last_ckpt > lcfg.checkpoint_every_s:
                    self.checkpoint()
                    last_ckpt = time.monotonic()
                if now - last_status > 0.5:
                    self._update_status(now)
                    last_status = now
            # Drain what the actor already sent, then checkpoint.
            deadline = time.monotonic() + 3.0
            while time.monotonic() < deadline and self.ingest(timeout=0.2):
                pass
            self.checkpoint()
            self._update_status(time.monotonic())
        finally:
            if getattr(self, "_updater", None) is not None:
                self._updater.shutdown(wait=True)
            self.close(self.rx, self.pub, self.values_rx, self.frames_tx)
        return 0

    def _update_status(self, now: float) -> None:
        rx = self.rx.stats()
        rec = [r for r in self.recent_episodes if not r.get("eval")]
        ev = [r for r in self.recent_episodes if r.get("eval")]
        info = {k: v for k, v in self.last_info.items() if isinstance(v, float) and math.isfinite(v)}
        self.set_status(
            phase="learning" if self.ready() else "warming up",
            env_steps=self.buffer.total_added,
            stored=len(self.buffer),
            updates=self.updates,
            updates_per_s=self.meter.rate(self.updates, now),
            env_steps_per_s=self.store_meter.rate(self.buffer.total_added, now),
            publishes=self.publishes,
            episodes=len(self.episode_keys),
            recent_return=float(np.mean([r["return"] for r in rec])) if rec else None,
            recent_success=float(np.mean([r["success"] for r in rec])) if rec else None,
            recent_eval_success=float(np.mean([r["success"] for r in ev])) if ev else None,
            demos=self.demos.num_frames if self.demos is not None else 0,
            streams=dict(self.stream_counts),
            rx_delivered=rx["delivered"],
            rx_duplicates=rx["duplicates"],
            rx_lost_by_sender=rx["lost_by_sender"],
            rx_rejected=rx["rejected"],
            rx_queue=rx["queue"]["depth"],
            checkpoints=self.ckpt_index,
            checkpoint_s=self.last_ckpt_s,
            **({"intervened_stored": self.buffer.num_intervened} if self.cfg.interventions.device is not None else {}),
            frames_dropped=self.frames_tx.counters["dropped"] if self.frames_tx else 0,
            **{f"agent_{k}": v for k, v in info.items()},
            **(self.phi_stats() if self.shaped else {}),
        )


def run(ctx, run_dir: str, addresses: dict | None = None) -> int:
    return Learner(ctx, run_dir, addresses).run()
