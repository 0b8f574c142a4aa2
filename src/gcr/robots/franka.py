"""A Franka arm behind the robot protocol, on franky (``pip install 'gcr[franka]'``: franky-control).

``gcr robot serve --backend franka --franka-host 172.16.0.2`` (or a franky-sim server's address). The
policy's end-effector deltas become franky Cartesian motions towards a *commanded* target (the
template's advice: the target does not drift with tracking error), sent asynchronously so that a
step returns within its control period; a new step's motion replaces the one in flight. The
orientation stays at the home pose's. Targets are kept inside the workspace box here too, behind
the server's own clipping, and within ``max_lead_m`` (4 cm) of the measured hand.

Frames: franky's ``ReferenceType.Relative`` composes a motion in the *end-effector* frame, whose z
points down at the home pose (a relative -2 cm in z moves the hand 2 cm up). This backend commands
absolute targets in the base frame, with the home orientation, so a +z action always moves up.

A reflex (franky's ``ControlException``, e.g. ``communication_constraints_violation`` or a joint
limit) is recovered with ``recover_from_errors`` and counted (``status()["recoveries"]``); after
``max_recoveries`` in a row the step fails with a :class:`RobotError` that names the last reflex.
An unreachable arm, a libfranka version mismatch or a lost connection are RobotErrors with the fix.

Task ``franka_reach``: reach a goal position drawn per episode near home; success is the measured
end effector within ``reach_tolerance_m`` (2 cm) of it (proprio carries the goal, so the policy sees it).

Task ``franka_pick_cube``: lift a 4 cm cube off the floor by ``lift_m`` (5 cm). The cube's pose comes
from the *cell* (``cell=`` a ZeroMQ address), what a real cell's camera and success detector would give:
``franka_cell.py`` serves franky-sim's cube, and places it at random near home on each reset, as an
operator does. The arm itself is still driven only through franky.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import time
from typing import Any

import numpy as np

from gcr.envs.franka_tasks import SPECS as FRANKA_SPECS
from gcr.errors import GcrError
from gcr.robots.backend import RobotBackend
from gcr.robots.protocol import RobotError, RobotSpec, RobotUnreachable

log = logging.getLogger(__name__)

__all__ = ["WORKSPACES", "CubeCell", "FrankaBackend", "import_franky", "scripted_pick"]

#: Every reset first goes to this joint configuration (the usual Franka "ready" pose), so that an arm
#: left anywhere by a reflex or a person comes back on a safe path; then to the home position.
Q_READY = (0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4)
#: The home end-effector position (metres, base frame) and the reach task's goal box around it.
HOME = np.array([0.45, 0.0, 0.35])
GOAL_RANGE_M = np.array([0.10, 0.10, 0.08])
#: franka_pick_cube: the hand starts above the cube's area; the cube is put within CUBE_RANGE_M of (x, y).
PICK_HOME = np.array([0.45, 0.0, 0.15])
CUBE_RANGE_M = 0.05
TASKS = tuple(FRANKA_SPECS)  # the task registry's Franka tasks
#: The box the hand is kept in when the server is given none (metres, base frame): around home, down to the
#: floor for the pick. Without a box a policy can stretch the arm out to where franky's planner fails every
#: reset (tried on franky-sim: a target 3 m out was taken, then each motion home failed, error -110).
WORKSPACES = {
    "franka_reach": ((0.30, -0.20, 0.05), (0.65, 0.20, 0.50)),
    "franka_pick_cube": ((0.30, -0.20, 0.0), (0.65, 0.20, 0.50)),
}


def import_franky():
    try:
        import franky
    except ImportError as e:
        raise GcrError(
            f"the Franka backend needs franky ({e}): pip install 'gcr[franka]' (franky-control; pick the wheel "
            "built for the libfranka version that matches your robot's firmware)"
        ) from None
    return franky


class FrankaBackend(RobotBackend):
    """A Franka (FR3 / Panda) through franky; ``host`` is the FCI address (a franky-sim server's too)."""

    def __init__(
        self,
        host: str = "172.16.0.2",
        *,
        realtime: bool = True,
        task: str = "franka_reach",
        control_hz: float = 10.0,
        episode_length: int = 50,
        action_scale_m: float = 0.02,
        dynamics: float = 0.15,
        workspace: tuple[tuple[float, float, float], tuple[float, float, float]] | None = None,  # task's box
        max_recoveries: int = 3,
        max_lead_m: float = 0.04,
        reach_tolerance_m: float = 0.02,
        gripper: bool = True,
        cell: str | None = None,
        lift_m: float = 0.05,
    ):
        if task not in TASKS:
            raise GcrError(f"unknown Franka task {task!r}; the Franka backend has: {', '.join(TASKS)}")
        if task == "franka_pick_cube" and not cell:
            raise GcrError(
                "franka_pick_cube needs the cell that reports the cube's pose: --franka-cell tcp://HOST:PORT "
                "(gcr/robots/franka_cell.py serves franky-sim's cube; on hardware, your camera or detector)"
            )
        self.cell = CubeCell(cell) if task == "franka_pick_cube" else None
        self.cameras = self.cell.cameras() if self.cell is not None else {}  # the cell's, e.g. {"front": 48}
        self.lift_m = lift_m
        self.franky = franky = import_franky()
        self.host, self.task, self.control_hz, self.episode_length = host, task, control_hz, episode_length
        self.action_scale_m, self.dynamics, self.tolerance = action_scale_m, dynamics, reach_tolerance_m
        self.max_recoveries, self.max_lead_m = max_recoveries, max_lead_m
        workspace = workspace or WORKSPACES[task]
        self.box = (np.asarray(workspace[0], float), np.asarray(workspace[1], float))
        rt = franky.RealtimeConfig.Enforce if realtime else franky.RealtimeConfig.Ignore
        try:
            self.robot = franky.Robot(host, realtime_config=rt)
        except franky.IncompatibleVersionException as e:
            raise RobotError(
                f"the Franka at {host} speaks another libfranka protocol version ({e}); install the franky wheel "
                "built for the libfranka version that matches the robot's firmware"
            ) from None
        except (franky.NetworkException, franky.Exception, RuntimeError) as e:
            rt_hint = " (no realtime kernel here: --franka-no-realtime for a simulator)"
            hint = rt_hint if "realtime" in str(e) else ""
            raise RobotUnreachable(
                f"no Franka answered at {host}: {e}{hint}. Check the address, that FCI is activated in Desk, "
                "and the network cable; for a simulator start `franky-sim -s mujoco`"
            ) from None
        self.robot.relative_dynamics_factor = dynamics
        self.gripper = franky.Gripper(host) if gripper else None
        self._gripper_closed: bool | None = None
        self._gripper_busy = None  # franky's future of the gripper command in flight
        self.home_orientation = np.asarray(self._pose().quaternion, float)
        self._target = self.ee_position()
        self._goal = HOME.copy()
        self._cube_rest_z = 0.0
        self._rng = np.random.default_rng()
        self._next_tick = time.monotonic()
        self.recoveries = 0
        self._lost = False
        self._failures_in_a_row = 0

    # --- state --------------------------------------------------------------------------------
    def _read(self, fn):
        """A state read; franky reports a lost connection there as a bare RuntimeError ("Net Exception")."""
        try:
            return fn()
        except (self.franky.NetworkException, RuntimeError) as e:
            raise self._gone(e) from None

    def _gone(self, e: Exception) -> RobotError:
        self._lost = True  # close() then skips franky's stop, which waits a minute on a dead connection
        return RobotError(
            f"the Franka at {self.host} stopped answering ({e}); check the cable and that FCI is still active, "
            "then restart the robot server; the data collected so far is kept"
        )

    def _pose(self):
        return self._read(lambda: self.robot.current_cartesian_state.pose.end_effector_pose)

    def ee_position(self) -> np.ndarray:
        return np.asarray(self._pose().translation, float)

    def describe(self) -> RobotSpec:
        return RobotSpec(
            task=self.task,
            action_names=("dx", "dy", "dz", "gripper"),
            cameras=tuple(self.cameras),
            image_size=max(self.cameras.values(), default=0),
            proprio_dim=len(self._proprio()),
            privileged_dim=3 if self.cell is not None else 0,
            control_hz=self.control_hz,
            episode_length=self.episode_length,
            simulator=True,  # the success check is this backend's own (a pose test), as a simulator's is
            action_scale_m=self.action_scale_m,
        )

    def _proprio(self) -> np.ndarray:
        q = np.asarray(self._read(lambda: self.robot.current_joint_state.position), float)
        ee = self.ee_position()
        width = float(self.gripper.width) if self.gripper is not None else 0.0
        goal = [] if self.cell is not None else self._goal - ee
        return np.concatenate([q, ee, [width], goal]).astype(np.float32)

    def observe(self) -> dict[str, Any]:
        cube = self.cell.position() if self.cell is not None else np.zeros(0)
        images = {c: self.cell.image(c) for c in self.cameras}
        return {"images": images, "proprio": self._proprio(), "privileged": cube.astype(np.float32)}

    def success(self) -> bool:
        if self.cell is not None:
            return bool(self.cell.position()[2] >= self._cube_rest_z + self.lift_m)
        return bool(np.linalg.norm(self.ee_position() - self._goal) <= self.tolerance)

    def status(self) -> dict:
        return {"recoveries": self.recoveries, "failures_in_a_row": self._failures_in_a_row}

    # --- motion -------------------------------------------------------------------------------
    def _clamp(self, target: np.ndarray) -> np.ndarray:
        return np.clip(target, *self.box)

    def _lead(self, target: np.ndarray) -> np.ndarray:
        """The commanded target stays within ``max_lead_m`` of the measured hand: while the arm is held up (a
        contact, a slow controller) the target cannot run away, so the impedance force stays bounded."""
        ee = self.ee_position()
        return ee + np.clip(target - ee, -self.max_lead_m, self.max_lead_m)

    def _move_to(self, target: np.ndarray, asynchronous: bool) -> bool:
        f = self.franky
        motion = f.CartesianMotion(f.Affine(list(target), list(self.home_orientation)), f.ReferenceType.Absolute)
        return self._move(motion, asynchronous)

    def _move(self, motion, asynchronous: bool) -> bool:
        """True when the motion was taken; False after a reflex that was recovered (RobotError past too many)."""
        f = self.franky
        try:
            self.robot.move(motion, asynchronous=asynchronous)
            self._failures_in_a_row = 0
            return True
        except f.NetworkException as e:
            raise self._gone(e) from None
        except (f.ControlException, RuntimeError) as e:  # a reflex, or a target the planner cannot reach
            self._recover(e)
            return False

    def _recover(self, error: Exception) -> None:
        """A reflex stops the arm; clear it and go on, unless it keeps happening."""
        self._failures_in_a_row += 1
        if self._failures_in_a_row > self.max_recoveries:
            raise RobotError(
                f"the Franka at {self.host} stopped with a reflex {self._failures_in_a_row} steps in a row (last: "
                f"{error}); check the workspace, the collision thresholds and the network (a "
                "communication_constraints_violation means missed 1 kHz packets), then resume"
            )
        try:
            self.robot.recover_from_errors()
        except self.franky.NetworkException as e:
            what = f"the Franka at {self.host} stopped answering while recovering from {error}"
            raise RobotError(f"{what}: {e}") from None
        self.recoveries += 1
        self._target = self.ee_position()  # the arm stopped where it was: command from there

    def act(self, action: np.ndarray, period_s: float) -> None:
        self._target = self._clamp(self._lead(self._target + np.asarray(action[:3], float) * self.action_scale_m))
        self._move_to(self._target, asynchronous=True)
        self._set_gripper(float(action[3]) > 0.0)
        self._next_tick = max(self._next_tick + period_s, time.monotonic())
        time.sleep(max(0.0, self._next_tick - time.monotonic()))
        if self._read(lambda: self.robot.has_errors):
            self._recover(RobotError("the arm reported an error during the step"))

    def _set_gripper(self, close: bool, wait_s: float = 0.0) -> None:
        """Open or close, one command at a time: a command takes ~0.4 s, and franky's gripper blocks (for
        good, against franky-sim) on a second one sent while the first runs. So a change the policy asks
        for meanwhile waits for a later step; only a change is ever sent. ``wait_s``: wait this long for
        the command in flight first (resets)."""
        if self.gripper is None:
            return
        if self._gripper_busy is not None:
            if not self._gripper_busy.wait(wait_s):
                return
            self._gripper_busy = None
        if close == self._gripper_closed:
            return
        self._gripper_closed = close
        if close:
            self._gripper_busy = self.gripper.grasp_async(0.0, 0.05, 20.0, epsilon_inner=0.1, epsilon_outer=0.1)
        else:
            self._gripper_busy = self.gripper.move_async(self.gripper.max_width, 0.05)

    def reset(self, *, seed: int | None, mode: str, offset_m: float) -> None:
        rng = np.random.default_rng(seed) if seed is not None else self._rng
        if mode == "operator":
            input("reset the scene, then press Enter ")  # the server's terminal; keep the hardware e-stop at hand
        # The last step's motion first: franky changes motion type only at rest. A motion that a stop (the
        # watchdog's, an e-stop's) or a reflex cut short re-raises here ("Move command preempted"): the arm
        # is at rest, which is all the reset needs.
        try:
            self.robot.join_motion(5.0)
        except self.franky.NetworkException as e:
            raise self._gone(e) from None
        except (self.franky.ControlException, RuntimeError) as e:
            log.info("the last motion ended early (%s); the arm is at rest, resetting from there", e)
        if self._read(lambda: self.robot.has_errors):
            self.robot.recover_from_errors()
        start = self._clamp((PICK_HOME if self.cell else HOME) + rng.uniform(-offset_m, offset_m, 3))
        # Each try that a reflex cuts short is recovered and tried again (RobotError after max_recoveries).
        ready = False
        while not ready:
            ready = self._move(self.franky.JointMotion(list(Q_READY)), asynchronous=False)
        at_start = False
        while not at_start:
            at_start = self._move_to(start, asynchronous=False)
        self._target = start
        self._set_gripper(False, wait_s=5.0)
        self._goal = self._clamp(HOME + rng.uniform(-GOAL_RANGE_M, GOAL_RANGE_M))
        if self.cell is not None:  # the hand is up and open: the cube can be put back
            xy = PICK_HOME[:2] + rng.uniform(-CUBE_RANGE_M, CUBE_RANGE_M, 2)
            self._cube_rest_z = float(self.cell.place(xy)[2])
        self._next_tick = time.monotonic()

    def stop(self) -> None:
        """Halt now: end the motion in flight (franky's ``stop`` brings the arm to rest) and hold there."""
        try:
            self.robot.stop()
        finally:
            self._target = self.ee_position()

    def close(self) -> None:
        if self.cell is not None:
            self.cell.close()
        if not self._lost:
            with contextlib.suppress(Exception):  # closing must not fail on an arm that is already gone
                self.robot.stop()
        with contextlib.suppress(Exception):  # a gripper command still in flight crashes franky at exit
            if self._gripper_busy is not None and not self._lost:
                self._gripper_busy.wait(2.0)
        self._release()

    def _release(self) -> None:
        """Drop franky's objects newest first. Freed the other way round (a dict's order, as at garbage
        collection), a gripper future left behind by a lost connection outlives its gripper: a segfault."""
        if self.__dict__.get("_lost") and self.__dict__.get("gripper") is not None:
            # Freeing a gripper whose connection died holds the interpreter for a minute (franky waits out the
            # socket with the GIL held) or crashes it at exit: it is kept, on purpose, until the process ends.
            ctypes.pythonapi.Py_IncRef(ctypes.py_object(self.gripper))
        for name in ("_gripper_busy", "gripper", "robot"):
            if name in self.__dict__:
                setattr(self, name, None)

    def __del__(self) -> None:
        self._release()


def scripted_pick(proprio: np.ndarray, privileged: np.ndarray) -> np.ndarray:
    """franka_pick_cube's scripted expert, from the observation alone: over the cube, down, close, lift.

    proprio[7:10] is the hand (its fingertip point), proprio[10] the gripper's width (8 cm open, 4 cm
    on the cube), privileged[0:3] the cube's centre. A grasp that closed on nothing (width under 3 cm)
    opens and goes up to try again."""
    hand, width, cube = np.asarray(proprio[7:10], float), float(proprio[10]), np.asarray(privileged[:3], float)
    d = cube - hand
    # Each action moves the commanded target, which leads the measured hand: half the error per step, or
    # the hand overshoots and circles the cube.
    xy = np.clip(d[:2] / 0.04, -1.0, 1.0)
    if width < 0.03:  # closed on nothing
        return np.array([0.0, 0.0, 1.0, -1.0], np.float32)
    if width < 0.05 and np.linalg.norm(d) < 0.04:  # holding it: lift
        return np.array([0.0, 0.0, 1.0, 1.0], np.float32)
    # Over the cube first (within 1 cm), 6 cm above it; once down, a drift of up to 2.5 cm is tolerated.
    if np.linalg.norm(d[:2]) > (0.025 if hand[2] < cube[2] + 0.02 else 0.01):
        return np.array([*xy, np.clip((cube[2] + 0.06 - hand[2]) / 0.04, -1, 1), -1.0], np.float32)
    if hand[2] > cube[2] - 0.01:  # down until the fingertips are level with the cube's lower half
        return np.array([*xy, np.clip((cube[2] - 0.015 - hand[2]) / 0.04, -1, 1), -1.0], np.float32)
    return np.array([0.0, 0.0, 0.0, 1.0], np.float32)  # close; once it holds, lift


class CubeCell:
    """The cube's pose from the cell (``franka_cell.py``, or a real cell's detector speaking its JSON):
    ZeroMQ request/reply, so a lost cell is a RobotError within ``timeout_s``, not a hang."""

    def __init__(self, address: str, timeout_s: float = 5.0):
        import zmq

        self.address, self.timeout_ms, self.zmq = address, int(timeout_s * 1000), zmq
        self._ctx = zmq.Context.instance()
        self._sock = None

    def _request(self, body: dict) -> dict:
        return json.loads(self._exchange(body)[0])

    def _exchange(self, body: dict) -> list[bytes]:
        zmq = self.zmq
        if self._sock is None:
            self._sock = self._ctx.socket(zmq.REQ)
            self._sock.setsockopt(zmq.LINGER, 0)
            self._sock.connect(self.address)
        self._sock.send_json(body)
        if not self._sock.poll(self.timeout_ms):
            self._sock.close()  # a REQ socket that got no answer cannot send again: a new one next time
            self._sock = None
            raise RobotError(
                f"the cell at {self.address} did not report the cube within {self.timeout_ms / 1000:g} s; is "
                "franka_cell.py (or your detector) running there? The data collected so far is kept"
            )
        frames = self._sock.recv_multipart()
        reply = json.loads(frames[0])
        if "error" in reply:
            raise RobotError(f"the cell at {self.address} refused {body.get('op')!r}: {reply['error']}")
        return frames

    def cameras(self) -> dict[str, int]:
        """The cell's cameras and their square size in pixels (none: a state-only cell)."""
        return {str(k): int(v) for k, v in self._request({"op": "describe"}).get("cameras", {}).items()}

    def image(self, camera: str) -> np.ndarray:
        header, pixels = self._exchange({"op": "image", "camera": camera})
        shape = tuple(json.loads(header)["shape"])
        if len(pixels) != int(np.prod(shape)):
            raise RobotError(f"the cell at {self.address} sent {len(pixels)} bytes for a {shape} image")
        return np.frombuffer(pixels, np.uint8).reshape(shape)

    def position(self) -> np.ndarray:
        return np.asarray(self._request({"op": "cube"})["pos"], float)

    def place(self, xy) -> np.ndarray:
        return np.asarray(self._request({"op": "place", "xy": [float(v) for v in xy]})["pos"], float)

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = None
