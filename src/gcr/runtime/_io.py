"""A background thread that owns a component's sockets.

ZeroMQ sockets are not thread-safe, yet the actor, the learner's training loop and callbacks all
want to send from their own threads. So each component's sockets live in one I/O thread; other
threads hand it work through locked state and wake it through a pipe, which the ZeroMQ poller
watches next to the sockets. Nothing the I/O thread does blocks: a slow peer shows up as a
queue that fills, never as a stalled caller.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Callable

import zmq

from gcr.runtime.queues import Counters, RateLimitedLog

log = logging.getLogger(__name__)


class IOComponent:
    """Base for components with an I/O thread: subclasses register sockets and implement :meth:`_service`."""

    def __init__(self, name: str):
        self.name = name
        self.counters = Counters()
        self._poller = zmq.Poller()
        self._handlers: dict[object, Callable[[], None]] = {}
        self._sockets: list = []  # closed by the I/O thread on exit (or by close() if it never ran)
        self._wake_r, self._wake_w = os.pipe()
        os.set_blocking(self._wake_r, False)
        os.set_blocking(self._wake_w, False)
        self._poller.register(self._wake_r, zmq.POLLIN)
        self._wake_pending = False
        self._stopping = threading.Event()
        self._thread: threading.Thread | None = None
        self._error_log = RateLimitedLog(log)

    # -- called from the owning (constructor) thread before start ---------------------------------
    def _register(self, sock: zmq.Socket, handler: Callable[[], None] | None, closer: Callable[[], None] | None = None) -> None:
        if handler is not None:
            self._handlers[sock] = handler
            self._poller.register(sock, zmq.POLLIN)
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
        # Thread.start is a memory barrier: sockets made here are safe to hand to the new thread.
        self._thread = threading.Thread(target=self._run, name=f"gcr-{self.name}", daemon=True)
        self._thread.start()

    # -- called from any thread -------------------------------------------------------------------
    def _wake(self) -> None:
        if not self._wake_pending:
            self._wake_pending = True
            try:
                os.write(self._wake_w, b"x")
            except (BlockingIOError, OSError):
                pass  # the pipe is full or closed: the loop is awake or gone anyway

    @property
    def running(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    def close(self, timeout: float = 5.0) -> None:
        """Stop the I/O thread and close its sockets (unsent messages are dropped)."""
        if self._stopping.is_set():
            return
        self._stopping.set()
        self._wake()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(timeout)
        if self._thread is None:
            self._close_sockets()
        for fd in (self._wake_r, self._wake_w):
            try:
                os.close(fd)
            except OSError:
                pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- the I/O thread -----------------------------------------------------------------------------
    def _service(self, now: float) -> float | None:
        """Do pending work (sends, timers); return the longest the loop may sleep, in seconds."""
        return None

    def _set_interest(self, sock: zmq.Socket, readable: bool = True, writable: bool = False) -> None:
        self._poller.modify(sock, (zmq.POLLIN if readable else 0) | (zmq.POLLOUT if writable else 0))

    def _close_sockets(self) -> None:
        for closer in self._sockets:
            try:
                closer()
            except Exception:  # noqa: BLE001 - closing must go on for the other sockets
                log.debug("closing a socket of %s failed", self.name, exc_info=True)
        self._sockets.clear()

    def _run(self) -> None:
        try:
            while not self._stopping.is_set():
                try:
                    timeout = self._service(time.monotonic())
                    events = self._poller.poll(None if timeout is None else max(0, int(timeout * 1000) + 1))
                    for sock, _ in events:
                        if sock == self._wake_r:
                            try:
                                while os.read(self._wake_r, 4096):
                                    pass
                            except (BlockingIOError, OSError):
                                pass
                            # Drain, then clear, then _service: a wake() after the clear writes a new byte,
                            # one before it is covered by the _service call that follows.
                            self._wake_pending = False
                        elif not self._stopping.is_set():
                            self._handlers[sock]()
                except zmq.ContextTerminated:
                    break
                except Exception as e:  # noqa: BLE001 - the loop serves other peers; a bug is counted and logged
                    n = self.counters.inc("errors")
                    self._error_log("%s: I/O loop error %s: %s (%d so far)", self.name, type(e).__name__, e, n)
                    log.debug("%s I/O loop error", self.name, exc_info=True)
                    time.sleep(0.01)
        finally:
            self._close_sockets()
