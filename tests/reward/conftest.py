import numpy as np
import pytest

from gcr.reward.sampling import Video


def square_video(
    T: int,
    start: float,
    end: float,
    size: int = 32,
    embodiment: str = "panda",
    success: bool = True,
    color=(255, 60, 60),
) -> Video:
    """A bright square sliding from x=start to x=end (fractions of the width) over a dark floor."""
    frames = np.full((T, size, size, 3), 30, np.uint8)
    for t in range(T):
        x = int((start + (end - start) * t / max(T - 1, 1)) * (size - 8))
        frames[t, size // 2 - 4 : size // 2 + 4, x : x + 8] = color
    return Video(frames, success, embodiment)


@pytest.fixture
def toy_videos():
    rng = np.random.default_rng(0)
    good = [square_video(int(rng.integers(18, 26)), rng.uniform(0, 0.1), rng.uniform(0.9, 1.0)) for _ in range(6)]
    # Near-misses travel as far but end high up the frame: close to the goal in pixels, not in task terms.
    bad = []
    for _ in range(4):
        v = square_video(20, 0.0, 0.95, success=False)
        v.frames[-4:] = np.roll(v.frames[-4:], -10, axis=1)
        bad.append(v)
    return good, bad
