"""Bounded queues: a full queue pushes back, and a put that gives up is counted — never silent."""

import queue
import threading
import time

import pytest

from gcr.messaging import BoundedQueue, Counters


def test_block_is_backpressure_with_a_deadline():
    q = BoundedQueue(1)
    q.put(1)
    t0 = time.monotonic()
    assert not q.put(2, timeout=0.1)  # still full: counted as a drop, not silent
    assert time.monotonic() - t0 >= 0.09 and q.counters["dropped"] == 1
    threading.Timer(0.05, q.get).start()
    assert q.put(3, timeout=2.0)  # the consumer made room
    assert q.get(timeout=1.0) == 3
    with pytest.raises(queue.Empty):
        q.get(timeout=0.01)


def test_bad_arguments():
    with pytest.raises(ValueError):
        BoundedQueue(0)


def test_counters_are_thread_safe():
    c = Counters(["n"])
    threads = [threading.Thread(target=lambda: [c.inc("n") for _ in range(10_000)]) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert c.snapshot() == {"n": 40_000}
