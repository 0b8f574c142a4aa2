"""The replay buffer: every frame stored once, rewards kept as (R, Φ) so shaping can change later.

Layout. A ring of ``capacity`` *frame slots*. Frame ids are global and only grow (slot =
id % capacity), so an id handed out once stays meaningful: a late Φ label for a frame that
has since been overwritten is simply ignored. A transition lives in the slot of its
observation and points to the frame id of its next observation, so obs and next_obs share
storage (an episode of T steps costs T + 1 frames, its terminal frame included) and episodes
from several actor streams may interleave. Since ids grow, a transition's next frame is always
newer than its observation and is never overwritten first.

Rewards. A transition stores the sparse task reward R; each frame stores Φ(frame) (NaN until
the reward predictor labels it). The learner composes R' = shaped_reward(R, Φ(s), Φ(s′)) per
batch, so refreshing Φ after a reward-model update is :meth:`ReplayBuffer.set_phi` on frame ids,
never a rewrite of stored rewards.

Interventions. A transition may be flagged ``intervened`` (an operator's action, HIL-SERL
style); :meth:`ReplayBuffer.sample` can draw from the flagged ones only, which is how RLPD's
demo side of a batch takes them in (:class:`~gcr.agents.rlpd.MixedSampler`). The flag is saved
with the buffer; files from before it load as "not intervened".

Threads. Every public method takes one lock, so one thread may insert while another samples
(the learner does both from its one loop). :meth:`save` holds the lock for the whole write.
"""

from __future__ import annotations

import json
import os
import threading
import warnings
from collections.abc import Hashable
from pathlib import Path

import numpy as np

from gcr.agents.config import ObsSpec
from gcr.agents.obs import check_action, check_obs
from gcr.checkpoint_io import atomic_path
from gcr.errors import GcrError

FORMAT = "gcr-replay-1"
_FLOAT_KEYS = ("proprio", "privileged")
#: Datasets added after FORMAT was fixed; older files lack them and load with the default (all False).
_OPTIONAL = ("intervened",)


class NonFiniteTransitionWarning(RuntimeWarning):
    """A transition with NaN/inf was stored but will never be sampled."""


class ReplayBuffer:
    """Fixed-capacity uint8 replay with an episode-aware frame index; see the module docstring.

    ``capacity`` counts frame slots: with T-step episodes it holds capacity·T/(T+1)
    transitions. Arrays are allocated zeroed, so the OS commits memory only as it fills.
    """

    def __init__(self, spec: ObsSpec, capacity: int = 200_000, seed: int | None = None, phi_dim: int = 1):
        if capacity < 2:
            raise GcrError(f"replay capacity must be >= 2 frames, got {capacity}")
        if phi_dim < 1:
            raise GcrError(f"phi_dim must be >= 1 label channel per frame, got {phi_dim}")
        self.spec, self.capacity = spec, int(capacity)
        #: Label channels per frame: 1 (Φ, or a baseline's reward) or 2 (AIRL's g and h).
        self.phi_dim = int(phi_dim)
        n = self.capacity
        self._images = {cam: np.zeros((n, *spec.image_shape), np.uint8) for cam in spec.cameras}
        self._proprio = np.zeros((n, spec.proprio_dim), np.float32)
        self._privileged = np.zeros((n, spec.privileged_dim), np.float32)
        self._phi = np.full((n,) if phi_dim == 1 else (n, phi_dim), np.nan, np.float32)
        self._frame_id = np.full(n, -1, np.int64)
        self._episode = np.full(n, -1, np.int64)
        self._action = np.zeros((n, spec.action_dim), np.float32)
        self._reward = np.zeros(n, np.float32)
        self._terminated = np.zeros(n, bool)
        self._truncated = np.zeros(n, bool)
        self._success = np.zeros(n, bool)
        self._intervened = np.zeros(n, bool)  # the operator's action, not the policy's
        self._next_id = np.full(n, -1, np.int64)
        self._valid = np.zeros(n, bool)  # slot holds a sampleable transition
        self._written = 0  # frames ever written (the next frame id)
        self._added = 0  # transitions ever added
        self._episodes = 0  # episode ids handed out
        self._num_valid = 0
        self._num_intervened = 0  # sampleable transitions flagged intervened
        self._rejected = 0  # non-finite transitions stored as not sampleable
        self._open: dict[Hashable, int] = {}  # actor stream → frame id of its last next_obs
        self._lock = threading.RLock()
        self._rng = np.random.default_rng(seed)

    # --- sizes ---------------------------------------------------------------------------------
    def __len__(self) -> int:
        """Sampleable transitions."""
        return self._num_valid

    @property
    def num_frames(self) -> int:
        return min(self._written, self.capacity)

    @property
    def total_added(self) -> int:
        return self._added

    @property
    def num_intervened(self) -> int:
        """Sampleable transitions flagged ``intervened``."""
        return self._num_intervened

    @property
    def rejected_nonfinite(self) -> int:
        return self._rejected

    def frame_nbytes(self) -> int:
        """Bytes of one slot: its frame (images + vectors + Φ + id) and its transition fields."""
        per_slot = sum(a.itemsize * int(np.prod(a.shape[1:])) for a in self._arrays().values())
        return int(per_slot)

    def bytes_per_transition(self, episode_length: int) -> float:
        """Memory per stored transition for T-step episodes: (T + 1)/T slots each."""
        return self.frame_nbytes() * (episode_length + 1) / episode_length

    # --- insertion -----------------------------------------------------------------------------
    def _write_frames(self, obs: dict, n: int, episode: int, phi: np.ndarray | None) -> np.ndarray:
        """Write n frames (lock held); returns their ids. Overwritten slots lose their transition."""
        if n > self.capacity:
            raise GcrError(
                f"{n} frames do not fit a replay buffer of capacity {self.capacity}; "
                "raise the capacity or add shorter episodes"
            )
        ids = self._written + np.arange(n, dtype=np.int64)
        slots = ids % self.capacity
        lost = self._valid[slots]
        self._num_valid -= int(lost.sum())
        self._num_intervened -= int((lost & self._intervened[slots]).sum())
        self._valid[slots] = False
        self._intervened[slots] = False
        self._next_id[slots] = -1
        for cam, arr in self._images.items():
            arr[slots] = obs["images"][cam]
        if self.spec.proprio_dim:
            self._proprio[slots] = obs["proprio"]
        if self.spec.privileged_dim:
            self._privileged[slots] = obs["privileged"]
        self._phi[slots] = np.nan if phi is None else self._phi_rows(phi, n)
        self._frame_id[slots] = ids
        self._episode[slots] = episode
        self._written += n
        return ids

    def _phi_rows(self, values, n: int, what: str = "phi") -> np.ndarray:
        """``values`` as n label rows: (n,) for one channel, (n, phi_dim) for several."""
        values = np.asarray(values, np.float32)
        shape = (n,) if self.phi_dim == 1 else (n, self.phi_dim)
        if values.size != int(np.prod(shape)):
            raise GcrError(
                f"{what} has {values.size} values for {n} frames with {self.phi_dim} label channel(s); "
                f"pass an array of shape {shape}"
            )
        return values.reshape(shape)

    def _unlabelled(self, slots) -> np.ndarray:
        nan = np.isnan(self._phi[slots])
        return nan if self.phi_dim == 1 else nan.any(axis=-1)

    def _alive(self, ids: np.ndarray) -> np.ndarray:
        ids = np.asarray(ids, np.int64)
        return (ids >= 0) & (self._frame_id[ids % self.capacity] == ids)

    def _same_frame(self, fid: int, obs: dict) -> bool:
        s = fid % self.capacity
        if self.spec.proprio_dim and not np.array_equal(self._proprio[s], obs["proprio"]):
            return False
        if self.spec.privileged_dim and not np.array_equal(self._privileged[s], obs["privileged"]):
            return False
        return all(np.array_equal(self._images[c][s], obs["images"][c]) for c in self._images)

    def _set_transitions(
        self, obs_ids, next_ids, action, reward, terminated, truncated, success, intervened=False
    ) -> None:
        slots = obs_ids % self.capacity
        self._action[slots] = action
        self._reward[slots] = reward
        self._terminated[slots] = terminated
        self._truncated[slots] = truncated
        self._success[slots] = success
        self._next_id[slots] = next_ids
        finite = np.isfinite(action).all(axis=1) & np.isfinite(reward)
        for arr in (self._proprio, self._privileged):
            if arr.shape[1]:
                finite &= np.isfinite(arr[slots]).all(axis=1) & np.isfinite(arr[next_ids % self.capacity]).all(axis=1)
        self._valid[slots] = finite
        self._num_valid += int(finite.sum())
        self._intervened[slots] = intervened
        self._num_intervened += int((finite & self._intervened[slots]).sum())
        self._added += len(slots)
        if not finite.all():
            self._rejected += int((~finite).sum())
            warnings.warn(
                f"replay buffer: {int((~finite).sum())} transition(s) with NaN/inf in obs, action or reward "
                f"are stored but will never be sampled ({self._rejected} so far); check the env and policy",
                NonFiniteTransitionWarning,
                stacklevel=3,
            )

    def add(
        self,
        obs,
        action,
        reward: float,
        next_obs,
        terminated: bool,
        truncated: bool,
        success: bool = False,
        phi=np.nan,
        phi_next=np.nan,
        stream: Hashable = 0,
        intervened: bool = False,
    ) -> tuple[int, int]:
        """Insert one env step (gym order); returns (obs frame id, next_obs frame id).

        Consecutive calls on one ``stream`` reuse the previous next_obs frame as this step's obs,
        so each frame is stored once; a step whose obs is not that frame (a reset without a
        done flag) starts a new episode. ``phi``/``phi_next``: Φ of the frames if known, else
        NaN (label later with :meth:`set_phi`); ``phi_dim`` values each when it is > 1. One stream
        per actor thread. ``intervened``: the action was an operator's (see the module docstring).
        """
        o, _ = check_obs(self.spec, obs, batched=False, what="obs")
        nx, _ = check_obs(self.spec, next_obs, batched=False, what="next_obs")
        a = check_action(self.spec, action, batched=False)
        with self._lock:
            oid = self._open.get(stream)
            # Reuse only a live frame that will not be overwritten by writing next_obs.
            if (
                oid is None
                or not self._alive(np.array([oid]))[0]
                or oid <= self._written - self.capacity
                or not self._same_frame(oid, o)
            ):
                oid = int(self._write_frames(_batch1(o), 1, self._episodes, None)[0])
                self._episodes += 1
            if not np.isnan(np.asarray(phi, np.float32)).any():
                self._phi[oid % self.capacity] = self._phi_rows(phi, 1)[0]
            episode = int(self._episode[oid % self.capacity])
            nid = int(
                self._write_frames(
                    _batch1(nx),
                    1,
                    episode,
                    self._phi_rows(np.broadcast_to(np.asarray(phi_next, np.float32), (self.phi_dim,)), 1, "phi_next"),
                )[0]
            )
            self._set_transitions(
                np.array([oid]),
                np.array([nid]),
                a[None],
                np.float32(reward),
                bool(terminated),
                bool(truncated),
                bool(success),
                bool(intervened),
            )
            if terminated or truncated:
                self._open.pop(stream, None)
            else:
                self._open[stream] = nid
        return oid, nid

    def add_episode(
        self, obs, actions, rewards, *, terminated=False, truncated=None, success=None, phi=None
    ) -> np.ndarray:
        """Insert a whole episode of T steps at once; returns the T + 1 frame ids.

        ``obs`` holds T + 1 observations (the last is the frame after the final action).
        ``terminated``/``truncated``/``success`` are per-step arrays of length T, or a bool for
        the last step (``truncated`` defaults to "not terminated": a time limit). ``phi`` is
        Φ of the T + 1 frames, or None (unlabelled).
        """
        actions = check_action(self.spec, actions, batched=True, what="actions")
        t = len(actions)
        if t == 0:
            raise GcrError("add_episode got an episode with no steps; drop empty episodes")
        o, b = check_obs(self.spec, obs, batched=True, what="episode obs")
        if b != t + 1:
            raise GcrError(
                f"an episode with {t} actions needs {t + 1} observations (the last is the frame after the "
                f"final action), got {b}"
            )
        rewards = np.asarray(rewards, np.float32).reshape(-1)
        if len(rewards) != t:
            raise GcrError(f"rewards has {len(rewards)} entries for {t} actions")

        def steps(x, default_last: bool, name: str) -> np.ndarray:
            if x is None or np.ndim(x) == 0:
                out = np.zeros(t, bool)
                out[-1] = default_last if x is None else bool(x)
                return out
            x = np.asarray(x, bool).reshape(-1)
            if len(x) != t:
                raise GcrError(f"{name} has {len(x)} entries for {t} actions")
            return x

        term = steps(terminated, False, "terminated")
        trunc = steps(truncated, not term[-1], "truncated")
        succ = np.zeros(t, bool) if success is None else steps(success, False, "success")
        if phi is not None:
            phi = self._phi_rows(phi, t + 1)
        with self._lock:
            ids = self._write_frames(o, t + 1, self._episodes, phi)
            self._episodes += 1
            self._set_transitions(ids[:-1], ids[1:], actions, rewards, term, trunc, succ)
        return ids

    # --- Φ labels --------------------------------------------------------------------------------
    def set_phi(self, ids, values) -> int:
        """Set Φ of frames by id (an array, or an int start of a contiguous range); returns how
        many were still stored (labels of overwritten frames are dropped)."""
        values = np.asarray(values, np.float32)
        n = values.size // self.phi_dim
        ids = (int(ids) + np.arange(n)) if np.ndim(ids) == 0 else np.asarray(ids, np.int64).reshape(-1)
        values = values.reshape(-1) if self.phi_dim == 1 else values
        if values.size != len(ids) * self.phi_dim or (self.phi_dim > 1 and values.shape[-1:] != (self.phi_dim,)):
            raise GcrError(
                f"set_phi got {len(ids)} ids and {len(values)} values; pass one value "
                f"({self.phi_dim} channel(s)) per frame id"
            )
        if self.phi_dim > 1:
            values = values.reshape(len(ids), self.phi_dim)
        with self._lock:
            alive = self._alive(ids)
            self._phi[ids[alive] % self.capacity] = values[alive]
        return int(alive.sum())

    def unlabelled_ids(self, limit: int | None = None) -> np.ndarray:
        """Ids of stored frames whose Φ is NaN, newest first (what the reward predictor labels next)."""
        with self._lock:
            n = self.num_frames
            slots = np.flatnonzero(self._unlabelled(slice(0, n)))
            ids = np.sort(self._frame_id[slots])[::-1]
        return ids if limit is None else ids[:limit]

    def alive(self, ids) -> np.ndarray:
        with self._lock:
            return self._alive(np.asarray(ids, np.int64))

    def frames(self, ids, camera: str) -> np.ndarray:
        """uint8 frames of one camera by frame id (e.g. to label Φ); every id must still be stored."""
        if camera not in self._images:
            raise GcrError(f"the buffer stores no camera {camera!r}; it has {list(self._images) or 'none'}")
        ids = np.asarray(ids, np.int64).reshape(-1)
        with self._lock:
            alive = self._alive(ids)
            if not alive.all():
                raise GcrError(
                    f"frame ids {ids[~alive][:5].tolist()} are no longer stored (overwritten); "
                    "check buffer.alive(ids) first"
                )
            return self._images[camera][ids % self.capacity].copy()

    # --- sampling ------------------------------------------------------------------------------------
    def sample(self, n: int, require_phi: bool = False, intervened_only: bool = False) -> dict:
        """n transitions drawn uniformly with replacement (copies; safe while others insert).

        ``require_phi`` draws only transitions whose Φ(s) and Φ(s′) are both labelled, as a
        shaped-reward learner needs; ``intervened_only`` only those flagged intervened. Keys: obs,
        next_obs (dicts of images/proprio/privileged), action, reward (sparse R), phi, phi_next,
        terminated, truncated, success, intervened, ids.
        """
        with self._lock:
            valid = self._candidates(require_phi, intervened_only)
            if len(valid) == 0:
                what = ("intervened " if intervened_only else "") + (
                    "with Φ labelled for both frames " if require_phi else ""
                )
                raise GcrError(
                    f"the replay buffer has no transition {what}to sample yet "
                    f"({self._num_valid} stored); add steps (or label Φ with set_phi) before sampling"
                )
            slots = valid[self._rng.integers(0, len(valid), n)]
            nslots = self._next_id[slots] % self.capacity
            return {
                "obs": self._gather_obs(slots),
                "next_obs": self._gather_obs(nslots),
                "action": self._action[slots],
                "reward": self._reward[slots],
                "phi": self._phi[slots],
                "phi_next": self._phi[nslots],
                "terminated": self._terminated[slots],
                "truncated": self._truncated[slots],
                "success": self._success[slots],
                "intervened": self._intervened[slots],
                "ids": self._frame_id[slots],
            }

    def _candidates(self, require_phi: bool, intervened_only: bool) -> np.ndarray:
        """Slots :meth:`sample` draws from (lock held), in slot order."""
        if intervened_only:  # few: check the labels of these slots only, not of the whole ring
            slots = np.flatnonzero(self._valid & self._intervened)
            if require_phi:
                slots = slots[~self._unlabelled(slots) & ~self._unlabelled(self._next_id[slots] % self.capacity)]
            return slots
        mask = self._valid
        if require_phi:
            nxt = np.where(mask, self._next_id, 0) % self.capacity
            mask = mask & ~self._unlabelled(slice(None)) & ~self._unlabelled(nxt)
        return np.flatnonzero(mask)

    def num_sampleable(self, require_phi: bool = False, intervened_only: bool = False) -> int:
        """How many transitions :meth:`sample` with the same arguments draws from."""
        with self._lock:
            if not require_phi:
                return self._num_intervened if intervened_only else self._num_valid
            return len(self._candidates(require_phi, intervened_only))

    def _gather_obs(self, slots: np.ndarray) -> dict:
        out: dict = {"images": {c: a[slots] for c, a in self._images.items()}}
        if self.spec.proprio_dim:
            out["proprio"] = self._proprio[slots]
        if self.spec.privileged_dim:
            out["privileged"] = self._privileged[slots]
        return out

    # --- disk ------------------------------------------------------------------------------------------
    def _arrays(self) -> dict[str, np.ndarray]:
        arrays = {f"images/{c}": a for c, a in self._images.items()}
        arrays.update(
            proprio=self._proprio,
            privileged=self._privileged,
            phi=self._phi,
            frame_id=self._frame_id,
            episode=self._episode,
            action=self._action,
            reward=self._reward,
            terminated=self._terminated,
            truncated=self._truncated,
            success=self._success,
            next_id=self._next_id,
            valid=self._valid,
            intervened=self._intervened,
        )
        return arrays

    def save(self, path: str | os.PathLike, compression: str | None = "lzf") -> Path:
        """Write the stored slots and counters to one HDF5 file (atomically: tmp + rename).

        lzf is the default because it is fast; ``"gzip"`` is smaller and slower, None fastest.
        Inserts wait while it writes.
        """
        import h5py

        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        with self._lock:
            n = self.num_frames
            try:
                with atomic_path(path) as tmp, h5py.File(tmp, "w") as f:
                    for key, arr in self._arrays().items():
                        part = arr[:n]
                        kw = {}
                        if n and part.ndim == 4:
                            kw = {"chunks": (min(n, 64), *part.shape[1:]), "compression": compression}
                        f.create_dataset(key, data=part, **kw)
                    meta = {
                        "format": FORMAT,
                        "spec": self.spec.to_dict(),
                        "capacity": self.capacity,
                        "written": self._written,
                        "added": self._added,
                        "episodes": self._episodes,
                        "rejected": self._rejected,
                        "open": [[_key_json(k), v] for k, v in self._open.items()],
                        "phi_dim": self.phi_dim,
                        "rng": self._rng.bit_generator.state,
                    }
                    f.attrs["gcr_replay"] = json.dumps(meta, default=int)
            except OSError as e:
                raise GcrError(
                    f"{path}: cannot write the replay buffer ({e}); check the folder and free disk space"
                ) from e
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> ReplayBuffer:
        """Restore a buffer written by :meth:`save`: same capacity, frames, Φ labels, open episodes and RNG."""
        import h5py

        path = Path(path)
        if not path.exists():
            raise GcrError(f"{path}: no such replay-buffer file; check the path (it is written by ReplayBuffer.save)")
        try:
            f = h5py.File(path, "r")
        except OSError as e:
            raise GcrError(
                f"{path}: not a readable HDF5 file ({e}); the save was probably interrupted - use an older copy"
            ) from e
        with f:
            raw = f.attrs.get("gcr_replay")
            if raw is None:
                raise GcrError(
                    f"{path}: not a gcr replay buffer (no 'gcr_replay' metadata); pass a file from ReplayBuffer.save"
                )
            meta = json.loads(raw)
            if meta.get("format") != FORMAT:
                raise GcrError(
                    f"{path}: replay format {meta.get('format')!r} is not {FORMAT!r}; "
                    "it was written by another gcr version"
                )
            buf = cls(ObsSpec.from_dict(meta["spec"]), meta["capacity"], phi_dim=int(meta.get("phi_dim", 1)))
            n = min(meta["written"], buf.capacity)
            for key, arr in buf._arrays().items():
                if key not in f and key in _OPTIONAL:
                    continue  # a file from before the field: its default (zeros) is right
                if key not in f:
                    raise GcrError(f"{path}: missing dataset {key!r}; the file is incomplete - use an older copy")
                arr[:n] = f[key][()]
        buf._written, buf._added, buf._episodes = meta["written"], meta["added"], meta["episodes"]
        buf._rejected = meta["rejected"]
        buf._num_valid = int(buf._valid.sum())
        buf._num_intervened = int((buf._valid & buf._intervened).sum())
        buf._open = {k: int(v) for k, v in meta["open"]}
        buf._rng.bit_generator.state = meta["rng"]
        return buf


def _batch1(obs: dict) -> dict:
    return {k: ({c: a[None] for c, a in v.items()} if k == "images" else v[None]) for k, v in obs.items()}


def _key_json(k: Hashable):
    if isinstance(k, (int, str)):
        return k
    raise GcrError(f"stream keys must be int or str to be saved, got {type(k).__name__}")
