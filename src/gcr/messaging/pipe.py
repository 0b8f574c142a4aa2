"""At-most-once messages one way (ZeroMQ PUSH → PULL), for traffic whose sender asks again when an answer is
missing: the learner's Φ requests and the reward predictor's answers. The learner's labeller
(:class:`gcr.reward.labelling.PhiLabeller`) asks again for frames whose Φ did not come back within
``learner.phi_request_timeout_s``, so this channel keeps nothing for re-sending, acknowledges nothing and
logs nothing to disk: the actor's transition stream is the one reliable channel of a run.

A message sent before the receiver is up, or while it restarts, waits in ZeroMQ's queue (``hwm``
messages) and arrives once it connects; a message that meets a full queue is dropped at once (counted,
and :meth:`PipeSender.send` says so, so the caller can ask again); messages a dying receiver had already
taken are lost (asked again after the timeout). Neither end is thread-safe: use each from one thread.
"""

from __future__ import annotations

import logging
from typing import Any

import zmq

from gcr.messaging.errors import MessageError
from gcr.messaging.messages import Message, decode, encode
from gcr.messaging.queues import Counters, RateLimitedLog
from gcr.messaging.transport import Transport

__all__ = ["PipeReceiver", "PipeSender"]

log = logging.getLogger(__name__)


class _End:
    """What both ends share: a socket and counters."""

    _sock: zmq.Socket
    counters: Counters

    def stats(self) -> dict:
        return self.counters.snapshot()

    def close(self, timeout: float = 0.0) -> None:
        self._sock.close(linger=0)


class PipeSender(_End):
    """Connects to a :class:`PipeReceiver` at ``address``; :meth:`send` never blocks."""

    def __init__(self, address: str, *, transport: Transport | None = None, peer: str = "receiver", hwm: int = 16):
        self.transport, self.address, self.peer = transport or Transport.default(), address, peer
        self.counters = Counters(("sent", "dropped"))
        self._sock = self.transport.socket(zmq.PUSH)
        self._sock.sndhwm = hwm
        try:
            self.transport.connect(self._sock, address)
        except BaseException:
            self._sock.close()
            raise

    def send(self, body: Any, *, kind: str, copy: bool = True) -> bool:
        """Queue one message; False (counted as dropped) when the queue to the receiver is full."""
        frames = encode(kind, body, None, copy=copy)
        try:
            self._sock.send_multipart(frames, flags=zmq.NOBLOCK, copy=False)
        except zmq.Again:
            self.counters.inc("dropped")
            return False
        self.counters.inc("sent")
        return True


class PipeReceiver(_End):
    """Binds ``address`` and hands over what :class:`PipeSender` s send, in arrival order."""

    def __init__(self, address: str, *, transport: Transport | None = None, name: str = "pipe", hwm: int = 16):
        self.transport, self.name = transport or Transport.default(), name
        self.counters = Counters(("received", "rejected"))
        self._reject_log = RateLimitedLog(log)
        self._sock = self.transport.socket(zmq.PULL)
        self._sock.rcvhwm = hwm
        try:
            self.address = self.transport.bind(self._sock, address)
        except BaseException:
            self._sock.close()
            raise

    def recv_many(self, max_items: int, timeout: float = 0.0) -> list[Message]:
        """Up to ``max_items`` messages, waiting up to ``timeout`` s for the first one; a malformed one is
        counted, logged and skipped."""
        out: list[Message] = []
        if not self._sock.poll(int(timeout * 1000)):
            return out
        while len(out) < max_items:
            try:
                frames = self._sock.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                break
            try:
                out.append(decode(frames, source=f"a sender to {self.name} on {self.address}"))
            except MessageError as e:
                n = self.counters.inc("rejected")
                self._reject_log("%s: %s (%d rejected so far)", self.name, e, n)
                continue
            self.counters.inc("received")
        return out
