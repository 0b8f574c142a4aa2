"""Teleoperation: devices that give an operator's action, takeover and success key (see ``base``).

``open_device("keyboard" | "spacemouse" | "gamepad", **options)`` opens a driver; each module
documents its controls. Recording operator demos: :mod:`gcr.teleop.record`; the operator as
goal classifier: :mod:`gcr.teleop.human_goal`.
"""

from __future__ import annotations

from gcr.errors import GcrError
from gcr.teleop.base import ScriptedDevice, TeleopDevice, TeleopState

#: Device names accepted by :func:`open_device` (and ``gcr collect --teleop``).
DEVICES = ("keyboard", "spacemouse", "gamepad")


def open_device(name: str, **options) -> TeleopDevice:
    """Open a teleop device by name; ``options`` go to its driver (``action_names``, ``speed``, ...).

    keyboard: ``keymap`` (a KeyMap), ``toggle_debounce_s``; spacemouse: ``path`` (hidraw node),
    ``full_scale``, ``dead_zone``, ``axis_map``, ``buttons``; gamepad: ``index``, ``mapping``,
    ``dead_zone``. A missing device or display raises a GcrError that says what to do.
    """
    if name == "keyboard":
        from gcr.teleop.keyboard import KeyboardDevice

        _check_options(name, options, KeyboardDevice)
        return KeyboardDevice(listen=True, **options)
    if name == "spacemouse":
        from gcr.teleop.spacemouse import SpaceMouseDevice, open_spacemouse

        _check_options(name, options, SpaceMouseDevice, open_spacemouse)
        return open_spacemouse(**options)
    if name == "gamepad":
        from gcr.teleop.gamepad import GamepadDevice, open_gamepad

        _check_options(name, options, GamepadDevice, open_gamepad)
        return open_gamepad(**options)
    raise GcrError(f"unknown teleop device {name!r}; choose one of {', '.join(DEVICES)}")


def _check_options(name: str, options: dict, *callables) -> None:
    import inspect

    internal = {"self", "options", "listen", "hid_device", "joystick"}
    valid = {p for c in callables for p in inspect.signature(c).parameters} - internal
    if bad := sorted(set(options) - valid):
        raise GcrError(f"unknown option(s) {bad} for the {name} device; valid: {', '.join(sorted(valid))}")


__all__ = ["DEVICES", "ScriptedDevice", "TeleopDevice", "TeleopState", "open_device"]
