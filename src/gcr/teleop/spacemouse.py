"""3Dconnexion SpaceMouse teleoperation through ``hidapi`` (module ``hid``), without spacenavd.

The device sends HID input reports: id 1 carries translation (three little-endian int16: x right,
y towards the operator, z down); older models send rotation as report 2 (rx, ry, rz) while
newer ones append it to report 1 (twelve bytes); report 3 is a button bit mask (bit 0 the left
button). :meth:`SpaceMouseDevice.feed` parses one raw report, which the read thread calls for
each report and tests call with bytes they build.

Mapping, for an operator facing the robot along its +x axis: pushing the cap away moves +x, to
the left +y, lifting it +z; tilting and twisting rotate about the same axes. Change
``axis_map`` (source axis, sign per robot axis) when the device sits another way. A value
below ``dead_zone`` (a fraction of ``full_scale``) reads as zero so a resting hand does not drift.

Buttons (indices into the bit mask, None to leave one out): left toggles the gripper, right marks
success. With no ``intervene`` button the operator intervenes while the cap is deflected (the
HIL-SERL convention); the two-button models have no e-stop button: give ``stop`` an index on
larger models, or stop with the keyboard.

Linux gives hidraw nodes to root only: add a udev rule such as
``KERNEL=="hidraw*", ATTRS{idVendor}=="256f", MODE="0666"`` (and ``046d`` for older models).
"""

from __future__ import annotations

import struct
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from gcr.errors import GcrError
from gcr.teleop.common import DEFAULT_ACTION_NAMES, EventDevice

#: (vendor id, product id) of 3Dconnexion devices known to use the report layout above.
KNOWN_DEVICES = {
    (0x046D, 0xC626): "SpaceNavigator",
    (0x046D, 0xC628): "SpaceNavigator for Notebooks",
    (0x046D, 0xC627): "SpaceExplorer",
    (0x046D, 0xC62B): "SpaceMouse Pro",
    (0x256F, 0xC62E): "SpaceMouse Wireless (cabled)",
    (0x256F, 0xC62F): "SpaceMouse Wireless receiver",
    (0x256F, 0xC631): "SpaceMouse Pro Wireless (cabled)",
    (0x256F, 0xC632): "SpaceMouse Pro Wireless receiver",
    (0x256F, 0xC633): "SpaceMouse Enterprise",
    (0x256F, 0xC635): "SpaceMouse Compact",
    (0x256F, 0xC652): "3Dconnexion Universal Receiver",
}
#: Robot axis (dx dy dz droll dpitch dyaw) <- (device axis tx ty tz rx ry rz, sign).
DEFAULT_AXIS_MAP = ((1, -1.0), (0, -1.0), (2, -1.0), (4, -1.0), (3, -1.0), (5, -1.0))


@dataclass(frozen=True)
class ButtonMap:
    gripper: int | None = 0
    success: int | None = 1
    intervene: int | None = None
    stop: int | None = None


class SpaceMouseDevice(EventDevice):
    def __init__(
        self,
        action_names: Sequence[str] = DEFAULT_ACTION_NAMES,
        speed: float = 1.0,
        full_scale: float = 350.0,
        dead_zone: float = 0.1,
        axis_map: Sequence[tuple[int, float]] = DEFAULT_AXIS_MAP,
        buttons: ButtonMap | None = None,
        hid_device=None,
        read_timeout_ms: int = 50,
    ):
        super().__init__(action_names, speed)
        if not 0.0 <= dead_zone < 1.0:
            raise GcrError(f"spacemouse dead_zone is a fraction of full scale in [0, 1), got {dead_zone}")
        if len(axis_map) != 6:
            raise GcrError("spacemouse axis_map needs six (device axis, sign) pairs: dx dy dz droll dpitch dyaw")
        self.full_scale, self.dead_zone = float(full_scale), float(dead_zone)
        self.axis_map = tuple((int(i), float(s)) for i, s in axis_map)
        self.buttons = buttons or ButtonMap()
        self.raw = np.zeros(6)  # tx ty tz rx ry rz, device units
        self._pressed = 0
        self.counters = {"reports": 0, "unknown_reports": 0}
        self._hid = hid_device
        self.read_timeout_ms = read_timeout_ms
        if hid_device is not None:
            self._start_thread(self._read_loop, "gcr-spacemouse")

    # --- parsing ----------------------------------------------------------------------------
    def _scaled(self) -> np.ndarray:
        v = np.clip(self.raw / self.full_scale, -1.0, 1.0)
        keep = np.abs(v) >= self.dead_zone
        # Rescale past the dead zone, so a deflection just past it is a slow, not a sudden, motion.
        out = np.where(keep, np.sign(v) * (np.abs(v) - self.dead_zone) / (1.0 - self.dead_zone), 0.0)
        return np.array([sign * out[src] for src, sign in self.axis_map])

    def feed(self, report: bytes | Sequence[int]) -> None:
        """Parse one raw HID input report (report id first), as read from the device."""
        data = bytes(report)
        if not data:
            return
        rid, body = data[0], data[1:]
        with self._lock:
            self.counters["reports"] += 1
            if rid == 1 and len(body) >= 12:
                self.raw[:] = struct.unpack_from("<6h", body)
            elif rid == 1 and len(body) >= 6:
                self.raw[:3] = struct.unpack_from("<3h", body)
            elif rid == 2 and len(body) >= 6:
                self.raw[3:] = struct.unpack_from("<3h", body)
            elif rid == 3:
                self._buttons(int.from_bytes(body, "little"))
            else:
                self.counters["unknown_reports"] += 1
                return
            self.motion[:] = self._scaled()
            if self.buttons.intervene is None:
                self.intervening = bool(np.any(self.motion != 0.0))
            self._touch()

    def _buttons(self, mask: int) -> None:
        """Act on buttons that went down since the last report (lock held)."""
        down = mask & ~self._pressed
        self._pressed = mask
        b = self.buttons

        def went_down(i: int | None) -> bool:
            return i is not None and bool(down >> i & 1)

        if went_down(b.gripper):
            self.gripper = -self.gripper
        if went_down(b.success):
            self._success = True
        if went_down(b.stop):
            self._stop = True
        if went_down(b.intervene):
            self.intervening = not self.intervening

    # --- device -----------------------------------------------------------------------------
    def _read_loop(self) -> None:
        while not self._closing.is_set():
            data = self._hid.read(64, self.read_timeout_ms)
            if data:
                self.feed(data)

    def close(self) -> None:
        super().close()
        if self._hid is not None:
            try:
                self._hid.close()
            finally:
                self._hid = None


def find_spacemouse(path: str | None = None):
    """Open the first 3Dconnexion device (or the hidraw ``path``); a clear error when there is none."""
    try:
        import hid
    except ImportError as e:
        raise GcrError("the spacemouse device needs hidapi: pip install hidapi") from e
    if path is None:
        found = [
            d
            for d in hid.enumerate()
            if (d["vendor_id"], d["product_id"]) in KNOWN_DEVICES
            or (d["vendor_id"] in (0x046D, 0x256F) and "space" in (d.get("product_string") or "").lower())
        ]
        if not found:
            raise GcrError(
                "no 3Dconnexion SpaceMouse found over HID: plug it in (wireless: the receiver), stop "
                "spacenavd if it holds the device, and on Linux give the hidraw node read access with "
                'a udev rule KERNEL=="hidraw*", ATTRS{idVendor}=="256f", MODE="0666" (046d for older '
                "models); or pass path=/dev/hidrawN"
            )
        path = found[0]["path"]
    dev = hid.device()
    try:
        dev.open_path(path if isinstance(path, bytes) else str(path).encode())
    except OSError as e:
        raise GcrError(
            f"cannot open the SpaceMouse at {path!r} ({e}): check its permissions (udev rule, see "
            "gcr.teleop.spacemouse) and that no other program (spacenavd) holds it"
        ) from e
    return dev


def open_spacemouse(path: str | None = None, **options) -> SpaceMouseDevice:
    return SpaceMouseDevice(hid_device=find_spacemouse(path), **options)
