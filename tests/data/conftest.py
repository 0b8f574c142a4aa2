"""Small synthetic episodes and videos: a coloured square moving over a plain background."""

from __future__ import annotations

import numpy as np
import pytest

from gcr.data.episode import Episode


def moving_square(n: int, h: int = 24, w: int = 32, color=(255, 40, 40), seed: int = 0) -> np.ndarray:
    frames = np.empty((n, h, w, 3), np.uint8)
    frames[:] = np.array([30, 60, 90], np.uint8) + seed * 7 % 50
    side = max(h // 3, 2)
    for i in range(n):
        x = (i * 2) % (w - side)
        frames[i, h // 3 : h // 3 + side, x : x + side] = color
    return frames


def make_episode(
    steps: int = 6,
    passive: bool = False,
    success: bool = True,
    kind: str = "expert",
    embodiment: str = "panda",
    seed: int = 0,
    cams=("front", "wrist"),
    h: int = 24,
    w: int = 32,
) -> Episode:
    rng = np.random.default_rng(seed)
    n = steps if passive else steps + 1
    images = {c: moving_square(n, h, w, color=(255, 40 * i, 40), seed=seed) for i, c in enumerate(cams)}
    if passive:
        return Episode(
            images=images,
            task="push",
            embodiment=embodiment,
            kind="video",
            success=success,
            control_hz=15.0,
            meta={"source_file": f"clip_{seed}.mp4"},
        )
    return Episode(
        images=images,
        task="push",
        embodiment=embodiment,
        kind=kind,
        success=success,
        proprio=rng.normal(size=(n, 7)).astype(np.float32),
        privileged=rng.normal(size=(n, 4)).astype(np.float32),
        actions=rng.uniform(-1, 1, size=(steps, 4)).astype(np.float32),
        rewards=rng.uniform(size=steps).astype(np.float32),
        step_success=(np.arange(steps) == steps - 1).astype(np.uint8) if success else np.zeros(steps, np.uint8),
        control_hz=20.0,
        meta={"seed": seed, "options": {"noise": 0.1, "levels": [1, 2]}},
    )


@pytest.fixture(name="moving_square")
def moving_square_fixture():
    return moving_square


@pytest.fixture(name="make_episode")
def make_episode_fixture():
    return make_episode


@pytest.fixture
def episodes() -> list[Episode]:
    """Two episodes with actions (one failed) and one passive video."""
    return [
        make_episode(6, seed=0),
        make_episode(4, success=False, kind="near_miss", seed=1, embodiment="ur5"),
        make_episode(9, passive=True, seed=2, embodiment="human"),
    ]
