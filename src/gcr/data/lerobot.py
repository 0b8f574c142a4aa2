"""LeRobotDataset folders in and out of the store, written against the documented layout.

The ``lerobot`` package pins an older torch than gcr, so it cannot be installed beside gcr; this
module reads and writes the files themselves with pyarrow (parquet) and av (mp4). Read: v3.0
(many episodes per parquet/mp4 file, located through ``meta/episodes``) and v2.0/v2.1 (one
parquet and one mp4 per episode, ``meta/*.jsonl``). Written: v3.0.

Row convention. A LeRobot row is (observation_t, action_t, next.reward_t, next.done_t): the
observation after the last action is not recorded. Imported episodes with actions therefore get
the last observation repeated as the final one (what LeRobot's own RL replay buffer does), so no
reward is lost. gcr's export writes the observation after the final action as one more row whose
action repeats the previous one, and marks that in ``meta/episodes`` (``gcr/final_observation``) so
that an import gives back exactly the stored episode.
"""

from __future__ import annotations

import contextlib
import json
import math
import os
import shutil
import uuid
import warnings
from collections.abc import Iterable
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np

from gcr.data.episode import EPISODE_KINDS, Episode
from gcr.data.hdf5 import Dataset, DatasetWriter, EpisodeView, check_output
from gcr.data.video import _target_hw, resize_frame
from gcr.errors import GcrError

#: Layout versions read; v2.0 differs from v2.1 only in how stats are kept, which import ignores.
READ_VERSIONS = ("v3.0", "v2.1", "v2.0")
WRITE_VERSION = "v3.0"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
#: LeRobot's defaults for v3.0; they go into info.json so LeRobot's own writer can append later.
CHUNKS_SIZE, DATA_FILES_MB, VIDEO_FILES_MB = 1000, 100, 200
#: Close to lossless at robot-camera sizes; a short GOP keeps seeking to an episode cheap.
VIDEO_CODEC, VIDEO_OPTIONS = "libx264", {"crf": "12", "g": "2", "preset": "veryfast"}
SUCCESS_RULES = ("auto", "all", "none", "last-reward", "any-reward")
_DEFAULT_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")
_STATE, _ENV_STATE = "observation.state", "observation.environment_state"
_MARK = "gcr/"  # per-episode columns gcr adds to meta/episodes; LeRobot ignores unknown columns


def _pa():
    """pyarrow imported on use, so the rest of gcr does not pay for it."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    return pa, pq


def camera_name(key: str) -> str:
    """``observation.images.front`` -> ``front``; ``observation.image`` -> ``image``."""
    for prefix in ("observation.images.", "observation."):
        if key.startswith(prefix):
            return key[len(prefix) :]
    return key


# ---------------------------------------------------------------------------------------- import


@dataclass
class _Layout:
    root: Path
    info: dict
    version: str
    episodes: list[dict]
    tasks: dict[int, str]

    @property
    def fps(self) -> float:
        return float(self.info.get("fps") or 0)

    @property
    def features(self) -> dict[str, dict]:
        return self.info.get("features") or {}

    @property
    def cameras(self) -> list[str]:
        return [k for k, f in self.features.items() if f.get("dtype") in ("video", "image")]

    def data_file(self, ep: dict) -> Path:
        tpl = self.info.get("data_path") or (
            DATA_PATH
            if self.version == "v3.0"
            else "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"
        )
        if self.version == "v3.0":
            return self.root / tpl.format(
                chunk_index=int(ep["data/chunk_index"]), file_index=int(ep["data/file_index"])
            )
        i = int(ep["episode_index"])
        return self.root / tpl.format(episode_chunk=i // self._chunks, episode_index=i)

    def video_file(self, ep: dict, key: str) -> tuple[Path, float]:
        """The mp4 holding this episode's frames of ``key`` and where they start in it (seconds)."""
        tpl = self.info.get("video_path")
        if self.version == "v3.0":
            tpl = tpl or VIDEO_PATH
            try:
                chunk, file = int(ep[f"videos/{key}/chunk_index"]), int(ep[f"videos/{key}/file_index"])
                start = float(ep[f"videos/{key}/from_timestamp"])
            except (KeyError, TypeError) as e:
                raise GcrError(
                    f"{self.root}: meta/episodes has no videos/{key}/... entry ({e}) for episode "
                    f"{ep['episode_index']}; the metadata is incomplete - re-create the dataset"
                ) from e
            return self.root / tpl.format(video_key=key, chunk_index=chunk, file_index=file), start
        tpl = tpl or "videos/chunk-{episode_chunk:03d}/{video_key}/episode_{episode_index:06d}.mp4"
        i = int(ep["episode_index"])
        return self.root / tpl.format(episode_chunk=i // self._chunks, video_key=key, episode_index=i), 0.0

    @property
    def _chunks(self) -> int:
        return int(self.info.get("chunks_size") or CHUNKS_SIZE)


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise GcrError(f"{path}: cannot read as JSON ({e}); the file is corrupt - re-download or re-create it") from e


def _read_jsonl(path: Path) -> list[dict]:
    if not path.is_file():
        raise GcrError(f"{path}: missing; a LeRobot v2.x dataset needs it - re-download the dataset's meta/ folder")
    rows = []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if line.strip():
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError as e:
                raise GcrError(f"{path} line {n}: invalid JSON ({e}); the file is corrupt - re-download it") from e
    return rows


def _read_parquet(path: Path, columns: list[str] | None = None):
    _, pq = _pa()
    if not path.is_file():
        raise GcrError(f"{path}: missing parquet file; the dataset is incomplete - re-download or re-copy it")
    try:
        if columns is not None:  # read only what is needed: other cameras' embedded images can be large
            names = pq.read_schema(path).names
            if missing := [c for c in columns if c not in names]:
                raise GcrError(
                    f"{path}: no column(s) {missing}; it has {names} - the file does not match meta/info.json"
                )
        return pq.read_table(path, columns=columns)
    except GcrError:
        raise
    except Exception as e:  # pyarrow raises several types for damaged files
        raise GcrError(
            f"{path}: cannot read as parquet ({e}); the file is corrupt or truncated - re-download or re-copy it"
        ) from e


def _load_layout(src: Path) -> _Layout:
    if not src.is_dir():
        raise GcrError(f"{src}: not a directory; pass the LeRobot dataset folder (the one holding meta/)")
    info_path = src / "meta" / "info.json"
    if not info_path.is_file():
        raise GcrError(
            f"{src}: not a LeRobot dataset folder: no meta/info.json; pass the dataset's root folder "
            "(download it first, e.g. with `huggingface-cli download --repo-type dataset REPO`)"
        )
    info = _read_json(info_path)
    if not isinstance(info, dict):
        raise GcrError(f"{info_path}: expected a JSON object; the file is corrupt - re-download it")
    version = str(info.get("codebase_version", "?"))
    if version not in READ_VERSIONS:
        raise GcrError(
            f"{info_path}: codebase_version {version!r} is not supported; gcr reads "
            f"{', '.join(READ_VERSIONS)} - convert the dataset with LeRobot's converter to v3.0"
        )
    if version == "v3.0":
        files = sorted((src / "meta" / "episodes").glob("chunk-*/*.parquet"))
        if not files:
            raise GcrError(f"{src}: empty dataset: no meta/episodes/chunk-*/file-*.parquet; nothing to import")
        episodes = [row for f in files for row in _read_parquet(f).to_pylist()]
        tasks_path = src / "meta" / "tasks.parquet"
        tasks: dict[int, str] = {}
        if tasks_path.exists():
            t = _read_parquet(tasks_path)
            name = next((c for c in ("task", "__index_level_0__") if c in t.column_names), None)
            if name is None or "task_index" not in t.column_names:
                raise GcrError(f"{tasks_path}: expected columns task and task_index, got {t.column_names}")
            tasks = dict(zip(t["task_index"].to_pylist(), t[name].to_pylist(), strict=True))
    else:
        episodes = _read_jsonl(src / "meta" / "episodes.jsonl")
        tasks_path = src / "meta" / "tasks.jsonl"
        tasks = {int(r["task_index"]): str(r["task"]) for r in _read_jsonl(tasks_path)} if tasks_path.exists() else {}
    episodes = sorted(episodes, key=lambda e: int(e["episode_index"]))
    if not episodes or not any(int(e.get("length") or 0) for e in episodes):
        raise GcrError(f"{src}: empty dataset: meta lists no episodes with frames; nothing to import")
    return _Layout(src, info, version, episodes, tasks)


def _seconds(frame: av.VideoFrame, fallback: float) -> float:
    return float(frame.time) if frame.time is not None else fallback


def _decode_at(path: Path, times: np.ndarray, fps: float) -> list[np.ndarray]:
    """RGB frames at ``times`` (seconds into the file), matched within half a frame period."""
    if not path.is_file():
        raise GcrError(f"{path}: missing video file; the dataset is incomplete - re-download or re-copy it")
    tol = 0.5 / fps if fps else 1e-3
    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError) as e:
        raise GcrError(
            f"{path}: cannot read as a video ({e}); the file is corrupt or truncated - re-download or re-copy it"
        ) from e
    got: list[tuple[float, np.ndarray]] = []
    with container:
        if not container.streams.video:
            raise GcrError(f"{path}: no video stream in this file; re-download or re-copy it")
        stream = container.streams.video[0]
        first, last = float(times.min()), float(times.max())
        try:
            if first > tol and stream.time_base:
                container.seek(int(max(first - 1.0, 0.0) / stream.time_base), stream=stream, backward=True)
            for i, frame in enumerate(container.decode(stream)):
                t = _seconds(frame, i / fps if fps else 0.0)
                if t < first - tol:
                    continue
                if t > last + tol:
                    break
                got.append((t, frame.to_ndarray(format="rgb24")))
        except av.FFmpegError as e:
            raise GcrError(
                f"{path}: decoding failed ({e}); the file is corrupt or truncated - re-download or re-copy it"
            ) from e
    if not got:
        raise GcrError(
            f"{path}: no frames between {first:.3f}s and {last:.3f}s; the video is shorter than "
            "meta says (truncated?) - re-download or re-copy it"
        )
    stamps = np.array([t for t, _ in got])
    idx = np.searchsorted(stamps, times).clip(1, len(stamps) - 1) if len(stamps) > 1 else np.zeros(len(times), int)
    if len(stamps) > 1:
        idx = np.where(np.abs(stamps[idx - 1] - times) <= np.abs(stamps[idx] - times), idx - 1, idx)
    worst = int(np.argmax(np.abs(stamps[idx] - times)))
    if abs(stamps[idx[worst]] - times[worst]) > tol:
        raise GcrError(
            f"{path}: no frame at {times[worst]:.3f}s (nearest {stamps[idx[worst]]:.3f}s); the video "
            "is truncated or its timestamps disagree with the parquet data - re-download or re-copy it"
        )
    return [got[i][1] for i in idx]


def _decode_image(cell: Any, where: str) -> np.ndarray:
    """An ``image`` feature cell: ``{"bytes": PNG/JPEG, "path": ...}``."""
    import imageio.v3 as iio

    data = cell.get("bytes") if isinstance(cell, dict) else cell
    if not data:
        raise GcrError(f"{where}: image cell has no embedded bytes; gcr reads images stored inside the parquet")
    try:
        img = np.asarray(iio.imread(data))
    except Exception as e:  # any decoder failure means a damaged cell
        raise GcrError(f"{where}: cannot decode the embedded image ({e}); the file is corrupt") from e
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    return np.ascontiguousarray(img[..., :3]).astype(np.uint8)


def _vector(table, key: str) -> np.ndarray:
    """A numeric column as float32 (N, D): fixed or variable lists (D values a row) or scalars (D = 1)."""
    pa, _ = _pa()
    col = table[key].combine_chunks()
    if pa.types.is_list(col.type) or pa.types.is_large_list(col.type) or pa.types.is_fixed_size_list(col.type):
        col = col.flatten()
    if col.null_count:
        raise GcrError(f"column {key!r} has {col.null_count} missing values; gcr needs a value in every row")
    return np.asarray(col.to_numpy(zero_copy_only=False), dtype=np.float32).reshape(len(table), -1)


def _flag(table, key: str) -> np.ndarray:
    return _vector(table, key)[:, 0]


@dataclass
class LeRobotImportSummary:
    out_path: Path
    version: str
    cameras: list[str]
    episodes: int = 0
    frames: int = 0
    successes: int = 0
    has_actions: bool = False
    success_rule: str = ""

    def __str__(self) -> str:
        acts = "with actions (usable as RLPD demos)" if self.has_actions else "without actions (passive videos)"
        return (
            f"Imported {self.episodes} LeRobot {self.version} episodes ({self.frames} frames, {self.successes} "
            f"successful by {self.success_rule}) {acts}, cameras {', '.join(self.cameras)}, into {self.out_path}"
        )


def _pick_cameras(layout: _Layout, camera: str | Iterable[str] | None) -> list[str]:
    available = layout.cameras
    if not available:
        raise GcrError(
            f"{layout.root}: the dataset has no camera (no video or image feature in meta/info.json); gcr needs frames"
        )
    wanted = [camera] if isinstance(camera, str) else list(camera or [])
    wanted = [c.strip() for w in wanted for c in w.split(",") if c.strip()]
    if not wanted:
        return available
    keys = []
    for w in wanted:
        key = next((k for k in available if w in (k, camera_name(k))), None)
        if key is None:
            raise GcrError(
                f"{layout.root}: no camera {w!r}; cameras there are: "
                f"{', '.join(f'{camera_name(k)} ({k})' for k in available)}"
            )
        keys.append(key)
    return keys


def import_lerobot(
    src_dir: str | os.PathLike,
    out_path: str | os.PathLike,
    camera: str | Iterable[str] | None = None,
    success: str = "auto",
    success_column: str | None = None,
    size: int | tuple[int, int] | None = None,
    task: str | None = None,
    embodiment: str | None = None,
    kind: str | None = None,
    actions: bool = True,
    overwrite: bool = False,
    progress: bool = True,
) -> LeRobotImportSummary:
    """Read a local LeRobotDataset folder into a new store, one gcr episode per LeRobot episode.

    ``camera``: names (``front`` or ``observation.images.front``, comma-separated or a list); default
    all. ``success``: ``auto`` (gcr's own export flag, else ``next.success``, else the last
    ``next.reward``), ``all``, ``none``, ``last-reward`` or ``any-reward``; ``success_column`` names a
    per-frame column whose any-true marks success (and which becomes ``step_success``). Episodes
    get actions when the dataset has an ``action`` feature (``actions=False`` imports frames only).
    The store is written to a temporary file and moved into place only when complete.
    """
    from tqdm import tqdm

    src, out = Path(src_dir), Path(out_path)
    if success not in SUCCESS_RULES:
        raise GcrError(f"unknown success rule {success!r}; use one of {', '.join(SUCCESS_RULES)}")
    if kind is not None and kind not in EPISODE_KINDS:
        raise GcrError(f"unknown episode kind {kind!r}; use one of {', '.join(EPISODE_KINDS)}")
    check_output(out, overwrite)
    layout = _load_layout(src)
    keys = _pick_cameras(layout, camera)
    hw = _target_hw(size)
    feats = layout.features
    shapes = {k: tuple(feats[k].get("shape") or ())[:2] for k in keys}
    if hw is None and len(set(shapes.values())) > 1:
        desc = ", ".join(f"{camera_name(k)} {s[0]}x{s[1]}" for k, s in shapes.items() if len(s) == 2)
        raise GcrError(
            f"{src}: the chosen cameras have different image sizes ({desc}); a gcr episode needs one "
            "size for all its cameras - pick one with --camera or resize with --size"
        )
    has_actions = actions and "action" in feats
    marked = f"{_MARK}final_observation" in layout.episodes[0]
    if success_column is not None and success_column not in feats:
        cols = [k for k, f in feats.items() if f.get("dtype") not in ("video", "image")]
        raise GcrError(f"{src}: no column {success_column!r} for --success-column; columns: {', '.join(cols)}")
    rule = success
    if success_column is not None:
        rule = f"column {success_column}"
    elif success == "auto":
        if f"{_MARK}success" in layout.episodes[0]:
            rule = "gcr/success"
        elif "next.success" in feats:
            rule, success_column = "column next.success", "next.success"
        elif "next.reward" in feats:
            rule = "last-reward"
        else:
            raise GcrError(
                f"{src}: no success information (no next.success or next.reward column); pass --success "
                "all (every episode shows the task done), --success none, or --success-column NAME"
            )
    if rule in ("last-reward", "any-reward") and "next.reward" not in feats:
        raise GcrError(
            f"{src}: --success {rule} needs a next.reward column, and the dataset has none; "
            "use --success all|none or --success-column NAME"
        )
    step_col = success_column or ("next.success" if "next.success" in feats else None)
    lowdim = [k for k in ("action", _STATE, _ENV_STATE, "next.reward", step_col) if k and k in feats]
    image_keys = [k for k in keys if feats[k].get("dtype") == "image"]
    columns = ["episode_index", "timestamp", *(["task_index"] if "task_index" in feats else []), *lowdim, *image_keys]
    columns = list(dict.fromkeys(columns))
    fps = layout.fps
    names = [camera_name(k) for k in keys]
    summary = LeRobotImportSummary(
        out_path=out, version=layout.version, cameras=names, has_actions=has_actions, success_rule=rule
    )
    env_args = {
        "env_name": task or (layout.tasks.get(0) if layout.tasks else None) or "lerobot",
        "type": "lerobot",
        "env_kwargs": {
            "source_dir": str(src),
            "codebase_version": layout.version,
            "fps": fps,
            "cameras": dict(zip(names, keys, strict=True)),
            "has_actions": has_actions,
            "robot_type": layout.info.get("robot_type"),
            "size": size,
            "success_rule": rule,
        },
    }
    tmp = out.with_name(f".{out.name}.{uuid.uuid4().hex[:8]}.tmp")
    tables: dict[Path, Any] = {}
    try:
        with DatasetWriter(tmp, env_args["env_name"], env_args=env_args) as writer:
            for ep in tqdm(layout.episodes, desc=f"import {src.name}", unit="episode", disable=not progress):
                if not int(ep.get("length") or 0):
                    continue
                data_file = layout.data_file(ep)
                if data_file not in tables:
                    tables = {data_file: _read_parquet(data_file, columns)}  # one file at a time in memory
                table = tables[data_file]
                if layout.version == "v3.0":
                    import pyarrow.compute as pc

                    table = table.filter(pc.equal(table["episode_index"], int(ep["episode_index"])))
                n = len(table)
                if n == 0:
                    raise GcrError(
                        f"{data_file}: no rows for episode {ep['episode_index']}, which meta/episodes "
                        "lists; the data does not match the metadata - re-download the dataset"
                    )
                stamps = np.asarray(table["timestamp"].to_pylist(), dtype=np.float64).reshape(n)
                images = {}
                for key, name in zip(keys, names, strict=True):
                    if key in image_keys:
                        frames = [_decode_image(c, f"{data_file} ({key})") for c in table[key].to_pylist()]
                    else:
                        path, start = layout.video_file(ep, key)
                        frames = _decode_at(path, start + stamps, fps)
                    want = shapes[key]
                    if len(want) == 2 and frames[0].shape[:2] != want:
                        raise GcrError(
                            f"{src}: camera {name} frames are {frames[0].shape[0]}x{frames[0].shape[1]}, "
                            f"meta/info.json says {want[0]}x{want[1]}; the dataset is inconsistent"
                        )
                    if hw is not None:
                        frames = [resize_frame(f, hw) for f in frames]
                    images[name] = np.stack(frames)
                if hw is None and len({a.shape[1:3] for a in images.values()}) > 1:
                    raise GcrError(
                        f"{src}: episode {ep['episode_index']}: cameras have different image sizes "
                        f"({', '.join(f'{c} {a.shape[1]}x{a.shape[2]}' for c, a in images.items())}); "
                        "pick one with --camera or resize with --size"
                    )
                final_obs = bool(ep.get(f"{_MARK}final_observation")) if marked else False
                summary.frames += n
                episode = _episode(
                    layout, ep, table, images, has_actions, final_obs, step_col, rule, task, embodiment, kind
                )
                writer.add(episode)
                summary.episodes += 1
                summary.successes += bool(episode.success)
        if not summary.episodes:
            raise GcrError(f"{src}: empty dataset: no episode has frames; nothing to import")
        os.replace(tmp, out)
    finally:
        tmp.unlink(missing_ok=True)
    return summary


def _episode(
    layout: _Layout,
    ep: dict,
    table,
    images: dict[str, np.ndarray],
    has_actions: bool,
    final_obs: bool,
    step_col: str | None,
    rule: str,
    task: str | None,
    embodiment: str | None,
    kind: str | None,
) -> Episode:
    """One LeRobot episode as a gcr Episode (see the module docstring for the row convention)."""
    n = len(table)
    cols = table.column_names
    rewards = _flag(table, "next.reward").astype(np.float32) if "next.reward" in cols else None
    steps = _flag(table, step_col) > 0 if step_col else None
    if rule == "all":
        ok = True
    elif rule == "none":
        ok = False
    elif rule == "gcr/success":
        ok = bool(ep.get(f"{_MARK}success"))
    elif rule == "last-reward":
        ok = bool(rewards[-1] > 0)
    elif rule == "any-reward":
        ok = bool(np.any(rewards > 0))
    else:
        ok = bool(steps.any())
    proprio = _vector(table, _STATE) if _STATE in cols else None
    privileged = _vector(table, _ENV_STATE) if _ENV_STATE in cols else None
    meta: dict[str, Any] = {"lerobot_episode_index": int(ep["episode_index"])}
    acts = None
    if has_actions:
        acts = _vector(table, "action")
        if final_obs and n >= 2:
            acts, rewards = acts[:-1], None if rewards is None else rewards[:-1]
            steps = None if steps is None else steps[:-1]
        else:  # no observation after the last action was recorded: repeat the last one
            images = {c: np.concatenate([a, a[-1:]]) for c, a in images.items()}
            proprio = None if proprio is None else np.concatenate([proprio, proprio[-1:]])
            privileged = None if privileged is None else np.concatenate([privileged, privileged[-1:]])
            meta["lerobot_final_obs_repeated"] = True
    else:
        rewards = steps = None  # a passive video has no transitions to attach them to
    if task is None:
        listed = ep.get("tasks")
        if isinstance(listed, list) and listed:
            task = str(listed[0])
        elif "task_index" in cols and layout.tasks:
            task = layout.tasks.get(int(table["task_index"][0].as_py()), "lerobot")
        else:
            task = "lerobot"
    emb = embodiment or ep.get(f"{_MARK}embodiment") or layout.info.get("robot_type") or "unknown"
    kind = kind or ep.get(f"{_MARK}kind") or ("teleop" if acts is not None else "video")
    return Episode(
        images=images,
        task=task,
        embodiment=str(emb),
        kind=str(kind),
        success=ok,
        proprio=proprio,
        privileged=privileged,
        actions=acts,
        rewards=rewards,
        step_success=None if steps is None else steps.astype(np.uint8),
        control_hz=layout.fps,
        meta=meta,
    )


# ---------------------------------------------------------------------------------------- export


@dataclass
class LeRobotExportSummary:
    out_dir: Path
    episodes: int
    frames: int
    cameras: list[str]
    has_actions: bool
    files: list[Path] = field(default_factory=list)

    def __str__(self) -> str:
        acts = "with actions" if self.has_actions else "without actions"
        return (
            f"Wrote LeRobot {WRITE_VERSION} dataset {self.out_dir}: {self.episodes} episodes, {self.frames} "
            f"frames, cameras {', '.join(self.cameras)}, {acts}"
        )


class _Stats:
    """Per-feature count/mean/std/min/max, as LeRobot's stats.json and meta/episodes hold them.

    Frames are kept as per-channel histograms of their 0..255 values: exact, and no float copy
    of a long high-resolution episode is ever made. Image stats are in [0, 1] with shape (3, 1, 1).
    """

    def __init__(self) -> None:
        self.acc: dict[str, list] = {}

    def add(self, key: str, values: np.ndarray, image: bool = False) -> None:
        """Add (N, ...) rows, or (N, H, W, 3) uint8 frames."""
        if image:
            part = [len(values), np.stack([np.bincount(values[..., c].ravel(), minlength=256) for c in range(3)])]
        else:
            v = values.reshape(len(values), -1).astype(np.float64)
            part = [len(values), v.sum(0), (v**2).sum(0), v.min(0), v.max(0)]
        self._merge(key, part)

    def _merge(self, key: str, part: list) -> None:
        if key not in self.acc:
            self.acc[key] = part
        elif len(part) == 2:
            self.acc[key] = [self.acc[key][0] + part[0], self.acc[key][1] + part[1]]
        else:
            a = self.acc[key]
            self.acc[key] = [
                a[0] + part[0],
                a[1] + part[1],
                a[2] + part[2],
                np.minimum(a[3], part[3]),
                np.maximum(a[4], part[4]),
            ]

    def absorb(self, other: _Stats) -> None:
        for key, part in other.acc.items():
            self._merge(key, part)

    @staticmethod
    def _finish(a: list) -> dict[str, list]:
        if len(a) == 2:  # histogram of frame values
            n, hist = a
            levels = np.arange(256) / 255.0
            total = hist.sum(1)
            mean = hist @ levels / total
            std = np.sqrt(np.maximum(hist @ levels**2 / total - mean**2, 0.0))
            lo = np.array([levels[np.flatnonzero(h)[0]] for h in hist])
            hi = np.array([levels[np.flatnonzero(h)[-1]] for h in hist])
            shape: tuple[int, ...] = (3, 1, 1)
        else:
            n, s, sq, lo, hi = a
            mean = s / n
            std = np.sqrt(np.maximum(sq / n - mean**2, 0.0))
            shape = (-1,)
        return {
            "min": lo.reshape(shape).tolist(),
            "max": hi.reshape(shape).tolist(),
            "mean": mean.reshape(shape).tolist(),
            "std": std.reshape(shape).tolist(),
            "count": [int(n)],
        }

    def result(self) -> dict[str, dict[str, list]]:
        return {k: self._finish(a) for k, a in self.acc.items()}


class _VideoFile:
    """One mp4 that episodes are appended to; pts count frames, so timestamps are exact multiples of 1/fps."""

    def __init__(self, path: Path, fps: int, hw: tuple[int, int]) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path, self.frames = path, 0
        self.container = av.open(str(path), "w")
        self.stream = self.container.add_stream(VIDEO_CODEC, rate=fps, options=VIDEO_OPTIONS)
        self.stream.width, self.stream.height, self.stream.pix_fmt = hw[1], hw[0], "yuv420p"
        self.stream.codec_context.time_base = Fraction(1, fps)
        self.fps = fps

    def add(self, frames: Iterable[np.ndarray]) -> None:
        for f in frames:
            vf = av.VideoFrame.from_ndarray(np.ascontiguousarray(f), format="rgb24")
            vf.pts, vf.time_base = self.frames, Fraction(1, self.fps)
            self.container.mux(self.stream.encode(vf))
            self.frames += 1

    def close(self) -> None:
        self.container.mux(self.stream.encode())
        self.container.close()


def _tasks_table(tasks: list[str]):
    """tasks.parquet as pandas would write a frame indexed by ``task``, which is how LeRobot reads it."""
    pa, _ = _pa()
    pandas_meta = {
        "index_columns": ["task"],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": "task_index",
                "field_name": "task_index",
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.0",
    }
    schema = pa.schema(
        [("task_index", pa.int64()), ("task", pa.string())], metadata={b"pandas": json.dumps(pandas_meta).encode()}
    )
    return pa.table({"task_index": list(range(len(tasks))), "task": tasks}, schema=schema)


def _vector_feature(dim: int, dtype: str, prefix: str) -> dict:
    return {"dtype": dtype, "shape": [dim], "names": [f"{prefix}_{i}" for i in range(dim)]}


def export_lerobot(
    store_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    fps: float | None = None,
    camera: str | Iterable[str] | None = None,
    episodes: Iterable[int | str] | None = None,
    actions: bool = True,
    episodes_per_file: int = 500,
    overwrite: bool = False,
    progress: bool = True,
) -> LeRobotExportSummary:
    """Write a store's episodes as a LeRobot v3.0 folder (parquet + one mp4 per camera per file).

    ``camera``: cameras to write (default: every camera of the first episode; all episodes need
    them). Actions are written when every selected episode has them (``actions=False``: frames
    only). The folder is built beside ``out_dir`` and renamed into place when complete.
    """
    from tqdm import tqdm

    pa, pq = _pa()
    out = Path(out_dir)
    if out.exists() and not overwrite and (not out.is_dir() or any(out.iterdir())):
        raise GcrError(
            f"{out} already exists; pass --overwrite (overwrite=True) to replace it, or choose another --out"
        )
    if episodes_per_file < 1:
        raise GcrError(f"episodes_per_file must be at least 1, got {episodes_per_file}")
    with Dataset(store_path) as ds:
        views = list(ds) if episodes is None else [ds[i] for i in episodes]
        cams = _store_cameras(ds, views, camera)
        has_actions = actions and all(v.actions is not None for v in views)
        if actions and not has_actions and any(v.actions is not None for v in views):
            passive = [v.name for v in views if v.actions is None]
            raise GcrError(
                f"{ds.path}: {len(passive)} of {len(views)} episodes have no actions "
                f"({', '.join(passive[:5])}{' ...' if len(passive) > 5 else ''}); "
                "a LeRobot dataset has actions for all or none - "
                "export frames only with --no-actions, or pick episodes with --episodes"
            )
        rate = _export_fps(ds, views, fps)
        hw = views[0].image_size()
        if any(v.image_size() != hw for v in views):
            sizes = sorted({f"{s[0]}x{s[1]}" for v in views if (s := v.image_size())})
            raise GcrError(
                f"{ds.path}: episodes have different image sizes ({', '.join(sizes)}); a LeRobot dataset "
                "has one size per camera - export them separately with --episodes"
            )
        if hw[0] % 2 or hw[1] % 2:
            raise GcrError(
                f"{ds.path}: frames are {hw[0]}x{hw[1]}; H.264 (yuv420p) needs even sizes - re-import or "
                "re-collect at an even --size"
            )
        dims, dropped = {}, []
        for key, attr in ((_STATE, "proprio"), (_ENV_STATE, "privileged"), ("action", "actions")):
            if key == "action" and not has_actions:
                continue
            found = {a.shape[1] for v in views if (a := getattr(v, attr)) is not None}
            if len(found) == 1 and all(getattr(v, attr) is not None for v in views):
                dims[key] = found.pop()
            elif found:  # a LeRobot feature has one shape in every row
                dropped.append((attr, key))
        if dropped:
            warnings.warn(
                f"{ds.path}: {' and '.join(a for a, _ in dropped)} missing from some episodes or of "
                f"different sizes; not exported ({', '.join(k for _, k in dropped)})",
                stacklevel=2,
            )
        with_rewards = has_actions and any(v.rewards is not None for v in views)
        tasks = list(dict.fromkeys(v.task for v in views))
        features: dict[str, dict] = {}
        for cam in cams:
            features[f"observation.images.{cam}"] = {
                "dtype": "video",
                "shape": [hw[0], hw[1], 3],
                "names": ["height", "width", "channels"],
                "info": {
                    "video.height": hw[0],
                    "video.width": hw[1],
                    "video.codec": "h264",
                    "video.pix_fmt": "yuv420p",
                    "video.is_depth_map": False,
                    "video.fps": rate,
                    "video.channels": 3,
                    "has_audio": False,
                },
            }
        for key, dim in dims.items():
            features[key] = _vector_feature(dim, "float32", camera_name(key) if key != "action" else "action")
        if with_rewards:
            features["next.reward"] = {"dtype": "float32", "shape": [1], "names": None}
        features["next.success"] = {"dtype": "bool", "shape": [1], "names": None}
        features["next.done"] = {"dtype": "bool", "shape": [1], "names": None}
        for key, dtype in zip(_DEFAULT_FEATURES, ("float32", "int64", "int64", "int64", "int64"), strict=True):
            features[key] = {"dtype": dtype, "shape": [1], "names": None}

        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = out.with_name(f".{out.name}.{uuid.uuid4().hex[:8]}.tmp")
        tmp.mkdir()
        stats = _Stats()
        ep_rows: list[dict] = []
        total = 0
        files: list[Path] = []
        try:
            videos: dict[str, _VideoFile] = {}
            rows: list[Any] = []
            file_index = 0
            for i, v in enumerate(tqdm(views, desc="export lerobot", unit="episode", disable=not progress)):
                chunk, file = divmod(file_index, CHUNKS_SIZE)
                if not videos:
                    videos = {
                        cam: _VideoFile(
                            tmp
                            / VIDEO_PATH.format(
                                video_key=f"observation.images.{cam}", chunk_index=chunk, file_index=file
                            ),
                            rate,
                            hw,
                        )
                        for cam in cams
                    }
                ep_stats = _Stats()
                table, n, final_obs = _episode_rows(
                    v, cams, i, total, tasks, dims, with_rewards, has_actions, rate, ep_stats
                )
                row = {
                    "episode_index": i,
                    "tasks": [v.task],
                    "length": n,
                    "data/chunk_index": chunk,
                    "data/file_index": file,
                    "dataset_from_index": total,
                    "dataset_to_index": total + n,
                }
                for cam in cams:
                    key = f"observation.images.{cam}"
                    start = videos[cam].frames / rate
                    for s in range(0, n, 64):  # a long episode never sits in memory whole
                        batch = v.frames(cam, s, min(s + 64, n))
                        videos[cam].add(batch)
                        ep_stats.add(key, batch, image=True)
                    row.update(
                        {
                            f"videos/{key}/chunk_index": chunk,
                            f"videos/{key}/file_index": file,
                            f"videos/{key}/from_timestamp": start,
                            f"videos/{key}/to_timestamp": videos[cam].frames / rate,
                        }
                    )
                stats.absorb(ep_stats)
                for key, st in ep_stats.result().items():
                    for name, value in st.items():
                        row[f"stats/{key}/{name}"] = value
                row.update(
                    {
                        f"{_MARK}success": bool(v.success),
                        f"{_MARK}kind": v.kind,
                        f"{_MARK}embodiment": v.embodiment,
                        f"{_MARK}final_observation": final_obs,
                        "meta/episodes/chunk_index": 0,
                        "meta/episodes/file_index": 0,
                    }
                )
                ep_rows.append(row)
                rows.append(table)
                total += n
                if len(rows) == episodes_per_file or i == len(views) - 1:
                    files += _flush(tmp, chunk, file, rows, videos)
                    rows, videos = [], {}
                    file_index += 1
            path = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
            path.parent.mkdir(parents=True, exist_ok=True)
            pq.write_table(pa.Table.from_pylist(ep_rows), path, compression="snappy")
            pq.write_table(_tasks_table(tasks), tmp / "meta" / "tasks.parquet")
            info = {
                "codebase_version": WRITE_VERSION,
                "robot_type": _robot_type(views),
                "total_episodes": len(views),
                "total_frames": total,
                "total_tasks": len(tasks),
                "chunks_size": CHUNKS_SIZE,
                "data_files_size_in_mb": DATA_FILES_MB,
                "video_files_size_in_mb": VIDEO_FILES_MB,
                "fps": rate,
                "splits": {"train": f"0:{len(views)}"},
                "data_path": DATA_PATH,
                "video_path": VIDEO_PATH if cams else None,
                "features": features,
            }
            (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4))
            (tmp / "meta" / "stats.json").write_text(json.dumps(stats.result(), indent=4))
            files += [path, tmp / "meta" / "tasks.parquet", tmp / "meta" / "info.json", tmp / "meta" / "stats.json"]
            _move_into_place(tmp, out)
        except BaseException:
            for vf in videos.values():
                with contextlib.suppress(Exception):  # the folder is removed anyway
                    vf.container.close()
            shutil.rmtree(tmp, ignore_errors=True)
            raise
    return LeRobotExportSummary(
        out_dir=out,
        episodes=len(views),
        frames=total,
        cameras=cams,
        has_actions=has_actions,
        files=[out / p.relative_to(tmp) for p in files],
    )


def _store_cameras(ds: Dataset, views: list[EpisodeView], camera: str | Iterable[str] | None) -> list[str]:
    if not views:
        raise GcrError(f"{ds.path}: no episodes selected; nothing to export")
    wanted = [camera] if isinstance(camera, str) else list(camera or [])
    wanted = [c.strip() for w in wanted for c in w.split(",") if c.strip()] or views[0].cameras
    if not wanted:
        raise GcrError(f"{ds.path}: episode {views[0].name} has no camera; LeRobot export needs frames")
    for v in views:
        for cam in wanted:
            if cam not in v.cameras:
                raise GcrError(
                    f"{ds.path}: episode {v.name} has no camera {cam!r}; it has "
                    f"{', '.join(v.cameras) or 'none'} - pick cameras every episode has with --camera"
                )
    return wanted


def _export_fps(ds: Dataset, views: list[EpisodeView], fps: float | None) -> int:
    rates = {v.control_hz for v in views} if fps is None else {float(fps)}
    if len(rates) > 1:
        raise GcrError(
            f"{ds.path}: episodes have different control rates ({', '.join(f'{r:g}' for r in sorted(rates))}"
            " Hz); a LeRobot dataset has one fps - pass --fps"
        )
    rate = next(iter(rates)) or 10.0
    if rate <= 0 or not math.isclose(rate, round(rate)):
        raise GcrError(
            f"{ds.path}: frame rate {rate:g} is not a positive whole number, which LeRobot's fps must be; pass --fps"
        )
    return round(rate)


def _robot_type(views: list[EpisodeView]) -> str | None:
    kinds = {v.embodiment for v in views}
    return kinds.pop() if len(kinds) == 1 else None


def _episode_rows(
    v: EpisodeView,
    cams: list[str],
    ep_index: int,
    offset: int,
    tasks: list[str],
    dims: dict[str, int],
    with_rewards: bool,
    has_actions: bool,
    fps: int,
    stats: _Stats,
):
    """The episode's parquet rows (stats added to ``stats``); with actions, one more row for the final observation.

    Returns (table, rows, whether the last row is the observation after the final action).
    """
    pa, _ = _pa()
    frames = min(v.num_frames(c) for c in cams)
    lowdim = {
        key: np.asarray(getattr(v, attr), np.float32)
        for key, attr in ((_STATE, "proprio"), (_ENV_STATE, "privileged"))
        if key in dims
    }
    n = min([frames, *(len(a) for a in lowdim.values())])
    acts = v.actions if has_actions else None
    if acts is not None:  # a robomimic file without next_obs has no frame after the last action: drop that one
        t = min(len(acts), n - 1)
        acts, n = np.asarray(acts[:t], np.float32), t + 1
    cols: dict[str, np.ndarray] = {key: a[:n] for key, a in lowdim.items()}
    steps = v.step_success
    if acts is not None:
        cols["action"] = np.concatenate([acts, acts[-1:]])  # the final-observation row repeats the last action
    if acts is not None and steps is not None and len(steps) >= n - 1 and n > 1:
        success = np.concatenate([steps[: n - 1], steps[n - 2 : n - 1]]).astype(bool)
    else:  # no per-step flags: only the last frame is known to show the outcome
        success = np.zeros(n, bool)
        success[-1] = bool(v.success)
    if with_rewards:
        r = v.rewards
        r = np.asarray(r[: n - 1], np.float32) if r is not None and len(r) >= n - 1 else success[:-1].astype(np.float32)
        cols["next.reward"] = np.concatenate([r, r[-1:]]) if len(r) else np.zeros(n, np.float32)
    cols["next.success"] = success
    cols["next.done"] = np.arange(n) == n - 1
    cols["timestamp"] = (np.arange(n) / fps).astype(np.float32)
    cols["frame_index"] = np.arange(n, dtype=np.int64)
    cols["episode_index"] = np.full(n, ep_index, np.int64)
    cols["index"] = np.arange(offset, offset + n, dtype=np.int64)
    cols["task_index"] = np.full(n, tasks.index(v.task), np.int64)
    arrays = {}
    for key, arr in cols.items():
        stats.add(key, arr)
        if arr.ndim == 2:
            arrays[key] = pa.FixedSizeListArray.from_arrays(pa.array(arr.reshape(-1)), arr.shape[1])
        else:
            arrays[key] = pa.array(arr)
    return pa.table(arrays), n, acts is not None


def _flush(root: Path, chunk: int, file: int, rows: list, videos: dict[str, _VideoFile]) -> list[Path]:
    pa, pq = _pa()
    path = root / DATA_PATH.format(chunk_index=chunk, file_index=file)
    path.parent.mkdir(parents=True, exist_ok=True)
    pq.write_table(pa.concat_tables(rows), path, compression="snappy")
    for vf in videos.values():
        vf.close()
    return [path, *(vf.path for vf in videos.values())]


def _move_into_place(tmp: Path, out: Path) -> None:
    """Swap the finished folder in; an existing one is removed only after the new one is in place."""
    old = None
    if out.exists():
        old = out.with_name(f".{out.name}.{uuid.uuid4().hex[:8]}.old")
        os.replace(out, old)
    try:
        os.replace(tmp, out)
    except OSError:
        if old is not None:
            os.replace(old, out)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True) if old.is_dir() else old.unlink()
