"""Latest-value broadcast (actor weights, reward checkpoints) with a version counter.

A subscriber wants the newest version, not every version: a slow one skips intermediate
versions (counted) instead of queueing them. Plain PUB/SUB loses everything published before a
subscriber connects, so the publisher is an XPUB that re-sends its latest value whenever a
subscription arrives: a late or reconnecting subscriber gets the current weights at once.
Every update carries ``(epoch, version)``; ``epoch`` changes when the publisher restarts, so a
receiver can tell an old version from a restarted counter.
"""

from __future__ import annotations

import dataclasses
import logging
import threading
import time
import uuid
from typing import Any

import zmq

from gcr.errors import GcrError
from gcr.messaging.errors import MessageError, PeerTimeout
from gcr.messaging.io_component import IOComponent
from gcr.messaging.messages import decode, encode
from gcr.messaging.queues import Counters, RateLimitedLog
from gcr.messaging.transport import Transport

__all__ = ["Publisher", "Subscriber", "Update"]

log = logging.getLogger(__name__)


@dataclasses.dataclass(frozen=True)
class Update:
    """One received version. ``sent_at`` is the publisher's wall clock; ``received_at`` is monotonic here."""

    topic: str
    version: int
    epoch: str
    kind: str
    body: Any
    sent_at: float
    received_at: float

    @property
    def age_s(self) -> float:
        """Seconds since this update arrived (clock-skew free, unlike ``sent_at``)."""
        return time.monotonic() - self.received_at


class Publisher(IOComponent):
    """Binds ``address`` and broadcasts the latest value of ``topic``; :meth:`publish` never blocks.

    The publisher keeps only the latest encoded value, for late subscribers. ZeroMQ drops a
    message for a subscriber whose queue (``hwm`` messages) is full; for latest-value data that
    is the intent, and the subscriber sees it as a version gap (its ``skipped`` counter). So that
    a dropped *newest* value does not leave a subscriber on an old one until the next publish (a
    reward checkpoint may be the last for minutes), each version is sent once more ``resend_s``
    later; subscribers ignore the copy they already have (``ignored_old``). Thread-safe.
    """

    def __init__(
        self,
        address: str,
        topic: str,
        *,
        transport: Transport | None = None,
        name: str | None = None,
        hwm: int = 4,
        resend_s: float = 1.0,
    ):
        super().__init__(name or f"publisher-{topic}")
        self.resend_s = resend_s
        self._resend_at: float | None = None
        self.topic = topic
        self.transport = transport or Transport.default()
        self.epoch = uuid.uuid4().hex[:12]
        self.counters = Counters(("published", "sent", "subscriptions", "errors"))
        self.version = 0
        self._lock = threading.Lock()
        self._latest: list | None = None
        self._dirty = False
        sock = self.transport.socket(zmq.XPUB)
        sock.sndhwm = hwm
        sock.xpub_verbose = True  # every new subscriber's subscription reaches us, not only the first
        self.address = self._bind(sock, address)
        self._register(sock, self._on_subscription)
        self._start()

    def publish(self, body: Any, *, version: int | None = None, kind: str = "update", copy: bool = True) -> int:
        """Broadcast ``body`` as the next version (or ``version``, which must grow); return the version.

        The arrays are copied now (``copy=True``), so the caller may keep training in place.
        A learner can pass its step count as ``version`` so subscribers know how old weights are.
        """
        if self._stopping.is_set():
            raise GcrError(f"{self.name} is closed; create a new Publisher")
        with self._lock:
            version = self.version + 1 if version is None else int(version)
            if version <= self.version:
                raise ValueError(f"version must grow: {version} after {self.version}")
            frames = encode(
                kind,
                body,
                {"topic": self.topic, "version": version, "epoch": self.epoch, "time": time.time()},
                copy=copy,
            )
            self._latest = [self.topic.encode(), *frames]
            self.version = version
            self._dirty = True
        self.counters.inc("published")
        self._wake()
        return version

    def _on_subscription(self) -> None:
        while True:
            try:
                event = self._sock.recv(zmq.NOBLOCK)
            except zmq.Again:
                return
            if event[:1] == b"\x01" and self.topic.encode().startswith(event[1:]):
                self.counters.inc("subscriptions")
                with self._lock:
                    self._dirty = self._latest is not None

    def _service(self, now: float) -> float | None:
        with self._lock:
            frames = None
            if self._dirty:
                frames, self._dirty, self._resend_at = self._latest, False, now + self.resend_s
            elif self._resend_at is not None and now >= self._resend_at:
                frames, self._resend_at = self._latest, None  # the one re-send of this version
            resend_at = self._resend_at
        if frames is not None:
            self._sock.send_multipart(frames, flags=zmq.NOBLOCK, copy=False)  # XPUB drops, never blocks
            self.counters.inc("sent")
        return None if resend_at is None else max(0.0, resend_at - now)


class Subscriber(IOComponent):
    """Connects to a :class:`Publisher` and keeps the newest update of ``topic``.

    :meth:`poll_latest` (non-blocking, for the actor's loop) and :meth:`wait` (blocking with a
    timeout, e.g. for the first weights) each return an update at most once. Counters:
    ``received``, ``skipped`` (versions never handed out), ``ignored_old`` (re-sends and
    older versions), ``rejected`` (malformed). Thread-safe.
    """

    def __init__(
        self,
        address: str,
        topic: str,
        *,
        transport: Transport | None = None,
        name: str | None = None,
        hwm: int = 4,
        peer: str | None = None,
    ):
        super().__init__(name or f"subscriber-{topic}")
        self.address, self.topic = address, topic
        self.peer = peer or f"publisher of {topic!r}"
        self.transport = transport or Transport.default()
        self.counters = Counters(("received", "skipped", "ignored_old", "rejected", "errors"))
        self._cond = threading.Condition()
        self._latest: Update | None = None
        self._taken: Update | None = None
        self._reject_log = RateLimitedLog(log)
        sock = self.transport.socket(zmq.SUB)
        sock.rcvhwm = hwm
        sock.setsockopt(zmq.SUBSCRIBE, topic.encode())
        self._watch = self._connect(sock, address, watch=True)
        self._register(sock, self._on_update)
        self._register(self._watch.monitor, self._watch.poll, closer=self._watch.close)
        self._sockets.reverse()  # close the monitor before its socket
        self._start()

    def _on_update(self) -> None:
        for frames in self._incoming():
            if frames[0].bytes != self.topic.encode():
                continue  # a longer topic with our topic as prefix
            try:
                msg = decode(frames[1:], source=f"{self.peer} at {self.address}")
                version, epoch, sent_at = int(msg.meta["version"]), str(msg.meta["epoch"]), float(msg.meta["time"])
            except (MessageError, KeyError, TypeError, ValueError) as e:
                self.counters.inc("rejected")
                self._reject_log("%s: %s", self.name, e)
                continue
            with self._cond:
                current = self._latest
                if current is not None and current.epoch == epoch and version <= current.version:
                    self.counters.inc("ignored_old")
                    continue
                if current is not None and current.epoch != epoch:
                    log.info("%s: %s restarted (epoch %s -> %s)", self.name, self.peer, current.epoch, epoch)
                self._latest = Update(self.topic, version, epoch, msg.kind, msg.body, sent_at, time.monotonic())
                self.counters.inc("received")
                self._cond.notify_all()

    def _take(self) -> Update | None:
        latest, taken = self._latest, self._taken
        if latest is None or latest is taken:
            return None
        if taken is not None and taken.epoch == latest.epoch:
            self.counters.inc("skipped", max(0, latest.version - taken.version - 1))
        self._taken = latest
        return latest

    def poll_latest(self) -> Update | None:
        """The newest update if it has not been returned yet, else None. Never blocks."""
        with self._cond:
            return self._take()

    def latest(self) -> Update | None:
        """The newest update received so far (returned or not)."""
        with self._cond:
            return self._latest

    def wait(self, timeout: float) -> Update:
        """Block until there is an update not yet returned; :class:`PeerTimeout` after ``timeout`` s."""
        with self._cond:
            if self._cond.wait_for(lambda: self._latest is not None and self._latest is not self._taken, timeout):
                return self._take()
        why = self._watch.failure or (
            "connected, but nothing was published" if self._watch.connected else "no connection could be established"
        )
        raise PeerTimeout(
            f"no {self.topic!r} update from the {self.peer} at {self.address} within {timeout:g} s "
            f"({why}). Check that the publishing process is running and bound to that address."
        )
