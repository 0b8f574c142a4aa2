from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pytest

from gcr.data.hdf5 import Dataset, DatasetWriter
from gcr.data.video import export_videos, import_videos, read_labels, read_video, resize_frame, write_video
from gcr.errors import GcrError


def err(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.abs(a.astype(int) - b.astype(int)).mean())


@pytest.mark.parametrize("ext", [".mp4", ".webm", ".avi"])
def test_write_read_round_trip(tmp_path, ext, moving_square):
    frames = moving_square(12, 48, 64)
    write_video(tmp_path / f"v{ext}", frames, fps=10)
    got, fps = read_video(tmp_path / f"v{ext}")
    assert got.shape == frames.shape and got.dtype == np.uint8 and fps == pytest.approx(10)
    assert err(got, frames) < 6


def test_odd_size_is_padded_to_even(tmp_path, moving_square):
    frames = moving_square(5, 23, 31)
    write_video(tmp_path / "odd.mp4", frames, fps=10)
    got, _ = read_video(tmp_path / "odd.mp4")
    assert got.shape == (5, 24, 32, 3) and err(got[:, :23, :31], frames) < 6


def test_resize_center_crops_instead_of_stretching(tmp_path):
    frame = np.zeros((32, 64, 3), np.uint8)
    frame[:, :16] = (255, 0, 0)  # left quarter: cropped away for a square target
    frame[:, 16:48] = (0, 255, 0)
    frame[:, 48:] = (0, 0, 255)
    small = resize_frame(frame, (8, 8))
    assert small.shape == (8, 8, 3) and (small == (0, 255, 0)).all()
    tall = resize_frame(frame, (16, 8))  # 2:1 portrait out of a 1:2 landscape frame
    assert tall.shape == (16, 8, 3) and (tall == (0, 255, 0)).all()
    write_video(tmp_path / "bands.mp4", np.repeat(frame[None], 4, 0), fps=10)
    got, _ = read_video(tmp_path / "bands.mp4", size=16)
    assert got.shape == (4, 16, 16, 3) and abs(got[..., 1].mean() - 255) < 12 and got[..., 0].mean() < 12


def test_fps_subsampling_and_max_frames(tmp_path, moving_square):
    write_video(tmp_path / "v.mp4", moving_square(20, 24, 32), fps=20)
    got, fps = read_video(tmp_path / "v.mp4", fps=10)
    assert len(got) == 10 and fps == 10
    np.testing.assert_array_equal(got[1], read_video(tmp_path / "v.mp4")[0][2])
    assert len(read_video(tmp_path / "v.mp4", fps=50)[0]) == 20
    got, _ = read_video(tmp_path / "v.mp4", size=(12, 16), max_frames=3)
    assert got.shape == (3, 12, 16, 3)


def test_bad_videos_name_the_file(tmp_path, moving_square):
    with pytest.raises(GcrError, match="nope.mp4: video file not found"):
        read_video(tmp_path / "nope.mp4")
    rnd = tmp_path / "x.mp4"
    rnd.write_bytes(np.random.default_rng(0).integers(0, 256, 4000, dtype=np.uint8).tobytes())
    with pytest.raises(GcrError, match="x.mp4: cannot read as a video"):
        read_video(rnd)
    (tmp_path / "empty.mp4").write_bytes(b"")
    with pytest.raises(GcrError, match="empty.mp4: empty file"):
        read_video(tmp_path / "empty.mp4")
    with av.open(str(tmp_path / "noframes.mp4"), "w") as c:  # a valid mp4 holding no frames
        s = c.add_stream("libx264", rate=10)
        s.width, s.height, s.pix_fmt = 32, 32, "yuv420p"
        c.start_encoding()
    assert (tmp_path / "noframes.mp4").stat().st_size > 0
    with pytest.raises(GcrError, match="noframes.mp4: no video stream"):
        read_video(tmp_path / "noframes.mp4")
    write_video(tmp_path / "full.mp4", moving_square(20, 48, 64), fps=10)
    data = (tmp_path / "full.mp4").read_bytes()
    (tmp_path / "half.mp4").write_bytes(data[: len(data) // 2])  # index (moov) is at the end: unreadable
    with pytest.raises(GcrError, match="half.mp4: cannot read as a video.*truncated"):
        read_video(tmp_path / "half.mp4")
    with pytest.raises(GcrError, match="out.gif: cannot write .gif"):
        write_video(tmp_path / "out.gif", moving_square(2), fps=10)


def test_truncated_video_with_index_first_keeps_decoded_frames(tmp_path, moving_square):
    frames = (
        (moving_square(40, 96, 128).astype(int) + np.random.default_rng(0).integers(0, 40, (40, 96, 128, 3)))
        .clip(0, 255)
        .astype(np.uint8)
    )
    with av.open(str(tmp_path / "fs.mp4"), "w", options={"movflags": "faststart"}) as c:
        s = c.add_stream("libx264", rate=10)
        s.width, s.height, s.pix_fmt = 128, 96, "yuv420p"
        for f in frames:
            c.mux(s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")))
        c.mux(s.encode())
    data = (tmp_path / "fs.mp4").read_bytes()
    (tmp_path / "cut.mp4").write_bytes(data[: len(data) // 2])
    with pytest.warns(UserWarning, match=r"cut.mp4: decoded only \d+ of 40 frames.*truncated, keeping the \d+"):
        got, _ = read_video(tmp_path / "cut.mp4")
    assert 0 < len(got) < 40


def make_clips(moving_square, folder: Path, n: int = 3, frames: int = 8) -> list[Path]:
    folder.mkdir(exist_ok=True)
    return [write_video(folder / f"clip_{i}.mp4", moving_square(frames + i, 36, 48, seed=i), fps=10) for i in range(n)]


def test_import_with_labels_csv(tmp_path, moving_square):
    src = tmp_path / "clips"
    make_clips(moving_square, src, 3)
    (src / "labels.csv").write_text(
        "file,success,embodiment\nclip_0.mp4,yes,human\nclip_1.mp4,0,panda\nghost.mp4,1,human\n"
    )
    out = tmp_path / "clips.hdf5"
    with pytest.warns(UserWarning, match="ghost.mp4"):
        summary = import_videos(src, out, task="push", size=16, success=True, progress=False)
    assert summary.imported == ["clip_0.mp4", "clip_1.mp4", "clip_2.mp4"] and summary.frames == 8 + 9 + 10
    with Dataset(out) as ds:
        assert [(v.success, v.embodiment) for v in ds] == [(True, "human"), (False, "panda"), (True, "unknown")]
        v = ds[2]
        assert (v.kind, v.task, v.actions, v.num_steps, v.control_hz) == ("video", "push", None, 10, 10.0)
        assert v.frames("front").shape == (10, 16, 16, 3) and v.load().meta["source_file"] == "clip_2.mp4"


def test_import_labels_json_and_flag_defaults(tmp_path, moving_square):
    src = tmp_path / "clips"
    make_clips(moving_square, src, 2)
    (src / "labels.json").write_text(json.dumps({"clip_1.mp4": {"success": "false"}}))
    out = tmp_path / "o.hdf5"
    import_videos(
        src, out, task="push", size=(8, 12), success=True, embodiment="human", camera="wrist", fps=5, progress=False
    )
    with Dataset(out) as ds:
        assert [(v.success, v.embodiment, v.cameras) for v in ds] == [(True, "human", ["wrist"])] * 1 + [
            (False, "human", ["wrist"])
        ]
        assert ds[0].frames("wrist").shape == (4, 8, 12, 3) and ds[0].control_hz == 5


def test_import_errors(tmp_path, moving_square):
    src = tmp_path / "clips"
    make_clips(moving_square, src, 2)
    out = tmp_path / "o.hdf5"
    with pytest.raises(GcrError, match=r"no success label for 2 videos \(clip_0.mp4, clip_1.mp4\).*--success"):
        import_videos(src, out, task="push", progress=False)
    (src / "labels.csv").write_text("file,success\nclip_0.mp4,1\nclip_1.mp4,maybe\n")
    with pytest.raises(GcrError, match=r"labels.csv line 3: bad success value 'maybe'"):
        import_videos(src, out, task="push", progress=False)
    (src / "labels.csv").unlink()
    (src / "clip_1b.mp4").write_bytes(b"\x00garbage" * 100)
    with pytest.raises(GcrError, match=r"clip_1b.mp4: cannot read as a video.*--skip-bad"):
        import_videos(src, out, task="push", success=True, progress=False)
    assert not out.exists()  # no half-imported file left to trip over
    summary = import_videos(src, out, task="push", success=True, skip_bad=True, size=8, progress=False)
    assert summary.imported == ["clip_0.mp4", "clip_1.mp4"] and [f for f, _ in summary.skipped] == ["clip_1b.mp4"]
    with pytest.raises(GcrError, match=r"o.hdf5 already exists.*--overwrite"):
        import_videos(src, out, task="push", success=True, skip_bad=True, progress=False)
    assert out.exists()  # an existing file is never removed by a refused import
    (tmp_path / "none").mkdir()
    with pytest.raises(GcrError, match="none: no video files found"):
        import_videos(tmp_path / "none", tmp_path / "n.hdf5", task="push", success=True, progress=False)


def test_read_labels_formats(tmp_path):
    (tmp_path / "l.json").write_text(
        json.dumps([{"file": "a.mp4", "success": 1, "embodiment": "human"}, {"file": "sub/b.mp4", "success": "no"}])
    )
    assert read_labels(tmp_path / "l.json") == {
        "a.mp4": {"success": True, "embodiment": "human"},
        "b.mp4": {"success": False, "embodiment": None},
    }
    (tmp_path / "l.csv").write_text("name,success\na.mp4,1\n")
    with pytest.raises(GcrError, match="l.csv: needs a header row with a 'file' column"):
        read_labels(tmp_path / "l.csv")


def test_export_videos_and_contact_sheet(tmp_path, episodes):
    path = tmp_path / "d.hdf5"
    with DatasetWriter(path, "push") as w:
        for e in episodes:
            w.add(e)
    out = tmp_path / "videos"
    summary = export_videos(path, out, progress=False)
    assert [p.name for p in summary.videos] == ["demo_0_success.mp4", "demo_1_failed.mp4", "demo_2_success.mp4"]
    for p, ep in zip(summary.videos, episodes, strict=True):
        got, fps = read_video(p)
        assert len(got) == ep.num_frames and got.shape[1:] == (24, 32, 3)
        assert fps == pytest.approx(ep.control_hz)
        assert err(got, ep.images["front"]) < 8
    sheet = summary.contact_sheet
    assert sheet == out / "contact_sheet.png" and sheet.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(GcrError, match=r"videos: 4 output files already exist.*--overwrite"):
        export_videos(path, out, progress=False)
    summary = export_videos(
        path, out, camera="wrist", episodes=[1], fps=5, contact_sheet=False, overwrite=True, progress=False
    )
    assert [p.name for p in summary.videos] == ["demo_1_failed.mp4"] and summary.contact_sheet is None
    assert read_video(summary.videos[0])[1] == 5
    with pytest.raises(GcrError, match="demo_0 has no camera 'side'"):
        export_videos(path, tmp_path / "x", camera="side", progress=False)
