"""A transition stream that loses nothing across reconnects and restarts of the receiver.

Sender (e.g. the actor, a DEALER) and receiver (e.g. the learner, a ROUTER) number every item:
``(sender_id, epoch, seq)``, ``seq`` counting from 1 and ``epoch`` changing when the sender
process restarts. The sender keeps each item in a bounded outbox until the receiver
acknowledges it, cumulatively. The receiver delivers items in order, exactly once per
incarnation: duplicates (re-sends) are dropped and re-acknowledged, and an item after a gap is
dropped and "nacked" so the sender goes back to the first missing one (go-back-N).

The sender goes back to its oldest unacknowledged item when
* a connection is (re-)established (the ZeroMQ monitor reports a completed handshake),
* the receiver nacks a gap, or
* it heard nothing from the receiver for ``resend_after`` s (the receiver acks at least every
  ``ack_interval`` s while it knows the sender, so a live receiver never triggers this).

Across a receiver *restart* the guarantee is exactly-once if the receiver passes ``resume``:
what its previous incarnation had stored (``progress()`` saved with the data, e.g. with the
replay buffer). Acknowledge only after storing (``auto_ack=False`` + :meth:`ack`) and nothing is
lost either. Without ``resume`` it is at-least-once: items stored but not yet acknowledged
before the crash arrive again.

If the receiver is gone for so long that the outbox overflows, the sender drops its oldest item
(the actor must not stall; counted, logged, and counted again at the receiver as ``lost_by_sender``).
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import threading
import time
import uuid
from collections.abc import Iterable, Mapping
from typing import Any

import zmq

from gcr.errors import GcrError
from gcr.messaging.errors import MessageError, PeerTimeout
from gcr.messaging.io_component import IOComponent
from gcr.messaging.messages import decode, encode
from gcr.messaging.queues import BoundedQueue, Counters, RateLimitedLog
from gcr.messaging.transport import Transport

__all__ = ["Delivery", "ReliableReceiver", "ReliableSender"]

log = logging.getLogger(__name__)

DATA = "rel.data"
ACK = "rel.ack"
_NACK_EVERY_S = 0.5
_HWM = 256  # messages ZeroMQ queues on a connection (and so the size of a re-send burst)


@dataclasses.dataclass(frozen=True)
class Delivery:
    """One received item: ``(sender, epoch, seq)`` identifies it; ``kind``/``body``/``meta`` are the payload."""

    sender: str
    epoch: str
    seq: int
    kind: str
    body: Any
    meta: dict


class ReliableSender(IOComponent):
    """Streams items to a :class:`ReliableReceiver` at ``address``; :meth:`send` never blocks.

    ``sender_id`` must be unique among the receiver's live senders ("actor-0"). ``outbox_size``
    (items) and ``outbox_bytes`` bound the unacknowledged items kept for re-sending: 10,000
    transitions are half an hour of 5 Hz control, enough to ride out a learner restart.
    Thread-safe.
    """

    def __init__(
        self,
        address: str,
        *,
        sender_id: str,
        transport: Transport | None = None,
        outbox_size: int = 10_000,
        outbox_bytes: int = 1 << 30,
        resend_after: float = 3.0,
        peer: str = "receiver",
    ):
        super().__init__(f"sender-{sender_id}")
        self.address, self.sender_id, self.peer = address, sender_id, peer
        self.outbox_size, self.outbox_bytes = outbox_size, outbox_bytes
        self.resend_after = resend_after
        self.epoch = uuid.uuid4().hex[:12]
        self.transport = transport or Transport.default()
        self.counters = Counters(("queued", "sent", "resent", "acked", "dropped", "go_backs", "rejected", "errors"))
        self._cond = threading.Condition()
        self._outbox: collections.OrderedDict[int, tuple[list, int]] = (
            collections.OrderedDict()
        )  # seq → (frames, bytes)
        self._bytes = 0
        self._next_seq = 1
        self._next_send = 1
        self._acked = 0
        self._heard_at = time.monotonic()  # last ack/keepalive from the receiver, or (re)start of sending
        self._last_go_back = -float("inf")
        self._blocked = False
        self._drop_log = RateLimitedLog(log)
        self._reject_log = RateLimitedLog(log)
        sock = self.transport.socket(zmq.DEALER)
        sock.sndhwm = _HWM
        sock.immediate = True  # queue only on a live connection: a dead one's queue would be lost anyway
        self._watch = self._connect(sock, address, watch=True)
        self._register(sock, self._on_readable)
        self._register(self._watch.monitor, self._on_monitor, closer=self._watch.close)
        self._sockets.reverse()
        self._start()

    # -- any thread ---------------------------------------------------------------------------------
    def send(self, body: Any, *, kind: str = "transition", meta: Mapping | None = None, copy: bool = True) -> int:
        """Queue ``body`` for delivery; return its sequence number. A full outbox evicts its oldest item
        (counted, logged). ``copy=True`` copies arrays now (the caller may reuse its buffers)."""
        if self._stopping.is_set():
            raise GcrError(f"{self.name} is closed; create a new ReliableSender")
        frames = encode(kind, body, meta, copy=copy)
        size = sum(memoryview(f).nbytes for f in frames)
        dropped = []

        def full() -> bool:
            return bool(self._outbox) and (
                len(self._outbox) >= self.outbox_size or self._bytes + size > self.outbox_bytes
            )

        with self._cond:
            while full():
                old, (_, old_size) = self._outbox.popitem(last=False)
                self._bytes -= old_size
                self._next_send = max(self._next_send, old + 1)
                dropped.append(old)
            if not self._outbox:
                self._heard_at = time.monotonic()
            seq = self._next_seq
            self._next_seq += 1
            self._outbox[seq] = (frames, size)
            self._bytes += size
        if dropped:
            n = self.counters.inc("dropped", len(dropped))
            self._drop_log(
                "%s: outbox full (%d items / %d bytes max; %s at %s silent): dropped items %d..%d; %d dropped so far",
                self.name,
                self.outbox_size,
                self.outbox_bytes,
                self.peer,
                self.address,
                dropped[0],
                dropped[-1],
                n,
            )
        self.counters.inc("queued")
        self._wake()
        return seq

    def flush(self, timeout: float) -> None:
        """Wait until every queued item is acknowledged; :class:`PeerTimeout` after ``timeout`` s."""
        with self._cond:
            if self._cond.wait_for(lambda: not self._outbox, timeout):
                return
            n = len(self._outbox)
        raise PeerTimeout(
            f"{self.peer} at {self.address} did not acknowledge {n} items within {timeout:g} s "
            f"({self._why()}). Is it running and bound to that address?"
        )

    def resend_unacked(self) -> None:
        """Re-send every unacknowledged item now (the receiver drops what it already has).

        Not needed after reconnects, which are detected; for a caller that learns otherwise that
        the receiver lost data.
        """
        self._go_back(None, "re-send requested")
        self._wake()

    @property
    def unacked(self) -> int:
        with self._cond:
            return len(self._outbox)

    def stats(self) -> dict:
        with self._cond:
            unacked, acked, last, size = len(self._outbox), self._acked, self._heard_at, self._bytes
        return {
            **self.counters.snapshot(),
            "unacked": unacked,
            "unacked_bytes": size,
            "acked_seq": acked,
            "seconds_since_heard": time.monotonic() - last,
            "connected": self._watch.connected,
        }

    def _why(self) -> str:
        return self._watch.failure or ("connected" if self._watch.connected else "not connected")

    # -- I/O thread ---------------------------------------------------------------------------------
    def _go_back(self, to: int | None, why: str) -> None:
        with self._cond:
            first = next(iter(self._outbox), self._next_seq)
            target = first if to is None else max(first, to)
            if target >= self._next_send:
                return
            n = self._next_send - target
            self._next_send = target
            self._last_go_back = self._heard_at = time.monotonic()
        self.counters.inc("go_backs")
        self.counters.inc("resent", n)
        log.info("%s: %s; re-sending %d items from %d", self.name, why, n, target)

    def _on_monitor(self) -> None:
        # The first handshake opens the first connection: nothing can have been lost before it.
        if zmq.EVENT_HANDSHAKE_SUCCEEDED in self._watch.poll() and self._watch.handshakes > 1:
            self._go_back(None, f"reconnected to {self.peer} at {self.address}")

    def _on_readable(self) -> None:
        self._blocked = False  # POLLOUT may be what woke us; _service retries sending
        while True:
            try:
                frames = self._sock.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return
            try:
                msg = decode(frames, source=f"{self.peer} at {self.address}")
                if msg.kind != ACK or msg.meta.get("s") != self.sender_id:
                    raise MessageError(f"unexpected {msg.kind!r} message")
                if msg.meta.get("e") != self.epoch:
                    continue  # an ack for a previous incarnation of this sender
                acked, nack = int(msg.meta["a"]), msg.meta.get("n")
            except (MessageError, KeyError, TypeError, ValueError) as e:
                self.counters.inc("rejected")
                self._reject_log("%s: %s", self.name, e)
                continue
            with self._cond:
                self._heard_at = time.monotonic()
                n = 0
                while self._outbox and next(iter(self._outbox)) <= acked:
                    self._bytes -= self._outbox.popitem(last=False)[1][1]
                    n += 1
                self._acked = max(self._acked, acked)
                if n:
                    self._cond.notify_all()
            if n:
                self.counters.inc("acked", n)
            if nack is not None and time.monotonic() - self._last_go_back > _NACK_EVERY_S / 2:
                self._go_back(int(nack), f"{self.peer} is missing item {nack}")

    def _service(self, now: float) -> float | None:
        with self._cond:
            pending = bool(self._outbox)
            silent = now - self._heard_at
        if pending and silent > self.resend_after:
            self._go_back(None, f"no word from {self.peer} at {self.address} for {silent:.1f} s")
        while not self._blocked:
            with self._cond:
                while self._next_send < self._next_seq and self._next_send not in self._outbox:
                    self._next_send += 1  # acked or dropped meanwhile
                if self._next_send >= self._next_seq:
                    break
                seq, payload = self._next_send, self._outbox[self._next_send][0]
                base = next(iter(self._outbox))
            control = encode(DATA, None, {"s": self.sender_id, "e": self.epoch, "q": seq, "b": base})
            try:
                self._sock.send_multipart(control + payload, flags=zmq.NOBLOCK, copy=False)
            except zmq.Again:  # no connection or its queue is full: wait until the socket is writable
                self._blocked = True
                break
            with self._cond:
                if self._next_send == seq:
                    self._next_send = seq + 1
            self.counters.inc("sent")
        self._set_interest(self._sock, readable=True, writable=self._blocked)
        with self._cond:
            if not self._outbox:
                return None
            return max(0.0, self.resend_after - (now - self._heard_at)) + 0.01


@dataclasses.dataclass
class _Peer:
    epoch: str
    expected: int  # next seq to deliver
    acked: int  # highest seq acknowledged (by the application, or skipped as malformed)
    routing: bytes | None = None
    ack_sent: int = -1
    ack_sent_at: float = -float("inf")
    nack_sent: int = -1
    nack_sent_at: float = -float("inf")
    skipped: set = dataclasses.field(default_factory=set)


class ReliableReceiver(IOComponent):
    """Binds ``address`` and delivers every sender's items in order, each once.

    ``maxsize`` bounds the delivered-but-not-taken items; when it is full the receiver stops
    reading, so the senders' outboxes absorb the load (backpressure, nothing dropped).
    ``auto_ack=True`` acknowledges an item when :meth:`recv` returns it; with ``False`` call
    :meth:`ack` once the item is stored. ``resume``: ``{sender_id: (epoch, last_seq)}`` as
    returned by :meth:`progress` in a previous incarnation. Thread-safe.
    """

    def __init__(
        self,
        address: str,
        *,
        transport: Transport | None = None,
        name: str = "receiver",
        maxsize: int = 1000,
        auto_ack: bool = True,
        resume: Mapping[str, tuple[str, int]] | None = None,
        ack_interval: float = 1.0,
    ):
        super().__init__(name)
        self.auto_ack, self.ack_interval = auto_ack, ack_interval
        self.transport = transport or Transport.default()
        self.counters = Counters(
            (
                "delivered",
                "duplicates",
                "out_of_order",
                "lost_by_sender",
                "rejected",
                "acks_sent",
                "nacks_sent",
                "unroutable",
                "errors",
            )
        )
        self._queue: BoundedQueue[Delivery] = BoundedQueue(maxsize, name=f"{name} deliveries", logger=log)
        self._lock = threading.Lock()
        self._peers: dict[str, _Peer] = {s: _Peer(str(e), int(q) + 1, int(q)) for s, (e, q) in (resume or {}).items()}
        self._gated = False
        self._reject_log = RateLimitedLog(log)
        self._loss_log = RateLimitedLog(log)
        sock = self.transport.socket(zmq.ROUTER)
        sock.rcvhwm = _HWM
        sock.router_mandatory = True  # an ack to a vanished sender raises instead of vanishing silently
        self.address = self._bind(sock, address)
        self._register(sock, self._on_readable)
        self._start()

    # -- any thread ---------------------------------------------------------------------------------
    def recv(self, timeout: float | None = None) -> Delivery | None:
        """The next item, waiting up to ``timeout`` s (None: forever); None if nothing came."""
        items = self.recv_many(1, timeout)
        return items[0] if items else None

    def recv_many(self, max_items: int, timeout: float | None = 0.0) -> list[Delivery]:
        """Up to ``max_items`` items, waiting up to ``timeout`` s for the first one."""
        items = self._queue.get_many(max_items, timeout)
        if items:
            if self._gated:
                self._wake()
            if self.auto_ack:
                self.ack(items)
        return items

    def ack(self, items: Delivery | Iterable[Delivery]) -> None:
        """Acknowledge items (cumulatively: an item acknowledges its sender's earlier ones too)."""
        if isinstance(items, Delivery):
            items = (items,)
        changed = False
        with self._lock:
            for d in items:
                peer = self._peers.get(d.sender)
                if peer is not None and peer.epoch == d.epoch and d.seq > peer.acked:
                    peer.acked = d.seq
                    self._advance(peer)
                    changed = True
        if changed:
            self._wake()

    def progress(self) -> dict[str, tuple[str, int]]:
        """``{sender_id: (epoch, last acknowledged seq)}``: save it with the data, pass it as ``resume``."""
        with self._lock:
            return {s: (p.epoch, p.acked) for s, p in self._peers.items()}

    def stats(self) -> dict:
        return {**self.counters.snapshot(), "queue": self._queue.stats(), "senders": len(self._peers)}

    # -- I/O thread ---------------------------------------------------------------------------------
    @staticmethod
    def _advance(peer: _Peer) -> None:
        while peer.acked + 1 in peer.skipped:
            peer.skipped.discard(peer.acked + 1)
            peer.acked += 1

    def _send_ack(self, sender: str, peer: _Peer, now: float, nack: int | None = None) -> None:
        if peer.routing is None:
            return
        meta = {"s": sender, "e": peer.epoch, "a": peer.acked}
        if nack is not None:
            meta["n"] = nack
        try:
            self._sock.send_multipart([peer.routing, *encode(ACK, None, meta)], flags=zmq.NOBLOCK)
        except zmq.Again:
            return
        except zmq.ZMQError as e:
            if e.errno != zmq.EHOSTUNREACH:
                raise
            self.counters.inc("unroutable")  # that sender is gone; its next message brings a new route
            peer.routing = None
            return
        peer.ack_sent, peer.ack_sent_at = peer.acked, now
        self.counters.inc("acks_sent")
        if nack is not None:
            peer.nack_sent, peer.nack_sent_at = nack, now
            self.counters.inc("nacks_sent")

    def _on_readable(self) -> None:
        for _ in range(256):  # then let _service send acks
            if self._queue.full():
                return
            try:
                frames = self._sock.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return
            self._handle(frames[0].bytes, frames[1:])

    def _handle(self, routing: bytes, frames: list) -> None:
        try:
            control = decode(frames[:1], source=f"a sender to {self.name} on {self.address}")
            if control.kind != DATA:
                raise MessageError(f"unexpected {control.kind!r} message")
            sender, epoch = str(control.meta["s"]), str(control.meta["e"])
            seq, base = int(control.meta["q"]), int(control.meta["b"])
        except (MessageError, KeyError, TypeError, ValueError) as e:
            self.counters.inc("rejected")
            self._reject_log("%s: %s", self.name, e)
            return
        now = time.monotonic()
        with self._lock:
            peer = self._peers.get(sender)
            if peer is None or peer.epoch != epoch:
                if peer is not None:
                    log.info("%s: sender %r restarted (epoch %s -> %s)", self.name, sender, peer.epoch, epoch)
                peer = self._peers[sender] = _Peer(epoch, base, base - 1)
            peer.routing = routing
            if base > peer.expected:  # the sender no longer holds items we never delivered
                lost = base - peer.expected
                total = self.counters.inc("lost_by_sender", lost)
                self._loss_log(
                    "%s: sender %r no longer holds items %d..%d: evicted from its full outbox (see its "
                    "'dropped' counter) or acknowledged to an earlier incarnation of this receiver whose "
                    "progress was not passed as resume; %d such items so far",
                    self.name,
                    sender,
                    peer.expected,
                    base - 1,
                    total,
                )
                peer.expected = base
            if seq < peer.expected:
                self.counters.inc("duplicates")
                self._send_ack(sender, peer, now)
                return
            if seq > peer.expected:
                self.counters.inc("out_of_order")
                if peer.nack_sent != peer.expected or now - peer.nack_sent_at > _NACK_EVERY_S:
                    self._send_ack(sender, peer, now, nack=peer.expected)
                return
            peer.expected += 1
            try:
                payload = decode(frames[1:], source=f"sender {sender!r}")
            except MessageError as e:  # skip it for good: re-sending the same bytes cannot help
                self.counters.inc("rejected")
                self._reject_log("%s: item %d: %s", self.name, seq, e)
                peer.skipped.add(seq)
                self._advance(peer)
                return
        self._queue.put(Delivery(sender, epoch, seq, payload.kind, payload.body, payload.meta))
        self.counters.inc("delivered")

    def _service(self, now: float) -> float | None:
        self._gated = self._queue.full()
        self._set_interest(self._sock, readable=not self._gated)
        with self._lock:
            for sender, peer in self._peers.items():
                if peer.acked != peer.ack_sent or now - peer.ack_sent_at > self.ack_interval:
                    self._send_ack(sender, peer, now)
        return self.ack_interval / 2
