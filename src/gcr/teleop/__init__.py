"""Teleoperation: devices that give an operator's action, takeover and success key (see ``base``)."""

from gcr.teleop.base import ScriptedDevice, TeleopDevice, TeleopState

__all__ = ["ScriptedDevice", "TeleopDevice", "TeleopState"]
