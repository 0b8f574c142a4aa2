"""Heartbeats: each role beats to a monitor, which reports a peer dead after N missed beats.

An exit code only tells that a process ended; a role hung in a CUDA call or a dead network
link only shows as silence. Every role runs a :class:`HeartbeatSender` (PUSH) to the
:class:`HeartbeatMonitor` (PULL, bound by the supervising process). A beat carries the role's
name, pid, incarnation (changes on restart), interval and an optional status dict (counters),
so the monitor also sees queue depths and drop counts of every role in one place.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import os
import threading
import time
import uuid
from collections.abc import Callable
from typing import Any

import zmq

from gcr.messaging.errors import MessageError, PeerTimeout
from gcr.messaging.io_component import IOComponent
from gcr.messaging.messages import decode, encode
from gcr.messaging.queues import Counters, RateLimitedLog
from gcr.messaging.transport import Transport

__all__ = ["HeartbeatMonitor", "HeartbeatSender", "PeerEvent", "PeerState"]

log = logging.getLogger(__name__)

BEAT = "heartbeat"


class HeartbeatSender(IOComponent):
    """Beats every ``interval`` s to the monitor at ``address`` from its own thread.

    ``status``, if given, is called on that thread before each beat and must return a small
    encodable dict (e.g. counters). Beats are never queued: when the monitor is unreachable
    they are skipped (counter ``unsent``), since a stale beat would claim liveness.
    """

    def __init__(
        self,
        address: str,
        name: str,
        *,
        interval: float = 1.0,
        transport: Transport | None = None,
        status: Callable[[], dict] | None = None,
        incarnation: str | None = None,
    ):
        super().__init__(f"heartbeat-{name}")
        self.address, self.role, self.interval, self.status = address, name, interval, status
        self.incarnation = incarnation or uuid.uuid4().hex[:12]
        self.transport = transport or Transport.default()
        self.counters = Counters(("sent", "unsent", "status_errors", "errors"))
        self._seq = 0
        self._created_at, self._sent_at = time.monotonic(), None
        self._next = time.monotonic()
        sock = self.transport.socket(zmq.PUSH)
        sock.sndhwm = 1
        sock.immediate = True
        self._connect(sock, address)
        self._register(sock, None)
        self._start()

    def _service(self, now: float) -> float | None:
        if now >= self._next:
            self._next = max(self._next + self.interval, now)
            status = None
            if self.status is not None:
                try:
                    status = self.status()
                except Exception as e:  # noqa: BLE001 - a broken status callback must not stop the beats
                    self.counters.inc("status_errors")
                    status = {"status_error": f"{type(e).__name__}: {e}"}
            self._seq += 1
            meta = {
                "name": self.role,
                "pid": os.getpid(),
                "incarnation": self.incarnation,
                "interval": self.interval,
                "seq": self._seq,
            }
            try:
                frames = encode(BEAT, status, meta)
            except MessageError as e:
                self.counters.inc("status_errors")
                frames = encode(BEAT, {"status_error": str(e)}, meta)
            try:
                self._sock.send_multipart(frames, flags=zmq.NOBLOCK)
                self.counters.inc("sent")
                self._sent_at = now
            except zmq.Again:
                self.counters.inc("unsent")
        return max(0.0, self._next - time.monotonic())

    @property
    def reached(self) -> bool:
        """Whether a beat has ever left for the monitor."""
        return self._sent_at is not None

    def unreachable_s(self) -> float:
        """Seconds since a beat last left for the monitor (since this sender began, before the first): a
        monitor whose process ended takes its connection with it, and beats are never queued, so this grows
        from that moment."""
        sent_at = self._sent_at
        return max(0.0, time.monotonic() - (self._created_at if sent_at is None else sent_at))


@dataclasses.dataclass
class PeerState:
    """What the monitor knows about one role; ``last_seen`` is this host's monotonic clock."""

    name: str
    alive: bool
    pid: int
    incarnation: str
    interval: float
    last_seen: float
    beats: int = 0
    deaths: int = 0
    rejoins: int = 0
    restarts: int = 0
    status: Any = None

    @property
    def silent_s(self) -> float:
        return time.monotonic() - self.last_seen


@dataclasses.dataclass(frozen=True)
class PeerEvent:
    """``event``: "joined" (first beat), "dead" (missed beats), "rejoined" (beats again after
    being dead), "restarted" (a new incarnation while still counted alive)."""

    name: str
    event: str
    time: float
    peer: PeerState


class HeartbeatMonitor(IOComponent):
    """Binds ``address``, tracks every role that beats to it, and reports deaths and rejoins.

    A peer is dead when it missed ``missed`` of its own announced intervals. ``on_event`` is
    called on the monitor's thread (keep it short, e.g. log or set a flag); events are also kept
    for :meth:`events`. Thread-safe.
    """

    def __init__(
        self,
        address: str,
        *,
        missed: int = 3,
        transport: Transport | None = None,
        on_event: Callable[[PeerEvent], None] | None = None,
        name: str = "heartbeat-monitor",
        keep_events: int = 1000,
    ):
        super().__init__(name)
        self.missed, self.on_event = missed, on_event
        self.transport = transport or Transport.default()
        self.counters = Counters(("beats", "rejected", "errors"))
        self._cond = threading.Condition()
        self._peers: dict[str, PeerState] = {}
        self._events: collections.deque[PeerEvent] = collections.deque(maxlen=keep_events)
        self._reject_log = RateLimitedLog(log)
        sock = self.transport.socket(zmq.PULL)
        self.address = self._bind(sock, address)
        self._register(sock, self._on_beat)
        self._start()

    def _emit(self, name: str, event: str, peer: PeerState) -> None:
        ev = PeerEvent(name, event, time.time(), dataclasses.replace(peer))
        self._events.append(ev)
        self._cond.notify_all()
        level = logging.WARNING if event == "dead" else logging.INFO
        log.log(level, "%s: role %r %s (pid %d, incarnation %s)", self.name, name, event, peer.pid, peer.incarnation)
        if self.on_event is not None:
            try:
                self.on_event(ev)
            except Exception:  # noqa: BLE001
                log.exception("%s: on_event callback failed", self.name)

    def _on_beat(self) -> None:
        for frames in self._incoming():
            try:
                msg = decode(frames, source=f"a role beating to {self.address}")
                if msg.kind != BEAT:
                    raise MessageError(f"unexpected {msg.kind!r} message")
                m = msg.meta
                name, pid, inc, interval = str(m["name"]), int(m["pid"]), str(m["incarnation"]), float(m["interval"])
            except (MessageError, KeyError, TypeError, ValueError) as e:
                self.counters.inc("rejected")
                self._reject_log("%s: %s", self.name, e)
                continue
            self.counters.inc("beats")
            now = time.monotonic()
            with self._cond:
                peer = self._peers.get(name)
                if peer is None:
                    peer = self._peers[name] = PeerState(name, True, pid, inc, interval, now, status=msg.body)
                    event = "joined"
                else:
                    event = None
                    if not peer.alive:
                        peer.rejoins += 1
                        event = "rejoined"
                    elif inc != peer.incarnation:
                        event = "restarted"
                    if inc != peer.incarnation:
                        peer.restarts += 1
                    peer.alive, peer.pid, peer.incarnation, peer.interval = True, pid, inc, interval
                    peer.last_seen, peer.status = now, msg.body
                peer.beats += 1
                if event:
                    self._emit(name, event, peer)

    def _service(self, now: float) -> float | None:
        wait = None
        with self._cond:
            for name, peer in self._peers.items():
                if not peer.alive:
                    continue
                deadline = peer.last_seen + self.missed * peer.interval
                if now >= deadline:
                    peer.alive = False
                    peer.deaths += 1
                    self._emit(name, "dead", peer)
                else:
                    wait = deadline - now if wait is None else min(wait, deadline - now)
        return wait

    def peers(self) -> dict[str, PeerState]:
        """A snapshot of every role seen so far."""
        with self._cond:
            return {n: dataclasses.replace(p) for n, p in self._peers.items()}

    def is_alive(self, name: str) -> bool:
        with self._cond:
            peer = self._peers.get(name)
            return peer is not None and peer.alive

    def events(self) -> list[PeerEvent]:
        """The events recorded so far (oldest first), without removing them."""
        with self._cond:
            return list(self._events)

    def wait_for(self, name: str, *, alive: bool = True, timeout: float = 10.0) -> PeerState:
        """Block until role ``name`` is alive (or dead); :class:`PeerTimeout` after ``timeout`` s."""

        def ready() -> bool:
            peer = self._peers.get(name)
            return (peer is not None and peer.alive) if alive else (peer is not None and not peer.alive)

        with self._cond:
            if self._cond.wait_for(ready, timeout):
                return dataclasses.replace(self._peers[name])
        state = "beating" if alive else "silent"
        raise PeerTimeout(f"role {name!r} was not {state} on {self.address} within {timeout:g} s")
