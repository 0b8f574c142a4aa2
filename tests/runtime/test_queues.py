"""Bounded queues: a full queue either pushes back or drops — never silently."""

import logging
import queue
import threading
import time

import pytest

from gcr.runtime import BoundedQueue, Counters


def test_drop_oldest_counts_and_logs_every_drop(caplog):
    dropped = []
    q = BoundedQueue(3, name="transitions", policy="drop_oldest", on_drop=dropped.append)
    with caplog.at_level(logging.WARNING):
        assert all(q.put(i) for i in range(10))  # never blocks, never refuses
    assert q.get_many(10) == [7, 8, 9]
    assert dropped == list(range(7))
    stats = q.stats()
    assert stats["dropped"] == 7 and stats["put"] == 10 and stats["got"] == 3 and stats["high_water"] == 3
    warnings = [r.getMessage() for r in caplog.records if r.levelno == logging.WARNING]
    assert len(warnings) == 1 and "'transitions'" in warnings[0] and "dropped" in warnings[0]  # rate-limited


def test_drop_newest_refuses_and_counts():
    q = BoundedQueue(2, policy="drop_newest")
    assert q.put("a") and q.put("b")
    assert not q.put("c")
    assert q.counters["dropped"] == 1 and q.get() == "a"


def test_block_is_backpressure_with_a_deadline():
    q = BoundedQueue(1, policy="block")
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
    with pytest.raises(ValueError):
        BoundedQueue(1, policy="lossy")


def test_counters_are_thread_safe():
    c = Counters(["n"])
    threads = [threading.Thread(target=lambda: [c.inc("n") for _ in range(10_000)]) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert c.snapshot() == {"n": 40_000}
