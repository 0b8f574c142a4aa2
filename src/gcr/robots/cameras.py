"""Cameras for a real robot: OpenCV (USB / V4L2 / files / streams), Intel RealSense, and video files.

Every camera has one interface, :meth:`Camera.read` -> :class:`Frame` (an RGB ``uint8`` HxWx3
image at the configured square size, its grab time and its index). A background thread grabs
continuously and keeps only the newest frame, so a control loop reads the present, not a
queue of old frames that grows while the policy thinks. Counters say what that costs:
``dropped`` frames were replaced before anyone read them (normal when the camera is faster
than the loop), ``stale`` reads returned a frame already returned (the loop is faster than the
camera). A camera that is not there fails when opened; one that stops delivering fails the
read after ``timeout_s`` with a GcrError that says so, never with an old frame passed as new.

Images are centre-cropped to a square, then resized (area interpolation) to ``size``: the
reward model and the simulators use square images.

``open_camera("opencv:0")``, ``open_camera("realsense:<serial>")``, ``open_camera("file:clip.mp4")``.
"""

from __future__ import annotations

import os
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from gcr.errors import GcrError

__all__ = ["Camera", "Frame", "OpenCVCamera", "RealSenseCamera", "VideoFileCamera", "open_camera", "square_resize"]

#: Returned by ``_grab`` at the end of a finite stream (a file).
_END = object()


@dataclass(frozen=True)
class Frame:
    image: np.ndarray  # (size, size, 3) uint8 RGB
    stamp: float  # time.monotonic() when grabbed
    index: int  # frames this camera delivered before this one


def square_resize(image: np.ndarray, size: int | None) -> np.ndarray:
    """Centre-crop to a square, then resize to ``size`` (None: crop only)."""
    h, w = image.shape[:2]
    side = min(h, w)
    y, x = (h - side) // 2, (w - side) // 2
    image = image[y : y + side, x : x + side]
    if size is not None and side != size:
        import cv2

        interp = cv2.INTER_AREA if side > size else cv2.INTER_LINEAR
        image = cv2.resize(image, (size, size), interpolation=interp)
    return np.ascontiguousarray(image)


class Camera:
    """Base class: subclasses open the device in ``_open``, return one RGB frame per ``_grab``.

    ``_grab`` returns an image, None for a failed grab (retried; counted in ``grab_failures``),
    or ``_END`` at the end of a finite stream.
    """

    #: Seconds between frames of a file played at its own rate (0: as fast as it decodes).
    _period = 0.0
    _next = 0.0

    def _pace(self) -> None:
        """Play a file at its frame rate; a reader that falls behind skips the wait, never catches up."""
        if self._period:
            wait = self._next - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            self._next = max(self._next + self._period, time.monotonic() - self._period)

    def __init__(self, name: str, size: int | None = 128, timeout_s: float = 2.0):
        if size is not None and size < 1:
            raise GcrError(f"camera {name}: size must be a positive number of pixels, got {size}")
        self.name, self.size, self.timeout_s = name, size, float(timeout_s)
        self.counters = {"delivered": 0, "dropped": 0, "stale": 0, "grab_failures": 0}
        self._cond = threading.Condition()
        self._latest: Frame | None = None
        self._last_read = -1
        self._ended = False
        self._error: BaseException | None = None
        self._closing = threading.Event()
        self._thread: threading.Thread | None = None

    # --- for subclasses -------------------------------------------------------------------------
    def _open(self) -> None:
        raise NotImplementedError

    def _grab(self):
        raise NotImplementedError

    def _release(self) -> None:
        pass

    # --- lifecycle ------------------------------------------------------------------------------
    def start(self, wait_first: bool = True) -> Camera:
        """Open the device and start grabbing; by default wait for the first frame (a missing camera fails here)."""
        self._open()
        self._thread = threading.Thread(target=self._loop, name=f"gcr-camera-{self.name}", daemon=True)
        self._thread.start()
        if wait_first:
            try:
                self.read(fresh=True)
            except BaseException:
                self.close()
                raise
            self._last_read = -1  # the first frame is still new to the caller
        return self

    def _loop(self) -> None:
        while not self._closing.is_set():
            try:
                image = self._grab()
            except BaseException as e:  # noqa: BLE001 - reported by read()
                with self._cond:
                    self._error = e
                    self._cond.notify_all()
                return
            if image is _END:
                with self._cond:
                    self._ended = True
                    self._cond.notify_all()
                return
            if image is None:
                self.counters["grab_failures"] += 1
                time.sleep(0.005)
                continue
            if image.ndim == 2:
                image = np.repeat(image[..., None], 3, axis=2)
            frame = Frame(
                square_resize(np.asarray(image, np.uint8), self.size), time.monotonic(), self.counters["delivered"]
            )
            with self._cond:
                if self._latest is not None and self._latest.index > self._last_read:
                    self.counters["dropped"] += 1
                self._latest = frame
                self.counters["delivered"] += 1
                self._cond.notify_all()

    def read(self, fresh: bool = True, timeout_s: float | None = None) -> Frame:
        """The newest frame. ``fresh``: wait (at most ``timeout_s``) for one not returned before;
        otherwise return the newest at once (counted ``stale`` when already returned), failing only
        when it is older than ``timeout_s``."""
        timeout = self.timeout_s if timeout_s is None else timeout_s
        if self._thread is None:
            raise GcrError(f"camera {self.name}: read() before start(); call camera.start() (or use open_camera)")
        deadline = time.monotonic() + timeout
        with self._cond:
            while True:
                f = self._latest
                if f is not None and f.index > self._last_read:
                    break
                if f is not None and not fresh:
                    if time.monotonic() - f.stamp > timeout:
                        self._raise_stopped(timeout)
                    self.counters["stale"] += 1
                    break
                if self._error is not None:
                    raise GcrError(
                        f"camera {self.name} failed: {self._error}; check its connection and open it again"
                    ) from self._error
                if self._ended:
                    raise GcrError(
                        f"camera {self.name}: the stream ended after {self.counters['delivered']} "
                        "frames (end of the video file; pass loop=True to replay it)"
                    )
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    self._raise_stopped(timeout)
                self._cond.wait(remaining)
            self._last_read = f.index
            return f

    def _raise_stopped(self, timeout: float) -> None:
        raise GcrError(
            f"camera {self.name} stopped delivering: no new frame for {timeout:g} s "
            f"({self.counters['delivered']} delivered, {self.counters['grab_failures']} failed grabs); "
            "check the cable and USB bandwidth (one camera per USB controller at high resolution), "
            "or raise timeout_s"
        )

    def close(self) -> None:
        self._closing.set()
        if self._thread is not None:
            self._thread.join(max(1.0, self.timeout_s))
            self._thread = None
        self._release()

    def __enter__(self) -> Camera:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class OpenCVCamera(Camera):
    """``cv2.VideoCapture``: a device index (``/dev/videoN``), a device path, a file or a stream URL.

    ``width``/``height``/``fps`` ask the device for a mode (it may pick the nearest). A file is
    paced at its own frame rate when ``realtime`` (as a camera would deliver it) and ends there.
    """

    def __init__(
        self,
        source: int | str = 0,
        size: int | None = 128,
        timeout_s: float = 2.0,
        width: int | None = None,
        height: int | None = None,
        fps: float | None = None,
        realtime: bool = True,
    ):
        super().__init__(f"opencv:{source}", size, timeout_s)
        if isinstance(source, str) and source.isdigit():
            source = int(source)
        self.source, self.width, self.height, self.fps, self.realtime = source, width, height, fps, realtime
        self.is_file = isinstance(source, str) and "://" not in source
        self._cap = None
        self._period = 0.0
        self._next = 0.0

    def _open(self) -> None:
        import cv2

        if self.is_file and not os.path.exists(self.source) and not self.source.startswith("/dev/"):
            raise GcrError(f"camera {self.name}: no such file {self.source!r}; check the path")
        cap = cv2.VideoCapture(self.source)
        if not cap.isOpened():
            cap.release()
            if isinstance(self.source, int):
                raise GcrError(
                    f"camera index {self.source} not found (no /dev/video{self.source} that OpenCV can "
                    "open): list cameras with `ls /dev/video*` or `v4l2-ctl --list-devices`, check "
                    "that your user is in the video group, and pass the right index"
                )
            raise GcrError(
                f"camera {self.name}: OpenCV cannot open {self.source!r} (missing device, unsupported "
                "codec or unreachable stream)"
            )
        for prop, value in (
            (cv2.CAP_PROP_FRAME_WIDTH, self.width),
            (cv2.CAP_PROP_FRAME_HEIGHT, self.height),
            (cv2.CAP_PROP_FPS, self.fps),
        ):
            if value:
                cap.set(prop, value)
        if self.is_file and self.realtime:
            file_fps = cap.get(cv2.CAP_PROP_FPS) or 30.0
            self._period = 1.0 / (self.fps or file_fps)
        self._cap = cap
        self._next = time.monotonic()

    def _grab(self):
        import cv2

        self._pace()
        ok, bgr = self._cap.read()
        if not ok:
            return _END if self.is_file else None
        return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)

    def _release(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None


class VideoFileCamera(Camera):
    """A video file decoded with PyAV, played at its own frame rate: a camera for replays and tests."""

    def __init__(
        self,
        path: str | os.PathLike,
        size: int | None = 128,
        timeout_s: float = 2.0,
        realtime: bool = True,
        loop: bool = False,
    ):
        super().__init__(f"file:{path}", size, timeout_s)
        self.path, self.realtime, self.loop = Path(path), realtime, loop
        self._container = None
        self._frames = None
        self._period = 0.0
        self._next = 0.0

    def _open(self) -> None:
        if not self.path.is_file():
            raise GcrError(f"camera {self.name}: no such video file {str(self.path)!r}; check the path")
        import av

        try:
            self._container = av.open(str(self.path))
            stream = self._container.streams.video[0]
        except (av.error.FFmpegError, IndexError) as e:
            raise GcrError(f"camera {self.name}: cannot decode {self.path} as a video ({e})") from e
        rate = float(stream.average_rate or stream.guessed_rate or 30)
        self._period = 1.0 / rate if self.realtime else 0.0
        self._frames = self._container.decode(stream)
        self._next = time.monotonic()

    def _grab(self):
        self._pace()
        frame = next(self._frames, None)
        if frame is None:
            if not self.loop:
                return _END
            self._release()
            self._open()
            frame = next(self._frames, None)
            if frame is None:
                return _END
        return frame.to_ndarray(format="rgb24")

    def _release(self) -> None:
        if self._container is not None:
            self._container.close()
            self._container = None


def _realsense():
    try:
        import pyrealsense2 as rs
    except ImportError as e:
        raise GcrError(
            "RealSense cameras need Intel's pyrealsense2: pip install pyrealsense2 (Linux x86_64, "
            "Windows; other platforms build librealsense from source)"
        ) from e
    return rs


class RealSenseCamera(Camera):
    """An Intel RealSense colour stream (``pyrealsense2``, imported only when a RealSense is opened)."""

    def __init__(
        self,
        serial: str | None = None,
        size: int | None = 128,
        timeout_s: float = 2.0,
        width: int = 640,
        height: int = 480,
        fps: int = 30,
    ):
        super().__init__(f"realsense:{serial or 'first'}", size, timeout_s)
        self.serial, self.width, self.height, self.fps = serial, width, height, fps
        self._pipeline = None

    def _open(self) -> None:
        rs = _realsense()
        serials = [d.get_info(rs.camera_info.serial_number) for d in rs.context().query_devices()]
        if not serials:
            raise GcrError(
                "no RealSense camera connected: plug it into a USB 3 port and check it in "
                "`rs-enumerate-devices` (librealsense's udev rules must be installed)"
            )
        serial = self.serial or serials[0]
        if serial not in serials:
            raise GcrError(f"RealSense serial {serial!r} not found; connected: {', '.join(serials)}")
        config = rs.config()
        config.enable_device(serial)
        config.enable_stream(rs.stream.color, self.width, self.height, rs.format.rgb8, self.fps)
        pipeline = rs.pipeline()
        try:
            pipeline.start(config)
        except RuntimeError as e:
            raise GcrError(
                f"RealSense {serial}: cannot start {self.width}x{self.height} colour at {self.fps} fps "
                f"({e}); pick a mode `rs-enumerate-devices` lists"
            ) from e
        self._pipeline = pipeline
        self.name = f"realsense:{serial}"

    def _grab(self):
        try:
            frames = self._pipeline.wait_for_frames(int(1000 * self.timeout_s))
        except RuntimeError:  # librealsense's timeout: retried, and read() reports the stall
            return None
        color = frames.get_color_frame()
        if not color:
            return None
        return np.asanyarray(color.get_data()).copy()

    def _release(self) -> None:
        if self._pipeline is not None:
            try:
                self._pipeline.stop()
            finally:
                self._pipeline = None


def open_camera(spec: str | int, start: bool = True, **options) -> Camera:
    """``opencv:<index|path|url>``, ``realsense[:<serial>]`` or ``file:<video>``; a bare index or path
    means OpenCV. ``options`` go to the camera class (``size``, ``timeout_s``, ...)."""
    text = str(spec)
    kind, sep, rest = text.partition(":")
    if not sep or kind not in ("opencv", "realsense", "file"):
        kind, rest = "opencv", text
    if kind == "opencv":
        cam: Camera = OpenCVCamera(rest, **options)
    elif kind == "realsense":
        cam = RealSenseCamera(rest or None, **options)
    else:
        cam = VideoFileCamera(rest, **options)
    return cam.start() if start else cam
