"""Human interventions during ``gcr train`` (HIL-SERL style): the operator's side of the actor.

The actor polls the operator's device once per step (``poll()`` never blocks). While the
device reports ``intervening``, the env executes the operator's action instead of the
policy's and the transition is flagged ``intervened``; the learner stores it in the online
buffer and, for RLPD with ``interventions.to_demos``, also draws it on the demo side of each
batch (:class:`gcr.agents.MixedSampler`). ``stop`` pauses the actor until it clears: nothing
is stepped, labels and transitions already made keep flowing to the learner.

Devices are named by ``interventions.device`` (:func:`open_operator_device`):

* a driver name (``keyboard``, ``spacemouse``, ``gamepad``, ...) → ``gcr.teleop.open_device(name,
  **options)``, the drivers' factory;
* ``scripted:FILE.json`` → a :class:`gcr.teleop.ScriptedDevice` replaying a JSON list of states,
  one per actor step, the last repeated: ``{"action": [..] | null, "intervening": bool,
  "stop": bool, "success": bool, "repeat": N}`` (all optional; ``repeat``: that state for N polls);
* ``package.module:function`` or ``path/to/file.py:function`` → ``function(**options)``, which
  returns an object with ``poll()`` and ``close()`` (:class:`gcr.teleop.TeleopDevice`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from gcr.errors import GcrError
from gcr.teleop.base import ScriptedDevice, TeleopDevice, TeleopState

_STATE_KEYS = {"action", "intervening", "success", "stop", "repeat"}


def load_scripted_states(path: str | Path) -> list[TeleopState]:
    """The states of a ``scripted:FILE.json`` device (format in the module docstring)."""
    path = Path(path)
    try:
        raw = json.loads(path.read_text())
    except OSError as e:
        raise GcrError(
            f"{path}: cannot read the scripted device's states ({e}); check the path after 'scripted:'"
        ) from None
    except ValueError as e:
        raise GcrError(
            f"{path}: not JSON ({e}); a scripted device is a JSON list of states like "
            '{"intervening": true, "action": [0, 0, 0.5, 1]}'
        ) from None
    if not isinstance(raw, list) or not all(isinstance(s, dict) for s in raw):
        raise GcrError(f"{path}: a scripted device is a JSON list of state objects, got {type(raw).__name__}")
    states = []
    for i, s in enumerate(raw):
        bad = set(s) - _STATE_KEYS
        if bad:
            raise GcrError(f"{path}: state {i} has unknown key(s) {sorted(bad)}; known: {sorted(_STATE_KEYS)}")
        repeat = s.get("repeat", 1)
        if not isinstance(repeat, int) or isinstance(repeat, bool) or repeat < 0:
            raise GcrError(f"{path}: state {i} has repeat {repeat!r}; give a whole number of polls >= 0")
        try:
            action = None if s.get("action") is None else np.asarray(s["action"], np.float32).reshape(-1)
        except (TypeError, ValueError):
            raise GcrError(f"{path}: state {i} has action {s['action']!r}; give a list of numbers or null") from None
        state = TeleopState(
            action=action,
            intervening=bool(s.get("intervening", False)),
            success=bool(s.get("success", False)),
            stop=bool(s.get("stop", False)),
        )
        states += [state] * repeat
    return states


def open_operator_device(spec: str, options: dict | None = None) -> TeleopDevice:
    """The device ``interventions.device`` names (see the module docstring)."""
    options = dict(options or {})
    if spec.startswith("scripted:"):
        if options:
            raise GcrError(f"interventions.options {sorted(options)}: a scripted device takes no options")
        return ScriptedDevice(load_scripted_states(spec.removeprefix("scripted:")))
    if ":" in spec:
        from gcr.runtime.launch import resolve

        try:
            factory = resolve(spec)
        except (ImportError, OSError) as e:
            raise GcrError(
                f"interventions.device {spec!r}: cannot import it ({e}); give package.module:function "
                "or path/to/file.py:function"
            ) from None
        device = factory(**options)
    else:
        try:
            from gcr.teleop import open_device
        except ImportError:
            raise GcrError(
                f"interventions.device {spec!r}: this gcr has no device drivers (gcr.teleop.open_device "
                "is missing); install a gcr with the teleop drivers, or use scripted:FILE.json or "
                "module:function"
            ) from None
        device = open_device(spec, **options)
    if not callable(getattr(device, "poll", None)):
        raise GcrError(
            f"interventions.device {spec!r} gave {type(device).__name__}, which has no poll(); a device "
            "returns gcr.teleop.TeleopState from poll() (see gcr.teleop.base.TeleopDevice)"
        )
    return device


class Operator:
    """The actor's view of the device: the newest state, and the action to execute while intervening.

    The operator's action is clipped to [-1, 1] as the env clips the policy's. Intervening with no
    action (a takeover key held, nothing moved) holds the arm: zero deltas, the last executed
    gripper command kept. A wrong-sized action is a device for another task: a GcrError.
    """

    def __init__(self, device: TeleopDevice, action_dim: int, name: str = "device"):
        self.device, self.action_dim, self.name = device, int(action_dim), name

    def poll(self) -> TeleopState:
        state = self.device.poll()
        if not isinstance(state, TeleopState):
            raise GcrError(
                f"intervention device {self.name!r} returned {type(state).__name__} from poll(), not a "
                "gcr.teleop.TeleopState"
            )
        return state

    def action(self, state: TeleopState, last_action: np.ndarray | None) -> np.ndarray:
        if state.action is None:
            hold = np.zeros(self.action_dim, np.float32)
            if last_action is not None and self.action_dim:
                hold[-1] = last_action[-1]
            return hold
        a = np.asarray(state.action, np.float32).reshape(-1)
        if a.shape != (self.action_dim,):
            raise GcrError(
                f"intervention device {self.name!r} gave a {a.size}-d action; this task's actions are "
                f"{self.action_dim}-d (end-effector deltas, then the gripper): is it set up for another "
                "robot or task?"
            )
        if not np.isfinite(a).all():
            raise GcrError(f"intervention device {self.name!r} gave a non-finite action {a.tolist()}")
        return np.clip(a, -1.0, 1.0)

    def close(self) -> None:
        close = getattr(self.device, "close", None)
        if callable(close):
            close()
