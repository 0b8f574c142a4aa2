"""Video files in and out of the store: decode/resize, import a folder of videos, export episodes."""

from __future__ import annotations

import csv
import json
import os
import re
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from fractions import Fraction
from itertools import chain
from pathlib import Path
from typing import Any

import av
import numpy as np

from gcr.data.episode import Episode
from gcr.data.hdf5 import Dataset, DatasetWriter, EpisodeView
from gcr.errors import GcrError

VIDEO_EXTENSIONS = (".mp4", ".webm", ".avi", ".mov", ".mkv")
#: Encoder per extension, with options that keep 84x84 frames close to lossless.
_ENCODERS: dict[str, tuple[str, dict[str, str]]] = {
    ".mp4": ("libx264", {"crf": "17"}),
    ".mov": ("libx264", {"crf": "17"}),
    ".mkv": ("libx264", {"crf": "17"}),
    ".webm": ("libvpx-vp9", {"crf": "20", "b": "0"}),
    ".avi": ("mpeg4", {"qmin": "1", "qmax": "3"}),
}
_TRUE = {"1", "true", "yes", "y", "t", "success"}
_FALSE = {"0", "false", "no", "n", "f", "failed", "fail"}


def _target_hw(size: int | tuple[int, int] | None) -> tuple[int, int] | None:
    if size is None:
        return None
    h, w = (size, size) if isinstance(size, int) else size
    if h <= 0 or w <= 0:
        raise GcrError(f"image size must be positive, got {size!r}; pass e.g. --size 84")
    return int(h), int(w)


def resize_frame(frame: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """Center-crop to the target aspect ratio, then antialiased bilinear resize (no stretching)."""
    import torch
    import torch.nn.functional as F

    h, w = frame.shape[:2]
    th, tw = hw
    if h * tw > w * th:  # too tall: crop rows
        ch, cw = round(w * th / tw), w
    else:
        ch, cw = h, round(h * tw / th)
    y, x = (h - ch) // 2, (w - cw) // 2
    frame = frame[y : y + ch, x : x + cw]
    if frame.shape[:2] == hw:
        return np.ascontiguousarray(frame)
    t = torch.from_numpy(np.ascontiguousarray(frame)).permute(2, 0, 1)[None].float()
    t = F.interpolate(t, size=hw, mode="bilinear", antialias=True, align_corners=False)
    return t[0].permute(1, 2, 0).round().clamp(0, 255).to(torch.uint8).numpy()


def resize_frames(frames: np.ndarray, size: int) -> np.ndarray:
    """(N, H, W, 3) frames as (N, size, size, 3) by :func:`resize_frame`; the same array when they already are."""
    if frames.shape[1:3] == (size, size):
        return frames
    return np.stack([resize_frame(f, (size, size)) for f in frames])


def read_video(
    path: str | os.PathLike,
    size: int | tuple[int, int] | None = None,
    max_frames: int | None = None,
    fps: float | None = None,
) -> tuple[np.ndarray, float]:
    """Decode a video to uint8 (N, H, W, 3) RGB frames and its frame rate.

    ``size`` (int = square, or (H, W)) resizes each frame as it is decoded so a long, large video
    never sits in memory at full resolution. ``fps`` keeps the first frame of each 1/fps interval.
    A truncated file that still decodes some frames gives a warning and those frames.
    """
    path = Path(path)
    hw = _target_hw(size)
    if not path.is_file():
        raise GcrError(f"{path}: video file not found; check the path")
    if path.stat().st_size == 0:
        raise GcrError(f"{path}: empty file (0 bytes), not a video; re-export or re-copy it")
    try:
        container = av.open(str(path))
    except (av.FFmpegError, OSError) as e:
        raise GcrError(
            f"{path}: cannot read as a video ({getattr(e, 'strerror', None) or e}; corrupt, "
            "truncated or not a video file); "
            "re-export or re-copy it"
        ) from e
    with container:
        if not container.streams.video:
            raise GcrError(f"{path}: no video stream in this file (no frames); re-export it with video")
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        src_fps = float(stream.average_rate or stream.guessed_rate or 0) or 30.0
        declared = int(stream.frames or 0)
        frames: list[np.ndarray] = []
        decoded, t0, last_bin, error = 0, None, -1, None
        try:
            for frame in container.decode(stream):
                decoded += 1
                if fps:
                    t = frame.time if frame.time is not None else (decoded - 1) / src_fps
                    t0 = t if t0 is None else t0
                    b = int((t - t0) * fps + 1e-6)
                    if b <= last_bin:
                        continue
                    last_bin = b
                rgb = frame.to_ndarray(format="rgb24")
                frames.append(resize_frame(rgb, hw) if hw else rgb)
                if max_frames is not None and len(frames) >= max_frames:
                    break
        except av.FFmpegError as e:
            error = e
    stopped_early = max_frames is not None and len(frames) >= max_frames
    if not frames:
        why = f"decoding failed ({error})" if error else "it contains no video frames"
        raise GcrError(
            f"{path}: no frames could be read, {why}; the file is empty, corrupt or truncated - re-export or re-copy it"
        )
    if error is not None or (declared and decoded < declared and not stopped_early):
        warnings.warn(
            f"{path}: decoded only {decoded} of {declared or '?'} frames "
            f"({error or 'stream ended early'}); the file looks truncated, keeping the "
            f"{len(frames)} frames read",
            stacklevel=2,
        )
    return np.stack(frames), (min(fps, src_fps) if fps else src_fps)


def write_video(path: str | os.PathLike, frames: np.ndarray | Iterable[np.ndarray], fps: float) -> Path:
    """Encode (H, W, 3) uint8 frames (an array or any iterable, so episodes can stream from disk).

    The codec follows the extension: .mp4/.mov/.mkv h264, .webm VP9, .avi MPEG-4; all yuv420p,
    which needs even sizes, so odd heights/widths are padded by repeating the edge.
    """
    path = Path(path)
    if path.suffix.lower() not in _ENCODERS:
        raise GcrError(
            f"{path}: cannot write {path.suffix or 'extension-less'} videos; use one of {', '.join(_ENCODERS)}"
        )
    if not fps or fps <= 0:
        raise GcrError(f"{path}: frame rate must be positive, got {fps!r}; pass --fps")
    codec, options = _ENCODERS[path.suffix.lower()]
    it = iter(frames)
    first = next(it, None)
    if first is None:
        raise GcrError(f"{path}: no frames to write; the episode is empty")
    h, w = first.shape[:2]
    pad = ((0, h % 2), (0, w % 2), (0, 0))
    path.parent.mkdir(parents=True, exist_ok=True)
    with av.open(str(path), "w") as container:
        stream = container.add_stream(codec, rate=Fraction(fps).limit_denominator(1001), options=options)
        stream.width, stream.height, stream.pix_fmt = w + w % 2, h + h % 2, "yuv420p"
        for frame in chain([first], it):
            if frame.dtype != np.uint8 or frame.shape != (h, w, 3):
                raise GcrError(f"{path}: every frame must be uint8 {(h, w, 3)}, got {frame.dtype} {frame.shape}")
            if h % 2 or w % 2:
                frame = np.pad(frame, pad, mode="edge")
            container.mux(stream.encode(av.VideoFrame.from_ndarray(frame, format="rgb24")))
        container.mux(stream.encode())
    return path


# ---------------------------------------------------------------------------------------- import


def _natural_key(name: str) -> list[Any]:
    """So clip_2 sorts before clip_10."""
    return [int(p) if p.isdigit() else p.lower() for p in re.split(r"(\d+)", name)]


def _parse_success(value: Any, where: str) -> bool | None:
    if value is None or isinstance(value, bool):
        return value
    s = str(value).strip().lower()
    if s == "":
        return None
    if s in _TRUE:
        return True
    if s in _FALSE:
        return False
    raise GcrError(f"{where}: bad success value {value!r}; use 1/0, true/false or yes/no")


def read_labels(path: str | os.PathLike) -> dict[str, dict[str, Any]]:
    """Per-file labels from a CSV (``file,success,embodiment``) or JSON sidecar.

    JSON may be a list of ``{"file", "success", "embodiment"}`` objects or ``{file: {...}}``.
    Returns ``{file name: {"success": bool | None, "embodiment": str | None}}``.
    """
    path = Path(path)
    if not path.is_file():
        raise GcrError(f"{path}: labels file not found; check --labels")
    rows: list[tuple[str, dict[str, Any]]] = []
    if path.suffix.lower() == ".json":
        try:
            raw = json.loads(path.read_text())
        except json.JSONDecodeError as e:
            raise GcrError(f"{path}: invalid JSON ({e}); fix the labels file") from e
        if isinstance(raw, dict):
            raw = [{"file": k, **(v if isinstance(v, dict) else {"success": v})} for k, v in raw.items()]
        if not isinstance(raw, list) or not all(isinstance(r, dict) for r in raw):
            raise GcrError(
                f"{path}: expected a list of {{file, success, embodiment}} objects or "
                "{file: {success, embodiment}}; fix the labels file"
            )
        rows = [(f"{path} entry {i} ({r.get('file')!r})", r) for i, r in enumerate(raw)]
    else:
        with path.open(newline="") as fh:
            reader = csv.DictReader(fh)
            if reader.fieldnames is None or "file" not in [c.strip().lower() for c in reader.fieldnames]:
                raise GcrError(f"{path}: needs a header row with a 'file' column (file,success,embodiment)")
            for r in reader:
                r = {(k or "").strip().lower(): (v or "").strip() for k, v in r.items()}
                if any(r.values()):
                    rows.append((f"{path} line {reader.line_num}", r))
    labels: dict[str, dict[str, Any]] = {}
    for where, r in rows:
        name = Path(str(r.get("file") or "")).name
        if not name:
            raise GcrError(f"{where}: missing file name; every row needs a 'file'")
        if name in labels:
            raise GcrError(f"{where}: {name} is listed twice; keep one row per file")
        labels[name] = {
            "success": _parse_success(r.get("success"), where),
            "embodiment": str(r.get("embodiment") or "").strip() or None,
        }
    return labels


@dataclass
class ImportSummary:
    out_path: Path
    imported: list[str] = field(default_factory=list)
    skipped: list[tuple[str, str]] = field(default_factory=list)  # (file, reason)
    warnings: list[str] = field(default_factory=list)
    frames: int = 0
    successes: int = 0

    def __str__(self) -> str:
        lines = [
            f"Imported {len(self.imported)} videos ({self.frames} frames, {self.successes} successful) "
            f"into {self.out_path}"
        ]
        lines += [f"  skipped {f}: {why}" for f, why in self.skipped]
        lines += [f"  warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def import_videos(
    src_dir: str | os.PathLike,
    out_path: str | os.PathLike,
    task: str,
    size: int | tuple[int, int] | None = 84,
    camera: str = "front",
    success: bool | None = None,
    embodiment: str | None = None,
    sidecar: str | os.PathLike | None = None,
    overwrite: bool = False,
    fps: float | None = None,
    skip_bad: bool = False,
    progress: bool = True,
) -> ImportSummary:
    """Turn every video in a folder into one passive (``kind="video"``) episode of a new store.

    Labels come from the sidecar (default: ``labels.csv``/``labels.json`` in the folder); ``success``
    and ``embodiment`` are defaults for files it does not label. A file with no success label at all
    is an error: silently guessing would corrupt the reward's positives or negatives.
    """
    from tqdm import tqdm

    src, out = Path(src_dir), Path(out_path)
    if not src.is_dir():
        raise GcrError(f"{src}: not a directory; pass the folder that holds the videos")
    files = sorted(
        (p for p in src.iterdir() if p.is_file() and p.suffix.lower() in VIDEO_EXTENSIONS),
        key=lambda p: _natural_key(p.name),
    )
    if not files:
        raise GcrError(f"{src}: no video files found (looked for {', '.join(VIDEO_EXTENSIONS)}); check the folder")
    if sidecar is None:
        sidecar = next((src / n for n in ("labels.csv", "labels.json") if (src / n).is_file()), None)
    labels = read_labels(sidecar) if sidecar is not None else {}
    summary = ImportSummary(out_path=out)
    names = {p.name for p in files}
    for name in labels:
        if name not in names:
            msg = f"{sidecar}: labels {name}, which is not a video in {src}; ignoring that row"
            warnings.warn(msg, stacklevel=2)
            summary.warnings.append(msg)
    plan = []
    for p in files:
        label = labels.get(p.name, {})
        ok = label.get("success") if label.get("success") is not None else success
        plan.append((p, ok, label.get("embodiment") or embodiment or "unknown"))
    unlabelled = [p.name for p, ok, _ in plan if ok is None]
    if unlabelled:
        shown = ", ".join(unlabelled[:5]) + (f" and {len(unlabelled) - 5} more" if len(unlabelled) > 5 else "")
        raise GcrError(
            f"{src}: no success label for {len(unlabelled)} videos ({shown}); pass --success "
            "(they show the task done) or --failed, or list them in labels.csv "
            "(columns file,success,embodiment)"
        )
    env_args = {
        "env_name": task,
        "type": "video",
        "env_kwargs": {"source_dir": str(src), "size": size, "fps": fps, "camera": camera},
    }
    writer = DatasetWriter(out, task, env_args=env_args, overwrite=overwrite)
    try:
        with writer:
            for p, ok, emb in tqdm(plan, desc=f"import {src.name}", unit="video", disable=not progress):
                try:
                    with warnings.catch_warnings(record=True) as caught:
                        warnings.simplefilter("always")
                        frames, video_fps = read_video(p, size=size, fps=fps)
                except GcrError as e:
                    if not skip_bad:
                        raise GcrError(
                            f"{e}, or pass --skip-bad (skip_bad=True) to skip unreadable videos and import the rest"
                        ) from e
                    summary.skipped.append((p.name, str(e)))
                    continue
                for w in caught:
                    summary.warnings.append(str(w.message))
                    warnings.warn(w.message, stacklevel=2)
                writer.add(
                    Episode(
                        images={camera: frames},
                        task=task,
                        embodiment=emb,
                        kind="video",
                        success=bool(ok),
                        control_hz=video_fps,
                        meta={"source_file": p.name},
                    )
                )
                summary.imported.append(p.name)
                summary.frames += len(frames)
                summary.successes += bool(ok)
        if not summary.imported:
            raise GcrError(f"{src}: none of the {len(files)} videos could be read; see the skipped list")
    except GcrError:
        out.unlink(missing_ok=True)  # a half import is useless; the user reruns with a fix
        raise
    return summary


# ---------------------------------------------------------------------------------------- export


@dataclass
class ExportSummary:
    videos: list[Path]
    contact_sheet: Path | None

    def __str__(self) -> str:
        sheet = f" and {self.contact_sheet}" if self.contact_sheet else ""
        where = self.videos[0].parent if self.videos else "."
        return f"Wrote {len(self.videos)} videos to {where}{sheet}"


def _stream_frames(view: EpisodeView, camera: str, chunk: int = 64) -> Iterator[np.ndarray]:
    """Frames read ``chunk`` at a time, so exporting a long episode needs little memory."""
    n = view.num_frames(camera)
    for start in range(0, n, chunk):
        yield from view.frames(camera, start, min(start + chunk, n))


def export_videos(
    dataset_path: str | os.PathLike,
    out_dir: str | os.PathLike,
    camera: str = "front",
    episodes: Iterable[int | str] | None = None,
    fps: float | None = None,
    contact_sheet: bool = True,
    overwrite: bool = False,
    progress: bool = True,
    max_sheet_rows: int = 50,
) -> ExportSummary:
    """One mp4 per episode (``demo_3_success.mp4``), for eyeballing what a dataset contains."""
    from tqdm import tqdm

    out = Path(out_dir)
    with Dataset(dataset_path) as ds:
        views = list(ds) if episodes is None else [ds[i] for i in episodes]
        for v in views:
            v.num_frames(camera)  # GcrError naming the available cameras, before writing anything
        targets = [(v, out / f"{v.name}_{'success' if v.success else 'failed'}.mp4") for v in views]
        sheet = out / "contact_sheet.png" if contact_sheet else None
        existing = [p for p in [t for _, t in targets] + [sheet] if p is not None and p.exists()]
        if existing and not overwrite:
            shown = ", ".join(p.name for p in existing[:3]) + (" ..." if len(existing) > 3 else "")
            raise GcrError(
                f"{out}: {len(existing)} output files already exist ({shown}); pass --overwrite or choose another --out"
            )
        out.mkdir(parents=True, exist_ok=True)
        for v, target in tqdm(targets, desc="export", unit="video", disable=not progress):
            write_video(target, _stream_frames(v, camera), fps or v.control_hz or 10.0)
        if sheet is not None:
            if len(views) > max_sheet_rows:
                warnings.warn(
                    f"contact sheet shows the first {max_sheet_rows} of {len(views)} episodes; "
                    "select episodes with --episodes to see others",
                    stacklevel=2,
                )
            _contact_sheet(views[:max_sheet_rows], camera, sheet)
    return ExportSummary(videos=[t for _, t in targets], contact_sheet=sheet)


def _contact_sheet(views: list[EpisodeView], camera: str, path: Path, cols: int = 8) -> None:
    """One row per episode, ``cols`` evenly spaced frames; no pyplot, so no global backend change."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(cols * 1.1 + 1.6, 1.2 * len(views)), dpi=100)
    FigureCanvasAgg(fig)
    for row, v in enumerate(views):
        n = v.num_frames(camera)
        idx = np.unique(np.linspace(0, n - 1, min(cols, n)).round().astype(int))
        tiles = [v.frames(camera, i, i + 1)[0] for i in idx]
        sep = np.full((tiles[0].shape[0], 2, 3), 255, np.uint8)
        strip = np.concatenate([x for t in tiles for x in (t, sep)][:-1], axis=1)
        ax = fig.add_subplot(len(views), 1, row + 1)
        ax.imshow(strip, interpolation="nearest")
        ax.set_xticks([])
        ax.set_yticks([])
        ax.set_ylabel(
            f"{v.name}\n{v.kind}\n{'success' if v.success else 'failed'}",
            rotation=0,
            ha="right",
            va="center",
            fontsize=8,
            color="green" if v.success else "red",
        )
    fig.subplots_adjust(left=0.14, right=0.99, top=0.99, bottom=0.01, hspace=0.08)
    fig.savefig(path)
