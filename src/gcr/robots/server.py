"""``RobotServer``: one :class:`~gcr.robots.backend.RobotBackend` behind ZeroMQ request/reply.

The server, not the client, is the last line of defence: it clips every action to its own
:class:`~gcr.robots.protocol.SafetyLimits`, halts the arm on ``estop`` (and refuses to move it
until ``resume``), and a watchdog thread halts it when ``act`` commands stop arriving for
``watchdog_s`` (a crashed or frozen client must not leave the arm tracking its last command).

Requests that move or read the arm (``observe``, ``act``, ``reset``) run one at a time on a
worker thread; ``estop``, ``stop``, ``resume``, ``status`` and ``describe`` are answered by the
I/O thread at once, also while a long ``reset`` (a scripted or operator reset) is under way, so
the backend's ``stop`` may be called from another thread at any moment.
"""

from __future__ import annotations

import collections
import dataclasses
import logging
import queue
import threading
import time
from dataclasses import dataclass, field

import numpy as np

from gcr.errors import GcrError
from gcr.messaging.messages import Message
from gcr.messaging.queues import Counters, RateLimitedLog
from gcr.messaging.reqrep import ReplyServer
from gcr.messaging.transport import Transport
from gcr.robots.backend import RobotBackend
from gcr.robots.protocol import DEFAULT_ADDRESS, KINDS, RESET_MODES, RobotSpec, SafetyFilter, SafetyLimits

__all__ = ["RobotServer", "ServerConfig"]

log = logging.getLogger(__name__)


class _BadRequest(GcrError):
    """A request the server cannot act on (wrong action shape, NaN): the client's bug, not the arm's."""


#: Answered on the I/O thread at once; everything else waits its turn on the worker.
_INLINE = frozenset(("describe", "status", "estop", "resume", "stop"))


class _WorkerReplyServer(ReplyServer):
    """A :class:`ReplyServer` that hands slow requests to one worker thread and answers the rest at once.

    A request that waited on the worker longer than its ``ttl_s`` (the client has given up on
    it by then) is dropped, not executed: a stale ``act`` must never move the arm.
    """

    def __init__(self, address, handler, *, name, transport):
        self._jobs: queue.Queue = queue.Queue()
        self._done: collections.deque = collections.deque()
        self._worker = threading.Thread(target=self._work, name=f"gcr-{name}-worker", daemon=True)
        super().__init__(address, handler, name=name, transport=transport)
        self.counters.inc("expired", 0)
        self._worker.start()

    def _dispatch(self, ident, request: Message) -> None:
        if request.kind in _INLINE:
            self._send(ident, self._reply_frames(request))
        else:
            self._jobs.put((time.monotonic(), ident, request))

    def _work(self) -> None:
        while not self._stopping.is_set():
            try:
                received, ident, request = self._jobs.get(timeout=0.1)
            except queue.Empty:
                continue
            ttl = request.body.get("ttl_s") if isinstance(request.body, dict) else None
            waited = time.monotonic() - received
            if isinstance(ttl, (int, float)) and waited > ttl:
                self.counters.inc("expired")
                self._reject_log(
                    "%s: dropped a %r request that waited %.2f s, past its %.2f s ttl (the client had given up on it)",
                    self.name,
                    request.kind,
                    waited,
                    ttl,
                )
                continue
            self._done.append((ident, self._reply_frames(request)))  # never raises: errors become replies
            self._wake()

    def _service(self, now: float):
        while self._done:
            self._send(*self._done.popleft())
        return None

    def close(self, timeout: float = 5.0) -> None:
        super().close(timeout)
        self._worker.join(timeout)


@dataclass
class ServerConfig:
    bind: str = DEFAULT_ADDRESS
    #: Halt the arm when no ``act`` arrived for this long while it was moving (0: no watchdog).
    watchdog_s: float = 1.0
    safety: SafetyLimits = field(default_factory=SafetyLimits)


class RobotServer:
    """Serves ``backend`` on ``config.bind``; :attr:`address` is the bound endpoint (port 0 picks one)."""

    def __init__(
        self, backend: RobotBackend, config: ServerConfig | None = None, *, transport: Transport | None = None
    ):
        self.backend = backend
        self.config = config or ServerConfig()
        self.spec: RobotSpec = backend.describe()
        self.spec = dataclasses.replace(self.spec, safety=self.config.safety.to_dict())
        self.safety = SafetyFilter(self.config.safety, self.spec.action_names, self.spec.action_scale_m)
        self.counters = Counters(
            (
                "acts",
                "observes",
                "resets",
                "stops",
                "estops",
                "resumes",
                "watchdog_stops",
                "late",
                "refused_estopped",
                "backend_errors",
                "bad_requests",
            )
        )
        self._late_log = RateLimitedLog(log)
        self.estopped = False
        self._moving = False  # an act was applied since the last stop/reset: the watchdog is armed
        self._last_act = time.monotonic()
        self._closed = threading.Event()
        self._reply = _WorkerReplyServer(self.config.bind, self._handle, name="robot-server", transport=transport)
        self.address = self._reply.address
        self._watchdog = None
        if self.config.watchdog_s > 0:
            self._watchdog = threading.Thread(target=self._watch, name="gcr-robot-watchdog", daemon=True)
            self._watchdog.start()

    # --- requests -----------------------------------------------------------------------------
    def _handle(self, msg: Message):
        if msg.kind not in KINDS:
            self.counters.inc("bad_requests")
            raise GcrError(f"unknown robot request {msg.kind!r}; this server answers {', '.join(KINDS)}")
        body = msg.body if isinstance(msg.body, dict) else {}
        try:
            return getattr(self, f"_on_{msg.kind}")(body)
        except _BadRequest:
            self.counters.inc("bad_requests")
            self._halt("stops")  # a confused client: hold still rather than keep its last command
            raise
        except Exception:
            if msg.kind not in _INLINE:
                self.counters.inc("backend_errors")
                self._halt("stops")  # whatever failed, the arm must not keep moving
            raise

    def _on_describe(self, body: dict) -> dict:
        return self.spec.to_dict()

    def _on_status(self, body: dict) -> dict:
        return self.status()

    def _reply_obs(self, body: dict) -> dict:
        """The observation; the end-effector position too when the client asks (``ee``: its own box)."""
        return {
            "obs": self.backend.observe(),
            "success": self.backend.success(),
            "ee_pos": self.backend.ee_position() if body.get("ee") else None,
            "estopped": False,
        }

    def _on_observe(self, body: dict) -> dict:
        self.counters.inc("observes")
        return self._reply_obs(body)

    def _on_act(self, body: dict) -> dict:
        t0 = time.monotonic()
        if self.estopped:
            self.counters.inc("refused_estopped")
            return {"estopped": True}
        action = np.asarray(body.get("action"), dtype=np.float64)
        if action.shape != (len(self.spec.action_names),) or not np.all(np.isfinite(action)):
            raise _BadRequest(
                f"act needs a finite action of shape ({len(self.spec.action_names)},) "
                f"[{', '.join(self.spec.action_names)}], got {action!r:.200}"
            )
        try:
            period = float(body.get("period_s") or self.spec.control_period_s)
            deadline = None if body.get("deadline_s") is None else float(body["deadline_s"])
        except (TypeError, ValueError):
            raise _BadRequest(
                f"act's period_s/deadline_s must be numbers, got {body.get('period_s')!r:.50}, "
                f"{body.get('deadline_s')!r:.50}"
            ) from None
        safe = self.safety(action, self.backend.ee_position() if self.safety.limits.has_box else None)
        self._last_act, self._moving = time.monotonic(), True
        self.backend.act(safe, period)
        self._last_act = time.monotonic()
        if self.estopped:  # an e-stop raced this act's start: halt again (it moved one period at most)
            self._halt_again()
        self.counters.inc("acts")
        reply = self._reply_obs(body)
        elapsed = time.monotonic() - t0
        late = deadline is not None and elapsed > deadline
        if late:
            n = self.counters.inc("late")
            self._late_log(
                "robot server: an act took %.3f s, past its %.3f s deadline (%d late so far)", elapsed, deadline, n
            )
        reply.update(applied=safe, late=late, elapsed_s=elapsed)
        return reply

    def _on_reset(self, body: dict) -> dict:
        if self.estopped:
            self.counters.inc("refused_estopped")
            return {"estopped": True}
        mode = body.get("mode") or "home"
        seed, offset = body.get("seed"), body.get("offset_m") or 0.0
        if mode not in RESET_MODES:
            raise _BadRequest(f"unknown reset mode {mode!r}; choose from {', '.join(RESET_MODES)}")
        if not (seed is None or isinstance(seed, int)) or not isinstance(offset, (int, float)) or offset < 0:
            raise _BadRequest(f"reset needs an int or null seed and offset_m >= 0, got {seed!r:.50}, {offset!r:.50}")
        self._moving = False  # a reset is one supervised motion to its end: no watchdog
        self.backend.reset(seed=seed, mode=mode, offset_m=float(offset))
        if self.estopped:  # e-stopped while resetting: the reset is incomplete, do it again after resume
            self._halt_again()
            self.counters.inc("refused_estopped")
            return {"estopped": True}
        self.counters.inc("resets")
        return self._reply_obs(body)

    def _on_stop(self, body: dict) -> dict:
        self._halt("stops")
        return {"stopped": True}

    def _on_estop(self, body: dict) -> dict:
        self.estopped = True
        self._halt("estops")
        log.warning(
            "robot server: E-STOP (%s); the arm stays halted until `gcr robot resume %s`",
            body.get("reason") or "no reason given",
            self.address,
        )
        return {"estopped": True}

    def _on_resume(self, body: dict) -> dict:
        was = self.estopped
        self.estopped = False
        if was:
            self.counters.inc("resumes")
            log.warning("robot server: resumed after an e-stop")
        return {"estopped": False, "was_estopped": was}

    # --- safety -------------------------------------------------------------------------------
    def _halt(self, counter: str) -> None:
        # No lock: stop() must interrupt an act or reset that is under way on the worker.
        self._moving = False
        self.counters.inc(counter)
        try:
            self.backend.stop()
        except Exception:  # noqa: BLE001 - logged loudly; the caller's reply still goes out
            log.exception("robot server: the backend's stop() failed: HALT THE ARM BY HAND")

    def _halt_again(self) -> None:
        try:
            self.backend.stop()
        except Exception:  # noqa: BLE001
            log.exception("robot server: the backend's stop() failed: HALT THE ARM BY HAND")

    def _watch(self) -> None:
        w = self.config.watchdog_s
        while not self._closed.wait(min(0.05, w / 4)):
            if self._moving and time.monotonic() - self._last_act > w:
                self._halt("watchdog_stops")
                log.warning("robot server: no act for %.2f s (or one hung that long): watchdog halted the arm", w)

    def status(self) -> dict:
        return {
            "address": self.address,
            "task": self.spec.task,
            "estopped": self.estopped,
            "moving": self._moving,
            "watchdog_s": self.config.watchdog_s,
            **self.counters.snapshot(),
            **self.safety.counters.snapshot(),
            "requests": self._reply.counters["requests"],
            "rejected": self._reply.counters["rejected"],
            "expired": self._reply.counters["expired"],
        }

    # --- lifetime -----------------------------------------------------------------------------
    def close(self) -> None:
        if self._closed.is_set():
            return
        self._closed.set()
        self._reply.close()
        if self._watchdog is not None:
            self._watchdog.join(1.0)
        try:
            self.backend.stop()
        finally:
            self.backend.close()

    def __enter__(self) -> RobotServer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()
