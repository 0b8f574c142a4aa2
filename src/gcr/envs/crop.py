"""A camera cropped to the workspace, then resized: the per-camera crop SERL and HIL-SERL configure.

At the 48–84 px a CPU can afford, a whole front view spends most of its pixels on floor, sky and
the arm's upper links; pick_cube's cube is about 4 px wide at 128 px and under 2 px at 48. A crop
around where the object moves gives the reward model (and a pixel agent) those pixels back.

A crop is ``(top, left, height, width)`` in pixels of the frame the camera renders
(``EnvConfig.render_size``, or a real camera's capture size); the cropped window is then resized
to ``image_size`` × ``image_size`` (area averaging), so a non-square crop is stretched.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from gcr.errors import GcrError

Crop = tuple[int, int, int, int]


def as_crop(camera: str, value: Sequence[int]) -> Crop:
    """``value`` (4 numbers, or "top,left,height,width") as a tuple of ints, or a GcrError naming the camera."""
    if isinstance(value, str):
        value = [v for v in value.replace("[", "").replace("]", "").split(",") if v.strip()]
    try:
        crop = tuple(int(v) for v in value)
        exact = all(float(v) == int(v) for v in value)
    except (TypeError, ValueError):
        crop, exact = (), False
    if len(crop) != 4 or not exact:
        raise GcrError(
            f"crop for camera {camera!r} must be 4 whole pixel counts [top, left, height, width], got {value!r}"
        )
    return crop  # type: ignore[return-value]


def normalise_crops(crops: Mapping[str, Sequence[int]] | Sequence | None) -> tuple[tuple[str, Crop], ...]:
    """A {camera: crop} mapping (or pairs) as sorted (camera, crop) pairs: hashable, for a frozen config."""
    if not crops:
        return ()
    items = crops.items() if isinstance(crops, Mapping) else crops
    try:
        pairs = {str(cam): as_crop(str(cam), c) for cam, c in items}
    except (TypeError, ValueError) as e:
        raise GcrError(f"crops must map a camera name to [top, left, height, width], got {crops!r}") from e
    return tuple(sorted(pairs.items()))


def check_crop(camera: str, crop: Crop, frame_size: int) -> None:
    """Refuse a crop that is empty or runs outside the ``frame_size`` × ``frame_size`` rendered frame."""
    top, left, height, width = crop
    where = f"crop {list(crop)} (top, left, height, width) of camera {camera!r}"
    size = f"the {frame_size}x{frame_size} frame the camera renders (env render_size {frame_size})"
    if height < 1 or width < 1:
        raise GcrError(f"{where} is empty: height and width must be at least 1 pixel")
    if top < 0 or left < 0:
        raise GcrError(f"{where} starts outside {size}: top and left must be >= 0")
    if top + height > frame_size or left + width > frame_size:
        raise GcrError(
            f"{where} runs outside {size}: top + height = {top + height}, left + width = {left + width}, "
            f"each must be <= {frame_size}; shrink the crop or raise render_size"
        )


def crop_and_resize(frame: np.ndarray, crop: Crop | None, size: int) -> np.ndarray:
    """The crop of an (H, W, 3) uint8 frame, resized to (size, size, 3); no crop: the frame resized."""
    if crop is not None:
        top, left, height, width = crop
        frame = frame[top : top + height, left : left + width]
    if frame.shape[0] == size and frame.shape[1] == size:
        return np.ascontiguousarray(frame)
    shrink = frame.shape[0] >= size and frame.shape[1] >= size
    return cv2.resize(frame, (size, size), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)
