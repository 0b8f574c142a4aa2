"""Cameras on a small mp4 the test writes: OpenCV and PyAV drivers, counters, missing and stalled cameras."""

from __future__ import annotations

import sys
import threading
import time
import types

import numpy as np
import pytest

from gcr.data.video import write_video
from gcr.errors import GcrError
from gcr.robots.cameras import Camera, OpenCVCamera, RealSenseCamera, VideoFileCamera, open_camera, square_resize

N, FPS = 12, 40.0


@pytest.fixture(scope="module")
def clip(tmp_path_factory):
    """N frames of 48x64: red background, a bright bar whose row encodes the frame number."""
    frames = np.zeros((N, 48, 64, 3), np.uint8)
    frames[..., 0] = 200
    for i in range(N):
        frames[i, 2 * i : 2 * i + 4, :, :] = 255
    path = tmp_path_factory.mktemp("cam") / "clip.mp4"
    write_video(path, frames, fps=FPS)
    return path


def wait_for(cond, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not cond() and time.monotonic() < deadline:
        time.sleep(0.01)


def bar_row(image: np.ndarray) -> int:
    return int(np.argmax(image[:, :, 1].mean(axis=1)))


@pytest.mark.parametrize("driver", ["opencv", "pyav"])
def test_file_camera_delivers_the_frames_in_order_at_size_and_counts_each_one_it_skips(clip, driver):
    cam = (OpenCVCamera(str(clip), size=32) if driver == "opencv" else VideoFileCamera(clip, size=32)).start()
    frames = []
    with pytest.raises(GcrError, match="stream ended after 12 frames"):
        while True:  # a reader that keeps up gets all 12; a starved one (a loaded machine) gets the newest
            frames.append(cam.read())
    idx = [f.index for f in frames]
    assert idx == sorted(set(idx)) and idx[-1] == N - 1  # in file order, none twice, to the last one
    assert len(frames) + cam.counters["dropped"] == N  # each frame is delivered or counted as dropped
    assert all(f.image.shape == (32, 32, 3) and f.image.dtype == np.uint8 for f in frames)
    img = frames[0].image
    assert img[..., 0].mean() > 150 and img[..., 2].mean() < 80  # RGB order, not BGR
    rows = [bar_row(f.image) for f in frames]
    assert rows == sorted(rows) and (len(rows) == 1 or rows[-1] > rows[0])  # the images follow the indices
    stamps = [f.stamp for f in frames]
    assert stamps[-1] - stamps[0] >= (idx[-1] - idx[0]) / FPS * 0.8  # paced at the file's frame rate
    cam.close()


def test_newest_frame_wins_and_counters(clip):
    cam = OpenCVCamera(str(clip), size=16, realtime=False).start()
    wait_for(lambda: cam._ended)  # the grab thread runs through the whole file meanwhile
    f = cam.read(fresh=False)
    assert f.index == N - 1 and cam.counters["dropped"] >= N - 2
    again = cam.read(fresh=False)
    assert again.index == f.index and cam.counters["stale"] == 1
    cam.close()


def test_loop_replays_a_file(clip):
    cam = VideoFileCamera(clip, size=16, realtime=False, loop=True).start()
    wait_for(lambda: cam.counters["delivered"] > N)
    assert cam.read().index >= N  # past the end: the file started over
    cam.close()


class Stalling(Camera):
    """Delivers two frames, then hangs like an unplugged USB camera."""

    def __init__(self, **kw):
        super().__init__("stall", **kw)
        self.n, self.release = 0, threading.Event()

    def _open(self):
        pass

    def _grab(self):
        self.n += 1
        if self.n > 2:
            self.release.wait(5)
            return None
        return np.full((20, 30, 3), 7 * self.n, np.uint8)


def test_a_camera_that_stops_delivering_fails_the_read():
    cam = Stalling(size=None, timeout_s=0.2).start()
    wait_for(lambda: cam.counters["delivered"] == 2)
    f = cam.read()
    assert f.index == 1 and f.image.shape == (20, 20, 3)  # centre crop only
    t0 = time.monotonic()
    with pytest.raises(GcrError, match="stopped delivering: no new frame for 0.2 s"):
        cam.read()
    assert 0.15 < time.monotonic() - t0 < 3.0
    time.sleep(0.25)
    with pytest.raises(GcrError, match="stopped delivering"):
        cam.read(fresh=False)  # the newest frame is too old to pass as current
    cam.release.set()
    cam.close()


def test_missing_cameras_are_clear_errors(tmp_path):
    with pytest.raises(GcrError, match="camera index 57 not found.*ls /dev/video"):
        open_camera("opencv:57")
    with pytest.raises(GcrError, match="no such file"):
        open_camera(str(tmp_path / "missing.mp4"))
    with pytest.raises(GcrError, match="no such video file"):
        open_camera(f"file:{tmp_path / 'missing.mp4'}")
    bad = tmp_path / "bad.mp4"
    bad.write_bytes(b"not a video")
    with pytest.raises(GcrError, match="cannot decode"):
        open_camera(f"file:{bad}")
    with pytest.raises(GcrError, match="before start"):
        OpenCVCamera(0).read()


def test_realsense_without_the_sdk_names_the_install(monkeypatch):
    monkeypatch.setitem(sys.modules, "pyrealsense2", None)  # import fails as if not installed
    with pytest.raises(GcrError, match="pip install pyrealsense2"):
        open_camera("realsense:123")


def fake_realsense(serials, frame):
    """The few pyrealsense2 calls the driver makes, with one colour frame per wait."""
    rs = types.ModuleType("pyrealsense2")
    rs.camera_info = types.SimpleNamespace(serial_number="serial")
    rs.stream = types.SimpleNamespace(color="color")
    rs.format = types.SimpleNamespace(rgb8="rgb8")

    class Dev:
        def __init__(self, s):
            self.s = s

        def get_info(self, what):
            return self.s

    rs.context = lambda: types.SimpleNamespace(query_devices=lambda: [Dev(s) for s in serials])

    class Config:
        def enable_device(self, s):
            self.serial = s

        def enable_stream(self, *args):
            self.stream = args

    class Color:
        def __bool__(self):
            return True

        def get_data(self):
            time.sleep(0.01)
            return frame

    class Pipeline:
        def start(self, config):
            self.config = config

        def wait_for_frames(self, timeout_ms):
            return types.SimpleNamespace(get_color_frame=Color)

        def stop(self):
            pass

    rs.config, rs.pipeline = Config, Pipeline
    return rs


def test_realsense_driver_with_a_stand_in_sdk(monkeypatch):
    frame = np.zeros((48, 64, 3), np.uint8)
    frame[:, 8:56] = (10, 200, 30)
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_realsense(["A1", "B2"], frame))
    with pytest.raises(GcrError, match="serial 'C3' not found; connected: A1, B2"):
        open_camera("realsense:C3")
    cam = open_camera("realsense:B2", size=24)
    f = cam.read()
    assert cam.name == "realsense:B2" and f.image.shape == (24, 24, 3) and tuple(f.image[12, 12]) == (10, 200, 30)
    cam.close()
    monkeypatch.setitem(sys.modules, "pyrealsense2", fake_realsense([], frame))
    with pytest.raises(GcrError, match="no RealSense camera connected"):
        RealSenseCamera().start()


def test_square_resize_crops_the_centre():
    img = np.zeros((10, 30, 3), np.uint8)
    img[:, 10:20] = 255
    out = square_resize(img, None)
    assert out.shape == (10, 10, 3) and out.min() == 255
    assert square_resize(img, 5).shape == (5, 5, 3)
