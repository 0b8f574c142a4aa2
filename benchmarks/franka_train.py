"""`gcr train` on a Franka task through `gcr robot serve --backend franka` against franky-sim (issue 26).

    python benchmarks/franka_train.py --task franka_reach --rewards sparse,oracle --env-steps 3000
    python benchmarks/franka_train.py --task franka_pick_cube --rewards gcr --demos 10 --camera 48 \
        --out franka_pick_cube_gcr_train

For each reward: a fresh franky-sim (the libfranka protocol over MuJoCo; ``.venv-franky-sim``, made by
``scripts/setup.sh``), a robot server on it, and ``gcr train --agent sac`` (state SAC, the CPU preset)
with ``env.robot`` set, so the actor drives the arm only through the robot protocol and franky, as on
hardware. A monitor polls the server's counters every 0.2 s: the control rate achieved is the acts per
second over the intervals in which the arm acted and was not being reset, against the 10 Hz asked
for; late acts are the server's own count. Run alone: the rate depends on load (recorded).

Writes ``benchmarks/results/<task>_train.{md,csv,png}``: per reward the learning curve (success over
10-episode windows of training episodes), the first window at >= 50%, the control rate and late acts.
"""

from __future__ import annotations

import argparse
import csv
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(Path(__file__).parent))
from machine import LoadGuard  # noqa: E402

HOST = "127.0.8.1"


def start_sim(exe: str, task: str, cell: str, camera: int = 0) -> subprocess.Popen:
    if task == "franka_pick_cube":  # franky-sim with a cube, and its pose (and a camera) served like a real cell's
        py = str(Path(exe).with_name("python"))
        cmd = [py, str(ROOT / "src/gcr/robots/franka_cell.py"), "--hostname", HOST, "--cell", cell]
        cmd += ["--camera", str(camera)]
    else:
        cmd = [exe, "-s", "mujoco", "--hostname", HOST]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    for line in proc.stdout:
        if b"Connect to the server" in line:
            threading.Thread(target=lambda: [None for _ in proc.stdout], daemon=True).start()
            return proc
    raise RuntimeError(f"franky-sim exited with {proc.wait()} before serving")


class Monitor(threading.Thread):
    """The robot server's counters every 0.2 s: (time, acts, resets, late)."""

    def __init__(self, address: str):
        super().__init__(daemon=True)
        self.address, self.samples, self.stop = address, [], threading.Event()

    def run(self) -> None:
        from gcr.messaging import Transport
        from gcr.robots import RobotClient

        with Transport() as transport:
            client = RobotClient(self.address, timeout_s=30.0, transport=transport)
            try:
                while not self.stop.wait(0.2):
                    s = client.status()
                    self.samples.append((time.monotonic(), s["acts"], s["resets"], s["late"]))
            finally:
                client.close()

    def rate(self) -> tuple[float, int, int]:
        """(acts per second while acting, acts, late acts)."""
        acts = secs = 0.0
        for (t0, a0, r0, _), (t1, a1, r1, _) in zip(self.samples, self.samples[1:]):
            if a1 > a0 and r1 == r0:  # acting, no reset began in between
                acts, secs = acts + a1 - a0, secs + t1 - t0
        last = self.samples[-1] if self.samples else (0, 0, 0, 0)
        return (acts / secs if secs else float("nan")), int(last[1]), int(last[3])


def record_demos(address: str, n: int, path: Path) -> dict:
    """``n`` episodes of the scripted pick through the robot server (``RobotEnv``, as the actor drives it),
    written as a gcr demo file for RLPD; the successful ones are its demos."""
    import numpy as np

    from gcr.data.episode import Episode
    from gcr.data.hdf5 import DatasetWriter
    from gcr.robots import RobotEnv
    from gcr.robots.franka import scripted_pick

    env = RobotEnv(address, task="franka_pick_cube", episode_length=100)
    wins = 0
    with DatasetWriter(path, task="franka_pick_cube", overwrite=True) as w:
        for seed in range(1000, 1000 + n):
            obs, info = env.reset(seed=seed)
            proprio, privileged, actions, rewards, flags = [obs["proprio"]], [obs["privileged"]], [], [], []
            frames = {c: [img] for c, img in obs["images"].items()}
            for _ in range(100):
                a = scripted_pick(obs["proprio"], obs["privileged"])
                obs, r, term, trunc, info = env.step(a)
                proprio.append(obs["proprio"])
                privileged.append(obs["privileged"])
                for c, img in obs["images"].items():
                    frames[c].append(img)
                actions.append(a)
                rewards.append(r)
                flags.append(bool(info["success"]))
                if info["success"] or term or trunc:
                    break
            wins += int(flags[-1])
            w.add(Episode(images={c: np.stack(f) for c, f in frames.items()}, task="franka_pick_cube", embodiment="fr3", kind="expert", success=flags[-1],
                          proprio=np.stack(proprio), privileged=np.stack(privileged), actions=np.stack(actions),
                          rewards=np.asarray(rewards, np.float32), step_success=np.asarray(flags), control_hz=10.0,
                          meta={"seed": seed}))  # fmt: skip
    env.close()
    return {"demos": n, "successful": wins}


def one_run(args, reward: str, port: int) -> dict:
    address, cell = f"tcp://127.0.0.1:{port}", f"tcp://127.0.0.1:{port + 1}"
    sim = start_sim(args.franky_sim, args.task, cell, args.camera)
    from gcr.robots.franka import WORKSPACES

    box = WORKSPACES[args.task]
    serve = [sys.executable, "-m", "gcr.cli", "robot", "serve", "--backend", "franka", "--franka-host", HOST,
             "--franka-no-realtime", "--franka-task", args.task, "--bind", address,
             "--workspace", ",".join(map(str, (*box[0], *box[1])))]  # fmt: skip
    if args.task == "franka_pick_cube":
        serve += ["--franka-cell", cell]
    server = subprocess.Popen(serve, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    agent = "rlpd" if args.demos else "sac"
    run = ROOT / "runs" / "franka" / f"{args.task}-{reward}-{agent}-s{args.seed}"
    demos = ROOT / "runs" / "franka" / f"{args.task}-demos{f'-{args.camera}px' if args.camera else ''}.hdf5"
    try:
        time.sleep(3.0)
        if args.demos and not demos.exists():
            print(f"[franka_train] {record_demos(address, args.demos, demos)}", flush=True)
        monitor = Monitor(address)
        monitor.start()
        cmd = [sys.executable, "-m", "gcr.cli", "train", "--task", args.task, "--reward", reward, "--agent", agent,
               "--cpu", "--seed", str(args.seed), "--env-steps", str(args.env_steps), "--run", str(run),
               "--set", f"env.robot={address}", "--quiet"]  # fmt: skip
        if args.demos:
            cmd += ["--demos", str(demos)]
        if args.camera:  # the server sends the cell's images: the run's size must match
            cmd += ["--image-size", str(args.camera)]
        if reward not in ("sparse", "oracle"):  # a reward model: the scripted episodes are its videos too
            cmd += ["--videos", str(demos), "--set", "reward_model.target_embodiment=fr3"]  # franky-sim's arm
        if run.exists():
            cmd = [sys.executable, "-m", "gcr.cli", "train", "--resume", str(run), "--quiet"]
        t0 = time.monotonic()
        res = subprocess.run(cmd, capture_output=True, text=True)
        wall = time.monotonic() - t0
        monitor.stop.set()
        monitor.join(10)
        if res.returncode != 0:
            raise RuntimeError(f"gcr train ({reward}) failed:\n{res.stderr[-3000:]}")
    finally:
        server.terminate()
        server.wait(30)
        sim.kill()
        sim.wait(10)
    hz, acts, late = monitor.rate()
    with open(run / "episodes.csv", newline="") as f:
        episodes = [r for r in csv.DictReader(f) if r["eval"] == "0" and r["interrupted"] == "0"]
    return {"reward": reward, "run": run, "wall_s": wall, "hz": hz, "acts": acts, "late": late, "episodes": episodes}


def windows(episodes: list[dict], k: int = 10) -> list[tuple[int, float]]:
    out = []
    for i in range(k, len(episodes) + 1):
        w = episodes[i - k : i]
        out.append((int(w[-1]["env_steps"]), sum(int(r["success"]) for r in w) / k))
    return out


def plot(results: list[dict], path: Path, task: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 3.5))
    for r in results:
        w = windows(r["episodes"])
        ax.plot([x for x, _ in w], [y for _, y in w], label=r["reward"])
    ax.set_xlabel("env steps")
    ax.set_ylabel("success, last 10 training episodes")
    ax.set_ylim(-0.05, 1.05)
    ax.set_title(f"{task} through franky-sim (state agent, seed 0)")
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="franka_reach", choices=("franka_reach", "franka_pick_cube"))
    ap.add_argument("--rewards", default="sparse,oracle")
    ap.add_argument("--env-steps", type=int, default=3000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--demos", type=int, default=0, help="record this many scripted episodes first; train RLPD")
    ap.add_argument("--camera", type=int, default=0, help="the cell renders a front camera of this many px "
                    "(franka_pick_cube; needed by gcr and the other reward models)")  # fmt: skip
    ap.add_argument("--franky-sim", default=str(ROOT / ".venv-franky-sim" / "bin" / "franky-sim"))
    ap.add_argument("--port", type=int, default=5780)
    ap.add_argument("--out", help="results name under benchmarks/results (default TASK_train)")
    args = ap.parse_args()
    if any(r not in ("sparse", "oracle") for r in args.rewards.split(",")) and not (args.camera and args.demos):
        ap.error("a reward model needs images and videos: franka_pick_cube with --camera PX and --demos N")
    guard = LoadGuard("franka_train", threads=2, enforce=False)
    os.environ.setdefault("MUJOCO_GL", "egl")
    results = []
    for i, reward in enumerate(args.rewards.split(",")):
        print(f"[franka_train] {args.task} {reward}: {args.env_steps} env steps", flush=True)
        results.append(one_run(args, reward, args.port + 2 * i))
    out = ROOT / "benchmarks" / "results" / (args.out or f"{args.task}_train")
    with open(out.with_suffix(".csv"), "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["reward", "episode", "env_steps", "success", "return", "length", "time_s"])
        for r in results:
            for e in r["episodes"]:
                w.writerow([r["reward"], e["episode"], e["env_steps"], e["success"], e["return"], e["length"],
                            e["time_s"]])  # fmt: skip
    plot(results, out.with_suffix(".png"), args.task)
    lines = guard.header() + [
        "",
        f"`python benchmarks/franka_train.py --task {args.task} --rewards {args.rewards} --env-steps "
        f"{args.env_steps} --seed {args.seed}{f' --demos {args.demos}' if args.demos else ''}"
        f"{f' --camera {args.camera}' if args.camera else ''}`: `gcr train --agent "
        f"{'rlpd (the scripted demos recorded through the same server)' if args.demos else 'sac'} --cpu` with "
        "`env.robot` set, through "
        "`gcr robot serve --backend franka` (franky-control 2.0.0) against franky-sim 1.0.4; 10 Hz asked for; "
        f"one seed ({args.seed}), so no claim beyond this run. Curve: `{out.name}.png`, rows: `{out.name}.csv`.",
        "",
        "| reward | episodes | successes | last 10 | first 10-episode window >= 50% (env steps) | "
        "Hz achieved while acting | acts | late acts | wall s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in results:
        eps, w = r["episodes"], windows(r["episodes"])
        first = next((x for x, y in w if y >= 0.5), None)
        last10 = sum(int(e["success"]) for e in eps[-10:])
        lines.append(
            f"| {r['reward']} | {len(eps)} | {sum(int(e['success']) for e in eps)} | {last10}/10 | "
            f"{first if first is not None else 'never'} | {r['hz']:.2f} | {r['acts']} | {r['late']} | "
            f"{r['wall_s']:.0f} |"
        )
    out.with_suffix(".md").write_text("\n".join(lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
