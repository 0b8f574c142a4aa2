"""The one interface between an operator's device and gcr: poll a :class:`TeleopState`.

Demonstration recording (``gcr collect --teleop``), human interventions during ``gcr train``
(HIL-SERL style) and the ``human`` goal classifier all read a device through ``poll()``, which
never blocks: a device driver (keyboard, SpaceMouse, gamepad) keeps its newest state from its own
event thread. Actions use the tasks' layout: end-effector deltas then gripper, each in [-1, 1].
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np


@dataclass
class TeleopState:
    #: The operator's action (task layout, in [-1, 1]); None while the operator gives none.
    action: np.ndarray | None = None
    #: The operator has taken over (intervention key / button held or toggled on).
    intervening: bool = False
    #: The operator marked the current step a success (a key press; reported once).
    success: bool = False
    #: E-stop, latched: on from the operator's stop press until the next press. While it is on the
    #: arm halts and the run pauses (nothing is lost); recording discards the episode in progress.
    stop: bool = False
    #: Monotonic time of the device's newest event (0: none yet).
    stamp: float = 0.0
    extra: dict = field(default_factory=dict)


@runtime_checkable
class TeleopDevice(Protocol):
    def poll(self) -> TeleopState:
        """The newest state; never blocks. ``success`` is one-shot (cleared by reading it); ``stop`` is latched."""
        ...

    def close(self) -> None: ...


class ScriptedDevice:
    """A device that replays a list of states, one per poll, then repeats the last (tests, replays)."""

    def __init__(self, states: Iterable[TeleopState]):
        self.states = list(states) or [TeleopState()]
        self.i = 0

    def poll(self) -> TeleopState:
        s = self.states[min(self.i, len(self.states) - 1)]
        self.i += 1
        return s

    def close(self) -> None:
        pass
