"""Online Φ labelling: keep the reward labels of stored frames fresh while the reward model trains.

The paper's online mechanism. The RL learner stores reward-camera frames; a reward predictor
labels them with the newest reward checkpoint it holds and says which (its *version*). Here is
the learner's side of that exchange, free of any transport so that it can be tested alone:

* **Request order.** Frames never labelled go first, newest first (the policy is learning from
  them now); once every frame has a label, frames labelled by older checkpoints are asked again,
  oldest label first. At most ``inflight`` frames are out at once, ``batch`` per request, and a
  request unanswered after ``request_timeout_s`` is asked again. Before the first answer (the
  predictor waits for a checkpoint) only one request is out.
* **Staleness bound.** A label more than ``max_lag`` checkpoint versions behind the newest one
  seen is discarded (NaN in the buffer), so an update never uses Φ older than that: sampling
  with ``require_phi=True`` waits for the relabel instead.
* **Relabel after a new checkpoint.** An answer never overwrites a label from a newer version,
  and an answer for a slot since reused by another frame is ignored.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Iterable
from pathlib import Path
from typing import Protocol

import numpy as np

__all__ = ["LabelTable", "PhiLabeller"]


class PhiStore(Protocol):
    """What a label table's buffer offers: it takes labels, and gives frames when the table keeps none."""

    def set_phi(self, ids: np.ndarray, values: np.ndarray) -> int: ...

    def frames(self, ids: np.ndarray, camera: str) -> np.ndarray: ...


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

    def new_frame(self, fid: int, frame: np.ndarray | None, phi: float | None = None, version: int = 0) -> None:
        """A stored frame, unlabelled; or labelled already with ``phi`` as ``version`` when its Φ is known
        as it is stored (``--reward oracle``), which the labeller then never asks for."""
        s = fid % self.capacity
        self.slot_id[s], self.phi[s], self.version[s], self.inflight[s] = fid, np.nan, -1, 0.0
        if phi is not None:
            self.phi[s], self.version[s] = phi, version
        if self.frames is not None and frame is not None:
            self.frames[s] = frame

    def alive(self, ids: np.ndarray) -> np.ndarray:
        return self.slot_id[ids % self.capacity] == ids

    def arrays(self) -> dict[str, np.ndarray]:
        out = {"slot_id": self.slot_id, "phi": self.phi, "version": self.version}
        if self.frames is not None:
            out["frames"] = self.frames
        return out

    @classmethod
    def load(cls, path: str | Path, capacity: int) -> LabelTable:
        """A table written as ``np.savez(path, **table.arrays())``."""
        with np.load(path) as z:
            shape = tuple(z["frames"].shape[1:]) if "frames" in z else None
            table = cls(capacity, shape, 1 if z["phi"].ndim == 1 else z["phi"].shape[1])
            table.slot_id[:] = z["slot_id"]
            table.phi[:] = z["phi"]
            table.version[:] = z["version"]
            if shape:
                table.frames[:] = z["frames"]
        return table

    def restore_labels(self, path: str | Path, store: PhiStore) -> None:
        """Labels (phi, version) saved from a table of the same frames, pushed to ``store`` too; a file of
        another shape (the demos changed) is ignored, and the frames are labelled afresh."""
        with np.load(path) as z:
            if z["phi"].shape == self.phi.shape:
                self.phi[:] = z["phi"]
                self.version[:] = z["version"]
                ok = self.version >= 0
                store.set_phi(self.slot_id[ok], self.phi[ok])


class PhiLabeller:
    """The request order, the staleness bound and the relabelling of the tables in ``tables``.

    ``tables``: name → (table, store), e.g. ``{"online": ..., "demo": ...}``; the name travels in
    each request and comes back in its answer. ``camera``: the frames of a table that keeps none
    are the store's frames of this camera.
    """

    def __init__(
        self,
        tables: dict[str, tuple[LabelTable, PhiStore]],
        *,
        batch: int,
        inflight: int,
        max_lag: int,
        request_timeout_s: float = 30.0,
        camera: str = "front",
        log: logging.Logger | None = None,
    ):
        self.tables = tables
        self.batch, self.inflight, self.max_lag = batch, inflight, max_lag
        self.request_timeout_s, self.camera = request_timeout_s, camera
        self.log = log or logging.getLogger(__name__)
        self.versions: list[int] = []  # checkpoint versions seen in answers, ascending (a recent window)
        self.requests = self.answers = self.discarded = self.rejected = 0
        self.latency_ms: list[float] = []
        self.used_lag: list[float] = []

    # --- requests ----------------------------------------------------------------------------------
    def next_requests(self, now: float | None = None) -> list[dict]:
        """The requests to send now: ``{"buf", "ids", "frames"}`` each; their frames count as in flight from ``now``."""
        now = time.monotonic() if now is None else now
        room = self.inflight
        for table, _ in self.tables.values():
            expired = (table.inflight > 0) & (now - table.inflight > self.request_timeout_s)
            table.inflight[expired] = 0.0
            room -= int((table.inflight > 0).sum())
        if not self.versions and room < self.inflight:
            return []  # no answer yet (the predictor waits for its first checkpoint): one request at a time
        out: list[dict] = []
        while room >= min(self.batch, 16) and not (out and not self.versions):
            picked = self._pick()
            if picked is None:
                break
            name, table, store, ids = picked
            frames = (
                table.frames[ids % table.capacity].copy()
                if table.frames is not None
                else store.frames(ids, self.camera)
            )
            table.inflight[ids % table.capacity] = now
            room -= len(ids)
            self.requests += 1
            out.append({"buf": name, "ids": ids, "frames": frames})
        return out

    def _pick(self) -> tuple[str, LabelTable, PhiStore, np.ndarray] | None:
        """Up to ``batch`` ids of one table: unlabelled ones (newest first) before any relabelling."""
        latest = self.versions[-1] if self.versions else None
        for priority in ("new", "stale"):
            for name, (table, store) in self.tables.items():
                free = (table.slot_id >= 0) & (table.inflight == 0)
                if priority == "new":
                    cand = np.flatnonzero(free & (table.version < 0))
                    order = np.argsort(-table.slot_id[cand])  # newest first
                elif latest is not None:
                    cand = np.flatnonzero(free & (table.version >= 0) & (table.version < latest))
                    order = np.lexsort((table.slot_id[cand], table.version[cand]))  # oldest label first
                else:
                    continue
                if len(cand):
                    return name, table, store, np.sort(table.slot_id[cand[order[: self.batch]]])
        return None

    def unsent(self, request: dict) -> None:
        """``request`` (one of :meth:`next_requests`) never left: its frames are free to be asked for again now
        rather than after ``request_timeout_s``."""
        table = self.tables[request["buf"]][0]
        table.inflight[np.asarray(request["ids"]) % table.capacity] = 0.0
        self.requests -= 1

    # --- answers -------------------------------------------------------------------------------------
    def apply(self, answers: Iterable[dict]) -> None:
        """Store the predictor's answers ``{"buf", "ids", "phi", "version"[, "sent_at"]}``, then drop
        labels beyond the staleness bound."""
        for b in answers:
            if b["buf"] not in self.tables:
                continue
            table, store = self.tables[b["buf"]]
            ids = np.asarray(b["ids"], np.int64)
            phi = np.asarray(b["phi"], np.float32)
            version = int(b["version"])
            if phi.shape != (len(ids), *table.phi.shape[1:]):
                self.rejected += 1
                self.log.error(
                    "reward predictor sent labels of shape %s for %d frames; this run's reward needs %s "
                    "per frame (rejected %d answers): is the predictor running another run's model?",
                    phi.shape,
                    len(ids),
                    table.phi.shape[1:] or "one value",
                    self.rejected,
                )
                continue
            slots = ids % table.capacity
            alive = table.alive(ids)
            ok = alive & (table.version[slots] <= version)
            table.inflight[slots[alive]] = 0.0
            store.set_phi(ids[ok], phi[ok])
            table.phi[slots[ok]] = phi[ok]
            table.version[slots[ok]] = version
            self.answers += 1
            if "sent_at" in b:
                self.latency_ms.append(1000 * (time.time() - float(b["sent_at"])))
                del self.latency_ms[:-200]
            if version not in self.versions:
                self.versions = sorted([*self.versions, version])[-(self.max_lag + 50) :]
        self.enforce_staleness()

    def enforce_staleness(self) -> None:
        """Discard every label more than ``max_lag`` versions behind the newest (it is asked again)."""
        k = self.max_lag
        if len(self.versions) <= k:
            return
        cut = self.versions[-(k + 1)]
        for table, store in self.tables.values():
            stale = (table.version >= 0) & (table.version < cut)
            if stale.any():
                store.set_phi(table.slot_id[stale], np.full(table.phi[stale].shape, np.nan, np.float32))
                table.phi[stale] = np.nan
                table.version[stale] = -1
                self.discarded += int(stale.sum())

    # --- what the learner reports ----------------------------------------------------------------------
    def lag(self, versions: np.ndarray) -> np.ndarray:
        """How many known checkpoint versions came after each label's version."""
        known = np.asarray(self.versions, np.int64)
        return len(known) - np.searchsorted(known, versions, side="right")

    def note_used(self, ids: np.ndarray, demo: np.ndarray | None = None) -> None:
        """Record the mean lag of the labels an update used; ``demo``: the rows drawn from the demo table."""
        if not self.versions:
            return
        online, _ = self.tables["online"]
        vers = online.version[ids % online.capacity]
        if demo is not None and "demo" in self.tables:
            table, _ = self.tables["demo"]
            vers = np.where(demo, table.version[ids % table.capacity], vers)
        self.used_lag.append(float(self.lag(vers).mean()))
        del self.used_lag[:-100]

    def stats(self) -> dict:
        t, _ = self.tables["online"]
        alive = t.slot_id >= 0
        labelled = alive & (t.version >= 0)
        out = {
            "phi_frames": int(alive.sum()),
            "phi_labelled_frac": float(labelled.sum() / max(1, alive.sum())),
            "phi_version": self.versions[-1] if self.versions else -1,
            "phi_discarded": self.discarded,
            "phi_requests": self.requests,
            "phi_answers": self.answers,
            "phi_rejected": self.rejected,
        }
        if labelled.any():
            phis = t.phi[labelled]
            lag = self.lag(t.version[labelled])
            out.update(
                phi_mean=float(phis.mean()),
                phi_std=float(phis.std()),
                phi_min=float(phis.min()),
                phi_max=float(phis.max()),
                phi_lag_mean=float(lag.mean()),
                phi_lag_max=int(lag.max()),
                phi_stale_frac=float((lag > 0).mean()),
            )
        if self.used_lag:
            out["phi_used_lag_mean"] = float(np.mean(self.used_lag))
            out["phi_used_lag_max"] = float(np.max(self.used_lag))
        if self.latency_ms:
            out["phi_latency_ms"] = float(np.median(self.latency_ms))
        return out
