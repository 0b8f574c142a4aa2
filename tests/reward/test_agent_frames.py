"""The agent-frame buffer of the baselines: whole episodes, pairs never across episodes, saved and restored."""

import numpy as np
import pytest

from gcr.errors import GcrError
from gcr.reward.agent_frames import AgentFrameBuffer


def _episode(start, n):
    return np.stack([np.full((4, 4, 3), v, np.uint8) for v in range(start, start + n)])


def test_pairs_are_consecutive_frames_of_one_episode_even_after_wrapping(tmp_path):
    buf = AgentFrameBuffer(capacity=7, frame_shape=(4, 4, 3))
    with pytest.raises(GcrError, match="agent-frame buffer is empty"):
        buf.sample(1, np.random.default_rng(0))
    buf.add_episode(_episode(0, 4), success=True)  # successes count too: the agent's state distribution
    buf.add_episode(_episode(100, 3))
    buf.add_episode(_episode(200, 3))  # wraps: frames 0..2 are overwritten
    assert len(buf) == 7 and buf.total_added == 10
    assert sorted(int(f[0, 0, 0]) for f in buf.ordered()) == [3, 100, 101, 102, 200, 201, 202]
    assert buf.num_pairs() == 4  # (100,101) (101,102) (200,201) (201,202); frame 3 has no successor left
    s, s1 = buf.sample_pairs(400, np.random.default_rng(0))
    pairs = {(int(a[0, 0, 0]), int(b[0, 0, 0])) for a, b in zip(s, s1)}
    assert pairs == {(100, 101), (101, 102), (200, 201), (201, 202)}
    buf.save(tmp_path / "af.safetensors")
    again = AgentFrameBuffer.load(tmp_path / "af.safetensors")
    assert again.num_pairs() == 4 and again.total_added == 10
    s, s1 = again.sample_pairs(400, np.random.default_rng(1))
    assert {(int(a[0, 0, 0]), int(b[0, 0, 0])) for a, b in zip(s, s1)} == pairs


def test_lone_frames_give_no_pairs():
    buf = AgentFrameBuffer(capacity=10, frame_shape=(4, 4, 3))
    buf.add_frames(_episode(0, 5))
    assert buf.num_pairs() == 0
    with pytest.raises(GcrError, match="consecutive"):
        buf.sample_pairs(2, np.random.default_rng(0))
