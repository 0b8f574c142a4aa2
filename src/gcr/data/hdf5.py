"""The one on-disk episode store, in robomimic's HDF5 layout.

Using robomimic's layout (``data/demo_N/obs/<key>``, ``actions``, ``rewards``, ``dones``, ``env_args``)
means a robomimic or MimicGen file a user already has loads without conversion. gcr extras
(``final_obs``, episode attrs, ``mask/successful``) are additions robomimic ignores.
"""

from __future__ import annotations

import json
import os
import re
import signal
import threading
from collections import Counter
from collections.abc import Iterator
from contextlib import contextmanager
from functools import cached_property
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from gcr.data.episode import Episode
from gcr.errors import GcrError

#: Bumped when the gcr additions to the layout change incompatibly.
GCR_FORMAT = 1
#: Measured on rendered 84x84 MuJoCo frames: gzip-4 compresses 3.3x at ~2300 frames/s, lzf only
#: 2.2x at ~4100 frames/s. Either is far faster than any robot or simulator produces frames, so
#: the better ratio wins; gzip is also readable by every HDF5 tool without h5py's lzf plugin.
IMAGE_COMPRESSION: dict[str, Any] = {"compression": "gzip", "compression_opts": 4}
LOWDIM_COMPRESSION: dict[str, Any] = {"compression": "gzip", "compression_opts": 4}

#: robomimic observation key -> gcr camera name; other ``*_image`` keys just lose the suffix.
CAMERA_ALIASES = {"agentview_image": "front", "robot0_eye_in_hand_image": "wrist"}
#: robomimic low-dim keys concatenated into ``proprio`` when a file has no ``obs/proprio``.
ROBOMIMIC_PROPRIO = ("robot0_eef_pos", "robot0_eef_quat", "robot0_gripper_qpos")
_RESERVED_ATTRS = {"num_samples", "success", "task", "embodiment", "kind", "control_hz", "gcr_meta_json"}
_DEMO_RE = re.compile(r"demo_(\d+)")
_INCOMPLETE_PREFIX = "_incomplete_"


def _str(value: Any) -> str:
    return value.decode() if isinstance(value, bytes) else str(value)


def _open_h5(path: Path, mode: str) -> h5py.File:
    """Open an HDF5 file, turning h5py's OSErrors into messages that say what to do."""
    if mode == "r" and not path.exists():
        raise GcrError(f"{path}: no such file; check the path to the dataset .hdf5")
    if mode != "w" and path.exists() and path.stat().st_size > 0 and not h5py.is_hdf5(path):
        raise GcrError(f"{path}: not an HDF5 file; pass a gcr/robomimic .hdf5 dataset (or a different --out path)")
    try:
        return h5py.File(path, mode)
    except OSError as e:
        if re.search(r"\block(ing)?\b", str(e).lower()):  # not "sblock->..." of a truncated file
            raise GcrError(
                f"{path}: file is open for writing in another process; wait for it to finish "
                "or copy the file and open the copy"
            ) from e
        if mode != "r":
            raise GcrError(f"{path}: cannot write the file ({e}); check that its folder is writable") from e
        raise GcrError(
            f"{path}: cannot open as HDF5 ({e}); the file is probably truncated or corrupt - "
            "re-create it or restore it from a copy"
        ) from e


def _camera_key(name: str) -> str:
    return name if name.endswith("_image") else f"{name}_image"


def _camera_name(key: str) -> str:
    return CAMERA_ALIASES.get(key, key.removesuffix("_image"))


def _meta_attr(value: Any) -> tuple[Any, bool]:
    """HDF5 attrs hold scalars and strings; anything else is stored as JSON (second item True)."""
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, (bool, int, float, str)):
        return value, False
    return json.dumps(value, default=lambda o: o.tolist() if isinstance(o, np.ndarray) else str(o)), True


@contextmanager
def _deferred_sigint() -> Iterator[None]:
    """Hold Ctrl-C until the block ends; a second Ctrl-C interrupts at once.

    A KeyboardInterrupt raised inside h5py often lands in one of its weakref callbacks, where
    Python prints "Exception ignored" and drops it, so collection would silently carry on.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    pending: list[int] = []

    def handler(signum: int, frame: object) -> None:
        if pending:
            signal.signal(signal.SIGINT, previous)
            raise KeyboardInterrupt
        pending.append(signum)

    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
    if pending:
        if callable(previous):
            previous(signal.SIGINT, None)
        elif previous != signal.SIG_IGN:
            raise KeyboardInterrupt


def check_output(path: str | os.PathLike, overwrite: bool = False, append: bool = False) -> None:
    """Refuse to replace an existing file unless asked: call it before any slow work starts."""
    path = Path(path)
    if path.exists() and not (overwrite or append):
        raise GcrError(
            f"{path} already exists; pass --overwrite (overwrite=True) to replace it, "
            "append=True to add to it, or choose another output path"
        )


class DatasetWriter:
    """Appends episodes to a store, one flushed and atomically named episode at a time.

    Each episode is written under ``data/_incomplete_N`` and renamed to ``demo_N`` only after it
    is flushed, so an interrupted collection leaves a readable file with every finished episode.
    """

    def __init__(
        self,
        path: str | os.PathLike,
        task: str,
        env_args: dict | None = None,
        overwrite: bool = False,
        append: bool = False,
    ) -> None:
        self.path = Path(path)
        check_output(self.path, overwrite, append)
        self._successful: list[str] = []
        self._failed: list[str] = []
        if append and self.path.exists():
            self._file = _open_h5(self.path, "a")
            if "data" not in self._file:
                self._file.close()
                raise GcrError(
                    f"{self.path}: cannot append, no 'data' group (not a gcr/robomimic dataset); "
                    "write to a new file instead"
                )
            self._data = self._file["data"]
            self._drop_incomplete()
            indices = [int(m.group(1)) for k in self._data if (m := _DEMO_RE.fullmatch(k))]
            self._next, self._count = max(indices, default=-1) + 1, len(indices)
            self._total = int(
                sum(int(self._data[k].attrs.get("num_samples", 0)) for k in self._data if _DEMO_RE.fullmatch(k))
            )
            self._load_masks()
            if env_args is not None:
                self._data.attrs["env_args"] = json.dumps(self._env_args(task, env_args))
        else:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
            except OSError as e:
                raise GcrError(f"{self.path}: cannot create its folder ({e}); choose another output path") from e
            self._file = _open_h5(self.path, "w")
            self._data = self._file.create_group("data")
            self._data.attrs["env_args"] = json.dumps(self._env_args(task, env_args))
            self._data.attrs["gcr_format"] = GCR_FORMAT
            self._next, self._total, self._count = 0, 0, 0
        self._data.attrs["total"] = self._total
        self._file.flush()

    @staticmethod
    def _env_args(task: str, env_args: dict | None) -> dict:
        return {"env_name": task, "type": "gcr", "env_kwargs": {}, **(env_args or {})}

    def _load_masks(self) -> None:
        mask = self._file.get("mask")
        if mask is not None and "successful" in mask and "failed" in mask:
            self._successful = [_str(n) for n in mask["successful"][()]]
            self._failed = [_str(n) for n in mask["failed"][()]]
            return
        for k in self._data:
            if _DEMO_RE.fullmatch(k) and "success" in self._data[k].attrs:
                (self._successful if self._data[k].attrs["success"] else self._failed).append(k)

    def _drop_incomplete(self) -> None:
        for k in [k for k in self._data if k.startswith(_INCOMPLETE_PREFIX)]:
            del self._data[k]

    @property
    def num_episodes(self) -> int:
        return self._count

    def add(self, episode: Episode) -> str:
        """Validate and write one episode; returns its name (``demo_N``)."""
        name = f"demo_{self._next}"
        try:
            episode.validate()
        except ValueError as e:
            raise GcrError(
                f"{self.path}: episode {self._next} ({name}) is invalid: {e}; fix the code that built this Episode"
            ) from e
        if episode.num_steps == 0:
            raise GcrError(
                f"{self.path}: episode {self._next} ({name}) is empty (no frames or actions); "
                "drop empty episodes before writing"
            )
        if clash := sorted(_RESERVED_ATTRS & set(episode.meta)):
            raise GcrError(
                f"{self.path}: episode {self._next} ({name}): meta keys {clash} clash with "
                "reserved attributes; rename them"
            )
        tmp = f"{_INCOMPLETE_PREFIX}{self._next}"
        with _deferred_sigint():
            if tmp in self._data:
                del self._data[tmp]
            try:
                self._write_group(self._data.create_group(tmp), episode)
            except BaseException:
                del self._data[tmp]
                raise
            self._file.flush()
            self._data.move(tmp, name)
            self._total += episode.num_steps
            self._data.attrs["total"] = self._total
            (self._successful if episode.success else self._failed).append(name)
            mask = self._file.require_group("mask")
            for key, names in (("successful", self._successful), ("failed", self._failed)):
                if key in mask:
                    del mask[key]
                mask.create_dataset(key, data=np.array(names, dtype="S"))
            self._file.flush()
            self._next += 1
            self._count += 1
        return name

    @staticmethod
    def _write_group(g: h5py.Group, ep: Episode) -> None:
        has_actions = ep.actions is not None
        n_obs = ep.num_steps if has_actions else ep.num_frames
        obs = g.create_group("obs")
        final = g.create_group("final_obs") if has_actions else None
        streams: dict[str, tuple[np.ndarray, bool]] = {_camera_key(cam): (arr, True) for cam, arr in ep.images.items()}
        for key in ("proprio", "privileged"):
            if (arr := getattr(ep, key)) is not None:
                streams[key] = (np.asarray(arr, dtype=np.float32), False)
        for key, (arr, image) in streams.items():
            for grp, part in ((obs, arr[:n_obs]), (final, arr[n_obs:])):
                if grp is None:
                    continue
                if image:
                    grp.create_dataset(key, data=part, chunks=(1, *part.shape[1:]), **IMAGE_COMPRESSION)
                else:
                    grp.create_dataset(key, data=part, **LOWDIM_COMPRESSION)
        if has_actions:
            g.create_dataset("actions", data=np.asarray(ep.actions, np.float32), **LOWDIM_COMPRESSION)
            dones = np.zeros(ep.num_steps, np.uint8)
            dones[-1] = 1
            g.create_dataset("dones", data=dones, **LOWDIM_COMPRESSION)
        if ep.rewards is not None:
            g.create_dataset("rewards", data=np.asarray(ep.rewards, np.float32), **LOWDIM_COMPRESSION)
        if ep.step_success is not None:
            g.create_dataset("step_success", data=np.asarray(ep.step_success, np.uint8), **LOWDIM_COMPRESSION)
        g.attrs.update(
            num_samples=ep.num_steps,
            success=bool(ep.success),
            task=ep.task,
            embodiment=ep.embodiment,
            kind=ep.kind,
            control_hz=float(ep.control_hz),
        )
        json_keys = []
        for key, value in ep.meta.items():
            g.attrs[key], is_json = _meta_attr(value)
            if is_json:
                json_keys.append(key)
        if json_keys:
            g.attrs["gcr_meta_json"] = json.dumps(json_keys)

    def close(self) -> None:
        if self._file.id.valid:
            with _deferred_sigint():
                self._drop_incomplete()
                self._file.close()

    def __enter__(self) -> DatasetWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class EpisodeView:
    """One stored episode; every property reads from disk on first use, frames only on request."""

    def __init__(self, dataset: Dataset, name: str) -> None:
        self.dataset, self.name = dataset, name
        self._g: h5py.Group = dataset._data[name]

    def __repr__(self) -> str:
        return f"EpisodeView({self.name!r}, steps={self.num_steps}, success={self.success})"

    @cached_property
    def attrs(self) -> dict[str, Any]:
        return dict(self._g.attrs)

    def _obs(self, key: str) -> h5py.Dataset | None:
        obs = self._g.get("obs")
        return obs.get(key) if obs is not None else None

    def _final_row(self, key: str) -> np.ndarray | None:
        """The observation after the last action: gcr's ``final_obs``, else robomimic's last ``next_obs``."""
        if "actions" not in self._g:
            return None
        for group, rows in (("final_obs", slice(None)), ("next_obs", slice(-1, None))):
            if group in self._g and key in self._g[group]:
                return self._g[group][key][rows]
        return None

    @cached_property
    def _camera_keys(self) -> dict[str, str]:
        keys: dict[str, str] = {}
        obs = self._g.get("obs", {})
        for key in obs:
            ds = obs[key]
            if key.endswith("_image") and isinstance(ds, h5py.Dataset) and ds.ndim == 4 and ds.shape[-1] == 3:
                keys.setdefault(_camera_name(key), key)
        shapes = {cam: obs[key].shape for cam, key in keys.items()}
        if len({s[:3] for s in shapes.values()}) > 1:
            desc = ", ".join(f"{cam} {s[0]} frames of {s[1]}x{s[2]}" for cam, s in shapes.items())
            raise GcrError(
                f"{self.dataset.path}: episode {self.name}: cameras have mismatched image sizes "
                f"({desc}); every camera of an episode must share frame count and HxW - "
                "re-create this episode with one image size"
            )
        return keys

    @property
    def cameras(self) -> list[str]:
        return list(self._camera_keys)

    def image_size(self) -> tuple[int, int] | None:
        """(H, W) shared by this episode's cameras, or None without cameras."""
        for key in self._camera_keys.values():
            return tuple(self._g["obs"][key].shape[1:3])  # type: ignore[return-value]
        return None

    @cached_property
    def num_steps(self) -> int:
        if "num_samples" in self.attrs:
            return int(self.attrs["num_samples"])
        if "actions" in self._g:
            return int(self._g["actions"].shape[0])
        for key in self._camera_keys.values():
            return int(self._g["obs"][key].shape[0])
        return 0

    @property
    def success_inferred(self) -> bool:
        """True when the file has no success flag (robomimic) and it was guessed from rewards/dones."""
        return "success" not in self.attrs

    @cached_property
    def success(self) -> bool:
        if not self.success_inferred:
            return bool(self.attrs["success"])
        rewards, dones = self._g.get("rewards"), self._g.get("dones")
        return bool(
            (rewards is not None and rewards.shape[0] and np.any(rewards[()] > 0))
            or (dones is not None and dones.shape[0] and dones[-1] == 1)
        )

    @property
    def _env_kwargs(self) -> dict:
        kwargs = self.dataset.env_args.get("env_kwargs", {})
        return kwargs if isinstance(kwargs, dict) else {}

    @property
    def task(self) -> str:
        if "task" in self.attrs:
            return _str(self.attrs["task"])
        return str(self.dataset.env_args.get("env_name", "unknown"))

    @property
    def embodiment(self) -> str:
        if "embodiment" in self.attrs:
            return _str(self.attrs["embodiment"])
        robots = self._env_kwargs.get("robots")
        robots = [robots] if isinstance(robots, str) else robots
        return str(robots[0]).lower() if robots else "unknown"

    @property
    def kind(self) -> str:
        return _str(self.attrs.get("kind", "unknown"))

    @property
    def control_hz(self) -> float:
        return float(self.attrs.get("control_hz", self._env_kwargs.get("control_freq", 0.0)))

    def num_frames(self, camera: str, include_final: bool = True) -> int:
        key = self._key(camera)
        final = self._final_row(key) if include_final else None
        return int(self._g["obs"][key].shape[0]) + (0 if final is None else len(final))

    def _key(self, camera: str) -> str:
        if camera not in self._camera_keys:
            raise GcrError(
                f"{self.dataset.path}: episode {self.name} has no camera {camera!r}; "
                f"available: {', '.join(self.cameras) or 'none'}"
            )
        return self._camera_keys[camera]

    def frames(self, camera: str, start: int = 0, stop: int | None = None, include_final: bool = True) -> np.ndarray:
        """uint8 (N, H, W, 3) frames ``[start:stop]``; reads only that slice from disk.

        With ``include_final`` the observation after the last action is frame ``num_steps``.
        """
        key = self._key(camera)
        obs = self._g["obs"][key]
        n_obs = obs.shape[0]
        final = self._final_row(key) if include_final else None
        start, stop, _ = slice(start, stop).indices(n_obs + (0 if final is None else len(final)))
        parts = [obs[start : min(stop, n_obs)]] if start < min(stop, n_obs) else []
        if final is not None and stop > n_obs:
            parts.append(final[max(start - n_obs, 0) : stop - n_obs])
        return np.concatenate(parts) if parts else np.zeros((0, *obs.shape[1:]), np.uint8)

    def _lowdim(self, keys: tuple[str, ...]) -> np.ndarray | None:
        cols = []
        for key in keys:
            if (ds := self._obs(key)) is None:
                continue
            arr = ds[()].reshape(ds.shape[0], -1)
            if (final := self._final_row(key)) is not None:
                arr = np.concatenate([arr, final.reshape(len(final), -1)])
            cols.append(arr.astype(np.float32))
        if not cols:
            return None
        n = min(len(c) for c in cols)  # a robomimic key missing from next_obs shortens all by one
        return np.concatenate([c[:n] for c in cols], axis=1)

    @property
    def proprio(self) -> np.ndarray | None:
        """float32 (T+1, D) incl. the final observation; robomimic eef pose + gripper if no ``proprio``."""
        return self._lowdim(("proprio",) if self._obs("proprio") is not None else ROBOMIMIC_PROPRIO)

    @property
    def privileged(self) -> np.ndarray | None:
        return self._lowdim(("privileged",) if self._obs("privileged") is not None else ("object",))

    def _array(self, key: str, dtype: type) -> np.ndarray | None:
        return self._g[key][()].astype(dtype) if key in self._g else None

    @property
    def actions(self) -> np.ndarray | None:
        return self._array("actions", np.float32)

    @property
    def rewards(self) -> np.ndarray | None:
        return self._array("rewards", np.float32)

    @property
    def step_success(self) -> np.ndarray | None:
        return self._array("step_success", np.uint8)

    @property
    def meta(self) -> dict[str, Any]:
        json_keys = set(json.loads(_str(self.attrs.get("gcr_meta_json", "[]"))))
        meta = {}
        for key, value in self.attrs.items():
            if key in _RESERVED_ATTRS:
                continue
            value = value.item() if isinstance(value, np.generic) else value
            meta[key] = json.loads(_str(value)) if key in json_keys else value
        return meta

    def load(self) -> Episode:
        """Read the whole episode into memory.

        A robomimic file without ``next_obs`` has no observation after the last action; the last
        transition is then dropped (``meta['dropped_last_transition']``) so the Episode stays valid.
        """
        images = {cam: self.frames(cam) for cam in self.cameras}
        proprio, privileged = self.proprio, self.privileged
        actions, rewards, step_success = self.actions, self.rewards, self.step_success
        meta = self.meta
        obs_lengths = [len(a) for a in (*images.values(), proprio, privileged) if a is not None]
        if actions is not None and obs_lengths:
            n = min(obs_lengths)
            t = min(len(actions), n - 1)
            if t < len(actions):
                meta["dropped_last_transition"] = True
            actions = actions[:t]
            rewards = rewards[:t] if rewards is not None else None
            step_success = step_success[:t] if step_success is not None else None
            images = {cam: a[: t + 1] for cam, a in images.items()}
            proprio = proprio[: t + 1] if proprio is not None else None
            privileged = privileged[: t + 1] if privileged is not None else None
        if self.success_inferred:
            meta["success_inferred"] = True
        return Episode(
            images=images,
            task=self.task,
            embodiment=self.embodiment,
            kind=self.kind,
            success=self.success,
            proprio=proprio,
            privileged=privileged,
            actions=actions,
            rewards=rewards,
            step_success=step_success,
            control_hz=self.control_hz,
            meta=meta,
        )


class Dataset:
    """Read-only, lazy view of a store: the file stays open, nothing is read until asked."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        self._file = _open_h5(self.path, "r")
        if "data" not in self._file:
            self._file.close()
            raise GcrError(
                f"{self.path}: not a gcr/robomimic dataset: no 'data' group; pass a file written by "
                "gcr (e.g. `gcr dataset import-videos`) or a robomimic/MimicGen .hdf5"
            )
        self._data: h5py.Group = self._file["data"]
        names = [k for k in self._data if _DEMO_RE.fullmatch(k)]
        if not names:
            self._file.close()
            raise GcrError(
                f"{self.path}: empty dataset: 'data' has no demo_N episodes; the collection that "
                "wrote it probably stopped before its first episode - collect again"
            )
        self.episode_names: list[str] = sorted(names, key=lambda k: int(k[5:]))

    @cached_property
    def env_args(self) -> dict:
        raw = self._data.attrs.get("env_args")
        if raw is None:
            return {}
        try:
            args = json.loads(_str(raw))
        except json.JSONDecodeError:
            return {}
        return args if isinstance(args, dict) else {}

    @property
    def format_version(self) -> int | None:
        """gcr layout version, or None for a plain robomimic/MimicGen file."""
        v = self._data.attrs.get("gcr_format")
        return None if v is None else int(v)

    @property
    def masks(self) -> dict[str, list[str]]:
        """robomimic filter keys (``mask/train`` ...) and gcr's ``successful``/``failed`` lists."""
        mask = self._file.get("mask")
        return {} if mask is None else {k: [_str(n) for n in mask[k][()]] for k in mask}

    def __len__(self) -> int:
        return len(self.episode_names)

    def __getitem__(self, index: int | str) -> EpisodeView:
        if isinstance(index, str):
            if index not in self.episode_names:
                raise GcrError(
                    f"{self.path}: no episode {index!r}; it has {self.episode_names[0]}..{self.episode_names[-1]}"
                )
            return EpisodeView(self, index)
        try:
            return EpisodeView(self, self.episode_names[index])
        except IndexError:
            raise GcrError(
                f"{self.path}: episode index {index} out of range; it has {len(self)} episodes (0..{len(self) - 1})"
            ) from None

    def __iter__(self) -> Iterator[EpisodeView]:
        return (EpisodeView(self, n) for n in self.episode_names)

    def select(
        self,
        success: bool | None = None,
        embodiment: str | None = None,
        kind: str | None = None,
        task: str | None = None,
    ) -> list[EpisodeView]:
        """Episodes matching every given filter (None = any)."""
        return [
            e
            for e in self
            if (success is None or e.success == success)
            and (embodiment is None or e.embodiment == embodiment)
            and (kind is None or e.kind == kind)
            and (task is None or e.task == task)
        ]

    def successful(self) -> list[EpisodeView]:
        return self.select(success=True)

    def failed(self) -> list[EpisodeView]:
        return self.select(success=False)

    def with_embodiment(self, embodiment: str) -> list[EpisodeView]:
        return self.select(embodiment=embodiment)

    def close(self) -> None:
        self._file.close()

    def __enter__(self) -> Dataset:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def dataset_info(path: str | os.PathLike) -> dict[str, Any]:
    """Summary statistics from attrs and shapes only (no frames are read)."""
    with Dataset(path) as ds:
        eps = list(ds)
        lengths = np.array([e.num_steps for e in eps])
        cameras: dict[str, set[str]] = {}
        for e in eps:
            if (size := e.image_size()) is not None:
                for cam in e.cameras:
                    cameras.setdefault(cam, set()).add(f"{size[0]}x{size[1]}")
        successes = sum(e.success for e in eps)
        return {
            "path": str(ds.path),
            "format": f"gcr v{ds.format_version}" if ds.format_version is not None else "robomimic",
            "file_size_bytes": ds.path.stat().st_size,
            "episodes": len(eps),
            "total_steps": int(lengths.sum()),
            "length_min": int(lengths.min()),
            "length_mean": float(lengths.mean()),
            "length_max": int(lengths.max()),
            "successes": int(successes),
            "success_rate": successes / len(eps),
            "success_inferred": sum(e.success_inferred for e in eps),
            "kinds": dict(Counter(e.kind for e in eps)),
            "cameras": {cam: sorted(sizes) for cam, sizes in cameras.items()},
            "embodiments": dict(Counter(e.embodiment for e in eps)),
            "tasks": dict(Counter(e.task for e in eps)),
            "control_hz": sorted({e.control_hz for e in eps}),
            "masks": {k: len(v) for k, v in ds.masks.items()},
        }


def _human_bytes(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


def _counts(d: dict) -> str:
    return ", ".join(f"{k} ({v})" for k, v in d.items()) or "-"


def _info_rows(info: dict[str, Any]) -> list[tuple[str, str]]:
    inferred = f" ({info['success_inferred']} inferred from rewards/dones)" if info["success_inferred"] else ""
    return [
        ("File", f"{info['path']} ({_human_bytes(info['file_size_bytes'])}, {info['format']})"),
        ("Episodes", str(info["episodes"])),
        ("Total steps", str(info["total_steps"])),
        ("Length min/mean/max", f"{info['length_min']} / {info['length_mean']:.1f} / {info['length_max']}"),
        ("Success rate", f"{info['success_rate']:.1%} ({info['successes']}/{info['episodes']}){inferred}"),
        ("Kinds", _counts(info["kinds"])),
        ("Cameras", ", ".join(f"{c} {'/'.join(s)}" for c, s in info["cameras"].items()) or "-"),
        ("Embodiments", _counts(info["embodiments"])),
        ("Tasks", _counts(info["tasks"])),
        ("Control rate", ", ".join(f"{hz:g} Hz" for hz in info["control_hz"])),
        ("Masks", _counts(info["masks"])),
    ]


def info_markdown(info: dict[str, Any]) -> str:
    """Markdown table of :func:`dataset_info`, for pasting into notes and issues."""
    lines = ["| | |", "|---|---|"] + [f"| {k} | {v.replace('|', '/')} |" for k, v in _info_rows(info)]
    return "\n".join(lines)


def info_table(info: dict[str, Any]):  # -> rich.table.Table (rich imported lazily)
    """rich table of :func:`dataset_info` for the terminal (print it with :func:`gcr.tables.print_table`: the
    file's path stays whole, on a row of its own)."""
    from rich.text import Text

    from gcr.tables import new_table

    table = new_table(("key", "value"), names=("key",), title=f"Dataset {Path(info['path']).name}", show_header=False)
    table.columns[0].style = "bold"
    for key, value in _info_rows(info):
        if key == "File":
            table.add_row("File", Text(str(info["path"]), no_wrap=True))
            table.add_row("Size", f"{_human_bytes(info['file_size_bytes'])}, {info['format']}")
        else:
            table.add_row(key, value)
    return table
