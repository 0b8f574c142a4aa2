"""Issue 25's faults, tried as a new user would, on the process placement: what happens, and do counts agree.

    python benchmarks/process_faults.py [--out benchmarks/results/process_faults.md] [--only A B C]

A. ``gcr robot serve --sim pick_cube`` is killed -9 while ``gcr train --set env.robot=...`` runs: how long
   until ``gcr train`` exits, its exit code, how often the actor was started, what the terminal said.
B. The supervised actor is killed -9 and ``gcr serve actor --run RUN --rejoin`` takes over (a 300-step
   budget): does the rejoined actor exit when the run ends, and do the counts agree (learner, summary.json,
   episodes.csv)?
C. The whole ``gcr train`` is killed -9 twice and resumed (a 600-step budget): do the counts agree, do
   episode numbers run on, and is each cut-short episode recorded?

Correctness, not speed: the seconds depend on load (recorded in the header). Sparse reward, state SAC,
tiny networks; each scenario takes about a minute.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import re
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))
from machine import LoadGuard  # noqa: E402

BEFORE = """Before the fixes (issue 25's figures, by hand on a fresh clone): A. `gcr train` never exited (watched
6.5 min), the actor was started 4 times, each restart waited out a 5 s `describe`; the terminal showed
only exit codes. B. the rejoined actor was still alive 30 s after `gcr train` exited 0, sending 649
more acts; the counts were 423 (CLI), 378 (metrics.csv), 364 (summary.json) for a 300-step budget.
C. `episode` restarted at 0 for every actor incarnation, and 750 against 800 / 656 against 659
(summary.json against the CLI) for a 600-step budget.
"""

SETS = [
    "env.episode_length=20",
    "sac.hidden_dims=[32,32]",
    "sac.batch_size=16",
    "sac.random_steps=20",
    "sac.buffer_capacity=4000",
    "learner.start_after=16",
    "learner.checkpoint_every_s=3",
    "runtime.log_every_s=1",
    "runtime.heartbeat_s=0.5",
]


def gcr(*args) -> list[str]:
    return [sys.executable, "-m", "gcr.cli", *map(str, args)]


def train_cmd(run: Path, steps: int, *sets: str) -> list[str]:
    cmd = gcr("train", "--task", "pick_cube", "--reward", "sparse", "--agent", "sac", "--cpu", "--image-size", 32)
    cmd += ["--run", str(run), "--env-steps", str(steps), "--placement", "processes"]
    return cmd + [a for s in (*SETS, *sets) for a in ("--set", s)]


def wait_until(pred, timeout: float, what: str) -> float:
    t0 = time.monotonic()
    while not pred():
        if time.monotonic() - t0 > timeout:
            raise RuntimeError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(0.2)
    return time.monotonic() - t0


def stored(run: Path) -> int:
    """The learner's stored count as metrics.csv last saw it."""
    try:
        rows = list(csv.DictReader(open(run / "metrics.csv")))
        return int(float(rows[-1]["env_steps"] or 0)) if rows else 0
    except (OSError, KeyError, ValueError):
        return 0


def counts(run: Path, cli_text: str) -> dict:
    latest = (run / "learner" / "LATEST").read_text().strip()
    learner = json.loads((run / "learner" / latest / "state.json").read_text())["env_steps"]
    rows = list(csv.DictReader(open(run / "episodes.csv")))
    summary = json.loads((run / "report" / "summary.json").read_text())
    m = re.findall(r"([\d,]+) env steps stored", cli_text)
    return {
        "cli": int(m[-1].replace(",", "")) if m else None,
        "learner": int(learner),
        "summary.json": int(summary["env_steps"]),
        "episodes.csv last env_steps": int(rows[-1]["env_steps"]) if rows else 0,
        "episodes.csv steps in rows": sum(int(r["length"]) for r in rows),
        "episodes": [int(r["episode"]) for r in rows],
        "interrupted": sum(int(r.get("interrupted") or 0) for r in rows),
    }


def scenario_a(work: Path) -> dict:
    server = subprocess.Popen(
        gcr("robot", "serve", "--sim", "pick_cube", "--image-size", 32, "--cameras", "front", "--bind",
            "tcp://127.0.0.1:0", "--watchdog-s", 2),
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    address = None
    for line in server.stderr:
        m = re.search(r" on (tcp://\S+);", line)
        if m:
            address = m.group(1)
            break
    threading.Thread(target=lambda: [None for _ in server.stderr], daemon=True).start()
    run, err = work / "a", work / "a.err"
    with open(err, "w") as f:
        train = subprocess.Popen(train_cmd(run, 100_000, f"env.robot={address}"), stdout=f, stderr=subprocess.STDOUT)
        wait_until(lambda: stored(run) >= 20, 180, "20 stored env steps")
        server.kill()
        killed = time.monotonic()
        try:
            rc = train.wait(timeout=300)
        except subprocess.TimeoutExpired:
            train.kill()
            rc = "still running after 300 s"
        took = time.monotonic() - killed
    text = err.read_text()
    state = json.loads((run / "run_state.json").read_text())
    return {
        "seconds from the kill to gcr train's exit": round(took, 1),
        "exit code": rc,
        "actor starts (exits reported)": text.count("exited with code"),
        "the actor's own error on the terminal": "stopped answering" in text,
        "resume command on the terminal": "gcr train --resume" in text,
        "run_state status": state.get("status"),
        "stop reason": state.get("stop_reason"),
    }


def scenario_b(work: Path) -> dict:
    run, err, rej_log = work / "b", work / "b.err", work / "b.rejoined.log"
    with open(err, "w") as f, open(rej_log, "w") as g:
        train = subprocess.Popen(train_cmd(run, 300, "runtime.auto_restart=0"), stdout=f, stderr=subprocess.STDOUT)
        wait_until(lambda: stored(run) >= 60, 180, "60 stored env steps")
        pid = json.loads((run / "run_state.json").read_text())["pids"]["actor"]
        os.kill(int(pid), signal.SIGKILL)
        rejoined = subprocess.Popen(gcr("serve", "actor", "--run", run, "--rejoin"), stdout=g, stderr=subprocess.STDOUT)
        rc = train.wait(timeout=600)
        ended = time.monotonic()
        try:
            rejoined.wait(timeout=120)
            outlived = round(time.monotonic() - ended, 1)
        except subprocess.TimeoutExpired:
            rejoined.kill()
            outlived = "still running after 120 s"
    return {"gcr train exit code": rc, "the rejoined actor exited, seconds after gcr train": outlived} | counts(
        run, err.read_text()
    )


def scenario_c(work: Path) -> dict:
    run, err = work / "c", work / "c.err"
    texts, kills = [], 0
    for attempt in range(3):
        cmd = train_cmd(run, 600) if attempt == 0 else gcr("train", "--resume", run)
        with open(err, "w") as f:
            train = subprocess.Popen(cmd, stdout=f, stderr=subprocess.STDOUT, start_new_session=True)
            if attempt < 2:
                target = 150 * (attempt + 1)
                wait_until(lambda t=target: stored(run) >= t, 300, f"{target} stored env steps")
                os.killpg(train.pid, signal.SIGKILL)
                train.wait()
                kills += 1
                time.sleep(12)  # its roles notice the orchestrator is gone and stop (launch.ORPHAN_GRACE_S)
            else:
                rc = train.wait(timeout=600)
        texts.append(err.read_text())
    return {"kill -9 of gcr train": kills, "final exit code": rc} | counts(run, texts[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "process_faults.md"))
    ap.add_argument("--only", nargs="+", choices=("A", "B", "C"), default=["A", "B", "C"])
    args = ap.parse_args()
    guard = LoadGuard("process_faults", threads=5, enforce=False)
    os.environ.setdefault("MUJOCO_GL", "egl")
    results = {}
    with tempfile.TemporaryDirectory(prefix="gcr_faults_") as tmp:
        for name, fn in (("A", scenario_a), ("B", scenario_b), ("C", scenario_c)):
            if name in args.only:
                print(f"scenario {name} ...", flush=True)
                results[name] = fn(Path(tmp))
                print(json.dumps(results[name]), flush=True)
    titles = {
        "A": "A. The robot server is killed -9 mid-run",
        "B": "B. The actor is killed -9 and rejoined by hand; 300-step budget",
        "C": "C. gcr train is killed -9 twice and resumed; 600-step budget",
    }
    lines = guard.header() + ["", f"`python benchmarks/process_faults.py --only {' '.join(args.only)}`", "", BEFORE]
    for name, res in results.items():
        lines += [f"### {titles[name]}", "", "| what | value |", "|---|---|"]
        lines += [f"| {k} | {v} |" for k, v in res.items()]
        lines.append("")
    Path(args.out).write_text("\n".join(lines))
    print("\n".join(lines))


if __name__ == "__main__":
    main()
