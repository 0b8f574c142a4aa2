"""CPU work per env step of the in-process engine, role by role: what bounds any placement on 2 cores.

Trains the placement benchmark's run (GCR + state RLPD on pick_cube, CPU preset, lock-step 1.0,
the reward learner at 0.2 steps per env step) in-process to ``--env-steps``, then loads its last
checkpoint and times each role's step on its own, one thread each: an actor env step (sim,
48x48 front camera, policy), a learner update (UTD 4), a reward-learner step. It then runs the
three at once in the engine's threads. From these: the CPU seconds one env step costs, the rate
two fully used cores would allow, and the learner's own chain (an update per env step) that
no placement can shorten.

    python benchmarks/engine_work.py --demos /tmp/gcr_bench_placement/pick_cube_48.hdf5

Writes benchmarks/results/engine_work.md (``--out-name``); refuses on a busy machine (benchmarks/machine.py).
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")

from machine import LoadGuard, add_force_arg
from placement import train_cmd
from runtime import collect_demos

RESULTS = Path(__file__).resolve().parent / "results"


def timed(fn, n: int) -> float:
    import torch

    torch.set_num_threads(1)
    t = time.perf_counter()
    for _ in range(n):
        fn()
    return time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", type=Path, help="pick_cube demos with a 48x48 front camera (default: collect)")
    ap.add_argument("--env-steps", type=int, default=600, help="training before the roles are timed")
    ap.add_argument("--steps", type=int, default=40, help="actor steps timed (updates: half, reward steps: a sixth)")
    ap.add_argument("--work", type=Path, default=Path("/tmp/gcr_bench_engine_work"))
    ap.add_argument("--out-name", default="engine_work", help="results/NAME.md (one per machine kind)")
    add_force_arg(ap)
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    guard = LoadGuard("engine_work", threads=3, force=args.force)
    demos = args.demos or collect_demos(args.work / "pick_cube_48.hdf5", 48)
    run = args.work / "run"
    shutil.rmtree(run, ignore_errors=True)
    cmd = train_cmd("inprocess", demos, run, args.env_steps, 0, [])
    subprocess.run(cmd, check=True, capture_output=True)

    from gcr.runtime.inprocess import InProcessRun

    eng = InProcessRun(run, progress=False)
    eng._build()
    roles = {
        "actor env step": (lambda: eng.actor.step(eng._policy), args.steps),
        "learner update (UTD 4)": (eng.learner.update, max(2, args.steps // 2)),
        "reward-learner step": (eng.reward.train_step, max(1, args.steps // 6)),
    }
    for fn, _ in roles.values():  # warm-up
        fn()
    alone = {k: timed(fn, n) / n for k, (fn, n) in roles.items()}
    together: dict[str, float] = {}

    def worker(k):
        fn, n = roles[k]
        together[k] = timed(fn, n) / n

    threads = [threading.Thread(target=worker, args=(k,)) for k in list(roles)[1:]]
    t0 = time.perf_counter()
    for t in threads:
        t.start()
    worker("actor env step")
    for t in threads:
        t.join()
    wall = time.perf_counter() - t0
    cpu = sum(alone[k] * roles[k][1] for k in roles)

    per_env_step = {
        "actor env step": 1.0,
        "learner update (UTD 4)": 1.0 / (eng.cfg.actor.max_steps_per_update or 1.0),
        "reward-learner step": eng.reward.steps_per_env_step,
    }
    work = {k: alone[k] * per_env_step[k] for k in roles}
    total = sum(work.values())
    learner = work["learner update (UTD 4)"]
    lines = guard.header()
    cmdline = "python benchmarks/engine_work.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines += [
        f"`{cmdline.strip()}`: the placement benchmark's run (GCR + state RLPD on pick_cube, CPU preset: 10 "
        f"critics at batch 128, UTD 4, 48x48 front camera, lock-step 1.0), trained in-process for "
        f"{args.env_steps:,} env steps, then each role's step timed from its checkpoint, one thread each.",
        "",
        "| role step | alone, ms | beside the other two (the engine's threads), ms | per env step | CPU ms per env step |",
        "|---|---|---|---|---|",
    ]
    for k in roles:
        lines.append(
            f"| {k} | {1000 * alone[k]:.1f} | {1000 * together[k]:.1f} | {per_env_step[k]:g} | {1000 * work[k]:.1f} |"
        )
    lines += [
        "",
        f"One env step costs **{1000 * total:.0f} ms of CPU**. Two fully used cores allow at most "
        f"**{2 / total:.1f} env steps/s**, and the learner's own chain (its updates follow one another) at most "
        f"**{1 / learner:.1f}**, whatever the placement. The three roles run at once in threads: "
        f"{cpu:.2f} s of single-thread work took {wall:.2f} s of wall ({cpu / wall:.2f} cores used).",
        "",
    ]
    eng.env.close()  # before the interpreter's exit takes the GL context away
    (RESULTS / f"{args.out_name}.md").write_text("\n".join(lines))
    print("\n".join(lines))
    shutil.rmtree(run, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
