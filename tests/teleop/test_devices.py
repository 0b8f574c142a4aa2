"""Keyboard, SpaceMouse and gamepad drivers driven by injected events (no hardware, no display)."""

from __future__ import annotations

import struct
import time
from types import SimpleNamespace

import numpy as np
import pytest

from gcr.errors import GcrError
from gcr.teleop import DEVICES, TeleopDevice, open_device
from gcr.teleop.gamepad import GamepadDevice, GamepadMap
from gcr.teleop.keyboard import KeyboardDevice, KeyMap
from gcr.teleop.spacemouse import SpaceMouseDevice


def key(char=None, name=None):
    """Stand-ins for pynput's KeyCode (has .char) and Key (has .name) objects."""
    return SimpleNamespace(char=char, name=name)


# ---------------------------------------------------------------------------------------- keyboard


def test_keyboard_held_keys_move_and_one_shot_flags():
    kb = KeyboardDevice(toggle_debounce_s=0.0)
    assert isinstance(kb, TeleopDevice)
    np.testing.assert_array_equal(kb.poll().action, [0, 0, 0, -1])  # open gripper, no motion
    kb.on_press(key(char="w"))
    kb.on_press(key(char="A"))  # shift held: still the 'a' key
    kb.on_press("r")
    np.testing.assert_array_equal(kb.poll().action, [1, 1, 1, -1])
    kb.on_press("s")  # opposite keys cancel
    kb.on_release(key(char="a"))
    np.testing.assert_array_equal(kb.poll().action, [0, 0, 1, -1])
    kb.on_press("c")
    kb.on_release("c")
    assert kb.poll().action[-1] == 1.0  # the gripper stays closed after the key is let go
    kb.on_press(key(name="enter"))
    s = kb.poll()
    assert s.success and not s.stop and s.stamp > 0
    assert not kb.poll().success  # reported once
    kb.on_press(key(name="esc"))
    kb.on_press(key(name="esc"))  # auto-repeat while held: still on
    assert kb.poll().stop and kb.poll().stop  # latched: the e-stop holds until the next press
    kb.on_release(key(name="esc"))
    kb.on_press(key(name="esc"))
    assert not kb.poll().stop
    kb.on_press("t")
    kb.on_release("t")
    assert kb.poll().intervening
    kb.on_press("t")
    kb.on_release("t")
    assert not kb.poll().intervening
    kb.close()


def test_keyboard_rotation_keys_follow_the_task_layout():
    kb = KeyboardDevice(action_names=("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"), speed=0.5)
    kb.on_press("q")
    kb.on_press("i")
    np.testing.assert_allclose(kb.poll().action, [0, 0, 0, 0, 0.5, 0.5, -1])
    with pytest.raises(GcrError, match="no device axis"):
        KeyboardDevice(action_names=("dx", "joint3"))


def test_keyboard_toggle_ignores_autorepeat_and_keymap_checks_duplicates():
    kb = KeyboardDevice(toggle_debounce_s=10.0)
    for _ in range(5):  # X11 autorepeat: press/release pairs while held
        kb.on_press("t")
        kb.on_release("t")
    assert kb.poll().intervening
    with pytest.raises(GcrError, match="more than one"):
        KeyMap(success="w")
    kb2 = KeyboardDevice(keymap=KeyMap(success="space", x_plus="up"))
    kb2.on_press(key(name="up"))
    kb2.on_press(key(name="space"))
    s = kb2.poll()
    assert s.success and s.action[0] == 1.0


def test_keyboard_without_display_names_the_fix(monkeypatch):
    for var in ("DISPLAY", "PYNPUT_BACKEND", "PYNPUT_BACKEND_KEYBOARD"):
        monkeypatch.delenv(var, raising=False)
    with pytest.raises(GcrError, match="DISPLAY"):
        open_device("keyboard")
    kb = KeyboardDevice()  # no listener until start(): handlers still work
    with pytest.raises(GcrError, match="X display"):
        kb.start()


def test_keyboard_start_wires_pynput_listener_to_the_handlers(monkeypatch):
    monkeypatch.setenv("PYNPUT_BACKEND", "dummy")  # pynput's import-only backend: real Key/KeyCode classes
    from pynput import keyboard

    made = []

    class FakeListener:
        def __init__(self, on_press, on_release):
            self.on_press, self.on_release, self.started, self.stopped = on_press, on_release, False, False
            made.append(self)

        def start(self):
            self.started = True

        def stop(self):
            self.stopped = True

    monkeypatch.setattr(keyboard, "Listener", FakeListener)
    kb = open_device("keyboard", action_names=("dx", "dy", "dz", "gripper"))
    (listener,) = made
    assert listener.started
    listener.on_press(keyboard.KeyCode.from_char("w"))
    listener.on_press(keyboard.KeyCode.from_char("c"))
    np.testing.assert_array_equal(kb.poll().action, [1, 0, 0, 1])
    listener.on_release(keyboard.KeyCode.from_char("w"))
    assert kb.poll().action[0] == 0
    kb.close()
    assert listener.stopped


def test_factory_rejects_unknown_names_and_options():
    with pytest.raises(GcrError, match="unknown teleop device 'joystick'.*keyboard, spacemouse, gamepad"):
        open_device("joystick")
    with pytest.raises(GcrError, match="unknown option.*'sped'"):
        open_device("keyboard", sped=0.5)
    assert DEVICES == ("keyboard", "spacemouse", "gamepad")


# ---------------------------------------------------------------------------------------- spacemouse


def report(rid, *values, fmt="h"):
    return bytes([rid]) + struct.pack(f"<{len(values)}{fmt}", *values)


def test_spacemouse_parses_translation_rotation_and_buttons():
    sm = SpaceMouseDevice(
        action_names=("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"), full_scale=350, dead_zone=0.1
    )
    # Push the cap away (device -y), to the left (device -x), no lift: +x, +y on the robot.
    sm.feed(report(1, -350, -350, 0))
    a = sm.poll().action
    np.testing.assert_allclose(a[:3], [1, 1, 0])
    s = sm.poll()
    assert s.intervening  # deflected cap = operator intervening (no intervene button configured)
    # Inside the dead zone: no drift.
    sm.feed(report(1, 20, -30, 10))
    np.testing.assert_allclose(sm.poll().action[:3], 0)
    # Older models: rotation as report 2. Twist (device +rz): -yaw.
    sm.feed(report(2, 0, 0, 350))
    np.testing.assert_allclose(sm.poll().action[3:6], [0, 0, -1])
    # Newer models: translation + rotation in one 12-byte report 1; half deflection past a 0.1 dead zone.
    sm.feed(report(1, 0, 0, -175, 0, 0, 0))
    np.testing.assert_allclose(sm.poll().action[:6], [0, 0, (0.5 - 0.1) / 0.9, 0, 0, 0], atol=1e-6)
    assert sm.poll().intervening  # lifting the cap is a deflection too
    # Buttons: left toggles the gripper on press (not on release), right marks success once.
    assert sm.poll().action[-1] == -1.0
    sm.feed(bytes([3, 0b01]))
    assert sm.poll().action[-1] == 1.0
    sm.feed(bytes([3, 0b01]))  # still held: no second toggle
    sm.feed(bytes([3, 0b00]))
    assert sm.poll().action[-1] == 1.0
    sm.feed(bytes([3, 0b10]))
    assert sm.poll().success and not sm.poll().success
    sm.feed(bytes([9, 1, 2]))
    assert sm.counters["unknown_reports"] == 1


class FakeHid:
    def __init__(self, reports):
        self.reports, self.closed = list(reports), False

    def read(self, n, timeout_ms):
        if self.reports:
            return list(self.reports.pop(0))
        time.sleep(timeout_ms / 1000)
        return []

    def close(self):
        self.closed = True


def test_spacemouse_read_thread_keeps_the_newest_state():
    fake = FakeHid([report(1, 0, -350, 0), report(3, 0b10, fmt="B")])
    sm = SpaceMouseDevice(hid_device=fake, read_timeout_ms=5)
    deadline = time.monotonic() + 2
    while time.monotonic() < deadline and sm.counters["reports"] < 2:
        time.sleep(0.01)
    s = sm.poll()
    assert s.action[0] == 1.0 and s.success
    sm.close()
    assert fake.closed


def test_spacemouse_thread_error_surfaces_in_poll():
    class Broken(FakeHid):
        def read(self, n, timeout_ms):
            raise OSError("read error")

    sm = SpaceMouseDevice(hid_device=Broken([]))
    time.sleep(0.05)
    with pytest.raises(GcrError, match="event thread stopped.*read error"):
        sm.poll()
    sm.close()


def test_spacemouse_missing_device_is_a_clear_error(monkeypatch):
    import hid

    monkeypatch.setattr(hid, "enumerate", lambda *a, **k: [])
    with pytest.raises(GcrError, match="no 3Dconnexion SpaceMouse found.*udev"):
        open_device("spacemouse")


# ---------------------------------------------------------------------------------------- gamepad


@pytest.fixture
def pygame_dummy(monkeypatch):
    monkeypatch.setenv("SDL_VIDEODRIVER", "dummy")
    monkeypatch.setenv("PYGAME_HIDE_SUPPORT_PROMPT", "1")
    import pygame

    pygame.display.init()
    yield pygame
    pygame.display.quit()


def test_gamepad_events_become_actions(pygame_dummy):
    pg = pygame_dummy
    gp = GamepadDevice(action_names=("dx", "dy", "dz", "dyaw", "gripper"), dead_zone=0.1)
    gp.handle_event(pg.event.Event(pg.JOYAXISMOTION, axis=1, value=-1.0, joy=0, instance_id=0))  # stick up
    gp.handle_event(pg.event.Event(pg.JOYAXISMOTION, axis=0, value=0.05, joy=0, instance_id=0))  # dead zone
    gp.handle_event(pg.event.Event(pg.JOYAXISMOTION, axis=3, value=0.55, joy=0, instance_id=0))  # right stick
    np.testing.assert_allclose(gp.poll().action, [1, 0, 0, -0.5, -1], atol=1e-6)
    gp.handle_event(pg.event.Event(pg.JOYBUTTONDOWN, button=0, joy=0, instance_id=0))
    assert gp.poll().action[-1] == 1.0
    gp.handle_event(pg.event.Event(pg.JOYBUTTONDOWN, button=1, joy=0, instance_id=0))
    gp.handle_event(pg.event.Event(pg.JOYBUTTONDOWN, button=3, joy=0, instance_id=0))
    s = gp.poll()
    assert s.intervening and s.success and not s.stop
    gp.handle_event(pg.event.Event(pg.JOYBUTTONDOWN, button=6, joy=0, instance_id=0))
    assert gp.poll().stop
    with pytest.raises(GcrError, match="six entries"):
        GamepadDevice(mapping=GamepadMap(axes=((0, 1.0),)))


def test_gamepad_thread_reads_posted_events_from_a_fake_joystick(pygame_dummy):
    pg = pygame_dummy
    joystick = SimpleNamespace(get_instance_id=lambda: 7)
    gp = GamepadDevice(joystick=joystick, poll_hz=200)
    pg.event.post(pg.event.Event(pg.JOYAXISMOTION, axis=4, value=-1.0, joy=0, instance_id=7))
    pg.event.post(pg.event.Event(pg.JOYBUTTONDOWN, button=3, joy=1, instance_id=8))  # another pad: ignored
    deadline = time.monotonic() + 2
    while time.monotonic() < deadline and gp.motion[2] == 0:
        time.sleep(0.01)
    s = gp.poll()
    assert s.action[2] == 1.0 and not s.success
    gp.close()


def test_gamepad_missing_is_a_clear_error(pygame_dummy):
    with pytest.raises(GcrError, match="gamepad 3 not found"):
        open_device("gamepad", index=3)
