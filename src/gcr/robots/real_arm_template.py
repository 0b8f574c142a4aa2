"""A skeleton for a real arm: copy this file, fill in the ``TODO`` controller calls, then

    gcr robot serve --backend my_arm:MyArm --bind tcp://0.0.0.0:5710 --keys keys/ --watchdog-s 0.5 \\
        --max-action 0.5 --workspace 0.30,-0.20,0.02,0.60,0.20,0.35

and train from the GPU machine with ``gcr train ... --keys keys/ --set env.robot=tcp://ROBOT_PC:5710``.

Advice from the paper's real-robot experiments (a table-top Franka and a Spot with an arm):

* **Compliant control.** Run the arm under impedance control (Franka) or admittance control
  (Spot) so that contact forces at the end effector stay bounded while a learning policy
  bumps into the table and objects; never stream raw joint-position targets from the policy.
* **End-effector delta actions.** The policy outputs a small end-effector translation (and,
  per task, a yaw) plus a gripper open/close fraction, every entry in [-1, 1], at a fixed rate
  (about 5-10 Hz). Scale a unit action to a few centimetres (``ACTION_SCALE_M``), keep the
  end-effector rotation fixed unless the task needs it, and add the scaled delta to the
  *commanded* target pose, not to the measured one, so the target does not drift with
  tracking error.
* **Fixed-length episodes and resets.** Episodes have a fixed length (100 steps for the
  Franka tasks, 150 for Spot). Between episodes the scene must be reset: a scripted routine
  where possible (the paper's Spot closes the drawer with a scripted policy and moves its base
  around the drawer), or a person (the paper resets the Franka scenes by hand). Start each
  episode from a home pose plus a small random offset so the policy sees varied starts.
* **Two cameras.** A front (shoulder) camera for the reward and a wrist camera; the reward
  models see only the front camera. The goal classifier (success detector) runs as its own
  process (``gcr.runtime.roles.goal_classifier``, interface in ``gcr.goals.base``); a real backend
  reports no success itself.
* **Plan for interruptions.** A run lasts hours (Spot ran about an hour per battery): the
  server halts the arm on e-stop and when commands stop (watchdog); the actor waits on an
  e-stop and goes on after ``gcr robot resume``, losing nothing.

The server calls these methods from one thread at a time and already clips actions to its
``--max-action`` and ``--workspace`` limits; keep the controller's own limits (joint, velocity,
force) on as a second line of defence.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from gcr.robots.backend import RobotBackend
from gcr.robots.protocol import RobotSpec

#: Metres of end-effector travel per unit position action (the sims use 3-5 cm).
ACTION_SCALE_M = 0.02
#: The home pose (metres, robot base frame) that every episode starts near.
HOME_POSITION = np.array([0.45, 0.0, 0.20])
CONTROL_HZ = 10.0
IMAGE_SIZE = 84
CAMERAS = ("front", "wrist")


class MyArm(RobotBackend):
    """Fill in the ``TODO`` lines with your controller's and cameras' calls."""

    def __init__(self):
        # TODO: connect to the controller (e.g. a Franka impedance controller through ROS / libfranka /
        # polymetis, or Spot's arm API), switch it to Cartesian impedance (or admittance) control, and open
        # the cameras (e.g. pyrealsense2 pipelines for a D455 front and a D435 wrist camera).
        self._target = HOME_POSITION.copy()
        self._gripper = 0.0
        self._rng = np.random.default_rng()
        self._next_tick = time.monotonic()

    def describe(self) -> RobotSpec:
        return RobotSpec(
            task="my_task",
            action_names=("dx", "dy", "dz", "gripper"),
            cameras=CAMERAS,
            image_size=IMAGE_SIZE,
            proprio_dim=4,
            privileged_dim=0,
            control_hz=CONTROL_HZ,
            episode_length=100,
            simulator=False,
            action_scale_m=ACTION_SCALE_M,
        )

    def observe(self) -> dict[str, Any]:
        # TODO: grab the latest frame of each camera, centre-crop and resize to IMAGE_SIZE (uint8 HxWx3,
        # upright), and read the measured end-effector position and gripper width.
        images = {c: np.zeros((IMAGE_SIZE, IMAGE_SIZE, 3), np.uint8) for c in CAMERAS}
        proprio = np.concatenate([self.ee_position(), [self._gripper]]).astype(np.float32)
        return {"images": images, "proprio": proprio, "privileged": np.zeros(0, np.float32)}

    def act(self, action: np.ndarray, period_s: float) -> None:
        # Accumulate on the commanded target (not the measured pose), then hold it for one period.
        self._target = self._target + action[:3] * ACTION_SCALE_M
        self._gripper = float((action[3] + 1.0) / 2.0)
        # TODO: controller.set_cartesian_target(self._target, fixed_orientation); gripper.move(self._gripper)
        self._next_tick = max(self._next_tick + period_s, time.monotonic())
        time.sleep(max(0.0, self._next_tick - time.monotonic()))

    def reset(self, *, seed: int | None, mode: str, offset_m: float) -> None:
        rng = np.random.default_rng(seed) if seed is not None else self._rng
        if mode == "scripted":
            pass  # TODO: run your scripted scene reset (e.g. close the drawer, put the object back)
        elif mode == "operator":
            input("reset the scene, then press Enter ")  # the server's terminal; keep the hardware e-stop at hand
        self._target = HOME_POSITION + rng.uniform(-offset_m, offset_m, 3)
        self._gripper = 0.0
        # TODO: controller.move_to(self._target) and wait until it is there; gripper.open()
        self._next_tick = time.monotonic()

    def stop(self) -> None:
        # TODO: controller.hold_current_pose() (zero velocity). Called from the e-stop / watchdog thread, also
        # while act() or reset() runs: it must make a move in progress end early (e.g. cancel the motion goal).
        self._target = self.ee_position()

    def ee_position(self) -> np.ndarray:
        # TODO: return the measured end-effector position from the controller.
        return self._target.copy()

    def close(self) -> None:
        # TODO: stop the controller and release the cameras.
        pass
