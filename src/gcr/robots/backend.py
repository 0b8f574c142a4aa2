"""The arm behind a robot server: :class:`RobotBackend` (what a real arm implements) and
:class:`SimBackend` (any gcr simulator task, so the protocol can be tested and benchmarked
without hardware).

A backend knows nothing about episodes, rewards or sockets: the client counts steps and the
server owns safety, the watchdog and the e-stop. The server calls ``observe``, ``act`` and
``reset`` from one worker thread, one at a time; ``stop`` comes from other threads (e-stop,
watchdog) at any moment, also during an ``act`` or ``reset``, which it must cut short.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import Any

import numpy as np

from gcr.robots.protocol import RESET_MODES, RobotSpec

__all__ = ["RobotBackend", "SimBackend"]

#: Metres of end-effector travel per unit position action, per simulator (pick_cube: gym-hil's
#: 3 cm; robosuite's OSC_POSE controller: its default output_max of 5 cm).
_SIM_ACTION_SCALE = {"gym-hil": 0.03, "robosuite": 0.05}
#: The simulator's own episode end must never cut an episode the client still runs.
_UNBOUNDED_EPISODE = 1_000_000_000


class RobotBackend(ABC):
    """One arm with its cameras. Subclass it for a real robot (see ``real_arm_template.py``)."""

    @abstractmethod
    def describe(self) -> RobotSpec:
        """The task, action names, cameras, image size, state sizes and control rate."""

    @abstractmethod
    def observe(self) -> dict[str, Any]:
        """``{"images": {camera: HxWx3 uint8}, "proprio": float32, "privileged": float32}`` now.

        A real arm has no privileged (object) state: return a zero-length float32 array.
        """

    @abstractmethod
    def act(self, action: np.ndarray, period_s: float) -> None:
        """Command one end-effector delta + gripper action (already clipped) and hold it for
        ``period_s``: a real arm returns when the control period is over, a simulator steps once."""

    @abstractmethod
    def reset(self, *, seed: int | None, mode: str, offset_m: float) -> None:
        """Bring the scene to a start state: ``home`` pose plus a uniform random offset of up
        to ``offset_m`` per axis, a ``scripted`` reset routine, or an ``operator`` reset
        (wait for a person)."""

    @abstractmethod
    def stop(self) -> None:
        """Halt the arm now (hold position, zero velocity). Called by e-stop, watchdog and ``stop``
        from another thread than ``act``/``reset``: safe at any time, repeatedly, and it must make a
        running ``act`` or ``reset`` return early."""

    def ee_position(self) -> np.ndarray | None:
        """End-effector position (metres) for the workspace box; None: no box can be enforced."""
        return None

    def success(self) -> bool | None:
        """The simulator's own success check; None on a real robot (a goal classifier decides)."""
        return None

    def close(self) -> None:  # noqa: B027  (optional: most backends have nothing to release)
        """Release the hardware or simulator."""


class SimBackend(RobotBackend):
    """A gcr simulator task (``gcr.envs.make``) behind the robot protocol."""

    def __init__(
        self,
        task: str,
        *,
        image_size: int = 84,
        cameras: tuple[str, ...] = ("front", "wrist"),
        seed: int | None = None,
        episode_length: int | None = None,
        **env_options,
    ):
        from gcr.envs import get_spec, make

        self.spec_task = get_spec(task)
        self.env = make(
            task,
            image_size=image_size,
            cameras=tuple(cameras),
            seed=seed,
            episode_length=_UNBOUNDED_EPISODE,
            **env_options,
        )
        self.episode_length = episode_length or self.spec_task.episode_length
        self._obs: dict | None = None
        self._success = False
        self._seed = seed

    def describe(self) -> RobotSpec:
        space = self.env.observation_space
        return RobotSpec(
            task=self.spec_task.name,
            action_names=self.spec_task.action_names,
            cameras=tuple(self.env.config.cameras),
            image_size=self.env.config.image_size,
            proprio_dim=int(space["proprio"].shape[0]),
            privileged_dim=int(space["privileged"].shape[0]),
            control_hz=float(self.env.control_hz),
            episode_length=int(self.episode_length),
            simulator=True,
            action_scale_m=_SIM_ACTION_SCALE.get(self.spec_task.simulator),
        )

    def observe(self) -> dict[str, Any]:
        if self._obs is None:
            self.reset(seed=self._seed, mode="home", offset_m=0.0)
        return self._obs

    def act(self, action: np.ndarray, period_s: float) -> None:
        if self._obs is None:
            self.reset(seed=self._seed, mode="home", offset_m=0.0)
        obs, _, _, _, info = self.env.step(action)
        self._obs, self._success = obs, bool(info["success"])

    def reset(self, *, seed: int | None, mode: str, offset_m: float) -> None:
        # The simulator randomises its own start (cube pose etc.); the mode is a real arm's concern.
        assert mode in RESET_MODES
        self._obs, info = self.env.reset(seed=seed)
        self._success = bool(info["success"])

    def stop(self) -> None:
        pass  # a simulated arm does not move between steps

    def ee_position(self) -> np.ndarray | None:
        return np.asarray(self.env.expert_state()["eef_pos"], dtype=np.float64)

    def success(self) -> bool | None:
        return self._success

    def close(self) -> None:
        self.env.close()
