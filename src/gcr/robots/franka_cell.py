"""franky-sim with a cube on the floor: the cell of the ``franka_pick_cube`` task, for tests and CPU runs.

This file runs under franky-sim's own interpreter (``.venv-franky-sim``: franky-sim pins numpy 2 and
mujoco 4, which gcr's environment cannot hold), so it imports nothing from gcr::

    .venv-franky-sim/bin/python src/gcr/robots/franka_cell.py --hostname 127.0.0.1 --cell tcp://127.0.0.1:5720

The arm is driven only through franky, over libfranka's network protocol, exactly as on hardware.
This process also answers what a real cell's cameras and success detector would, over ZeroMQ
(REQ/REP, JSON): ``{"op": "cube"}`` gives the cube's pose, ``{"op": "place", "xy": [x, y]}`` puts it
back on the floor at rest (what an operator does between episodes), ``{"op": "describe"}`` names the
cameras, and with ``--camera PX`` ``{"op": "image", "camera": "front"}`` renders the front camera: a
JSON header (shape) and the raw RGB bytes as a second frame. The simulation and these requests share
one lock, so a placement lands between two 1 ms physics steps; an image copies the state under the
lock and renders outside it, so the arm's 1 kHz loop is not held up for a frame.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import threading
import time
import xml.etree.ElementTree as ET

#: The cube's half size (m): a 4 cm cube, inside the Franka hand's 8 cm opening.
HALF = 0.02
CUBE_MASS_KG = 0.05


def add_cube(sim, xy=(0.45, 0.0)) -> None:
    """A free-jointed cube resting on franky-sim's ground plane (before ``start()``)."""
    body = ET.SubElement(sim.worldbody, "body", name="cube", pos=f"{xy[0]} {xy[1]} {HALF}")
    ET.SubElement(body, "freejoint", name="cube_joint")
    ET.SubElement(
        body,
        "geom",
        name="cube_geom",
        type="box",
        size=f"{HALF} {HALF} {HALF}",
        mass=str(CUBE_MASS_KG),
        friction="1.5 0.01 0.001",
        rgba="0.85 0.2 0.2 1",
    )


def add_front_camera(sim) -> None:
    """A fixed camera in front of the arm, looking down at the cube's area (before ``start()``)."""
    ET.SubElement(sim.worldbody, "camera", name="front", pos="1.1 0 0.45", xyaxes="0 1 0 -0.453 0 0.892")


class Cell:
    """The cube's pose and its placement, under the lock that the physics loop holds for each step."""

    def __init__(self, sim, lock: threading.Lock, camera_px: int = 0):
        import mujoco

        self.sim, self.lock, self.mujoco, self.camera_px = sim, lock, mujoco, camera_px
        jid = mujoco.mj_name2id(sim.model, mujoco.mjtObj.mjOBJ_JOINT, "cube_joint")
        self.qpos, self.qvel = int(sim.model.jnt_qposadr[jid]), int(sim.model.jnt_dofadr[jid])
        self._renderer = self._frame = None  # made by the serving thread: a GL context belongs to its thread

    def image(self) -> bytes:
        mujoco, model = self.mujoco, self.sim.model
        if self._renderer is None:
            self._renderer = mujoco.Renderer(model, self.camera_px, self.camera_px)
            self._frame = mujoco.MjData(model)
        with self.lock:
            self._frame.qpos[:] = self.sim.data.qpos
        mujoco.mj_forward(model, self._frame)
        self._renderer.update_scene(self._frame, camera="front")
        return self._renderer.render().tobytes()

    def pose(self) -> dict:
        q = self.sim.data.qpos[self.qpos : self.qpos + 7]
        return {"pos": [float(v) for v in q[:3]], "quat": [float(v) for v in q[3:7]]}

    def place(self, xy) -> dict:
        with self.lock:
            d = self.sim.data
            d.qpos[self.qpos : self.qpos + 7] = [float(xy[0]), float(xy[1]), HALF, 1.0, 0.0, 0.0, 0.0]
            d.qvel[self.qvel : self.qvel + 6] = 0.0
            self.mujoco.mj_forward(self.sim.model, d)
            return self.pose()

    def answer(self, request: dict) -> dict | tuple[dict, bytes]:
        op = request.get("op")
        if op == "describe":
            return {"cameras": {"front": self.camera_px} if self.camera_px else {}}
        if op == "image":
            if not self.camera_px or request.get("camera") != "front":
                return {"error": f"no camera {request.get('camera')!r:.40} here (start the cell with --camera PX)"}
            return {"shape": [self.camera_px, self.camera_px, 3]}, self.image()
        if op == "cube":
            with self.lock:
                return self.pose()
        if op == "place":
            xy = request.get("xy")
            if not (isinstance(xy, list) and len(xy) == 2 and all(isinstance(v, int | float) for v in xy)):
                return {"error": f"place needs xy: [x, y] in metres, got {xy!r:.60}"}
            return self.place(xy)
        return {"error": f"unknown op {op!r:.40}; this cell answers describe, cube, place and image"}


def serve_cell(cell: Cell, address: str, stop: threading.Event) -> None:
    import zmq

    ctx = zmq.Context.instance()
    sock = ctx.socket(zmq.REP)
    sock.setsockopt(zmq.LINGER, 0)
    sock.bind(address)
    poller = zmq.Poller()
    poller.register(sock, zmq.POLLIN)
    try:
        while not stop.is_set():
            if not poller.poll(100):
                continue
            try:
                request = json.loads(sock.recv())
                reply = cell.answer(request) if isinstance(request, dict) else {"error": "send a JSON object"}
            except ValueError as e:
                reply = {"error": f"not JSON: {e}"}
            if isinstance(reply, tuple):  # an image: its header, then the raw pixels
                sock.send_multipart([json.dumps(reply[0]).encode(), reply[1]])
            else:
                sock.send(json.dumps(reply).encode())
    finally:
        sock.close()


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--hostname", required=True, help="loopback address the simulated arm serves libfranka on")
    p.add_argument(
        "--cell", required=True, help="ZeroMQ address the cube's pose is served on, e.g. tcp://127.0.0.1:5720"
    )
    p.add_argument("--camera", type=int, default=0, metavar="PX", help="render a PX x PX front camera (0: none)")
    args = p.parse_args(argv)
    if args.camera:
        os.environ.setdefault("MUJOCO_GL", "egl")  # read once, when mujoco is imported (with franky_sim)
    try:
        import franky_sim
        from franky_sim.mujoco_simulator import MujocoSimulator
    except ImportError as e:
        print(
            f"franka_cell: franky-sim is not importable ({e}); run this with .venv-franky-sim/bin/python",
            file=sys.stderr,
        )
        return 2
    lock, stop = threading.Lock(), threading.Event()
    with MujocoSimulator(enable_visualization=False) as sim:
        robot = sim.add_robot()
        add_cube(sim)
        if args.camera:
            add_front_camera(sim)
        with franky_sim.SimulationServer(sim, hostname_candidates=[args.hostname]) as server:
            cell = Cell(sim, lock, args.camera)
            threading.Thread(target=serve_cell, args=(cell, args.cell, stop), daemon=True).start()
            print(
                f"Connect to the server using '{robot.hostname}'; the cube's pose at {args.cell}",
                flush=True,
            )
            next_tick = time.monotonic()
            try:
                with contextlib.suppress(KeyboardInterrupt):  # Ctrl-C ends the cell
                    while True:
                        with lock:
                            server.run_once(realtime=False)  # its own realtime sleep would hold the lock
                        # 1 kHz of wall clock, outside the lock; a loaded machine falls behind by 50 ms at most.
                        next_tick = max(next_tick + 0.001, time.monotonic() - 0.05)
                        time.sleep(max(0.0, next_tick - time.monotonic()))
            finally:
                stop.set()
    return 0


if __name__ == "__main__":
    sys.exit(main())
