"""The Franka backend's own logic, on a stand-in for franky (the real client against franky-sim is
``benchmarks/franka_sim.py``): commanded targets, the workspace box, the gripper, reflex recovery, resets,
and the errors a user gets for an unreachable arm, a version mismatch and a lost connection."""

import json
import sys
import types
from types import SimpleNamespace

import numpy as np
import pytest

from gcr.errors import GcrError
from gcr.robots.protocol import RobotError, RobotUnreachable


class ControlException(Exception):
    pass


class NetworkException(Exception):
    pass


class IncompatibleVersionException(Exception):
    pass


class FrankyError(Exception):
    pass


class Affine:
    def __init__(self, translation, quaternion=(0.0, 0.0, 0.0, 1.0)):
        self.translation, self.quaternion = np.asarray(translation, float), np.asarray(quaternion, float)


class CartesianMotion:
    def __init__(self, target, reference_type):
        self.target, self.reference_type = target, reference_type


class JointMotion:
    def __init__(self, q):
        self.q = list(q)


class Robot:
    """Moves at once to a Cartesian target; ``fail`` holds exceptions the next moves raise."""

    connect_error: Exception | None = None

    def __init__(self, host, realtime_config):
        if Robot.connect_error is not None:
            raise Robot.connect_error
        self.host, self.realtime_config = host, realtime_config
        self.ee = Affine([0.45, 0.0, 0.35], [1.0, 0.0, 0.0, 0.0])  # the hand points down
        self.q = [0.0] * 7
        self.moves, self.fail, self.recovered, self.stops = [], [], 0, 0
        self.has_errors = False
        self.relative_dynamics_factor = 1.0
        self.join_error = None

    @property
    def current_cartesian_state(self):
        return SimpleNamespace(pose=SimpleNamespace(end_effector_pose=self.ee))

    @property
    def current_joint_state(self):
        return SimpleNamespace(position=np.asarray(self.q))

    def move(self, motion, asynchronous=False):
        self.moves.append((motion, asynchronous))
        if self.fail:
            raise self.fail.pop(0)
        if isinstance(motion, CartesianMotion):
            self.ee = Affine(motion.target.translation, motion.target.quaternion)

    def stop(self):
        self.stops += 1

    def join_motion(self, timeout=None):
        self.moves.append(("join", timeout))
        if self.join_error:  # the motion in flight was cut short: franky re-raises its exception here
            error, self.join_error = self.join_error, None
            raise error
        return True

    def recover_from_errors(self):
        self.recovered += 1


class Future:
    """franky's gripper future; ``done`` is flipped by the test (a real command takes ~0.4 s)."""

    def __init__(self, done=True):
        self.done = done

    def wait(self, timeout=None):
        return self.done


class Gripper:
    def __init__(self, host):
        self.width, self.max_width, self.calls, self.finish_at_once = 0.04, 0.08, [], True
        self.last: Future | None = None

    def _command(self, call):
        if self.last is not None and not self.last.done:
            raise AssertionError("a second gripper command while one runs: franky's gripper blocks on it")
        self.calls.append(call)
        self.last = Future(self.finish_at_once)
        return self.last

    def grasp_async(self, width, speed, force, epsilon_inner=0.005, epsilon_outer=0.005):
        return self._command("grasp")

    def move_async(self, width, speed):
        return self._command(("move", width))


@pytest.fixture
def franky(monkeypatch):
    mod = types.ModuleType("franky")
    for cls in (ControlException, NetworkException, IncompatibleVersionException, Affine, CartesianMotion):
        setattr(mod, cls.__name__, cls)
    mod.Exception, mod.JointMotion, mod.Robot, mod.Gripper = FrankyError, JointMotion, Robot, Gripper
    mod.RealtimeConfig = SimpleNamespace(Enforce="enforce", Ignore="ignore")
    mod.ReferenceType = SimpleNamespace(Absolute="absolute", Relative="relative")
    monkeypatch.setitem(sys.modules, "franky", mod)
    Robot.connect_error = None
    return mod


def backend(**kw):
    from gcr.robots.franka import FrankaBackend

    return FrankaBackend("10.0.0.2", realtime=False, control_hz=1000.0, **kw)


def test_actions_move_a_commanded_target_in_the_base_frame_inside_the_box(franky):
    b = backend(workspace=((0.3, -0.2, 0.2), (0.5, 0.2, 0.5)))
    assert b.robot.realtime_config == "ignore" and b.robot.relative_dynamics_factor == 0.15
    b.robot.ee = Affine([0.449, 0.0, 0.35], b.robot.ee.quaternion)  # tracking error: measured ≠ commanded
    b.act(np.array([0.0, 0.0, 1.0, -1.0]), 0.001)  # +z is up in the base frame, whatever the hand's frame
    motion, asynchronous = b.robot.moves[-1]
    assert asynchronous and motion.reference_type == "absolute"
    np.testing.assert_allclose(motion.target.translation, [0.45, 0.0, 0.37])  # commanded + 2 cm, not measured
    np.testing.assert_allclose(motion.target.quaternion, [1.0, 0.0, 0.0, 0.0])  # the home orientation is kept
    for _ in range(10):
        b.act(np.array([1.0, 0.0, 0.0, -1.0]), 0.001)
    np.testing.assert_allclose(b.robot.moves[-1][0].target.translation[0], 0.5)  # clamped at the box
    b.robot.move = lambda motion, asynchronous=False: b.robot.moves.append((motion, asynchronous))  # a stuck arm
    for _ in range(10):
        b.act(np.array([-1.0, 0.0, 0.0, -1.0]), 0.001)
    np.testing.assert_allclose(b.robot.moves[-1][0].target.translation[0], 0.5 - 0.04)  # the lead is bounded
    assert b.gripper.calls == [("move", 0.08)]  # one open command, not one per step
    b.act(np.array([0.0, 0.0, 0.0, 1.0]), 0.001)
    assert b.gripper.calls[-1] == "grasp"
    proprio = b.observe()["proprio"]
    assert proprio.shape == (b.describe().proprio_dim,) and proprio.dtype == np.float32


def test_without_a_workspace_the_hand_keeps_to_its_tasks_box(franky):
    """A server started without --workspace: the task's box, not none (an arm stretched out of franky's reach
    could not be brought home again)."""
    from gcr.robots.franka import WORKSPACES

    b = backend()
    high = np.asarray(WORKSPACES["franka_reach"][1])
    for _ in range(40):  # 40 pushes of 2 cm up and out, the measured hand following its target
        b.act(np.array([1.0, 1.0, 1.0, -1.0]), 0.001)
        b.robot.ee = Affine(list(b.robot.moves[-1][0].target.translation), b.robot.ee.quaternion)
    np.testing.assert_allclose(b.robot.moves[-1][0].target.translation, high)
    b = backend(workspace=((0.3, -0.2, 0.2), (0.4, 0.2, 0.5)))  # one given replaces it
    b.act(np.array([1.0, 0.0, 0.0, -1.0]), 0.001)
    assert b.robot.moves[-1][0].target.translation[0] == 0.4 != high[0]


def test_the_gripper_gets_one_command_at_a_time_and_the_latest_wish_when_it_is_free(franky):
    b = backend()
    b.reset(seed=0, mode="home", offset_m=0.0)
    assert b.gripper.calls == [("move", 0.08)]
    b.gripper.finish_at_once = False
    b.act(np.array([0.0, 0.0, 0.0, 1.0]), 0.001)  # close: sent
    b.act(np.array([0.0, 0.0, 0.0, -1.0]), 0.001)  # open while the close runs: not sent on top of it
    b.act(np.array([0.0, 0.0, 0.0, 1.0]), 0.001)
    b.act(np.array([0.0, 0.0, 0.0, -1.0]), 0.001)
    assert b.gripper.calls == [("move", 0.08), "grasp"]
    b.gripper.last.done = True  # the close finished: the policy's latest wish (open) goes out at the next step
    b.act(np.array([0.0, 0.0, 0.0, -1.0]), 0.001)
    assert b.gripper.calls == [("move", 0.08), "grasp", ("move", 0.08)]
    b.gripper.last.done = True
    b.act(np.array([0.0, 0.0, 0.0, -1.0]), 0.001)  # no change: nothing sent
    assert len(b.gripper.calls) == 3


def test_a_reflex_is_recovered_and_counted_and_too_many_in_a_row_stop_with_the_reason(franky):
    b = backend(max_recoveries=2)
    b.robot.fail = [ControlException("cartesian_reflex")]
    b.act(np.zeros(4), 0.001)
    assert b.robot.recovered == 1 and b.status()["recoveries"] == 1
    b.act(np.zeros(4), 0.001)  # a good step clears the run of failures
    assert b.status()["failures_in_a_row"] == 0
    b.robot.fail = [ControlException("communication_constraints_violation")] * 3
    b.act(np.zeros(4), 0.001)
    b.act(np.zeros(4), 0.001)
    with pytest.raises(RobotError, match="reflex 3 steps in a row .*communication_constraints_violation"):
        b.act(np.zeros(4), 0.001)


def test_a_reset_goes_through_the_ready_pose_and_retries_after_a_reflex(franky):
    from gcr.robots.franka import HOME, Q_READY

    b = backend()
    b.robot.fail = [ControlException("joint_position_limits_violation")]
    b.reset(seed=0, mode="home", offset_m=0.01)
    kinds = [m if isinstance(m, str) else type(m).__name__ for m, _ in b.robot.moves]
    assert kinds == ["join", "JointMotion", "JointMotion", "CartesianMotion"]  # the last motion ends first
    assert b.robot.moves[1][0].q == list(Q_READY)
    assert np.all(np.abs(b.ee_position() - HOME) <= 0.01 + 1e-9) and b.status()["recoveries"] == 1
    goal = b._goal
    b.robot.ee = Affine(goal + [0.0, 0.015, 0.0])
    assert b.success()  # within 2 cm
    b.robot.ee = Affine(goal + [0.0, 0.025, 0.0])
    assert not b.success()


def test_stop_halts_the_motion_and_holds_where_the_arm_is(franky):
    b = backend()
    b.robot.ee = Affine([0.40, 0.05, 0.30])
    b.stop()
    assert b.robot.stops == 1
    np.testing.assert_allclose(b._target, [0.40, 0.05, 0.30])  # the next act starts from there


def test_errors_name_the_problem_and_the_fix(franky, monkeypatch):
    Robot.connect_error = NetworkException("Connection timeout")
    with pytest.raises(RobotUnreachable, match="no Franka answered at 10.0.0.2.*FCI is activated"):
        backend()
    Robot.connect_error = FrankyError("Running kernel does not have realtime capabilities.")
    with pytest.raises(RobotUnreachable, match="--franka-no-realtime"):
        backend()
    Robot.connect_error = IncompatibleVersionException("server version 9, library version 10")
    with pytest.raises(RobotError, match="libfranka version that matches the robot's firmware"):
        backend()
    Robot.connect_error = None
    b = backend()
    b.robot.fail = [NetworkException("UDP receive: Timeout")]
    with pytest.raises(RobotError, match="stopped answering .*the data collected so far is kept"):
        b.act(np.zeros(4), 0.001)
    with pytest.raises(GcrError, match="unknown Franka task 'lift'; the Franka backend has: franka_reach"):
        backend(task="lift")
    monkeypatch.setitem(sys.modules, "franky", None)  # not installed
    with pytest.raises(GcrError, match=r"pip install 'gcr\[franka\]'"):
        backend()


def _cell_server(replies):
    """A cell on a free loopback port that answers each request with the next of ``replies`` (dicts; an
    image as a (header, pixels) pair)."""
    import threading

    import zmq

    sock = zmq.Context.instance().socket(zmq.REP)
    sock.setsockopt(zmq.LINGER, 0)
    port = sock.bind_to_random_port("tcp://127.0.0.1")
    seen = []

    def serve():
        for reply in replies:
            seen.append(sock.recv_json())
            if isinstance(reply, tuple):
                sock.send_multipart([json.dumps(reply[0]).encode(), reply[1]])
            else:
                sock.send_json(reply)
        sock.close()

    threading.Thread(target=serve, daemon=True).start()
    return f"tcp://127.0.0.1:{port}", seen


def test_pick_cube_reads_the_cube_from_the_cell_and_puts_it_back_on_reset(franky):
    cube = {"pos": [0.47, 0.01, 0.02], "quat": [1, 0, 0, 0]}
    lifted = {"pos": [0.47, 0.01, 0.071], "quat": [1, 0, 0, 0]}
    address, seen = _cell_server([{"cameras": {}}, cube, cube, cube, lifted])
    b = backend(task="franka_pick_cube", cell=address)
    spec = b.describe()
    assert (spec.proprio_dim, spec.privileged_dim, spec.cameras) == (11, 3, ())
    b.reset(seed=4, mode="home", offset_m=0.0)
    assert seen[1]["op"] == "place" and np.all(np.abs(np.subtract(seen[1]["xy"], [0.45, 0.0])) <= 0.05)
    np.testing.assert_allclose(b.observe()["privileged"], [0.47, 0.01, 0.02], atol=1e-6)
    assert not b.success()  # still on the floor
    assert b.success()  # 5.1 cm above where the reset put it
    b.close()


def test_a_cell_with_a_camera_gives_the_observation_its_image(franky):
    cube = {"pos": [0.47, 0.01, 0.02], "quat": [1, 0, 0, 0]}
    pixels = np.arange(4 * 4 * 3, dtype=np.uint8)
    replies = [{"cameras": {"front": 4}}, cube, cube, ({"shape": [4, 4, 3]}, pixels.tobytes())]
    address, seen = _cell_server(replies + [cube, ({"shape": [4, 4, 3]}, b"short")])
    b = backend(task="franka_pick_cube", cell=address)
    spec = b.describe()
    assert (spec.cameras, spec.image_size) == (("front",), 4)
    b.reset(seed=0, mode="home", offset_m=0.0)
    img = b.observe()["images"]["front"]
    assert seen[-1] == {"op": "image", "camera": "front"} and img.dtype == np.uint8
    np.testing.assert_array_equal(img, pixels.reshape(4, 4, 3))
    with pytest.raises(RobotError, match="sent 5 bytes for a \\(4, 4, 3\\) image"):
        b.observe()
    b.close()


def test_pick_cube_without_a_cell_and_a_silent_or_refusing_cell_are_clear_errors(franky):
    from gcr.errors import GcrError
    from gcr.robots.franka import CubeCell

    with pytest.raises(GcrError, match="needs the cell .*--franka-cell"):
        backend(task="franka_pick_cube")
    with pytest.raises(GcrError, match="unknown Franka task 'franka_stack'.*franka_reach, franka_pick_cube"):
        backend(task="franka_stack")
    silent = CubeCell("tcp://127.0.0.1:9", timeout_s=0.2)  # nothing listens there
    with pytest.raises(RobotError, match="did not report the cube within 0.2 s"):
        silent.position()
    with pytest.raises(RobotError, match="did not report the cube"):  # a new socket: the call fails again, clearly
        silent.position()
    address, _ = _cell_server([{"error": "place needs xy"}])
    with pytest.raises(RobotError, match="refused 'place': place needs xy"):
        CubeCell(address).place([0.4, 0.0])


def test_the_franka_tasks_are_known_to_the_trainer_and_refuse_to_run_without_a_robot_server():
    import gcr.envs as E
    from gcr.config import TrainConfig, task_dims
    from gcr.errors import GcrError

    assert E.get_spec("franka_reach").simulator == E.get_spec("franka_pick_cube").simulator == "franky"
    assert task_dims("franka_reach") == {"action": 4, "proprio": 14, "privileged": 0}
    assert task_dims("franka_pick_cube") == {"action": 4, "proprio": 11, "privileged": 3}
    with pytest.raises(GcrError, match="runs on a Franka behind a robot server.*--backend franka"):
        E.make("franka_reach")
    with pytest.raises(GcrError, match="runs on a Franka behind a robot server.*env.robot=tcp://"):
        TrainConfig.preset("franka_pick_cube", cpu=True, reward="sparse", agent="sac").validate()
    cfg = TrainConfig.preset("franka_reach", cpu=True, reward="oracle", agent="sac", env={"robot": "tcp://h:1"})
    cfg.validate()
    assert cfg.env_cameras() == () and cfg.obs_spec().proprio_dim == 14  # a state run: no camera asked of the arm


def test_a_reset_after_a_stop_cut_a_motion_short_goes_home(franky):
    """The watchdog's or an e-stop's stop preempts the step's motion; the next reset joins it, and franky
    re-raises "Move command preempted" there. The arm is at rest: the reset goes on (it used to fail)."""
    b = backend()
    b.act(np.array([0.0, 0.0, 1.0, -1.0]), 0.001)
    b.stop()
    b.robot.join_error = ControlException("libfranka: Move command preempted!")
    b.reset(seed=0, mode="home", offset_m=0.0)
    assert isinstance(b.robot.moves[-1][0], CartesianMotion) and b.robot.moves[-1][1] is False  # went home
    b.robot.join_error = NetworkException("libfranka: UDP receive: Timeout")
    with pytest.raises(RobotError, match="stopped answering"):
        b.reset(seed=0, mode="home", offset_m=0.0)
