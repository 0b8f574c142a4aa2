"""Success rate of every scripted policy over many seeds (physics only: success needs no pixels).

"held" counts episodes still successful at their last step, 10 steps after the first success
(how demos are recorded): a demo that drops its object there has failure frames for goals.

    python benchmarks/expert_success.py --seeds 20 [--tasks lift,can,square:iiwa] [--kinds expert,near_miss]

A task written ``task:embodiment`` runs on that arm (default: ``--embodiment``).

Writes benchmarks/results/expert_success.{md,csv}.
"""

from __future__ import annotations

import argparse
import csv
import time
from pathlib import Path

import numpy as np

from gcr.data.collect import CollectConfig, rollout
from gcr.envs import EnvConfig, make
from gcr.envs.experts import PLANS, ScriptedPolicy
from machine import LoadGuard

OUT = Path(__file__).parent / "results"
#: Every scripted task on the panda, and Square on the IIWA (Lift and Can on it: pass lift:iiwa,can:iiwa).
DEFAULT_TASKS = ",".join([*PLANS, "square:iiwa"])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--tasks", default=DEFAULT_TASKS)
    ap.add_argument("--kinds", default="expert,near_miss")
    ap.add_argument("--embodiment", default="panda")
    ap.add_argument("--tag", default="")
    args = ap.parse_args()
    guard = LoadGuard("expert_success", threads=1, enforce=False)  # success rates do not depend on load
    OUT.mkdir(exist_ok=True)
    rows = []
    for item in args.tasks.split(","):
        task, _, embodiment = item.partition(":")
        embodiment = embodiment or args.embodiment
        env = make(task, EnvConfig(cameras=(), embodiment=embodiment))
        for kind in args.kinds.split(","):
            policy = ScriptedPolicy(task, kind)
            t0, ok, held, lengths = time.time(), 0, 0, []
            for seed in range(args.seeds):
                ep = rollout(env, policy, 1000 + seed, CollectConfig(task=task, post_success_steps=10, rest_steps=0))
                ok += ep.success
                held += ep.meta["final_success"]
                first = ep.meta["first_success_step"]
                lengths.append(first + 1 if first >= 0 else ep.num_steps)
            row = {
                "task": task,
                "embodiment": embodiment,
                "policy": kind,
                "seeds": args.seeds,
                "success": ok,
                "rate": ok / args.seeds,
                "held": held,
                "mean_steps": float(np.mean(lengths)),
                "seconds": time.time() - t0,
            }
            print(row, flush=True)
            rows.append(row)
        env.close()
    tag = f"_{args.tag}" if args.tag else ""
    with open(OUT / f"expert_success{tag}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    lines = [
        "| task | robot | policy | success | rate | still successful 10 steps later | mean steps to success (or end) |",
        "|---|---|---|---|---|---|---|",
    ]
    lines += [
        f"| {r['task']} | {r['embodiment']} | {r['policy']} | {r['success']}/{r['seeds']} | {r['rate']:.0%} | "
        f"{r['held']}/{r['success']} | {r['mean_steps']:.0f} |"
        for r in rows
    ]
    cmd = f"python benchmarks/expert_success.py --seeds {args.seeds}" + (
        f" --tasks {args.tasks}" if args.tasks != DEFAULT_TASKS else ""
    )
    lines += [
        "",
        f"`{cmd}` (seeds 1000+, physics only). A demo counts as held when the task is still done at its "
        "last step, 10 steps after its first success.",
    ]
    (OUT / f"expert_success{tag}.md").write_text("\n".join(guard.header() + lines) + "\n")
    print("\n".join(lines))


if __name__ == "__main__":
    main()
