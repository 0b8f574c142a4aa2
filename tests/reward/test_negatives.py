import threading

import numpy as np
import pytest

from gcr.errors import GcrError
from gcr.reward.negatives import NegativeBuffer, tail_indices


def _frames(values, shape=(4, 4, 3)):
    return np.stack([np.full(shape, v, np.uint8) for v in values])


def test_tail_is_the_last_five_percent():
    assert tail_indices(100).tolist() == list(range(95, 100))
    assert tail_indices(10).tolist() == [9]
    assert tail_indices(1).tolist() == [0]
    assert tail_indices(40, alpha=0.5).tolist() == list(range(20, 40))


def test_only_failed_episodes_add_and_oldest_go_first():
    buf = NegativeBuffer(capacity=6, frame_shape=(4, 4, 3), alpha=0.5)
    assert buf.add_episode(_frames(range(10)), success=True) == 0
    assert buf.add_episode(_frames(range(10)), success=False) == 5  # frames 5..9
    assert buf.add_episode(_frames(range(100, 104)), success=False) == 2  # 102, 103
    assert [int(f[0, 0, 0]) for f in buf.ordered()] == [6, 7, 8, 9, 102, 103]
    assert len(buf) == 6 and buf.total_added == 7
    buf.add_frames(_frames(range(200, 220)))  # more than capacity: the newest six
    assert [int(f[0, 0, 0]) for f in buf.ordered()] == list(range(214, 220))


def test_sample_and_bad_input():
    buf = NegativeBuffer(capacity=4, frame_shape=(4, 4, 3))
    with pytest.raises(GcrError, match="empty"):
        buf.sample(2, np.random.default_rng(0))
    buf.add_frames(_frames([1, 2]))
    s = buf.sample(50, np.random.default_rng(0))
    assert s.shape == (50, 4, 4, 3) and set(np.unique(s)) == {1, 2}
    with pytest.raises(GcrError, match="uint8"):
        buf.add_frames(np.zeros((1, 5, 5, 3), np.uint8))


def test_save_and_restore(tmp_path):
    buf = NegativeBuffer(capacity=5, frame_shape=(4, 4, 3), alpha=0.9)
    buf.add_frames(_frames(range(8)))
    buf.save(tmp_path / "neg.safetensors")
    back = NegativeBuffer.load(tmp_path / "neg.safetensors")
    np.testing.assert_array_equal(back.ordered(), buf.ordered())
    assert (back.capacity, back.alpha, back.total_added) == (5, 0.9, 8)
    (tmp_path / "bad.safetensors").write_bytes(b"not a file")
    with pytest.raises(GcrError, match="bad.safetensors"):
        NegativeBuffer.load(tmp_path / "bad.safetensors")


def test_concurrent_adds_and_samples_lose_nothing():
    buf = NegativeBuffer(capacity=10_000, frame_shape=(2, 2, 3))
    errors = []

    def writer(k):
        for _i in range(100):
            buf.add_frames(_frames([k] * 10, shape=(2, 2, 3)))

    def reader():
        rng = np.random.default_rng(0)
        try:
            for _ in range(200):
                if len(buf):
                    buf.sample(8, rng)
        except Exception as e:  # noqa: BLE001 - surfaced below
            errors.append(e)

    threads = [threading.Thread(target=writer, args=(k,)) for k in range(4)] + [threading.Thread(target=reader)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and len(buf) == 4000 and buf.total_added == 4000
    counts = np.bincount(buf.ordered()[:, 0, 0, 0], minlength=4)
    assert counts.tolist() == [1000] * 4
