"""Request/reply with a deadline on every call (e.g. the goal classifier, status queries).

ZeroMQ's REQ socket wedges after a lost reply (it refuses to send until it receives), so the
client is a DEALER that tags each request with an id, ignores replies to earlier requests and,
after a timeout, replaces its socket: the unanswered request is dropped instead of being
delivered to a peer that comes back minutes later.
"""

from __future__ import annotations

import itertools
import logging
import os
import threading
import time
from collections.abc import Callable, Mapping
from typing import Any

import zmq

from gcr.messaging.errors import MessageError, PeerTimeout, RemoteError
from gcr.messaging.io_component import IOComponent
from gcr.messaging.messages import Message, decode, encode
from gcr.messaging.queues import Counters, RateLimitedLog
from gcr.messaging.transport import SocketWatch, Transport

__all__ = ["ReplyServer", "RequestClient"]

log = logging.getLogger(__name__)

ERROR_KIND = "error"
REPLY_KIND = "reply"


class RequestClient:
    """Sends a request to a :class:`ReplyServer` and waits at most ``timeout`` s for the reply.

    ``peer`` names the server in errors ("goal classifier at tcp://…"). Thread-safe: calls from
    several threads are serialized (one request in flight at a time).
    """

    def __init__(
        self,
        address: str,
        *,
        peer: str = "peer",
        timeout: float = 5.0,
        transport: Transport | None = None,
        lost_after: float | None = None,
    ):
        #: A request with a long deadline (a robot's reset) gives up once the connection has been down this
        #: long: a server that died mid-request is not waited out for minutes. None: wait out the deadline.
        self.lost_after = lost_after
        self.address, self.peer, self.timeout = address, peer, timeout
        self.transport = transport or Transport.default()
        self.counters = Counters(("requests", "replies", "timeouts", "stale_replies", "rejected", "remote_errors"))
        self._ids = itertools.count(1)
        self._prefix = f"{os.getpid()}-{id(self):x}-"
        self._lock = threading.Lock()
        self._sock: zmq.Socket | None = None
        self._watch: SocketWatch | None = None
        self._reject_log = RateLimitedLog(log)
        self._open()

    def _open(self) -> None:
        sock = self.transport.socket(zmq.DEALER)
        try:
            watch = self.transport.connect(sock, self.address, watch=True)
        except BaseException:
            sock.close()
            raise
        self._sock, self._watch = sock, watch

    def _discard(self) -> None:
        if self._watch is not None:
            self._watch.close()
        if self._sock is not None:
            self._sock.close(linger=0)
        self._sock = self._watch = None

    def request(
        self, kind: str, body: Any = None, *, timeout: float | None = None, meta: Mapping | None = None
    ) -> Message:
        """The server's reply :class:`Message`.

        Raises :class:`PeerTimeout` (naming peer, address and why, e.g. a refused CURVE key)
        when no reply comes in time, and :class:`RemoteError` when the server's handler failed.
        """
        timeout = self.timeout if timeout is None else timeout
        with self._lock:
            if self._sock is None:
                self._open()
            rid = self._prefix + str(next(self._ids))
            frames = encode(kind, body, {**(meta or {}), "rid": rid})
            deadline = time.monotonic() + timeout
            self.counters.inc("requests")
            sent, down_since, why = False, None, None
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                if self.lost_after is not None:  # is the connection still there?
                    self._watch.poll()
                    if self._watch.handshakes and not self._watch.connected:
                        down_since = down_since or time.monotonic()
                        if time.monotonic() - down_since >= self.lost_after:
                            why = f"the connection dropped and did not come back within {self.lost_after:g} s"
                            break
                    else:
                        down_since = None
                    remaining = min(remaining, 0.25)
                if not sent:
                    try:
                        self._sock.send_multipart(frames, flags=zmq.NOBLOCK, copy=False)
                        sent = True
                    except zmq.Again:  # queue to the peer full: wait for room, within the deadline
                        self._sock.poll(int(remaining * 1000) + 1, zmq.POLLOUT)
                        continue
                if not self._sock.poll(int(remaining * 1000) + 1, zmq.POLLIN):
                    continue
                reply_frames = self._sock.recv_multipart(copy=False)
                try:
                    reply = decode(reply_frames, source=f"{self.peer} at {self.address}")
                except MessageError as e:
                    self.counters.inc("rejected")
                    self._reject_log("%s", e)
                    continue
                if reply.meta.get("rid") != rid:
                    self.counters.inc("stale_replies")  # the answer to a request that already timed out
                    continue
                if reply.kind == ERROR_KIND:
                    self.counters.inc("remote_errors")
                    raise RemoteError(f"{self.peer} at {self.address} failed on a {kind!r} request: {reply.body}")
                self.counters.inc("replies")
                return reply
            self._watch.poll()
            why = (
                why
                or self._watch.failure
                or ("connected, but no reply came" if self._watch.connected else "no connection could be established")
            )
            waited = timeout - max(0.0, deadline - time.monotonic())
            self._discard()  # drop the queued request and any late reply
            self.counters.inc("timeouts")
        raise PeerTimeout(
            f"{self.peer} at {self.address} did not answer a {kind!r} request within {waited:.3g} s "
            f"({why}). Check that the {self.peer} process is running and bound to that address."
        )

    def close(self) -> None:
        with self._lock:
            self._discard()

    def __enter__(self) -> RequestClient:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class ReplyServer(IOComponent):
    """Answers requests on its own thread: ``handler(message)`` returns the reply body or a :class:`Message`.

    A handler exception becomes a :class:`RemoteError` at the client (and is logged here); a
    malformed request is counted and logged, never fatal. The handler runs on the I/O thread, so
    a slow handler delays later requests, not the process.
    """

    def __init__(
        self,
        address: str,
        handler: Callable[[Message], Any],
        *,
        name: str = "reply-server",
        transport: Transport | None = None,
    ):
        super().__init__(name)
        self.handler = handler
        self.transport = transport or Transport.default()
        self.counters = Counters(("requests", "replies", "rejected", "handler_errors", "errors"))
        self._reject_log = RateLimitedLog(log)
        sock = self.transport.socket(zmq.ROUTER)
        self.address = self._bind(sock, address)
        self._register(sock, self._on_request)
        self._start()

    def _on_request(self) -> None:
        for frames in self._incoming():
            ident, payload = frames[0], frames[1:]
            try:
                request = decode(payload, source=f"a client of {self.name} on {self.address}")
            except MessageError as e:
                self.counters.inc("rejected")
                self._reject_log("%s", e)
                continue
            self.counters.inc("requests")
            self._dispatch(ident, request)

    def _dispatch(self, ident, request: Message) -> None:
        """Answer on the I/O thread (a subclass may hand slow requests to a worker instead)."""
        self._send(ident, self._reply_frames(request))

    def _reply_frames(self, request: Message) -> list:
        meta = {"rid": request.meta.get("rid")}
        try:
            result = self.handler(request)
            reply = result if isinstance(result, Message) else Message(REPLY_KIND, result)
            return encode(reply.kind, reply.body, {**reply.meta, **meta})
        except Exception as e:  # noqa: BLE001 - reported to the client, the server goes on
            self.counters.inc("handler_errors")
            log.exception("%s: handler failed on a %r request", self.name, request.kind)
            return encode(ERROR_KIND, f"{type(e).__name__}: {e}"[:2000], meta)

    def _send(self, ident, out: list) -> None:
        try:
            self._sock.send_multipart([ident, *out], flags=zmq.NOBLOCK, copy=False)
            self.counters.inc("replies")
        except zmq.Again:
            self._reject_log("%s: could not reply, the client's queue is full", self.name)
