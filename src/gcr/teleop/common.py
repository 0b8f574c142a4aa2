"""What the keyboard, SpaceMouse and gamepad drivers share: a locked newest state and the task layout.

Every driver turns its events into one 6-D motion (``dx dy dz droll dpitch dyaw``, each in
[-1, 1]) and a gripper command (+1 closed, -1 open, the tasks' convention); the task's
``action_names`` pick the dimensions it takes, so one device drives pick_cube (dx dy dz gripper)
and lift (all seven) alike. Drivers update the state from their own event thread; ``poll()``
only copies it under a lock, so it never blocks on the device.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

import numpy as np

from gcr.errors import GcrError
from gcr.teleop.base import TeleopState

#: Every dimension a device can drive, in the order of :attr:`EventDevice.motion` (+ gripper).
CANONICAL = ("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper")
#: pick_cube's layout: the default when a device is opened without a task.
DEFAULT_ACTION_NAMES = ("dx", "dy", "dz", "gripper")


def action_indices(action_names: Sequence[str]) -> list[int]:
    """Where each task action dimension sits in :data:`CANONICAL`; unknown names are an error."""
    unknown = [n for n in action_names if n not in CANONICAL]
    if unknown:
        raise GcrError(
            f"teleop devices drive {list(CANONICAL)}; the task's action dimension(s) {unknown} "
            "have no device axis: record this task with a scripted expert instead"
        )
    return [CANONICAL.index(n) for n in action_names]


class EventDevice:
    """Base of the drivers: event handlers write under a lock, :meth:`poll` reads a copy.

    ``success`` is latched by the handler and cleared when a poll reports it, so a press between
    two polls is never missed and is reported once per press. ``stop`` is an e-stop: a press turns
    it on and it stays on, poll after poll, until the next press (a deliberate resume).
    """

    def __init__(self, action_names: Sequence[str] = DEFAULT_ACTION_NAMES, speed: float = 1.0):
        if not 0.0 < speed <= 1.0:
            raise GcrError(f"teleop speed must be in (0, 1], got {speed}")
        self.action_names = tuple(action_names)
        self._index = action_indices(self.action_names)
        self.speed = float(speed)
        self._lock = threading.Lock()
        self.motion = np.zeros(6)
        self.gripper = -1.0
        self.intervening = False
        self._success = False
        self._stop = False
        self.stamp = 0.0
        #: An exception the event thread died of; poll() raises it as a GcrError.
        self.error: BaseException | None = None
        self._thread: threading.Thread | None = None
        self._closing = threading.Event()

    # --- called by handlers (with the lock held by the caller via `_update`) ---------------
    def _touch(self) -> None:
        self.stamp = time.monotonic()

    def mark_success(self) -> None:
        with self._lock:
            self._success = True
            self._touch()

    def mark_stop(self) -> None:
        with self._lock:
            self._stop = not self._stop
            self._touch()

    def toggle_intervening(self) -> None:
        with self._lock:
            self.intervening = not self.intervening
            self._touch()

    def action(self) -> np.ndarray:
        full = np.concatenate([np.clip(self.motion * self.speed, -1.0, 1.0), [self.gripper]])
        return full[self._index].astype(np.float32)

    def poll(self) -> TeleopState:
        if self.error is not None:
            raise GcrError(
                f"{type(self).__name__}: the device's event thread stopped ({self.error}); "
                "check the device connection and open it again"
            )
        with self._lock:
            state = TeleopState(
                action=self.action(),
                intervening=self.intervening,
                success=self._success,
                stop=self._stop,
                stamp=self.stamp,
            )
            self._success = False
        return state

    # --- event thread -----------------------------------------------------------------------
    def _start_thread(self, target, name: str) -> None:
        def run() -> None:
            try:
                target()
            except BaseException as e:  # noqa: BLE001 - reported by the next poll()
                if not self._closing.is_set():
                    self.error = e

        self._thread = threading.Thread(target=run, name=name, daemon=True)
        self._thread.start()

    def close(self) -> None:
        self._closing.set()
        if self._thread is not None and self._thread is not threading.current_thread():
            self._thread.join(1.0)
        self._thread = None

    def __enter__(self):
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
