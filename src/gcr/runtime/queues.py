"""Bounded queues that count and log every drop, and the counters every runtime component exposes.

SERL's queues drop silently when full; here a full queue is either backpressure (the producer
waits) or a counted, logged drop, so an overloaded learner shows up in the numbers.
"""

from __future__ import annotations

import collections
import logging
import queue
import threading
import time
from collections.abc import Callable, Iterable
from typing import Generic, TypeVar

__all__ = ["POLICIES", "BoundedQueue", "Counters", "RateLimitedLog"]

T = TypeVar("T")
POLICIES = ("block", "drop_oldest", "drop_newest")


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
    """A thread-safe FIFO of at most ``maxsize`` items with an explicit overflow ``policy``.

    * ``"block"``: :meth:`put` waits for space (backpressure); after ``timeout`` the item is
      dropped, counted and logged, and ``put`` returns False.
    * ``"drop_oldest"``: never blocks; the oldest item makes room (counted, logged). For
      producers that must not stall, e.g. the actor, where fresh data matters most.
    * ``"drop_newest"``: never blocks; the new item is dropped (counted, logged).

    Counters: ``put`` (accepted), ``got``, ``dropped``; :meth:`stats` adds depth and high-water mark.
    """

    def __init__(self, maxsize: int, *, name: str = "queue", policy: str = "block",
                 logger: logging.Logger | None = None, on_drop: Callable[[T], None] | None = None):
        if maxsize < 1:
            raise ValueError(f"maxsize must be >= 1, got {maxsize}")
        if policy not in POLICIES:
            raise ValueError(f"policy must be one of {POLICIES}, got {policy!r}")
        self.maxsize, self.name, self.policy, self.on_drop = maxsize, name, policy, on_drop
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

    def _drop(self, item: T, why: str) -> None:
        total = self.counters.inc("dropped")
        self._log("queue %r (maxsize %d, policy %s) dropped an item: %s; %d dropped so far",
                  self.name, self.maxsize, self.policy, why, total)
        if self.on_drop is not None:
            self.on_drop(item)

    def put(self, item: T, timeout: float | None = None) -> bool:
        """Enqueue ``item``; False if it was dropped (``drop_newest``, or ``block`` timing out)."""
        evicted = None
        with self._cond:
            if len(self._items) >= self.maxsize:
                if self.policy == "drop_oldest":
                    evicted = self._items.popleft()
                elif self.policy == "block":
                    self._cond.wait_for(lambda: len(self._items) < self.maxsize, timeout)
            rejected = len(self._items) >= self.maxsize
            if not rejected:
                self._items.append(item)
                self._high_water = max(self._high_water, len(self._items))
                self._cond.notify_all()
        if evicted is not None:
            self._drop(evicted, "full, evicted the oldest")
        if rejected:
            self._drop(item, "full" if self.policy == "drop_newest" else f"still full after {timeout} s")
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
