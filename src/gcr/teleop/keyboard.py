"""Keyboard teleoperation through ``pynput``: hold keys to move, press keys to grip, take over, mark success.

Default key map (change any key with :class:`KeyMap`; names are characters or pynput key names):

========================  ==========================================
``w`` / ``s``             +x / -x (away from / towards the robot base's front)
``a`` / ``d``             +y / -y
``r`` / ``f``             +z / -z (up / down)
``j`` / ``l``             +roll / -roll (tasks with free rotation)
``i`` / ``k``             +pitch / -pitch
``q`` / ``e``             +yaw / -yaw
``c`` / ``o``             close / open the gripper (stays until the other key)
``t``                     takeover toggle (``intervening``)
``enter``                 success (reported once per press)
``esc``                   e-stop: on until pressed again
========================  ==========================================

Motion keys act while held (opposite keys cancel); pynput's listener is global, so keys
typed into any window of the desktop session move the arm. The listener needs an X display
(or ``PYNPUT_BACKEND=uinput`` as root); it is created only by :meth:`KeyboardDevice.start`, and the
handlers :meth:`~KeyboardDevice.on_press` / :meth:`~KeyboardDevice.on_release` are plain methods,
so tests and other front ends can feed key events directly.
"""

from __future__ import annotations

import os
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass, fields

from gcr.errors import GcrError
from gcr.teleop.common import DEFAULT_ACTION_NAMES, EventDevice


@dataclass(frozen=True)
class KeyMap:
    x_plus: str = "w"
    x_minus: str = "s"
    y_plus: str = "a"
    y_minus: str = "d"
    z_plus: str = "r"
    z_minus: str = "f"
    roll_plus: str = "j"
    roll_minus: str = "l"
    pitch_plus: str = "i"
    pitch_minus: str = "k"
    yaw_plus: str = "q"
    yaw_minus: str = "e"
    gripper_close: str = "c"
    gripper_open: str = "o"
    intervene: str = "t"
    success: str = "enter"
    stop: str = "esc"

    def __post_init__(self) -> None:
        keys = [getattr(self, f.name) for f in fields(self)]
        dup = sorted({k for k in keys if keys.count(k) > 1})
        if dup:
            raise GcrError(f"keyboard key map assigns {dup} to more than one function; give each its own key")

    def describe(self) -> str:
        return ", ".join(f"{f.name}={getattr(self, f.name)}" for f in fields(self))


def key_name(key: object) -> str | None:
    """A pynput ``KeyCode`` (its character), ``Key`` (its name) or a plain string, lower-cased."""
    if isinstance(key, str):
        return key.lower()
    char = getattr(key, "char", None)
    if char:
        return str(char).lower()
    name = getattr(key, "name", None)
    return str(name).lower() if name else None


def display_problem() -> str | None:
    """Why pynput cannot listen here, or None (the check pynput's own import error would make, said plainly)."""
    if (
        not sys.platform.startswith("linux")
        or os.environ.get("PYNPUT_BACKEND")
        or os.environ.get("PYNPUT_BACKEND_KEYBOARD")
    ):
        return None
    if os.environ.get("DISPLAY"):
        return None
    return (
        "the keyboard device listens through pynput, which needs an X display and DISPLAY is not set: run "
        "in a desktop session (or `ssh -X`, or export DISPLAY=:0 for the local screen), or run as root with "
        "PYNPUT_BACKEND=uinput to read /dev/input directly; or use --teleop spacemouse/gamepad"
    )


class KeyboardDevice(EventDevice):
    def __init__(
        self,
        action_names: Sequence[str] = DEFAULT_ACTION_NAMES,
        speed: float = 1.0,
        keymap: KeyMap | None = None,
        toggle_debounce_s: float = 0.3,
        listen: bool = False,
    ):
        super().__init__(action_names, speed)
        self.keymap = keymap or KeyMap()
        #: X11 auto-repeat sends a held key as repeated presses: a toggle ignores repeats this close.
        self.toggle_debounce_s = toggle_debounce_s
        self._held: set[str] = set()
        self._last_toggle = -1e9
        self._listener = None
        m = self.keymap
        self._axes = [
            (m.x_plus, m.x_minus),
            (m.y_plus, m.y_minus),
            (m.z_plus, m.z_minus),
            (m.roll_plus, m.roll_minus),
            (m.pitch_plus, m.pitch_minus),
            (m.yaw_plus, m.yaw_minus),
        ]
        if listen:
            self.start()

    def start(self) -> None:
        """Create and start the pynput listener (its own thread calls the handlers)."""
        if self._listener is not None:
            return
        if problem := display_problem():
            raise GcrError(problem)
        try:
            from pynput import keyboard
        except ImportError as e:  # pynput raises ImportError when its backend cannot start
            raise GcrError(
                f"pynput cannot listen to the keyboard here ({str(e).splitlines()[0]}); run in a "
                "desktop session with DISPLAY set, or with PYNPUT_BACKEND=uinput as root"
            ) from e
        self._listener = keyboard.Listener(on_press=self.on_press, on_release=self.on_release)
        self._listener.start()

    def _update_motion(self) -> None:
        for i, (plus, minus) in enumerate(self._axes):
            self.motion[i] = float(plus in self._held) - float(minus in self._held)

    def on_press(self, key: object) -> None:
        name = key_name(key)
        if name is None:
            return
        m = self.keymap
        if name == m.success:
            self.mark_success()
        elif name == m.stop:
            if name not in self._held:  # auto-repeat of a held key must not toggle the e-stop off again
                self.mark_stop()
        elif name == m.intervene:
            now = time.monotonic()
            if name not in self._held and now - self._last_toggle >= self.toggle_debounce_s:
                self._last_toggle = now
                self.toggle_intervening()
        with self._lock:
            self._held.add(name)
            if name == m.gripper_close:
                self.gripper = 1.0
            elif name == m.gripper_open:
                self.gripper = -1.0
            self._update_motion()
            self._touch()

    def on_release(self, key: object) -> None:
        name = key_name(key)
        if name is None:
            return
        with self._lock:
            self._held.discard(name)
            self._update_motion()
            self._touch()

    def close(self) -> None:
        if self._listener is not None:
            self._listener.stop()
            self._listener = None
        super().close()
