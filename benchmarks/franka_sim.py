"""The Franka backend with the real franky client against franky-sim (the libfranka protocol over MuJoCo).

    python3.11 -m venv /tmp/fsim && /tmp/fsim/bin/pip install franky-sim==1.0.4   # its own venv: numpy 2, mujoco 4
    pip install 'gcr[franka]'                                                     # franky-control, in gcr's venv
    python benchmarks/franka_sim.py --franky-sim /tmp/fsim/bin/franky-sim [--episodes 5]

1. ``gcr robot serve --backend franka`` on a franky-sim server; episodes of ``franka_reach`` driven by a
   scripted policy (the goal offset in proprio, scaled) through ``RobotEnv`` at 10 Hz: success, steps, the
   control rate achieved against the one asked for, late acts.
2. The backend directly: the workspace box holds under 30 pushes out of it; ``stop`` during a motion ends
   it (drift after the stop); the simulator killed mid-episode gives a RobotError that says so.

Writes benchmarks/results/franka_sim.md. The seconds depend on load (recorded in the header).
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).parent))
from machine import LoadGuard  # noqa: E402

HOST = "127.0.0.7"
BOX = ((0.3, -0.2, 0.2), (0.6, 0.2, 0.5))


def start_sim(exe: str) -> subprocess.Popen:
    proc = subprocess.Popen([exe, "-s", "mujoco", "--hostname", HOST], stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    for line in proc.stdout:
        if b"Connect to the server" in line:
            threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()
            return proc
    raise RuntimeError(f"franky-sim exited with {proc.wait()} before serving")


def served_episodes(episodes: int, port: int) -> list[dict]:
    from gcr.robots import RobotEnv

    server = subprocess.Popen(
        [sys.executable, "-m", "gcr.cli", "robot", "serve", "--backend", "franka", "--franka-host", HOST,
         "--franka-no-realtime", "--bind", f"tcp://127.0.0.1:{port}", "--workspace",
         ",".join(map(str, (*BOX[0], *BOX[1])))],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    rows = []
    try:
        env = RobotEnv(f"tcp://127.0.0.1:{port}", task="franka_reach", episode_length=50)
        for ep in range(episodes):
            obs, _ = env.reset(seed=ep)
            t0, steps, late, success = time.monotonic(), 0, 0, False
            while steps < 50 and not success:
                a = np.r_[np.clip(obs["proprio"][-3:] / 0.02, -1, 1), -1.0].astype(np.float32)
                obs, _, _, _, info = env.step(a)
                steps, late, success = steps + 1, late + int(bool(info.get("late"))), bool(info["success"])
            rows.append({"episode": ep, "success": success, "steps": steps, "hz": steps / (time.monotonic() - t0),
                         "late": late})  # fmt: skip
        env.close()
    finally:
        server.terminate()
        server.wait(20)
    return rows


def direct_checks(sim: subprocess.Popen) -> dict:
    from gcr.robots.franka import FrankaBackend
    from gcr.robots.protocol import RobotError

    t0 = time.monotonic()
    b = FrankaBackend(HOST, realtime=False, workspace=BOX)
    out = {"connect s": round(time.monotonic() - t0, 2)}
    t0 = time.monotonic()
    b.reset(seed=0, mode="home", offset_m=0.0)
    out["reset s"] = round(time.monotonic() - t0, 2)
    for _ in range(30):
        b.act(np.array([1.0, 0.0, 0.0, -1.0]), 0.1)
    out["x after 30 pushes of +2 cm (box 0.6)"] = round(float(b.ee_position()[0]), 4)
    b.reset(seed=1, mode="home", offset_m=0.0)
    far = b.ee_position() + [-0.12, 0.0, 0.1]
    mover = threading.Thread(target=lambda: b._move_to(far, asynchronous=False))
    mover.start()
    time.sleep(0.4)
    t0 = time.monotonic()
    b.stop()
    mover.join(10)
    out["the motion ended after stop, s"] = round(time.monotonic() - t0, 2)
    p = b.ee_position()
    time.sleep(0.5)
    out["drift in 0.5 s after stop, mm"] = round(1000 * float(np.linalg.norm(b.ee_position() - p)), 2)
    out["short of the target, cm"] = round(100 * float(np.linalg.norm(b.ee_position() - far)), 1)
    out["recoveries"] = b.status()["recoveries"]
    sim.kill()
    sim.wait()
    try:
        for _ in range(50):
            b.act(np.array([0.0, 0.0, 0.2, -1.0]), 0.1)
        out["simulator killed mid-episode"] = "no error in 50 steps"
    except RobotError as e:
        out["simulator killed mid-episode"] = f"RobotError: {str(e)[:160]}"
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--franky-sim", default="franky-sim", help="the franky-sim executable (its own venv)")
    ap.add_argument("--episodes", type=int, default=5)
    ap.add_argument("--port", type=int, default=5798)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "franka_sim.md"))
    args = ap.parse_args()
    guard = LoadGuard("franka_sim", threads=2, enforce=False)
    os.environ.setdefault("MUJOCO_GL", "egl")
    sim = start_sim(args.franky_sim)
    try:
        rows = served_episodes(args.episodes, args.port)
        direct = direct_checks(sim)
    finally:
        if sim.poll() is None:
            sim.kill()
    lines = guard.header() + [
        "",
        f"`python benchmarks/franka_sim.py --episodes {args.episodes}`: franky-control 2.0.0 against franky-sim 1.0.4"
        " (MuJoCo), through `gcr robot serve --backend franka`; scripted reach policy; 10 Hz asked for.",
        "",
        "| episode | success | steps | Hz achieved | late acts |",
        "|---|---|---|---|---|",
        *[f"| {r['episode']} | {r['success']} | {r['steps']} | {r['hz']:.1f} | {r['late']} |" for r in rows],
        "",
        "| check (the backend directly) | value |",
        "|---|---|",
        *[f"| {k} | {v} |" for k, v in direct.items()],
        "",
    ]
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
