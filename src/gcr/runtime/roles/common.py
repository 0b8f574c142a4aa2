"""What every role shares: its config, addresses, transport, heartbeat, niceness and state folder."""

from __future__ import annotations

import logging
import os
import threading
import time
from pathlib import Path
from typing import Any

from gcr.config import TrainConfig
from gcr.messaging.addresses import RuntimeAddresses
from gcr.messaging.heartbeat import HeartbeatSender
from gcr.messaging.transport import Transport
from gcr.runtime.supervisor import cap_threads

ROLE_TARGETS = {
    "actor": "gcr.runtime.roles.actor:run",
    "learner": "gcr.runtime.roles.learner:run",
    "reward_learner": "gcr.runtime.roles.reward_learner:run",
    "reward_predictor": "gcr.runtime.roles.reward_predictor:run",
    "goal_classifier": "gcr.runtime.roles.goal_classifier:run",
}

#: Name of the CURVE client key pair roles present (``gcr keys DIR`` creates it).
KEY_ENV = "GCR_KEY_NAME"


def addresses_for(cfg: TrainConfig) -> RuntimeAddresses:
    """The channel addresses of a run, from its runtime section."""
    rt = cfg.runtime
    base = rt.base_port if rt.base_port is not None else 5555
    addr = RuntimeAddresses.local(base, rt.host)
    if rt.bind_host:
        addr = addr.with_host(rt.host, bind_host=rt.bind_host)
    if rt.keys_dir:
        import dataclasses

        addr = dataclasses.replace(addr, keys_dir=str(rt.keys_dir))
    return addr


class RoleBase:
    """Loads the run config, opens the transport and the heartbeat; subclasses fill ``status``."""

    def __init__(self, ctx, role: str, run_dir: str | os.PathLike, addresses: dict | None = None):
        self.ctx, self.role = ctx, role
        self.run_dir = Path(run_dir)
        self.cfg = TrainConfig.load(self.run_dir)
        self.addresses = RuntimeAddresses.from_dict(addresses) if addresses else addresses_for(self.cfg)
        self.log = logging.getLogger(f"gcr.role.{role}")
        nice = int(self.cfg.runtime.nice.get(role, 0))
        if nice:
            try:
                os.nice(nice)
            except OSError:
                self.log.warning("could not lower the priority of %s by %d", role, nice)
        threads = int(self.cfg.runtime.threads.get(role, 1))
        if "torch" in __import__("sys").modules or role != "goal_classifier":
            cap_threads(threads)
        keys = self.addresses.keys_dir
        self.transport = Transport(Path(keys) if keys else None, client=os.environ.get(KEY_ENV, "client"))
        self.state_dir = self.run_dir / role
        self.state_dir.mkdir(parents=True, exist_ok=True)
        self.started = time.monotonic()
        self._status: dict[str, Any] = {"phase": "starting"}
        self._status_lock = threading.Lock()
        self.heartbeat = HeartbeatSender(
            self.addresses.connect_address("heartbeats"),
            role,
            interval=self.cfg.runtime.heartbeat_s,
            transport=self.transport,
            status=self.status,
        )

    def address(self, channel: str, bind: bool = False) -> str:
        return self.addresses.bind_address(channel) if bind else self.addresses.connect_address(channel)

    def set_status(self, **values) -> None:
        with self._status_lock:
            self._status = {**self._status, **values}

    def status(self) -> dict:
        with self._status_lock:
            return {
                **self._status,
                "uptime_s": round(time.monotonic() - self.started, 1),
                "incarnation": self.ctx.incarnation,
            }

    def close(self, *components) -> None:
        for c in components:
            if c is None:
                continue
            try:
                c.close()
            except Exception:  # noqa: BLE001 - closing goes on for the others
                self.log.debug("closing %r failed", c, exc_info=True)
        self.heartbeat.close()
        self.transport.close(timeout=2.0)


class RateMeter:
    """Events per second over a sliding window (for status lines)."""

    def __init__(self, window_s: float = 20.0):
        self.window_s = window_s
        self._marks: list[tuple[float, int]] = []

    def rate(self, count: int, now: float | None = None) -> float:
        now = time.monotonic() if now is None else now
        self._marks.append((now, count))
        while len(self._marks) > 2 and now - self._marks[1][0] > self.window_s:
            self._marks.pop(0)
        t0, c0 = self._marks[0]
        return (count - c0) / (now - t0) if now > t0 else 0.0
