"""In-process against five processes: the same lock-step GCR + RLPD pick_cube run, side by side.

Each placement runs the CPU preset (10 critics at batch 128, UTD 4, the 48x48 front camera, the
reward learner at 0.2 steps per env step, lock-step 1.0) for the same env-step budget with the same
demos and seed, one after the other (alternating their order over ``--repeats``; ``--variant`` adds
in-process runs with other settings), as
``gcr train --placement P``. Measured per run: wall time from the command's start to its exit,
env steps stored, env steps/s over the training phase (first to last metrics row), the time from
the start to the first metrics row with a learner update, and the stored count against the budget.

    python benchmarks/placement.py                      # collects 5 demos + 2 near-misses first
    python benchmarks/placement.py --env-steps 1500 --repeats 1

Writes benchmarks/results/placement.{md,csv}; refuses on a busy machine (benchmarks/machine.py).
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

from machine import LoadGuard, add_force_arg
from runtime import collect_demos

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results"


def train_cmd(placement: str, demos: Path, run: Path, env_steps: int, seed: int, extra: list[str]) -> list[str]:
    """The ``gcr train`` command line of one benchmark run (also used by ``engine_work.py``)."""
    return [
        sys.executable,
        "-m",
        "gcr.cli",
        "train",
        "--task",
        "pick_cube",
        "--reward",
        "gcr",
        "--agent",
        "rlpd",
        "--cpu",
        "--demos",
        str(demos),
        "--videos",
        str(demos),
        "--run",
        str(run),
        "--seed",
        str(seed),
        "--env-steps",
        str(env_steps),
        "--lockstep",
        "1",
        "--placement",
        placement,
        "--quiet",
        "--set",
        "reward_model.steps_per_env_step=0.2",
        "--set",
        "runtime.log_every_s=2",
        "--set",
        "runtime.log_every_env_steps=50",
        *extra,
    ]


def one_run(placement: str, demos: Path, work: Path, env_steps: int, seed: int, extra: list[str]) -> dict:
    run = work / f"{placement}-{int(time.time())}"
    cmd = train_cmd(placement, demos, run, env_steps, seed, extra)
    t0 = time.monotonic()
    res = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.monotonic() - t0
    if res.returncode != 0:
        raise SystemExit(f"{placement}: gcr train failed:\n{res.stderr[-3000:]}")
    rows = list(csv.DictReader(open(run / "metrics.csv")))
    eps = list(csv.DictReader(open(run / "episodes.csv")))

    def num(r, k):
        try:
            return float(r[k])
        except (KeyError, ValueError, TypeError):
            return 0.0

    first = next((num(r, "time_s") for r in rows if num(r, "updates") > 0), float("nan"))
    train_rows = [r for r in rows if num(r, "env_steps") > 0]
    a, b = train_rows[0], train_rows[-1]
    span = num(b, "time_s") - num(a, "time_s")
    rate = (num(b, "env_steps") - num(a, "env_steps")) / span if span > 0 else float("nan")
    # With the learner at work: from the first row with an update (the warm-up's random steps run at the
    # simulator's pace in both placements and hide how fast the roles go together).
    rl = [r for r in train_rows if num(r, "updates") > 0]
    rl_span = num(rl[-1], "time_s") - num(rl[0], "time_s") if len(rl) > 1 else 0.0
    rl_rate = (num(rl[-1], "env_steps") - num(rl[0], "env_steps")) / rl_span if rl_span > 0 else float("nan")
    stored = int(eps[-1]["env_steps"]) if eps else 0
    state = json.loads((run / "run_state.json").read_text())
    shutil.rmtree(run, ignore_errors=True)
    return {
        "placement": placement,
        "wall_s": round(wall, 1),
        "run_elapsed_s": state.get("elapsed_s"),
        "env_steps_stored": stored,
        "budget": env_steps,
        "env_steps_per_s": round(rate, 2),
        "rl_env_steps_per_s": round(rl_rate, 2),
        "first_update_s": round(first, 1),
        "updates": int(num(b, "updates")),
        "reward_steps": int(num(b, "reward_step")),
        "episodes": len(eps),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", type=Path, help="pick_cube demos with a 48x48 front camera (default: collect)")
    ap.add_argument("--env-steps", type=int, default=1500)
    ap.add_argument("--repeats", type=int, default=1, help="runs per placement, alternating")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--work", type=Path, default=Path("/tmp/gcr_bench_placement"))
    ap.add_argument("--out-name", default="placement")
    ap.add_argument("--set", action="append", default=[], help="extra --set for both placements")
    ap.add_argument(
        "--variant",
        action="append",
        default=[],
        metavar="LABEL:KEY=VALUE[,KEY=VALUE]",
        help="one more in-process run per repeat with these --set, labelled LABEL (e.g. "
        "'compiled:runtime.compile_inprocess=true')",
    )
    add_force_arg(ap)
    args = ap.parse_args(argv)
    args.work.mkdir(parents=True, exist_ok=True)
    variants = {"inprocess": ("inprocess", []), "processes": ("processes", [])}
    for v in args.variant:
        label, _, sets = v.partition(":")
        if label in variants or not sets:  # a built-in label would replace that run
            ap.error(f"--variant {v!r}: give LABEL:KEY=VALUE with a label other than {', '.join(variants)}")
        variants[label] = ("inprocess", [x for s in sets.split(",") if s for x in ("--set", s)])
    guard = LoadGuard("placement", threads=3, force=args.force)  # 3: the in-process threads, or 5 processes on 2 cores
    demos = args.demos or collect_demos(args.work / "pick_cube_48.hdf5", 48)
    extra = [x for s in args.set for x in ("--set", s)]
    rows = []
    for i in range(args.repeats):
        for label in list(variants) if i % 2 == 0 else list(variants)[::-1]:
            placement, more = variants[label]
            r = one_run(placement, demos, args.work, args.env_steps, args.seed, extra + more)
            r["placement"] = label
            print(json.dumps(r), flush=True)
            rows.append(r)
    lines = guard.header()

    def mean(p, k):
        v = [r[k] for r in rows if r["placement"] == p]
        return sum(v) / len(v)

    speedup = mean("inprocess", "env_steps_per_s") / mean("processes", "env_steps_per_s")
    rl_speedup = mean("inprocess", "rl_env_steps_per_s") / mean("processes", "rl_env_steps_per_s")
    wall = mean("processes", "wall_s") / mean("inprocess", "wall_s")
    cmd = "python benchmarks/placement.py " + " ".join(argv if argv is not None else sys.argv[1:])
    lines += [
        f"`{cmd.strip()}`: GCR + state RLPD on pick_cube, CPU preset (10 critics, batch 128, UTD 4), 48x48 "
        f"front camera, lock-step 1.0, reward learner at 0.2 steps per env step, seed {args.seed}, "
        f"{args.env_steps:,} env steps per run, the placements one after the other.",
        "",
        "| placement | wall s (whole command) | env steps stored / budget | env steps/s (training) "
        "| env steps/s (from the first update) | first update at s | updates | reward steps |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['placement']} | {r['wall_s']} | {r['env_steps_stored']:,} / {r['budget']:,} | "
            f"{r['env_steps_per_s']} | {r['rl_env_steps_per_s']} | {r['first_update_s']} | {r['updates']:,} | "
            f"{r['reward_steps']:,} |"
        )
    lines += [
        "",
        f"In-process against processes: **{speedup:.2f}x the env steps/s** in training, **{rl_speedup:.2f}x** "
        "from the first update on; the whole command "
        f"(start-up, pre-training, training, the final checkpoint and report) took {1 / wall:.2f}x the "
        "processes' wall time.",
        "",
    ]
    for label in list(variants)[2:]:
        lines += [
            f"{label} against processes: **{mean(label, 'env_steps_per_s') / mean('processes', 'env_steps_per_s'):.2f}x"
            f"** in training, **{mean(label, 'rl_env_steps_per_s') / mean('processes', 'rl_env_steps_per_s'):.2f}x** "
            "from the first update on.",
            "",
        ]
    (RESULTS / f"{args.out_name}.md").write_text("\n".join(lines))
    with open(RESULTS / f"{args.out_name}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
