"""The operator as goal classifier (``gcr train --goal-classifier human --goal-option device=keyboard``).

On a real robot without a detector, a person watching the robot presses the device's success
key when the task is done. The goal classifier role owns the device (so the key is read in the
goal classifier's process, on the machine the operator sits at) and polls it once per batch.

Labelling rule: a press seen by the poll at the start of a ``classify`` call is placed at the
newest query of that batch (its episode ``e`` and step ``t_press``): that query and every later
query of episode ``e`` (``t >= t_press``) are successes; all other queries are failures. A newer
press replaces the older one (the newest press wins), so a press in a new episode ends the old
episode's successes. A press seen before any query arrived marks the first query that comes.
Labels already returned are not revised: a press counts from the batch it is seen in, so it
lags the robot by at most one batch (the actor keeps at most ``actor.goal_pending_max`` steps
in flight). The device's e-stop and takeover are not the classifier's business and are ignored.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

from gcr.errors import GcrError
from gcr.goals.base import GoalClassifier
from gcr.teleop.base import TeleopDevice


class HumanGoal(GoalClassifier):
    cameras: tuple[str, ...] = ()

    def setup(self, task: str, device: str | TeleopDevice = "keyboard", **device_options: Any) -> None:
        """``device``: ``keyboard`` / ``spacemouse`` / ``gamepad`` (opened with ``device_options``) or an
        open TeleopDevice."""
        from gcr.teleop import open_device

        self.task = task
        if isinstance(device, str):
            self.device_name = device
            self.device = open_device(device, **device_options)
        else:
            if not hasattr(device, "poll"):
                raise GcrError(f"the human goal classifier reads a device through poll(); got {type(device).__name__}")
            self.device_name, self.device = type(device).__name__, device
        #: (episode, t) of the newest press, once placed at a query.
        self.press: tuple[Any, int] | None = None
        self._unplaced = False
        self.presses = 0

    def classify(self, steps: Sequence[dict]) -> list[bool]:
        if self.device.poll().success:
            self.presses += 1
            self._unplaced = True
        if self._unplaced and steps:
            newest = steps[-1]  # queries arrive in step order
            self.press = (newest.get("episode"), int(newest.get("t", 0)))
            self._unplaced = False
        if self.press is None:
            return [False] * len(steps)
        episode, t_press = self.press
        return [s.get("episode") == episode and int(s.get("t", 0)) >= t_press for s in steps]

    def describe(self) -> dict:
        return {**super().describe(), "device": self.device_name}

    def close(self) -> None:
        self.device.close()
