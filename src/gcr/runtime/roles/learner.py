"""The RL learner: stores transitions exactly once, keeps Φ labels fresh, updates SAC/DrQ/RLPD.

Storage. Every batch of transitions from the actor is appended to a write-ahead log, then
stored in the replay buffer, then acknowledged; a checkpoint (agent, replay buffer, reward-camera
frames, Φ labels, counters, the receiver's progress) is written every
``learner.checkpoint_every_s`` and on exit. A restarted learner (``--rejoin``, or after
``kill -9``) loads the checkpoint, replays the log and resumes the receiver from the stored
progress: the actor re-sends what was never acknowledged and nothing is stored twice.

Φ labels. New frames of the reward camera go to the reward predictor in requests of
``learner.phi_batch`` frames (at most ``learner.phi_inflight`` in flight); its answers carry
the checkpoint version used. Once all frames are labelled, frames labelled by older
checkpoints are asked again, oldest first. A label more than ``learner.phi_max_lag``
checkpoints behind the newest is discarded (NaN), so ``sample(require_phi=True)`` never uses
it: the staleness of any Φ in an update is bounded. Demonstration frames (RLPD) are labelled the
same way. The CSV reports the lag of stored labels and of the labels actually used.

Interventions (HIL-SERL). A transition the operator made carries ``intervened: true`` (one
without the key, as every actor sent before, is not intervened); it is stored flagged in the
online buffer, so checkpoints keep the flag, and with ``interventions.to_demos`` RLPD batches
also draw it on their demo side (:class:`gcr.agents.MixedSampler`). ``episodes.csv`` counts
each episode's operator steps (``intervened_steps``, ``intervened_frac``).
"""

from __future__ import annotations

import csv
import math
import os
import shutil
import time
from pathlib import Path

import numpy as np

from gcr.errors import GcrError
from gcr.runtime.pubsub import Publisher
from gcr.runtime.reliable import ReliableReceiver, ReliableSender
from gcr.runtime.roles.common import RateMeter, RoleBase, read_json, write_json
from gcr.runtime.wal import WriteAheadLog

EPISODE_FIELDS = ("env_steps", "episode", "actor_epoch", "return", "success", "length", "policy_version",
                  "random_frac", "eval", "time_s", "intervened_steps", "intervened_frac")
#: Columns added after the first runs: an older episodes.csv gains them (0: no operator then).
_NEW_EPISODE_FIELDS = {"intervened_steps": 0, "intervened_frac": 0}


class LabelTable:
    """Per-slot bookkeeping of one buffer's reward-camera frames: id, Φ, label version, request time."""

    def __init__(self, capacity: int, frame_shape: tuple[int, int, int] | None, dim: int = 1):
        self.capacity = capacity
        self.slot_id = np.full(capacity, -1, np.int64)
        #: (capacity,) labels, or (capacity, dim) for several channels per frame (AIRL's g, h)
        self.phi = np.full((capacity,) if dim == 1 else (capacity, dim), np.nan, np.float32)
        self.version = np.full(capacity, -1, np.int64)  # -1: never labelled or discarded
        self.inflight = np.zeros(capacity, np.float64)  # monotonic time of the open request, 0: none
        self.frames = np.zeros((capacity, *frame_shape), np.uint8) if frame_shape else None

    def new_frame(self, fid: int, frame: np.ndarray | None) -> None:
        s = fid % self.capacity
        self.slot_id[s], self.phi[s], self.version[s], self.inflight[s] = fid, np.nan, -1, 0.0
        if self.frames is not None and frame is not None:
            self.frames[s] = frame

    def alive(self, ids: np.ndarray) -> np.ndarray:
        return self.slot_id[ids % self.capacity] == ids

    def arrays(self) -> dict[str, np.ndarray]:
        out = {"slot_id": self.slot_id, "phi": self.phi, "version": self.version}
        if self.frames is not None:
            out["frames"] = self.frames
        return out


class Learner(RoleBase):
    def __init__(self, ctx, run_dir, addresses=None):
        super().__init__(ctx, "learner", run_dir, addresses)
        import torch

        from gcr.agents import ReplayBuffer, SACAgent

        cfg = self.cfg
        self.lcfg = cfg.learner
        self.spec, self.sac = cfg.obs_spec(), cfg.sac_config()
        self.shaped = self.sac.reward == "shaped"
        self.rc = cfg.env.reward_camera
        self.ckpt_root = self.state_dir
        self.wal = WriteAheadLog(self.state_dir / "wal", fsync_every_s=self.lcfg.wal_fsync_s)
        size = cfg.env.image_size
        self.frame_shape = (size, size, 3)
        self.own_frames = self.shaped and self.rc not in self.spec.cameras
        self.demos = None
        self.demo_labels = None
        if cfg.agent == "rlpd":
            self._load_demos()
        latest = self._latest_checkpoint()
        self.updates = 0
        self.publishes = 0
        self.versions: list[int] = []
        self.progress: dict[str, tuple[str, int]] = {}
        self.stream_counts: dict[str, int] = {}
        self.trackers: dict[str, dict] = {}
        self.last_nid: dict[str, int] = {}
        self.ckpt_index = 0
        self.train_time_s = 0.0
        wal_from = 0
        if latest is not None:
            state = read_json(latest / "state.json")
            self.agent = SACAgent.load(latest / "agent", device=self.lcfg.device)
            self.buffer = ReplayBuffer.load(latest / "replay.h5")
            self.labels = self._load_labels(latest / "labels_online.npz", self.buffer.capacity)
            if self.demo_labels is not None and (latest / "labels_demo.npz").exists():
                self._restore_demo_labels(latest / "labels_demo.npz")
            self.updates, self.publishes = state["updates"], state["publishes"]
            self.versions = state["versions"]
            self.progress = {k: (v[0], int(v[1])) for k, v in state["progress"].items()}
            self.stream_counts, self.trackers = state["stream_counts"], state["trackers"]
            self.last_nid = state["last_nid"]
            self.ckpt_index, self.train_time_s = state["ckpt_index"], state.get("train_time_s", 0.0)
            wal_from = state["wal_from"]
            self.log.info("restored checkpoint %s: %d transitions, %d updates", latest.name, self.buffer.total_added,
                          self.updates)
        else:
            self.agent = SACAgent(self.spec, self.sac, device=self.lcfg.device, seed=cfg.seed)
            self.buffer = ReplayBuffer(self.spec, capacity=self.sac.buffer_capacity, seed=cfg.seed + 1,
                                       phi_dim=cfg.label_dim)
            self.labels = LabelTable(self.buffer.capacity, self.frame_shape if self.own_frames else None, cfg.label_dim)
        self.sampler = None
        if self.demos is not None:
            from gcr.agents import MixedSampler

            self.sampler = MixedSampler(self.buffer, self.demos, self.sac.demo_fraction,
                                        interventions_to_demos=cfg.interventions.to_demos, seed=cfg.seed + 3)
        if cfg.interventions.device is not None:
            if self.sampler is None:
                where = f"online data only (agent {cfg.agent} has no demo side)"
            elif cfg.interventions.to_demos:
                where = "drawn on the demo side of every batch as well as with the online data"
            else:
                where = "online data only (interventions.to_demos is off)"
            self.log.info("human interventions (%s): intervened transitions are %s", cfg.interventions.device, where)
        self.episode_csv = self.run_dir / "episodes.csv"
        self.recent_episodes: list[dict] = []
        self.episode_keys = self._episode_keys()
        replayed = 0
        for msg in self.wal.replay(wal_from):
            for (sender, epoch, seq), body in zip(msg.meta["items"], msg.body):
                done = self.progress.get(sender)
                if done is not None and done[0] == epoch and seq <= done[1]:
                    continue
                self._store(sender, epoch, int(seq), body)
                replayed += 1
        if replayed:
            self.log.info("replayed %d transitions from the write-ahead log", replayed)
        torch.set_num_threads(int(cfg.runtime.threads.get("learner", 1)))
        self.rx = ReliableReceiver(self.address("transitions", bind=True), transport=self.transport, name="transitions",
                                   maxsize=4096, auto_ack=False, resume=self.progress)
        self.pub = Publisher(self.address("actor_weights", bind=True), "actor_weights", transport=self.transport)
        self.values_rx = self.frames_tx = None
        if self.shaped:
            self.values_rx = ReliableReceiver(self.address("reward_values", bind=True), transport=self.transport,
                                              name="reward-values", maxsize=256)
            self.frames_tx = ReliableSender(self.address("reward_frames"), sender_id="learner",
                                            transport=self.transport, outbox_size=256, peer="reward predictor")
        self.meter = RateMeter()
        self.store_meter = RateMeter()
        self.last_info: dict = {}
        self.used_lag: list[float] = []
        self.phi_waits = 0
        self.phi_requests = self.phi_answers = self.phi_discarded = self.phi_rejected = 0
        self.phi_latency_ms: list[float] = []
        self.last_ckpt_s = 0.0

    # --- demonstrations --------------------------------------------------------------------------
    def _load_demos(self) -> None:
        from gcr.agents import load_demonstrations
        from gcr.data.hdf5 import Dataset

        cfg = self.cfg
        self.demos = load_demonstrations(cfg.demos, self.spec, successful_only=True, end_on_success=False,
                                         max_episodes=self.lcfg.num_demos, seed=cfg.seed + 2, phi_dim=cfg.label_dim)
        if not self.shaped:
            return
        with Dataset(cfg.demos) as ds:
            episodes = ds.successful()[: self.lcfg.num_demos] if self.lcfg.num_demos else ds.successful()
            parts = []
            for ev in episodes:
                if self.rc not in ev.cameras:
                    raise GcrError(f"{cfg.demos}: demo {ev.name} has no {self.rc!r} camera, which the reward model "
                                   f"needs; collect demos with --cameras {self.rc}")
                parts.append(_resized(ev.frames(self.rc), cfg.env.image_size))
        frames = np.concatenate(parts)
        n = self.demos.num_frames
        if len(frames) != n:
            raise GcrError(f"{cfg.demos}: {len(frames)} {self.rc} frames for {n} demo frames; the file is inconsistent")
        self.demo_labels = LabelTable(self.demos.capacity, self.frame_shape, cfg.label_dim)
        for i in range(n):
            self.demo_labels.new_frame(i, frames[i])

    def _restore_demo_labels(self, path: Path) -> None:
        with np.load(path) as z:
            if z["phi"].shape == self.demo_labels.phi.shape:
                self.demo_labels.phi[:] = z["phi"]
                self.demo_labels.version[:] = z["version"]
                ok = self.demo_labels.version >= 0
                ids = self.demo_labels.slot_id[ok]
                self.demos.set_phi(ids, self.demo_labels.phi[ok])

    @staticmethod
    def _load_labels(path: Path, capacity: int) -> LabelTable:
        with np.load(path) as z:
            shape = tuple(z["frames"].shape[1:]) if "frames" in z else None
            table = LabelTable(capacity, shape, 1 if z["phi"].ndim == 1 else z["phi"].shape[1])
            table.slot_id[:] = z["slot_id"]
            table.phi[:] = z["phi"]
            table.version[:] = z["version"]
            if shape:
                table.frames[:] = z["frames"]
        return table

    # --- storing -----------------------------------------------------------------------------------
    def _store(self, sender: str, epoch: str, seq: int, body: dict) -> None:
        stream = f"{sender}/{epoch}"
        obs, nobs = body["obs"], body["next_obs"]
        images = {c: obs["images"][c] for c in self.spec.cameras}
        nimages = {c: nobs["images"][c] for c in self.spec.cameras}
        oid, nid = self.buffer.add({**obs, "images": images}, body["action"], float(body["reward"]),
                                   {**nobs, "images": nimages}, bool(body["terminated"]), bool(body["truncated"]),
                                   success=bool(body["success"]), stream=stream,
                                   intervened=bool(body.get("intervened", False)))
        if self.shaped:
            if self.last_nid.get(stream) != oid:
                self.labels.new_frame(oid, obs["images"].get(self.rc))
            self.labels.new_frame(nid, nobs["images"].get(self.rc))
        self.last_nid[stream] = nid
        self.progress[sender] = (epoch, seq)
        self.stream_counts[stream] = self.stream_counts.get(stream, 0) + 1
        tr = self.trackers.setdefault(stream, {"return": 0.0, "success": False, "length": 0, "random": 0})
        tr["return"] += float(body["reward"])
        tr["success"] = tr["success"] or bool(body["success"])
        tr["length"] += 1
        tr["random"] += int(bool(body.get("random", False)))
        tr["intervened"] = tr.get("intervened", 0) + int(bool(body.get("intervened", False)))
        if body["terminated"] or body["truncated"]:
            key = f"{epoch}:{int(body['episode'])}"
            if key not in self.episode_keys:
                self.episode_keys.add(key)
                self._append_episode({"env_steps": self.buffer.total_added, "episode": int(body["episode"]),
                                      "actor_epoch": epoch, "return": round(tr["return"], 4),
                                      "success": int(tr["success"]), "length": tr["length"],
                                      "policy_version": int(body.get("policy_version", 0)),
                                      "random_frac": round(tr["random"] / max(1, tr["length"]), 3),
                                      "eval": int(bool(body.get("eval", False))),
                                      "time_s": round(self.train_time_s + time.monotonic() - self.started, 1),
                                      "intervened_steps": tr["intervened"],
                                      "intervened_frac": round(tr["intervened"] / max(1, tr["length"]), 3)})
            del self.trackers[stream]

    def _episode_keys(self) -> set[str]:
        if not self.episode_csv.exists():
            return set()
        with open(self.episode_csv, newline="") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
            header = reader.fieldnames or []
        if header and tuple(header) != EPISODE_FIELDS and set(header) <= set(EPISODE_FIELDS):
            self._upgrade_episode_csv(rows)
        return {f"{r['actor_epoch']}:{r['episode']}" for r in rows}

    def _upgrade_episode_csv(self, rows: list[dict]) -> None:
        """An episodes.csv from before the newer columns gains them (atomically), so rows stay aligned."""
        tmp = self.episode_csv.with_name(self.episode_csv.name + ".tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=EPISODE_FIELDS)
            w.writeheader()
            for r in rows:
                w.writerow({**_NEW_EPISODE_FIELDS, **{k: v for k, v in r.items() if k in EPISODE_FIELDS}})
        os.replace(tmp, self.episode_csv)
        self.log.info("episodes.csv: added the columns %s to %d earlier rows", ", ".join(_NEW_EPISODE_FIELDS),
                      len(rows))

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
        if not items:
            return 0
        self.wal.append("transitions", [d.body for d in items], {"items": [[d.sender, d.epoch, d.seq] for d in items]})
        for d in items:
            self._store(d.sender, d.epoch, d.seq, d.body)
        self.rx.ack(items)
        return len(items)

    # --- Φ labels ------------------------------------------------------------------------------------
    def _tables(self):
        yield "online", self.labels, self.buffer
        if self.demo_labels is not None:
            yield "demo", self.demo_labels, self.demos

    def _frames(self, name: str, table: LabelTable, ids: np.ndarray) -> np.ndarray:
        if table.frames is not None:
            return table.frames[ids % table.capacity].copy()
        return self.buffer.frames(ids, self.rc)

    def apply_values(self) -> None:
        if self.values_rx is None:
            return
        for d in self.values_rx.recv_many(64, timeout=0):
            b = d.body
            table, buf = (self.labels, self.buffer) if b["buf"] == "online" else (self.demo_labels, self.demos)
            if table is None:
                continue
            ids = np.asarray(b["ids"], np.int64)
            phi = np.asarray(b["phi"], np.float32)
            version = int(b["version"])
            if phi.shape != (len(ids), *table.phi.shape[1:]):
                self.phi_rejected += 1
                self.log.error("reward predictor sent labels of shape %s for %d frames; this run's reward needs %s "
                               "per frame (rejected %d answers): is the predictor running another run's model?",
                               phi.shape, len(ids), table.phi.shape[1:] or "one value", self.phi_rejected)
                continue
            slots = ids % table.capacity
            ok = table.alive(ids) & (table.version[slots] <= version)
            table.inflight[slots[table.alive(ids)]] = 0.0
            buf.set_phi(ids[ok], phi[ok])
            table.phi[slots[ok]] = phi[ok]
            table.version[slots[ok]] = version
            self.phi_answers += 1
            if "sent_at" in b:
                self.phi_latency_ms.append(1000 * (time.time() - float(b["sent_at"])))
                del self.phi_latency_ms[:-200]
            if version not in self.versions:
                self.versions = sorted([*self.versions, version])[-(self.lcfg.phi_max_lag + 50):]
        self._enforce_staleness()

    def _enforce_staleness(self) -> None:
        k = self.lcfg.phi_max_lag
        if len(self.versions) <= k:
            return
        cut = self.versions[-(k + 1)]
        for _, table, buf in self._tables():
            stale = (table.version >= 0) & (table.version < cut)
            if stale.any():
                ids = table.slot_id[stale]
                buf.set_phi(ids, np.full(table.phi[stale].shape, np.nan, np.float32))
                table.phi[stale] = np.nan
                table.version[stale] = -1
                self.phi_discarded += int(stale.sum())

    def request_phi(self) -> None:
        if self.frames_tx is None:
            return
        now = time.monotonic()
        room = self.lcfg.phi_inflight
        for _, table, _ in self._tables():
            expired = (table.inflight > 0) & (now - table.inflight > self.lcfg.phi_request_timeout_s)
            table.inflight[expired] = 0.0
            room -= int((table.inflight > 0).sum())
        if not self.versions and room < self.lcfg.phi_inflight:
            return  # no answer yet (the predictor waits for its first checkpoint): one request at a time
        latest = self.versions[-1] if self.versions else None
        batch = self.lcfg.phi_batch
        while room >= min(batch, 16):
            picked = None
            for priority in ("new", "stale"):
                for name, table, _ in self._tables():
                    free = (table.slot_id >= 0) & (table.inflight == 0)
                    if priority == "new":
                        cand = np.flatnonzero(free & (table.version < 0))
                        if len(cand):
                            order = np.argsort(-table.slot_id[cand])  # newest first
                            picked = (name, table, np.sort(table.slot_id[cand[order[:batch]]]))
                    elif latest is not None:
                        cand = np.flatnonzero(free & (table.version >= 0) & (table.version < latest))
                        if len(cand):
                            order = np.lexsort((table.slot_id[cand], table.version[cand]))  # oldest label first
                            picked = (name, table, np.sort(table.slot_id[cand[order[:batch]]]))
                    if picked:
                        break
                if picked:
                    break
            if not picked:
                return
            name, table, ids = picked
            frames = self._frames(name, table, ids)
            self.frames_tx.send({"buf": name, "ids": ids, "frames": frames, "sent_at": time.time()}, kind="frames",
                                copy=False)
            table.inflight[ids % table.capacity] = now
            room -= len(ids)
            self.phi_requests += 1
            if not self.versions:
                return

    def phi_stats(self) -> dict:
        t = self.labels
        alive = t.slot_id >= 0
        labelled = alive & (t.version >= 0)
        out = {"phi_frames": int(alive.sum()), "phi_labelled_frac": float(labelled.sum() / max(1, alive.sum())),
               "phi_version": self.versions[-1] if self.versions else -1, "phi_discarded": self.phi_discarded,
               "phi_requests": self.phi_requests, "phi_answers": self.phi_answers, "phi_waits": self.phi_waits,
               "phi_rejected": getattr(self, "phi_rejected", 0)}
        if labelled.any():
            phis = t.phi[labelled]
            lag = self._lag(t.version[labelled])
            out.update(phi_mean=float(phis.mean()), phi_std=float(phis.std()), phi_min=float(phis.min()),
                       phi_max=float(phis.max()), phi_lag_mean=float(lag.mean()), phi_lag_max=int(lag.max()),
                       phi_stale_frac=float((lag > 0).mean()))
        if self.used_lag:
            out["phi_used_lag_mean"] = float(np.mean(self.used_lag))
            out["phi_used_lag_max"] = float(np.max(self.used_lag))
        if self.phi_latency_ms:
            out["phi_latency_ms"] = float(np.median(self.phi_latency_ms))
        return out

    def _lag(self, versions: np.ndarray) -> np.ndarray:
        known = np.asarray(self.versions, np.int64)
        return len(known) - np.searchsorted(known, versions, side="right")

    # --- learning ------------------------------------------------------------------------------------
    def ready(self) -> bool:
        return len(self.buffer) >= max(1, self.lcfg.start_after)

    def update(self) -> bool:
        from gcr.errors import GcrError as _E

        cfg = self.sac
        try:
            if self.sampler is not None:
                batch = self.sampler.sample(cfg.batch_size, cfg.utd, require_phi=self.shaped)
            else:
                batch = self.buffer.sample(self.agent.sample_size, require_phi=self.shaped)
        except _E:
            self.phi_waits += 1
            return False
        if self.shaped and self.versions:
            ids = batch["ids"]
            # Demo-side rows that are intervened transitions come from the online buffer.
            demo = batch.get("demo", np.zeros(len(ids), bool)) & ~batch.get("intervened", np.zeros(len(ids), bool))
            vers = np.where(demo, self.demo_labels.version[ids % self.demo_labels.capacity] if self.demo_labels
                            is not None else 0, self.labels.version[ids % self.labels.capacity])
            self.used_lag.append(float(self._lag(vers).mean()))
            del self.used_lag[:-100]
        info = self.agent.update(batch)
        self.updates += 1
        self.last_info = info
        return True

    def publish(self) -> None:
        state = {k: v.numpy() for k, v in self.agent.policy_state_dict().items()}
        self.publishes += 1
        self.pub.publish({"state": state, "env_steps": self.buffer.total_added, "updates": self.updates},
                         version=self.publishes, copy=False)

    # --- checkpoints -----------------------------------------------------------------------------------
    def _latest_checkpoint(self) -> Path | None:
        pointer = self.state_dir / "LATEST"
        if not pointer.exists():
            return None
        path = self.state_dir / pointer.read_text().strip()
        return path if (path / "state.json").exists() else None

    def checkpoint(self) -> Path:
        t0 = time.monotonic()
        wal_from = self.wal.rotate()
        self.ckpt_index += 1
        name = f"ckpt-{self.ckpt_index:06d}"
        tmp = self.state_dir / (name + ".tmp")
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir(parents=True)
        self.agent.save(tmp / "agent", extra={"env_steps": self.buffer.total_added, "updates": self.updates})
        self.buffer.save(tmp / "replay.h5", compression=None)
        np.savez(tmp / "labels_online.npz", **self.labels.arrays())
        if self.demo_labels is not None:
            np.savez(tmp / "labels_demo.npz", phi=self.demo_labels.phi, version=self.demo_labels.version)
        write_json(tmp / "state.json", {
            "updates": self.updates, "publishes": self.publishes, "versions": self.versions,
            "progress": self.progress, "stream_counts": self.stream_counts, "trackers": self.trackers,
            "last_nid": self.last_nid, "ckpt_index": self.ckpt_index, "wal_from": wal_from,
            "env_steps": self.buffer.total_added, "train_time_s": self.train_time_s + time.monotonic() - self.started,
            "time": time.time()})
        final = self.state_dir / name
        os.replace(tmp, final)
        pointer = self.state_dir / "LATEST.tmp"
        pointer.write_text(name)
        os.replace(pointer, self.state_dir / "LATEST")
        for old in self.state_dir.glob("ckpt-*"):
            if old.name != name:
                shutil.rmtree(old, ignore_errors=True)
        self.wal.prune(wal_from)
        self.last_ckpt_s = time.monotonic() - t0
        self.log.info("checkpoint %s: %d transitions, %d updates (%.1f s)", name, self.buffer.total_added,
                      self.updates, self.last_ckpt_s)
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
                if (self.updates - pubs_at >= lcfg.weights_every
                        or (now - last_pub > lcfg.weights_every_s and self.updates > pubs_at)):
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
            self.wal.close()
            self.close(self.rx, self.pub, self.values_rx, self.frames_tx)
        return 0

    def _update_status(self, now: float) -> None:
        rx = self.rx.stats()
        rec = [r for r in self.recent_episodes if not r.get("eval")]
        ev = [r for r in self.recent_episodes if r.get("eval")]
        info = {k: v for k, v in self.last_info.items() if isinstance(v, float) and math.isfinite(v)}
        self.set_status(
            phase="learning" if self.ready() else "warming up", env_steps=self.buffer.total_added,
            stored=len(self.buffer), updates=self.updates, updates_per_s=self.meter.rate(self.updates, now),
            env_steps_per_s=self.store_meter.rate(self.buffer.total_added, now), publishes=self.publishes,
            episodes=len(self.episode_keys), recent_return=float(np.mean([r["return"] for r in rec])) if rec else None,
            recent_success=float(np.mean([r["success"] for r in rec])) if rec else None,
            recent_eval_success=float(np.mean([r["success"] for r in ev])) if ev else None,
            demos=self.demos.num_frames if self.demos is not None else 0, streams=dict(self.stream_counts),
            rx_delivered=rx["delivered"], rx_duplicates=rx["duplicates"], rx_lost_by_sender=rx["lost_by_sender"],
            rx_rejected=rx["rejected"], rx_queue=rx["queue"]["depth"], wal_records=self.wal.records_written,
            checkpoints=self.ckpt_index, checkpoint_s=self.last_ckpt_s,
            **({"intervened_stored": self.buffer.num_intervened} if self.cfg.interventions.device is not None else {}),
            frames_unacked=self.frames_tx.unacked if self.frames_tx else 0,
            **{f"agent_{k}": v for k, v in info.items()}, **(self.phi_stats() if self.shaped else {}))


def _resized(frames: np.ndarray, size: int) -> np.ndarray:
    if frames.shape[1:3] == (size, size):
        return frames
    from gcr.data.video import resize_frame

    return np.stack([resize_frame(f, (size, size)) for f in frames])


def run(ctx, run_dir: str, addresses: dict | None = None, rejoin: bool = False) -> int:
    return Learner(ctx, run_dir, addresses).run()
