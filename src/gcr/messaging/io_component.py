"""One background thread per ZeroMQ context that owns every component's sockets.

ZeroMQ sockets are not thread-safe, yet the actor, the learner's training loop and callbacks all
want to send from their own threads. So the sockets live in one I/O thread; other threads hand it
work through locked state and wake it through a pipe, which the ZeroMQ poller watches next to the
sockets. Nothing the I/O thread does blocks: a slow peer shows up as a queue that fills, never as
a stalled caller. A process shares the thread among its components (the learner has five), so
they do not compete for a few cores with a thread each; it ends when the last component closes.
"""

from __future__ import annotations

import contextlib
import logging
import os
import threading
import time
from collections.abc import Callable

import zmq

from gcr.messaging.queues import Counters, RateLimitedLog

log = logging.getLogger(__name__)

_LOCK = threading.Lock()  # guards _LOOPS and every loop's add/remove lists
_LOOPS: dict[int, _Loop] = {}  # id(zmq context) -> its loop


class _Loop:
    """The I/O thread of one context: polls the sockets of its components and calls their ``_service``."""

    def __init__(self, key: int):
        self.key = key
        self.poller = zmq.Poller()
        self.wake_r, self.wake_w = os.pipe()
        os.set_blocking(self.wake_r, False)
        os.set_blocking(self.wake_w, False)
        self.poller.register(self.wake_r, zmq.POLLIN)
        self.wake_pending = False
        self.components: list[IOComponent] = []
        self.adding: list[IOComponent] = []
        self.removing: list[IOComponent] = []
        self.owner: dict[object, IOComponent] = {}
        self.thread = threading.Thread(target=self._run, name="gcr-io", daemon=True)

    def wake(self) -> None:
        if not self.wake_pending:
            self.wake_pending = True
            with contextlib.suppress(OSError):  # the pipe is full or closed: the loop is awake or gone anyway
                os.write(self.wake_w, b"x")

    def attach(self, c: IOComponent) -> None:
        for sock in c._handlers:
            self.poller.register(sock, zmq.POLLIN)
            self.owner[sock] = c
        self.components.append(c)

    def detach(self, c: IOComponent) -> None:
        if c not in self.components:
            return
        for sock in c._handlers:
            self.owner.pop(sock, None)
            with contextlib.suppress(KeyError):  # never registered, or already gone
                self.poller.unregister(sock)
        self.components.remove(c)
        c._close_sockets()
        c._closed.set()

    def _run(self) -> None:
        try:
            while True:
                with _LOCK:
                    adding, self.adding = self.adding, []
                    removing, self.removing = self.removing, []
                    if not (adding or removing or self.components):
                        del _LOOPS[self.key]
                        return
                for c in adding:
                    self.attach(c)
                for c in removing:
                    self.detach(c)
                if not self.components:
                    continue  # the last one closed: end the thread, unless another came meanwhile
                timeout = None
                now = time.monotonic()
                for c in list(self.components):
                    if c._closed.is_set():  # closed by a handler of another component meanwhile
                        continue
                    t = c._guard(c._service, now)
                    if t is not None:
                        timeout = t if timeout is None else min(timeout, t)
                try:
                    events = self.poller.poll(None if timeout is None else max(0, int(timeout * 1000) + 1))
                except zmq.ContextTerminated:
                    for c in list(self.components):
                        self.detach(c)
                    continue
                for sock, _ in events:
                    if sock == self.wake_r:
                        with contextlib.suppress(OSError):  # BlockingIOError: drained
                            while os.read(self.wake_r, 4096):
                                continue
                        # Drain, then clear, then _service: a wake() after the clear writes a new byte,
                        # one before it is covered by the _service calls that follow.
                        self.wake_pending = False
                    else:
                        c = self.owner.get(sock)
                        if c is not None and not c._stopping.is_set():
                            c._guard(c._handlers[sock])
        finally:
            for c in list(self.components):
                self.detach(c)
            for fd in (self.wake_r, self.wake_w):
                with contextlib.suppress(OSError):
                    os.close(fd)


class IOComponent:
    """Base for components served by the I/O thread: subclasses register sockets and implement :meth:`_service`.

    A subclass sets ``self.transport``, makes and registers its sockets, then calls :meth:`_start`.
    Its handlers and ``_service`` run on the I/O thread and must not block.
    """

    def __init__(self, name: str):
        self.name = name
        self.counters = Counters()
        self._handlers: dict[object, Callable[[], None]] = {}
        self._sockets: list = []  # closers, called by the I/O thread on close (or by close() if never started)
        self._stopping = threading.Event()
        self._closed = threading.Event()
        self._loop: _Loop | None = None
        self._error_log = RateLimitedLog(log)

    # -- called from the owning (constructor) thread before start ---------------------------------
    def _register(
        self, sock: zmq.Socket, handler: Callable[[], None] | None, closer: Callable[[], None] | None = None
    ) -> None:
        if handler is not None:
            self._handlers[sock] = handler
        self._sockets.append(closer or sock.close)

    def _bind(self, sock: zmq.Socket, address: str) -> str:
        """Bind ``sock`` through ``self.transport`` and adopt it as ``self._sock``; closed if binding fails."""
        try:
            endpoint = self.transport.bind(sock, address)
        except BaseException:
            sock.close()
            raise
        self._sock = sock
        return endpoint

    def _connect(self, sock: zmq.Socket, address: str, watch: bool = False):
        """Connect ``sock`` (returning the transport's watch, if asked) and adopt it; closed on failure."""
        try:
            result = self.transport.connect(sock, address, watch=watch)
        except BaseException:
            sock.close()
            raise
        self._sock = sock
        return result

    def _start(self) -> None:
        # The lock (and the thread start) are memory barriers: sockets made here are safe to hand over.
        key = id(self.transport.context)
        with _LOCK:
            loop = _LOOPS.get(key)
            new = loop is None
            if new:
                loop = _LOOPS[key] = _Loop(key)
            loop.adding.append(self)
            self._loop = loop
        if new:
            loop.thread.start()
        loop.wake()

    # -- called from any thread -------------------------------------------------------------------
    def _wake(self) -> None:
        if self._loop is not None:
            self._loop.wake()

    @property
    def running(self) -> bool:
        return self._loop is not None and not self._closed.is_set() and self._loop.thread.is_alive()

    def close(self, timeout: float = 5.0) -> None:
        """Take this component off the I/O thread and close its sockets (unsent messages are dropped)."""
        if self._stopping.is_set():
            return
        self._stopping.set()
        loop = self._loop
        if loop is None:
            self._close_sockets()
            self._closed.set()
        elif threading.current_thread() is loop.thread:
            loop.detach(self)
        else:
            with _LOCK:
                loop.removing.append(self)
            loop.wake()
            self._closed.wait(timeout)

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the I/O thread -----------------------------------------------------------------------------
    def _service(self, now: float) -> float | None:
        """Do pending work (sends, timers); return the longest the loop may sleep, in seconds."""
        return None

    def _incoming(self, limit: int | None = None):
        """The messages waiting on ``self._sock`` (at most ``limit``) as frame lists, without blocking."""
        n = 0
        while limit is None or n < limit:
            try:
                yield self._sock.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                return
            n += 1

    def _set_interest(self, sock: zmq.Socket, readable: bool = True, writable: bool = False) -> None:
        self._loop.poller.modify(sock, (zmq.POLLIN if readable else 0) | (zmq.POLLOUT if writable else 0))

    def _guard(self, fn: Callable, *args):
        """Call a handler or ``_service``: an error is counted and logged (and retried soon: 0.0 as the
        sleep), and the loop serves the others."""
        try:
            return fn(*args)
        except zmq.ContextTerminated:
            self._loop.detach(self)
            return None
        except Exception as e:  # noqa: BLE001 - the loop serves other peers; a bug is counted and logged
            n = self.counters.inc("errors")
            self._error_log("%s: I/O loop error %s: %s (%d so far)", self.name, type(e).__name__, e, n)
            log.debug("%s I/O loop error", self.name, exc_info=True)
            time.sleep(0.01)
            return 0.0

    def _close_sockets(self) -> None:
        for closer in self._sockets:
            try:
                closer()
            except Exception:  # noqa: BLE001 - closing must go on for the other sockets
                log.debug("closing a socket of %s failed", self.name, exc_info=True)
        self._sockets.clear()
