"""Gamepad teleoperation through ``pygame``'s joystick module (SDL2; Xbox / PlayStation / generic pads).

Default layout (SDL's Linux numbering of an Xbox-style pad; change :class:`GamepadMap` for others):

=====================  =====================================================
left stick             x (push up: +x) and y (push left: +y)
right stick            z (push up: +z) and yaw (push left: +yaw)
A (button 0)           toggle the gripper (close / open)
B (button 1)           takeover toggle (``intervening``)
Y (button 3)           success (once per press)
Back / Select (6)      e-stop: on until pressed again
=====================  =====================================================

The event thread pumps pygame's event queue and hands each event to
:meth:`GamepadDevice.handle_event`, a plain method tests call with ``pygame.event.Event``
objects. No window opens: without a display, SDL's ``dummy`` video driver is selected.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gcr.errors import GcrError
from gcr.teleop.common import DEFAULT_ACTION_NAMES, EventDevice


@dataclass(frozen=True)
class GamepadMap:
    #: Robot axis (dx dy dz droll dpitch dyaw) <- (joystick axis index, sign); None: not driven.
    axes: tuple[tuple[int, float] | None, ...] = ((1, -1.0), (0, -1.0), (4, -1.0), None, None, (3, -1.0))
    gripper: int | None = 0
    intervene: int | None = 1
    success: int | None = 3
    stop: int | None = 6


def _pygame():
    os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    if not os.environ.get("DISPLAY") and not os.environ.get("WAYLAND_DISPLAY"):
        os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
    try:
        import pygame
    except ImportError as e:
        raise GcrError("the gamepad device needs pygame: pip install pygame") from e
    return pygame


class GamepadDevice(EventDevice):
    def __init__(
        self,
        action_names: Sequence[str] = DEFAULT_ACTION_NAMES,
        speed: float = 1.0,
        mapping: GamepadMap | None = None,
        dead_zone: float = 0.1,
        joystick=None,
        poll_hz: float = 100.0,
    ):
        super().__init__(action_names, speed)
        self.mapping = mapping or GamepadMap()
        if len(self.mapping.axes) != 6:
            raise GcrError("GamepadMap.axes needs six entries (dx dy dz droll dpitch dyaw), None for an unused one")
        self.dead_zone = float(dead_zone)
        self._axis_values: dict[int, float] = {}
        self.joystick = joystick
        self.poll_hz = poll_hz
        if joystick is not None:
            self._start_thread(self._loop, "gcr-gamepad")

    def _update_motion(self) -> None:
        for i, entry in enumerate(self.mapping.axes):
            if entry is None:
                self.motion[i] = 0.0
                continue
            src, sign = entry
            v = float(np.clip(self._axis_values.get(src, 0.0), -1.0, 1.0))
            v = 0.0 if abs(v) < self.dead_zone else np.sign(v) * (abs(v) - self.dead_zone) / (1 - self.dead_zone)
            self.motion[i] = sign * v

    def handle_event(self, event) -> None:
        """Apply one pygame event (JOYAXISMOTION, JOYBUTTONDOWN); other events are ignored."""
        pygame = _pygame()
        m = self.mapping
        if event.type == pygame.JOYAXISMOTION:
            with self._lock:
                self._axis_values[int(event.axis)] = float(event.value)
                self._update_motion()
                self._touch()
        elif event.type == pygame.JOYBUTTONDOWN:
            b = int(event.button)
            if b == m.success:
                self.mark_success()
            elif b == m.stop:
                self.mark_stop()
            elif b == m.intervene:
                self.toggle_intervening()
            elif b == m.gripper:
                with self._lock:
                    self.gripper = -self.gripper
                    self._touch()
        elif event.type == getattr(pygame, "JOYDEVICEREMOVED", -1):
            raise GcrError("the gamepad was unplugged; plug it in and open the device again")

    def _loop(self) -> None:
        pygame = _pygame()
        period = 1.0 / self.poll_hz
        while not self._closing.is_set():
            mine = getattr(self.joystick, "get_instance_id", lambda: None)()
            for event in pygame.event.get():
                if mine is None or getattr(event, "instance_id", mine) == mine:
                    self.handle_event(event)
            time.sleep(period)


def open_gamepad(index: int = 0, **options) -> GamepadDevice:
    """Initialise SDL's joystick module (dummy video driver when headless) and open pad ``index``."""
    pygame = _pygame()
    pygame.display.init()  # the event queue lives in the video subsystem
    pygame.joystick.init()
    count = pygame.joystick.get_count()
    if index >= count:
        raise GcrError(
            f"gamepad {index} not found ({count} joystick(s) connected): plug the pad in (wireless: "
            "pair it first), check `ls /dev/input/js*` and that your user may read /dev/input "
            "(the input group), or pass index=N"
        )
    joystick = pygame.joystick.Joystick(index)
    joystick.init()
    return GamepadDevice(joystick=joystick, **options)
