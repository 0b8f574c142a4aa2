"""One reliability mechanism: the receiver pulls a stream from the sender's own log on disk.

The sender (the actor) writes every item to an append-only log on its own host
(:class:`ItemLog`) before anything goes on the wire, and serves the log on request. The receiver
(the learner, the reward learner) asks each sender for the items after the last one it has, a
window of ``credit`` items at a time (credit-based flow control, the ZeroMQ guide's file
transfer pattern), and asks again from its first missing item when an answer is overdue. It
delivers items in order; its owner saves with each checkpoint how far into each sender's log
the checkpoint goes and passes that back as ``resume``. So:

* a receiver killed at any moment resumes from its checkpoint and pulls the rest again: nothing
  is lost, nothing is stored twice, and it needs no write-ahead log of its own;
* a sender killed at any moment restarts on the same log and serves what it had written;
* a lost, late or repeated message costs a re-ask: the receiver drops what it did not ask for.

The sender deletes a log segment once the receiver's checkpoint holds all of it (``keep`` in
its asks). A log that was replaced (deleted, or another machine's) has another id: the receiver
starts on it at its first item and says that the old log's rest is out of reach.

Wire (DEALER sender → ROUTER receiver; frames by :func:`gcr.messaging.messages.encode`, no pickle):
``log.head`` {sender, log, head, first} · ``log.ask`` {log, from, n, have, keep} · ``log.item``
{sender, log, seq, epoch} + the item's own frames.
"""

from __future__ import annotations

import array
import contextlib
import dataclasses
import fcntl
import logging
import os
import struct
import threading
import time
import uuid
import zlib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import msgpack
import zmq

from gcr.errors import GcrError
from gcr.messaging.errors import MessageError, PeerTimeout
from gcr.messaging.io_component import IOComponent
from gcr.messaging.messages import decode, encode
from gcr.messaging.queues import BoundedQueue, Counters, RateLimitedLog
from gcr.messaging.transport import Transport

__all__ = ["Delivery", "ItemLog", "LogReceiver", "LogSender"]

log = logging.getLogger(__name__)

HEAD, ASK, ITEM = "log.head", "log.ask", "log.item"
_REC = struct.Struct("<IIQ")  # payload length, crc32 of the payload, sequence number
_HWM = 256


class ItemLog:
    """Numbered items in segment files ``<first seq>.log`` under ``directory``; one writer process.

    A record is ``[u32 length][u32 crc32][u64 seq]`` and a msgpack ``[epoch, frames]``. A torn
    last record (the writer died mid-write) fails its length or checksum and is cut off on open
    (counted as ``torn``). Durable against a crash of the writer once :meth:`append` returns, and
    against a power cut within ``fsync_s``. Thread-safe (one appender, any readers)."""

    def __init__(self, directory: str | os.PathLike, *, fsync_s: float = 2.0, segment_bytes: int = 64 << 20):
        self.directory = Path(directory)
        self.directory.mkdir(parents=True, exist_ok=True)
        self.fsync_s, self.segment_bytes = fsync_s, segment_bytes
        self._lock = threading.Lock()
        self._owner = os.open(self.directory / "LOCK", os.O_RDWR | os.O_CREAT, 0o600)
        try:  # one writer: the lock goes with its process, kill -9 included
            fcntl.flock(self._owner, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self._owner)
            raise GcrError(
                f"another process is writing the log {self.directory} (an actor of this run that is still "
                "running?); stop it, or give this one another run folder"
            ) from None
        id_file = self.directory / "LOG_ID"
        if not id_file.exists():
            tmp = id_file.with_suffix(".tmp")
            tmp.write_text(uuid.uuid4().hex[:12])
            os.replace(tmp, id_file)
        self.id = id_file.read_text().strip()
        self.torn = 0
        self._segments: dict[int, array.array] = {}  # first seq → byte offsets of its records
        self._readers: dict[int, int] = {}
        found = sorted(int(p.stem) for p in self.directory.glob("*.log") if p.stem.isdigit())
        for first in found:
            self._segments[first] = self._scan(first, last=first == found[-1])
        self.head = max((f + len(o) - 1 for f, o in self._segments.items()), default=0)
        self._fd: int | None = None
        self._size = 0
        self._synced = time.monotonic()

    @property
    def first(self) -> int:
        """The oldest item still held (``head + 1`` when none is)."""
        with self._lock:
            return min((f for f, o in self._segments.items() if len(o)), default=self.head + 1)

    def _path(self, first: int) -> Path:
        return self.directory / f"{first:012d}.log"

    def _scan(self, first: int, last: bool) -> array.array:
        path, offsets, pos = self._path(first), array.array("q"), 0
        data = path.read_bytes()
        while pos + _REC.size <= len(data):
            length, crc, seq = _REC.unpack_from(data, pos)
            end = pos + _REC.size + length
            if end > len(data) or zlib.crc32(data[pos + _REC.size : end]) != crc or seq != first + len(offsets):
                break
            offsets.append(pos)
            pos = end
        if pos != len(data):
            if not last:
                raise GcrError(
                    f"{path}: a damaged record at byte {pos} in the middle of the log; move the folder "
                    f"{self.directory} aside to start a new log (the receiver then says what it could not read)"
                )
            log.warning(
                "%s: cutting off a torn last record (%d bytes; the writer died mid-write)", path, len(data) - pos
            )
            os.truncate(path, pos)
            self.torn += 1
        return offsets

    def append(self, frames: list, epoch: str) -> int:
        """Write one item (its encoded frames); returns its sequence number."""
        payload = msgpack.packb([epoch, [bytes(memoryview(f)) for f in frames]], use_bin_type=True)
        with self._lock:
            seq = self.head + 1
            if self._fd is None or self._size >= self.segment_bytes:
                self._new_segment(seq)
            data = _REC.pack(len(payload), zlib.crc32(payload), seq) + payload
            view = memoryview(data)
            while view:
                view = view[os.write(self._fd, view) :]
            self._segments[max(self._segments)].append(self._size)
            self._size += len(data)
            self.head = seq
            if time.monotonic() - self._synced >= self.fsync_s:
                os.fsync(self._fd)
                self._synced = time.monotonic()
        return seq

    def _new_segment(self, seq: int) -> None:
        last = max(self._segments, default=None)
        # The first append of an incarnation goes on in the segment that the last one left.
        reopen = self._fd is None and last is not None and last + len(self._segments[last]) == seq
        if self._fd is not None:
            os.fsync(self._fd)
            os.close(self._fd)
        first = last if reopen else seq
        if not reopen:
            self._segments[first] = array.array("q")
        self._fd = os.open(self._path(first), os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o600)
        self._size = os.fstat(self._fd).st_size

    def read(self, seq: int) -> tuple[str, list[bytes]] | None:
        """``(epoch, frames)`` of item ``seq``, or None when the log no longer (or not yet) holds it."""
        with self._lock:
            first = max((f for f in self._segments if f <= seq), default=None)
            if first is None or seq - first >= len(self._segments[first]):
                return None
            offsets = self._segments[first]
            start = offsets[seq - first]
            fd = self._readers.get(first)
            if fd is None:
                fd = self._readers[first] = os.open(self._path(first), os.O_RDONLY)
        head = os.pread(fd, _REC.size, start)
        length, crc, _ = _REC.unpack(head)
        payload = os.pread(fd, length, start + _REC.size)
        if zlib.crc32(payload) != crc:
            raise GcrError(f"{self._path(first)}: item {seq} no longer passes its checksum (a damaged disk?)")
        epoch, frames = msgpack.unpackb(payload, raw=False)
        return epoch, frames

    def keep_from(self, seq: int) -> int:
        """Delete the segments whose items all come before ``seq``; returns how many were deleted."""
        with self._lock:
            current = max(self._segments, default=None)
            gone = [f for f, o in self._segments.items() if f != current and f + len(o) <= seq]
            for f in gone:
                del self._segments[f]
                fd = self._readers.pop(f, None)
                if fd is not None:
                    os.close(fd)
                self._path(f).unlink(missing_ok=True)
        return len(gone)

    def close(self) -> None:
        with self._lock:
            if self._fd is not None:
                os.fsync(self._fd)
                os.close(self._fd)
                self._fd = None
            for fd in self._readers.values():
                os.close(fd)
            self._readers.clear()
            if self._owner is not None:
                os.close(self._owner)  # and so the lock goes
                self._owner = None


class LogSender(IOComponent):
    """Logs every item to ``directory`` (:class:`ItemLog`) and serves it to a :class:`LogReceiver` at ``address``.

    :meth:`send` never waits for the network. ``sender_id`` must be unique among the receiver's
    senders ("actor"). ``epoch`` names this incarnation; every item keeps the epoch it was logged
    in. Thread-safe."""

    def __init__(
        self,
        address: str,
        directory: str | os.PathLike,
        *,
        sender_id: str,
        transport: Transport | None = None,
        peer: str = "receiver",
        fsync_s: float = 2.0,
        announce_s: float = 1.0,
        segment_bytes: int = 64 << 20,
    ):
        super().__init__(f"sender-{sender_id}")
        self.address, self.sender_id, self.peer, self.announce_s = address, sender_id, peer, announce_s
        self.epoch = uuid.uuid4().hex[:12]
        self.log = ItemLog(directory, fsync_s=fsync_s, segment_bytes=segment_bytes)
        self.transport = transport or Transport.default()
        self.counters = Counters(("queued", "sent", "asks", "resent", "pruned", "rejected", "errors"))
        self._cond = threading.Condition()
        self._have = 0  # the receiver's last word: it holds every item up to this one
        self._heard_at: float | None = None
        self._serve = [1, 0]  # next item to send, last one asked for
        self._sent_max = 0
        self._announced = (-1, -float("inf"))
        self._reject_log = RateLimitedLog(log)
        sock = self.transport.socket(zmq.DEALER)
        sock.sndhwm = _HWM
        sock.immediate = True
        self._watch = self._connect(sock, address, watch=True)
        self._register(sock, self._on_readable)
        self._register(self._watch.monitor, self._on_monitor, closer=self._watch.close)
        self._sockets.reverse()
        self._start()

    # -- any thread ---------------------------------------------------------------------------------
    def send(self, body: Any, *, kind: str = "transition", meta: Mapping | None = None, copy: bool = True) -> int:
        """Log ``body`` and let the receiver know; returns its sequence number."""
        if self._stopping.is_set():
            raise GcrError(f"{self.name} is closed; create a new LogSender")
        seq = self.log.append(encode(kind, body, meta, copy=copy), self.epoch)
        self.counters.inc("queued")
        self._wake()
        return seq

    @property
    def unacked(self) -> int:
        """Items logged that the receiver has not said it holds."""
        with self._cond:
            return max(0, self.log.head - self._have)

    def flush(self, timeout: float) -> None:
        """Wait until the receiver holds every item logged; :class:`PeerTimeout` after ``timeout`` s
        (nothing is lost then: the log keeps them for the next incarnation to serve)."""
        with self._cond:
            if self._cond.wait_for(lambda: self._have >= self.log.head, timeout):
                return
            n = self.log.head - self._have
        raise PeerTimeout(
            f"{self.peer} at {self.address} has not taken {n} items within {timeout:g} s ({self._why()}); they stay "
            f"in {self.log.directory} for the next start to serve"
        )

    def stats(self) -> dict:
        with self._cond:
            have, heard = self._have, self._heard_at
        return {
            **self.counters.snapshot(),
            "head": self.log.head,
            "unacked": max(0, self.log.head - have),
            "acked_seq": have,
            "dropped": self.log.torn,
            "seconds_since_heard": -1.0 if heard is None else time.monotonic() - heard,
            "connected": self._watch.connected,
        }

    def _why(self) -> str:
        return self._watch.failure or ("connected" if self._watch.connected else "not connected")

    def close(self, timeout: float = 5.0) -> None:
        super().close(timeout)
        self.log.close()

    # -- I/O thread ---------------------------------------------------------------------------------
    def _on_monitor(self) -> None:
        if zmq.EVENT_HANDSHAKE_SUCCEEDED in self._watch.poll():
            self._announced = (-1, -float("inf"))  # a (new) receiver: tell it the head at once

    def _on_readable(self) -> None:
        for frames in self._incoming():
            try:
                msg = decode(frames, source=f"{self.peer} at {self.address}")
                if msg.kind != ASK or msg.meta.get("l") != self.log.id:
                    raise MessageError(f"unexpected {msg.kind!r} message for log {msg.meta.get('l')!r}")
                start, n = int(msg.meta["f"]), int(msg.meta["n"])
                have, keep = int(msg.meta["h"]), int(msg.meta["k"])
            except (MessageError, KeyError, TypeError, ValueError) as e:
                self.counters.inc("rejected")
                self._reject_log("%s: %s", self.name, e)
                continue
            with self._cond:
                self._have, self._heard_at = have, time.monotonic()
                self._cond.notify_all()
            if n > 0:
                self.counters.inc("asks")
                nxt, until = self._serve
                if not (start == until + 1 and nxt <= start):  # not a window that extends the one being served
                    self._serve[0] = start
                self._serve[1] = start + n - 1
            if keep > 1:
                self.counters.inc("pruned", self.log.keep_from(keep))

    def _service(self, now: float) -> float | None:
        head = self.log.head
        if head != self._announced[0] or now - self._announced[1] >= self.announce_s:
            control = encode(HEAD, None, {"s": self.sender_id, "l": self.log.id, "h": head, "f": self.log.first})
            with contextlib.suppress(zmq.Again):  # no connection yet, or its queue is full: the next pass tells it
                self._sock.send_multipart(control, flags=zmq.NOBLOCK)
                self._announced = (head, now)
        blocked = False
        while self._serve[0] <= min(self._serve[1], head):
            seq = self._serve[0]
            item = self.log.read(seq)
            if item is None:  # pruned or not there: the receiver learns the range from the head
                self._serve[0] = max(seq + 1, self.log.first)
                continue
            epoch, payload = item
            control = encode(ITEM, None, {"s": self.sender_id, "l": self.log.id, "q": seq, "e": epoch})
            try:
                self._sock.send_multipart(control + payload, flags=zmq.NOBLOCK, copy=False)
            except zmq.Again:
                blocked = True
                break
            self._serve[0] = seq + 1
            self.counters.inc("resent" if seq <= self._sent_max else "sent")
            self._sent_max = max(self._sent_max, seq)
        self._set_interest(self._sock, readable=True, writable=blocked)
        return max(0.0, self.announce_s - (now - self._announced[1])) + 0.005


@dataclasses.dataclass(frozen=True)
class Delivery:
    """One received item: ``(sender, log, seq)`` identifies it, ``epoch`` the sender incarnation that logged it."""

    sender: str
    epoch: str
    seq: int
    kind: str
    body: Any
    meta: dict
    log: str = ""


@dataclasses.dataclass
class _Peer:
    sender: str
    log: str | None  # the log id asked from
    next: int  # the next item to deliver
    routing: bytes | None = None
    head: int = 0
    asked: int = -1  # the last item asked for (set to next - 1 on creation)
    progress_at: float = 0.0  # when an asked-for item last came, or the first was asked for
    told: tuple = ()

    def __post_init__(self):
        self.asked = max(self.asked, self.next - 1)


class LogReceiver(IOComponent):
    """Binds ``address`` and pulls every sender's log, delivering its items in order, each once.

    ``maxsize`` bounds the items delivered but not taken; asks never exceed the room left
    (backpressure: the senders' logs hold the rest). ``resume``: ``{sender: (log id, last seq
    stored)}`` as saved with the owner's checkpoint. :meth:`keep` says what a checkpoint holds, so
    that the senders may delete it. ``reask_s``: ask again from the first missing item when an
    asked-for one is this late. Thread-safe."""

    def __init__(
        self,
        address: str,
        *,
        transport: Transport | None = None,
        name: str = "receiver",
        maxsize: int = 1000,
        credit: int = 256,
        resume: Mapping[str, tuple[str, int]] | None = None,
        reask_s: float = 1.0,
    ):
        super().__init__(name)
        self.credit, self.reask_s = credit, reask_s
        self.transport = transport or Transport.default()
        self.counters = Counters(
            (
                "delivered",
                "duplicates",
                "out_of_order",
                "deferred",
                "lost_by_sender",
                "rejected",
                "asks",
                "reasks",
                "errors",
            )
        )
        self._queue: BoundedQueue[Delivery] = BoundedQueue(maxsize, name=f"{name} deliveries", logger=log)
        self._lock = threading.Lock()
        self._peers = {s: _Peer(s, str(lg), int(q) + 1) for s, (lg, q) in (resume or {}).items()}
        self._keep: dict[str, tuple[str, int]] = {s: (str(lg), int(q)) for s, (lg, q) in (resume or {}).items()}
        self._reject_log = RateLimitedLog(log)
        sock = self.transport.socket(zmq.ROUTER)
        sock.rcvhwm = _HWM * 4
        sock.router_mandatory = True
        self.address = self._bind(sock, address)
        self._register(sock, self._on_readable)
        self._start()

    # -- any thread ---------------------------------------------------------------------------------
    def recv(self, timeout: float | None = None) -> Delivery | None:
        items = self.recv_many(1, timeout)
        return items[0] if items else None

    def recv_many(self, max_items: int, timeout: float | None = 0.0) -> list[Delivery]:
        """Up to ``max_items`` items, waiting up to ``timeout`` s for the first one."""
        items = self._queue.get_many(max_items, timeout)
        if items:
            self._wake()  # room for another ask
        return items

    def keep(self, progress: Mapping[str, tuple[str, int]]) -> None:
        """A checkpoint now holds ``{sender: (log id, last seq)}``: the senders may delete what comes before."""
        with self._lock:
            self._keep.update({s: (str(lg), int(q)) for s, (lg, q) in progress.items()})
        self._wake()

    def stats(self) -> dict:
        return {**self.counters.snapshot(), "queue": self._queue.stats(), "senders": len(self._peers)}

    # -- I/O thread ---------------------------------------------------------------------------------
    def _on_readable(self) -> None:
        for frames in self._incoming(512):
            try:
                control = decode(frames[1:2], source=f"a sender to {self.name} on {self.address}")
                meta = control.meta
                sender, log_id = str(meta["s"]), str(meta["l"])
                if control.kind == HEAD:
                    self._on_head(frames[0].bytes, sender, log_id, int(meta["h"]), int(meta["f"]))
                elif control.kind == ITEM:
                    self._on_item(sender, log_id, int(meta["q"]), str(meta["e"]), frames[2:])
                else:
                    raise MessageError(f"unexpected {control.kind!r} message")
            except (MessageError, KeyError, TypeError, ValueError) as e:
                self.counters.inc("rejected")
                self._reject_log("%s: %s", self.name, e)

    def _on_head(self, routing: bytes, sender: str, log_id: str, head: int, first: int) -> None:
        with self._lock:
            peer = self._peers.get(sender)
            if peer is None:
                peer = self._peers[sender] = _Peer(sender, log_id, first)
            elif peer.log != log_id:
                if peer.log is not None:
                    log.warning(
                        "%s: sender %r serves another log than the one this receiver read (%s, now %s): it starts "
                        "on the new one at item %d; what the old log held after item %d is out of reach",
                        self.name,
                        sender,
                        peer.log,
                        log_id,
                        first,
                        peer.next - 1,
                    )
                peer.log, peer.next, peer.asked = log_id, first, first - 1
            if peer.next < first:  # the sender deleted items never delivered (a checkpoint said it held them)
                lost = self.counters.inc("lost_by_sender", first - peer.next)
                log.warning(
                    "%s: sender %r no longer holds items %d..%d (%d lost so far)",
                    self.name,
                    sender,
                    peer.next,
                    first - 1,
                    lost,
                )
                peer.next, peer.asked = first, max(peer.asked, first - 1)
            peer.routing, peer.head = routing, head

    def _on_item(self, sender: str, log_id: str, seq: int, epoch: str, frames: list) -> None:
        with self._lock:
            peer = self._peers.get(sender)
            if peer is None or peer.log != log_id or seq != peer.next:
                key = "duplicates" if peer is not None and peer.log == log_id and seq < peer.next else "out_of_order"
                self.counters.inc(key)
                return
            if self._queue.full():  # not taken: it is asked for again once there is room (the I/O thread never waits)
                self.counters.inc("deferred")
                return
            peer.next += 1
            peer.progress_at = time.monotonic()
        try:
            payload = decode(frames, source=f"sender {sender!r}")
        except MessageError as e:  # skip it for good: asking again for the same bytes cannot help
            self.counters.inc("rejected")
            self._reject_log("%s: item %d of %r: %s", self.name, seq, sender, e)
            return
        self._queue.put(Delivery(sender, epoch, seq, payload.kind, payload.body, payload.meta, log_id), timeout=0)
        self.counters.inc("delivered")

    def _keep_of(self, peer: _Peer) -> int:
        """The first item of ``peer``'s log that no checkpoint holds yet (0: none is known)."""
        log_id, seq = self._keep.get(peer.sender, (None, 0))
        return seq + 1 if log_id == peer.log else 0

    def _ask(self, peer: _Peer, start: int, n: int, now: float) -> None:
        keep = self._keep_of(peer)
        meta = {"l": peer.log, "f": start, "n": n, "h": peer.next - 1, "k": keep}
        try:
            self._sock.send_multipart([peer.routing, *encode(ASK, None, meta)], flags=zmq.NOBLOCK)
        except zmq.Again:
            return
        except zmq.ZMQError as e:
            if e.errno != zmq.EHOSTUNREACH:
                raise
            peer.routing = None  # that sender is gone; its next head brings a new route
            return
        peer.told = (peer.next, keep)
        if n > 0:
            if peer.asked < peer.next:  # nothing was outstanding: the wait for this window starts now
                peer.progress_at = now
            peer.asked = max(peer.asked, start + n - 1)

    def _service(self, now: float) -> float | None:
        with self._lock:
            room = self._queue.maxsize - len(self._queue)
            for peer in self._peers.values():
                if peer.routing is None or peer.log is None:
                    continue
                base = max(peer.asked, peer.next - 1)
                outstanding = base - peer.next + 1
                if outstanding and now - peer.progress_at > self.reask_s:  # an asked-for item is overdue
                    self.counters.inc("reasks")
                    peer.asked = base = peer.next - 1
                    outstanding = 0
                window = min(self.credit, self._queue.maxsize)
                want = min(window - outstanding, room - outstanding, peer.head - base)
                if want > 0 and want >= min(window // 2, peer.head - base):  # a window, not an item at a time
                    self.counters.inc("asks")
                    self._ask(peer, base + 1, want, now)
                elif peer.told != (peer.next, self._keep_of(peer)):
                    self._ask(peer, peer.next, 0, now)  # what it holds and may delete: no items asked
        return self.reask_s / 2
