"""Env steps/s of a task in-process vs through the robot protocol (`gcr robot serve --sim TASK`).

    python benchmarks/robot_protocol.py [--task pick_cube] [--steps 1000] [--image-size 48] [--dry-run]

Both envs get the same seed and the same actions; the blocks of steps alternate between them
so that load from other processes hits both alike, and every observation and reward is compared
(the protocol must not change what the agent sees). The server is a separate process on
loopback, as in a one-machine `gcr train --set env.robot=...` run. Writes
benchmarks/results/robot_protocol.md (not with --dry-run).
"""

from __future__ import annotations

import argparse
import hashlib
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np

from machine import LoadGuard, add_force_arg

OUT = Path(__file__).parent / "results"


def start_server(task: str, image_size: int, cameras: str) -> tuple[subprocess.Popen, str]:
    cmd = [
        sys.executable,
        "-m",
        "gcr.cli",
        "robot",
        "serve",
        "--sim",
        task,
        "--image-size",
        str(image_size),
        "--cameras",
        cameras,
        "--bind",
        "tcp://127.0.0.1:0",
        "--watchdog-s",
        "5",
    ]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    for line in proc.stderr:
        m = re.search(r" on (tcp://\S+);", line)
        if m:
            threading.Thread(target=lambda: [None for _ in proc.stderr], daemon=True).start()  # drain
            return proc, m.group(1)
    proc.wait(5)
    raise SystemExit(f"gcr robot serve exited with {proc.returncode} before it printed its address")


class Stepper:
    """Steps one env through ``actions``, resetting at episode ends; keeps a digest of what it saw."""

    def __init__(self, env, seed: int):
        self.env, self.seed, self.episode, self.times = env, seed, 0, []
        self.frames, self.rewards = [], []
        env.reset(seed=seed)

    def run(self, actions: np.ndarray) -> None:
        for a in actions:
            t0 = time.perf_counter()
            obs, reward, terminated, truncated, _ = self.env.step(a)
            if terminated or truncated:
                self.episode += 1
                self.env.reset(seed=self.seed + self.episode)
            self.times.append(time.perf_counter() - t0)
            self.frames.append(
                hashlib.blake2b(obs["images"]["front"].tobytes() + obs["proprio"].tobytes(), digest_size=8).digest()
            )
            self.rewards.append(reward)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--task", default="pick_cube")
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--block", type=int, default=50, help="steps per alternating block (default 50)")
    ap.add_argument("--image-size", type=int, default=48)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--dry-run", action="store_true", help="print the table, write no results file")
    add_force_arg(ap)
    args = ap.parse_args()

    from gcr.envs import make
    from gcr.robots import RobotEnv

    # Three busy processes at times: this one (in-process env, client), the server, and their ZeroMQ I/O;
    # a dry run only checks that the script works.
    guard = LoadGuard("robot_protocol", threads=3, force=args.force, enforce=not args.dry_run)
    proc, address = start_server(args.task, args.image_size, "front")
    try:
        local = make(args.task, image_size=args.image_size, cameras=("front",), seed=args.seed)
        remote = RobotEnv(address, task=args.task, image_size=args.image_size, cameras=("front",), seed=args.seed)
        actions = np.random.default_rng(args.seed).uniform(-1, 1, (args.steps, local.action_space.shape[0]))
        actions = actions.astype(np.float32)
        steppers = {"in-process": Stepper(local, args.seed), "robot protocol": Stepper(remote, args.seed)}
        for i in range(0, args.steps, args.block):
            for s in steppers.values():
                s.run(actions[i : i + args.block])
        server_status = remote.client.status()
        remote.close()
        local.close()
    finally:
        proc.terminate()
        try:
            proc.wait(10)
        except subprocess.TimeoutExpired:
            proc.kill()
    a, b = steppers["in-process"], steppers["robot protocol"]
    same = a.frames == b.frames and a.rewards == b.rewards
    rows = []
    for name, s in steppers.items():
        t = np.asarray(s.times)
        rows.append(
            f"| {name} | {len(t) / t.sum():.1f} | {1000 * np.median(t):.2f} "
            f"| {1000 * np.percentile(t, 95):.2f} | {s.episode} |"
        )
    overhead = 1000 * (np.sum(b.times) - np.sum(a.times)) / args.steps
    lines = [
        f"# Robot protocol overhead: {args.task}, front camera {args.image_size} px",
        "",
        f"`python benchmarks/robot_protocol.py --task {args.task} --steps {args.steps} --image-size "
        f"{args.image_size}`: the same seed and {args.steps} uniform random actions, in-process "
        f"(`gcr.envs.make`) and through `gcr robot serve --sim {args.task}` on loopback (RobotEnv), in "
        f"alternating blocks of {args.block} steps; times include the resets at episode ends.",
        "",
        "| env | steps/s | median ms/step | p95 ms/step | episodes |",
        "|---|---|---|---|---|",
        *rows,
        "",
        f"Protocol overhead: {overhead:.2f} ms per step. Observations and rewards identical: "
        f"{'yes' if same else 'NO'}. Server counters: acts {server_status['acts']}, late "
        f"{server_status['late']}, watchdog stops {server_status['watchdog_stops']}.",
        "",
    ]
    print("\n".join(lines))
    if not same:
        print("robot_protocol: the protocol changed what the agent sees", file=sys.stderr)
        return 1
    if args.dry_run:
        return 0
    header = guard.header()
    OUT.mkdir(exist_ok=True)
    (OUT / "robot_protocol.md").write_text("\n".join([lines[0], "", *header, *lines[2:]]) + "\n")
    print(f"wrote {OUT / 'robot_protocol.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
