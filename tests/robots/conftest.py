import re
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from gcr.messaging import Transport
from gcr.robots import RobotBackend, RobotServer, RobotSpec, ServerConfig


class FakeArm(RobotBackend):
    """A point end effector that moves by action * scale per act; records every call."""

    def __init__(
        self, *, act_s: float = 0.0, control_hz: float = 20.0, fail_on_act: bool = False, reset_s: float = 0.0
    ):
        self.pos = np.array([0.4, 0.0, 0.2])
        self.act_s, self.control_hz, self.fail_on_act, self.reset_s = act_s, control_hz, fail_on_act, reset_s
        self.halted = threading.Event()  # stop() cuts a long reset short, as a real arm's must
        self.calls: list[str] = []
        self.actions: list[np.ndarray] = []

    def describe(self):
        return RobotSpec(
            task="fake",
            action_names=("dx", "dy", "dz", "gripper"),
            cameras=("front",),
            image_size=16,
            proprio_dim=3,
            privileged_dim=0,
            control_hz=self.control_hz,
            episode_length=5,
            simulator=False,
            action_scale_m=0.1,
        )

    def observe(self):
        img = np.full((16, 16, 3), len(self.actions) % 256, np.uint8)
        return {"images": {"front": img}, "proprio": self.pos.astype(np.float32), "privileged": np.zeros(0, np.float32)}

    def act(self, action, period_s):
        self.calls.append("act")
        if self.fail_on_act:
            raise RuntimeError("controller fault")
        self.actions.append(np.array(action))
        self.pos = self.pos + action[:3] * 0.1
        time.sleep(self.act_s)

    def reset(self, *, seed, mode, offset_m):
        self.calls.append(f"reset:{mode}")
        self.halted.clear()
        if self.reset_s and self.halted.wait(self.reset_s):
            self.calls.append("reset interrupted")
            return
        self.pos = np.array([0.4, 0.0, 0.2])

    def stop(self):
        self.calls.append("stop")
        self.halted.set()

    def ee_position(self):
        return self.pos.copy()


@pytest.fixture
def transport():
    t = Transport()
    yield t
    t.close(timeout=2.0)


@pytest.fixture
def serve(transport):
    """``serve(backend, **ServerConfig fields)`` → a RobotServer on a free loopback port, closed afterwards."""
    servers = []

    def start(backend, **config):
        s = RobotServer(backend, ServerConfig(bind="tcp://127.0.0.1:0", **config), transport=transport)
        servers.append(s)
        return s

    yield start
    for s in servers:
        s.close()


def gcr_cmd(*args):
    return [sys.executable, "-m", "gcr.cli", *map(str, args)]


def start_sim_server(*args, timeout: float = 60.0):
    """``gcr robot serve --sim ...`` as a subprocess on a free port → (process, address)."""
    proc = subprocess.Popen(
        gcr_cmd("robot", "serve", "--bind", "tcp://127.0.0.1:0", *args),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    deadline = time.monotonic() + timeout
    lines = []
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        if not line:
            proc.wait(5)
            raise AssertionError("gcr robot serve exited: " + "".join(lines)[-2000:])
        lines.append(line)
        m = re.search(r" on (tcp://\S+);", line)
        if m:  # keep draining stderr so the server never blocks on a full pipe
            threading.Thread(target=lambda: [lines.append(x) for x in proc.stderr], daemon=True).start()
            proc.log = lines
            return proc, m.group(1)
    proc.kill()
    raise AssertionError("gcr robot serve printed no address in time: " + "".join(lines)[-2000:])


@pytest.fixture(scope="session")
def fake_arm():
    """The FakeArm class: ``fake_arm(act_s=..., control_hz=..., fail_on_act=...)``."""
    return FakeArm


@pytest.fixture
def sim_server():
    """``sim_server(*serve args)`` → (process, address); the process is killed afterwards."""
    procs = []

    def start(*args):
        proc, address = start_sim_server(*args)
        procs.append(proc)
        return proc, address

    yield start
    for p in procs:
        if p.poll() is None:
            p.kill()
            p.wait(60)  # SIGKILL; on a loaded machine the exit can take more than 5 s to be reaped (a CI error once)
