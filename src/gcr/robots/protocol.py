"""What robot server and client agree on: the task description, the safety limits, the errors.

Messages travel as :mod:`gcr.messaging.messages` (msgpack header + raw array frames) over
:mod:`gcr.messaging.reqrep`; this module only fixes the request kinds and the bodies' fields.
Requests: ``describe``, ``observe``, ``act``, ``reset``, ``stop``, ``estop``, ``resume``, ``status``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from gcr.errors import GcrError
from gcr.messaging.queues import Counters

__all__ = [
    "DEFAULT_ADDRESS",
    "KINDS",
    "EStopped",
    "RobotError",
    "RobotSpec",
    "RobotUnreachable",
    "SafetyFilter",
    "SafetyLimits",
]

#: Where ``gcr robot serve`` binds unless told otherwise (loopback: no CURVE keys needed).
DEFAULT_ADDRESS = "tcp://127.0.0.1:5710"
KINDS = ("describe", "observe", "act", "reset", "stop", "estop", "resume", "status")
RESET_MODES = ("home", "scripted", "operator")
_POS = ("dx", "dy", "dz")


class RobotError(GcrError):
    """A robot server failed, died or answered late; the message says what and what to do."""


class RobotUnreachable(RobotError):
    """No robot server answered at the address (not started, wrong address or keys)."""


class EStopped(RobotError):
    """The arm is e-stopped: nothing moved. Resume (``gcr robot resume ADDRESS``), then step again;
    the episode and everything collected so far are intact."""


@dataclass(frozen=True)
class RobotSpec:
    """The answer to ``describe``: everything a client needs to build its spaces without a simulator."""

    task: str
    action_names: tuple[str, ...]
    cameras: tuple[str, ...]
    image_size: int
    proprio_dim: int
    privileged_dim: int
    control_hz: float
    episode_length: int
    #: True when the backend is a simulator with its own success check (``sim_success`` in info).
    simulator: bool
    #: Metres of end-effector motion per unit of a position action (for the workspace box); None: unknown.
    action_scale_m: float | None = None
    #: The server's own safety limits (it clips again whatever the client sends).
    safety: dict = dataclasses.field(default_factory=dict)

    @property
    def control_period_s(self) -> float:
        return 1.0 / self.control_hz

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: Any) -> RobotSpec:
        if not isinstance(d, dict):
            raise RobotError(f"a robot server's describe reply is not a map: {d!r:.200}")
        names = {f.name for f in dataclasses.fields(cls)}
        missing = names - set(d) - {"action_scale_m", "safety"}
        if missing:
            raise RobotError(f"a robot server's describe reply lacks {sorted(missing)}: is it the same gcr version?")
        kw = {k: v for k, v in d.items() if k in names}
        for k in ("action_names", "cameras"):
            kw[k] = tuple(kw[k])
        return cls(**kw)


@dataclass
class SafetyLimits:
    """Per-step action limits and a workspace box for the end effector (both clip and count).

    ``max_action`` bounds every non-gripper action dimension (in action units, 1.0 = no limit
    beyond the contract's [-1, 1]). The box (metres, the backend's frame) shrinks the position
    part of an action so the end effector's predicted next position stays inside; it needs
    the backend's end-effector position and ``action_scale_m``.
    """

    max_action: float = 1.0
    workspace_low: tuple[float, float, float] | None = None
    workspace_high: tuple[float, float, float] | None = None

    def validate(self) -> SafetyLimits:
        if not 0.0 < self.max_action <= 1.0:
            raise GcrError(f"max_action {self.max_action} must be in (0, 1]")
        if (self.workspace_low is None) != (self.workspace_high is None):
            raise GcrError("give both workspace_low and workspace_high (x, y, z in metres), or neither")
        if self.workspace_low is not None:
            lo, hi = np.asarray(self.workspace_low, float), np.asarray(self.workspace_high, float)
            if lo.shape != (3,) or hi.shape != (3,) or not np.all(lo < hi):
                raise GcrError(f"workspace box {list(lo)}..{list(hi)} needs three lows below three highs (metres)")
        return self

    @property
    def has_box(self) -> bool:
        return self.workspace_low is not None

    def to_dict(self) -> dict:
        return {
            "max_action": self.max_action,
            "workspace_low": list(self.workspace_low) if self.workspace_low is not None else None,
            "workspace_high": list(self.workspace_high) if self.workspace_high is not None else None,
        }

    @classmethod
    def parse_box(cls, text: str | None) -> tuple[tuple[float, ...], tuple[float, ...]] | tuple[None, None]:
        """``"x0,y0,z0,x1,y1,z1"`` → (low, high); None → (None, None)."""
        if not text:
            return None, None
        try:
            v = [float(x) for x in text.split(",")]
        except ValueError:
            v = []
        if len(v) != 6:
            raise GcrError(f"workspace {text!r}: expected six numbers x0,y0,z0,x1,y1,z1 in metres")
        return tuple(v[:3]), tuple(v[3:])


class SafetyFilter:
    """Applies :class:`SafetyLimits` to actions; counts ``action_clips`` and ``workspace_clips``.

    Client and server each run one: the client so the policy's data records what was sent, the
    server because it must not trust any client.
    """

    def __init__(self, limits: SafetyLimits, action_names: tuple[str, ...], action_scale_m: float | None):
        self.limits = limits.validate()
        self.action_names = tuple(action_names)
        self.scale = action_scale_m
        self.counters = Counters(("action_clips", "workspace_clips"))
        self._free = np.array([n != "gripper" for n in self.action_names])
        if limits.has_box:
            if self.action_names[:3] != _POS:
                raise GcrError(
                    f"a workspace box needs actions that start with {list(_POS)}, this task has "
                    f"{list(self.action_names)}"
                )
            if not self.scale:
                raise GcrError(
                    "a workspace box needs the backend's action scale (metres per action unit); "
                    "this backend does not report one"
                )
            self._lo = np.asarray(limits.workspace_low, float)
            self._hi = np.asarray(limits.workspace_high, float)

    def __call__(self, action: np.ndarray, ee_pos: np.ndarray | None) -> np.ndarray:
        a = np.clip(np.asarray(action, dtype=np.float64), -1.0, 1.0)
        m = self.limits.max_action
        if m < 1.0:
            limited = np.where(self._free, np.clip(a, -m, m), a)
            if not np.array_equal(limited, a):
                self.counters.inc("action_clips")
            a = limited
        if self.limits.has_box and ee_pos is not None:
            pos = np.asarray(ee_pos, float)[:3]
            target = np.clip(pos + a[:3] * self.scale, self._lo, self._hi)
            # Outside the box already: allow only motion back towards it.
            delta = np.clip((target - pos) / self.scale, -1.0, 1.0)
            if not np.allclose(delta, a[:3], atol=1e-9):
                self.counters.inc("workspace_clips")
                a[:3] = delta
        return a.astype(np.float32)
