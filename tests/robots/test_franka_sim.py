"""The Franka backend with the real franky client against franky-sim, the libfranka network protocol over
MuJoCo, started as its own process like an arm (``scripts/setup.sh`` installs it into ``.venv-franky-sim``).
If the simulator cannot start, these tests fail and say why; they never skip."""

import os
import subprocess
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from gcr.robots.protocol import RobotError

ROOT = Path(__file__).resolve().parents[2]
BOX = ((0.3, -0.2, 0.2), (0.6, 0.2, 0.5))
PICK_BOX = ((0.3, -0.2, 0.0), (0.65, 0.2, 0.5))  # down to the floor, where the cube is


def franky_sim_exe() -> str:
    exe = os.environ.get("GCR_FRANKY_SIM_EXE") or str(ROOT / ".venv-franky-sim" / "bin" / "franky-sim")
    if not os.access(exe, os.X_OK):
        pytest.fail(f"franky-sim is not installed at {exe}: run `bash scripts/setup.sh` (it makes .venv-franky-sim)")
    return exe


def start_sim(host: str, cmd: list[str] | None = None) -> subprocess.Popen:
    cmd = cmd or [franky_sim_exe(), "-s", "mujoco", "--hostname", host]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    lines = []
    for line in proc.stdout:
        lines.append(line.decode(errors="replace"))
        if "Connect to the server" in lines[-1]:
            threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()
            return proc
    pytest.fail(f"franky-sim exited with {proc.wait()} before serving:\n{''.join(lines)[-2000:]}")


def red(image: np.ndarray) -> int:
    """Pixels of the cube's red (0.85, 0.2, 0.2)."""
    r, g, b = (image[..., i].astype(int) for i in range(3))
    return int(((r > 100) & (r > 2 * g) & (r > 2 * b)).sum())


def loopback(k: int) -> str:
    """A loopback address of this test run's own (franky-sim's ports are fixed; the address is not)."""
    return f"127.{(os.getpid() >> 8) % 250 + 1}.{os.getpid() % 250 + 1}.{k}"


@pytest.fixture(scope="module")
def sim():
    host = loopback(1)
    proc = start_sim(host)
    yield host
    proc.kill()
    proc.wait(60)  # SIGKILL: reaped within seconds, more on a loaded machine


@pytest.mark.slow
def test_gcr_robot_serve_drives_the_arm_through_scripted_reaches(sim, sim_server, transport):
    """Connect, home, and reach the goal at 10 Hz through the robot protocol, as `gcr train` would."""
    from gcr.robots import RobotEnv

    # The fixture waits for the server to print its address: on a loaded machine its start alone can take
    # longer than a client's 5 s for the first answer.
    server, address = sim_server("--backend", "franka", "--franka-host", sim, "--franka-no-realtime")
    try:
        env = RobotEnv(address, task="franka_reach", episode_length=200, transport=transport)
        for seed in (0, 1):
            if seed:  # the watchdog halts the arm mid-motion; the reset after it used to fail ("preempted")
                time.sleep(1.5)
            obs, info = env.reset(seed=seed)
            assert obs["proprio"].shape == (14,) and not info["success"]
            for step in range(200):  # ~10 steps on a quiet machine; a loaded one slows franky-sim's 1 kHz loop
                # The gripper flips every step, as a random policy's does: franky's gripper blocked for good
                # on a command sent while one ran, so the backend sends one at a time.
                action = np.r_[np.clip(obs["proprio"][-3:] / 0.02, -1, 1), (-1.0) ** step].astype(np.float32)
                obs, _, _, _, info = env.step(action)
                if info["success"]:
                    break
            assert info["success"], f"the end effector is {np.linalg.norm(obs['proprio'][-3:]):.3f} m from the goal"
        env.close()
    finally:
        server.terminate()
        server.wait(60)
    assert server.returncode == 0, "".join(server.log)[-2000:]


@pytest.mark.slow
def test_the_workspace_box_holds_and_stop_ends_a_motion(sim):
    from gcr.robots.franka import FrankaBackend

    b = FrankaBackend(sim, realtime=False, workspace=BOX)
    try:
        b.reset(seed=0, mode="home", offset_m=0.0)
        for _ in range(200):  # push +x until the hand is at the box (a loaded machine slows the simulated arm)
            b.act(np.array([1.0, 0.0, 0.0, -1.0]), 0.1)
            if b.ee_position()[0] > 0.595:
                break
        for _ in range(10):  # and on: 20 cm more asked for, nothing allowed
            b.act(np.array([1.0, 0.0, 0.0, -1.0]), 0.1)
        b.robot.join_motion(5.0)
        assert abs(b.ee_position()[0] - 0.6) < 0.005
        b.reset(seed=1, mode="home", offset_m=0.0)
        far = b.ee_position() + [-0.12, 0.0, 0.1]
        mover = threading.Thread(target=lambda: b._move_to(far, asynchronous=False))
        mover.start()
        time.sleep(0.4)
        b.stop()
        mover.join(5)
        assert not mover.is_alive()  # the blocking motion returned at the stop
        held = b.ee_position()
        time.sleep(0.5)
        assert np.linalg.norm(b.ee_position() - held) < 0.005 and np.linalg.norm(held - far) > 0.02
        # A motion the arm refuses is recovered, counted, and the next steps move it. franky-sim raises no
        # reflexes, so the error is forced: a NaN target, which franky's planner rejects.
        before = b.recoveries
        assert not b._move_to(np.array([np.nan, 0.0, 0.3]), asynchronous=False)
        assert b.recoveries == before + 1 and b.status()["failures_in_a_row"] >= 1
        z = b.ee_position()[2]
        for _ in range(3):
            b.act(np.array([0.0, 0.0, -1.0, -1.0]), 0.1)
        b.robot.join_motion(5.0)
        assert b.ee_position()[2] < z - 0.03 and b.status()["failures_in_a_row"] == 0
    finally:
        b.close()


@pytest.mark.slow
def test_the_simulator_killed_mid_episode_gives_a_clear_robot_error():
    from gcr.robots.franka import FrankaBackend

    host = loopback(2)
    proc = start_sim(host)
    try:
        b = FrankaBackend(host, realtime=False)  # no reset: the arm starts at rest, and one is slow on a loaded CI
        b.act(np.array([0.0, 0.0, 0.5, -1.0]), 0.1)
        proc.kill()
        proc.wait(60)  # SIGKILL: reaped within seconds, more on a loaded machine
        with pytest.raises(RobotError, match="stopped answering .*the data collected so far is kept"):
            for _ in range(100):
                b.act(np.array([0.0, 0.0, 0.1, -1.0]), 0.1)
        b.close()  # on an arm that is gone; and once franky's objects are freed the process goes on (a segfault did)
        del b
    finally:
        if proc.poll() is None:
            proc.kill()


@pytest.mark.slow
def test_a_scripted_pick_lifts_the_cube_the_cell_reports_and_a_lost_cell_is_a_robot_error():
    """franka_pick_cube: franky-sim with a cube (franka_cell.py, on franky-sim's interpreter); the arm moves
    only through franky, the cube's pose comes from the cell, and the scripted expert lifts it."""
    from gcr.robots.franka import FrankaBackend, scripted_pick

    host, cell = loopback(3), f"tcp://127.0.0.1:{21000 + os.getpid() % 10000}"
    py = str(Path(franky_sim_exe()).with_name("python"))
    cmd = [py, str(ROOT / "src/gcr/robots/franka_cell.py"), "--hostname", host, "--cell", cell, "--camera", "32"]
    proc = start_sim(host, cmd)
    b = FrankaBackend(host, realtime=False, task="franka_pick_cube", cell=cell, workspace=PICK_BOX)
    try:
        spec = b.describe()
        assert (spec.proprio_dim, spec.privileged_dim, spec.cameras, spec.image_size) == (11, 3, ("front",), 32)
        b.reset(seed=0, mode="home", offset_m=0.02)
        first = b.observe()
        start, before = first["privileged"], first["images"]["front"]
        assert abs(start[2] - 0.02) < 0.002 and not b.success()  # on the floor, put there by the reset
        assert before.shape == (32, 32, 3) and red(before) > 0  # the front camera sees the red cube
        trace = []
        for step in range(1500):  # ~40 steps on a quiet machine; it stops at the lift
            # The state only: a frame every step shares the cell's interpreter with the simulated arm's 1 kHz
            # loop; on a loaded machine (a CI beside two experiment cells) that pick once failed. A starved
            # simulator also moves the arm only a few mm per 0.1 s act: once 300 acts were not enough.
            proprio, cube = b._proprio(), b.cell.position()
            action = scripted_pick(proprio, cube)
            trace.append((step, proprio[7:11].round(3).tolist(), cube.round(3).tolist(), action.round(2).tolist()))
            b.act(action, 0.1)
            if b.success():
                break
        assert b.success(), "no lift; (step, hand + width, cube, action), the last 15:\n" + "\n".join(
            map(str, trace[-15:])
        )
        after = b.observe()["images"]["front"]
        assert np.abs(after.astype(int) - before).mean() > 1.0  # the arm came down and the cube went up
        proc.kill()
        proc.wait(60)  # SIGKILL: reaped within seconds, more on a loaded machine
        with pytest.raises(RobotError, match="did not report the cube"):
            b.observe()
    finally:
        b.close()
        if proc.poll() is None:
            proc.kill()
