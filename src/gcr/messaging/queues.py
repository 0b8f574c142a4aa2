"""A bounded queue that pushes back, and the counters every runtime component exposes.

SERL's queues drop silently when full; here a full queue is backpressure (the producer waits),
and a put that gives up is a counted, logged drop, so an overloaded learner shows up in the numbers.
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from collections.abc import Iterable
from typing import Generic, TypeVar

__all__ = ["BoundedQueue", "Counters", "RateLimitedLog"]

T = TypeVar("T")


class Counters:
    """Named integer counters, safe to bump from any thread; :meth:`snapshot` for stats/heartbeats."""

    def __init__(self, names: Iterable[str] = ()):
        self._values: dict[str, int] = dict.fromkeys(names, 0)
        self._lock = threading.Lock()

    def inc(self, name: str, n: int = 1) -> int:
        with self._lock:
            value = self._values.get(name, 0) + n
            self._values[name] = value
            return value

    def __getitem__(self, name: str) -> int:
        with self._lock:
            return self._values.get(name, 0)

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._values)


class RateLimitedLog:
    """Warn on the first event and then at most every ``every_s`` seconds, with the running total.

    A queue overflowing at 1 kHz must not flood the log, yet must never go unreported.
    """

    def __init__(self, logger: logging.Logger, every_s: float = 5.0, level: int = logging.WARNING):
        self.logger, self.every_s, self.level = logger, every_s, level
        self._last = -float("inf")
        self._suppressed = 0
        self._lock = threading.Lock()

    def __call__(self, msg: str, *args) -> None:
        now = time.monotonic()
        with self._lock:
            if now - self._last < self.every_s:
                self._suppressed += 1
                return
            suppressed, self._suppressed, self._last = self._suppressed, 0, now
        if suppressed:
            msg += f" ({suppressed} similar events not logged since the last warning)"
        self.logger.log(self.level, msg, *args)


class BoundedQueue(Generic[T]):
    """A thread-safe FIFO of at most ``maxsize`` items: :meth:`put` waits for space (backpressure);
    after ``timeout`` the item is dropped, counted and logged, and ``put`` returns False.

    Counters: ``put`` (accepted), ``got``, ``dropped``; :meth:`stats` adds depth and high-water mark.
    """

    def __init__(self, maxsize: int, *, name: str = "queue", logger: logging.Logger | None = None):
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        self.maxsize, self.name = maxsize, name
        self.counters = Counters(("put", "got", "dropped"))
        self._items: collections.deque[T] = collections.deque()
        self._high_water = 0
        self._cond = threading.Condition()
        self._log = RateLimitedLog(logger or logging.getLogger(__name__))

    def __len__(self) -> int:
        with self._cond:
            return len(self._items)

    def full(self) -> bool:
        with self._cond:
            return len(self._items) >= self.maxsize

    def put(self, item: T, timeout: float | None = None) -> bool:
        """Enqueue ``item``, waiting up to ``timeout`` s (None: forever) for space; False if it was dropped."""
        with self._cond:
            added = self._cond.wait_for(lambda: len(self._items) < self.maxsize, timeout)
            if added:
                self._items.append(item)
                self._high_water = max(self._high_water, len(self._items))
                self._cond.notify_all()
        if not added:
            total = self.counters.inc("dropped")
            self._log(
                "queue %r (maxsize %d) dropped an item: still full after %s s; %d dropped so far",
                self.name,
                self.maxsize,
                timeout,
                total,
            )
            return False
        self.counters.inc("put")
        return True

    def get(self, timeout: float | None = None) -> T:
        """The oldest item; waits up to ``timeout`` (None: forever), then raises :class:`queue.Empty`."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._items, timeout):
                raise queue.Empty
            item = self._items.popleft()
            self._cond.notify_all()
        self.counters.inc("got")
        return item

    def get_many(self, max_items: int, timeout: float | None = 0.0) -> list[T]:
        """Up to ``max_items`` items, waiting up to ``timeout`` for the first; [] if none came."""
        with self._cond:
            if not self._cond.wait_for(lambda: self._items, timeout):
                return []
            items = [self._items.popleft() for _ in range(min(max_items, len(self._items)))]
            self._cond.notify_all()
        self.counters.inc("got", len(items))
        return items

    def stats(self) -> dict[str, int]:
        with self._cond:
            depth, high = len(self._items), self._high_water
        return {**self.counters.snapshot(), "depth": depth, "high_water": high, "maxsize": self.maxsize}
