"""Each reward baseline (r2r, gail, vice, airl) in a short real `gcr train` run: all five roles, a report.

    python benchmarks/baseline_runs.py [--env-steps 1500] [--work outputs/baseline_runs]

pick_cube, CPU preset, model-free state SAC (the paper's comparison of rewards), the reward
learnt from 5 scripted demos + 3 near-misses (48x48 front camera) as passive videos. A run that
already finished in --work is not run again. Writes benchmarks/results/baseline_runs.md with
what each run did: env steps, learner and reward-learner steps, agent frames streamed to the
discriminator (actor sent / reward learner took in), Φ labels, drops and restarts. This checks
that the baselines run end to end online; it is far too short to compare their learning.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

from machine import LoadGuard

RESULTS = Path(__file__).resolve().parent / "results"
BASELINES = ("r2r", "gail", "vice", "airl")


def gcr(*args) -> list[str]:
    return [sys.executable, "-m", "gcr.cli", *map(str, args)]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env-steps", type=int, default=1500)
    ap.add_argument("--rewards", default=",".join(BASELINES))
    ap.add_argument("--work", type=Path, default=Path("outputs/baseline_runs"))
    args = ap.parse_args(argv)
    # End-to-end checks, not timings; its own runs keep up to five roles + this process busy.
    guard = LoadGuard("baseline_runs", threads=6, enforce=False)
    args.work.mkdir(parents=True, exist_ok=True)
    data = args.work.parent / "pc48.hdf5"
    if not data.exists():
        subprocess.run(
            gcr(
                "collect",
                "--task",
                "pick_cube",
                "--expert",
                5,
                "--near-miss",
                3,
                "--image-size",
                48,
                "--cameras",
                "front",
                "--out",
                data,
            ),
            check=True,
        )
    rows = []
    for reward in args.rewards.split(","):
        run = args.work / reward
        state = json.loads((run / "run_state.json").read_text()) if (run / "run_state.json").exists() else {}
        if state.get("status") != "finished":
            cmd = (
                gcr("train", "--resume", run, "--quiet")
                if (run / "config.json").exists()
                else gcr(
                    "train",
                    "--task",
                    "pick_cube",
                    "--reward",
                    reward,
                    "--agent",
                    "sac",
                    "--videos",
                    data,
                    "--env-steps",
                    args.env_steps,
                    "--run",
                    run,
                    "--quiet",
                )
            )
            subprocess.run(cmd, check=True)
        s = json.loads((run / "report" / "summary.json").read_text())
        actor = [json.loads(x) for x in (run / "actor" / "stats.jsonl").read_text().splitlines()][-1]
        rl = json.loads((run / "reward_learner" / "state.json").read_text())
        rows.append((reward, s, actor, rl))
    lines = guard.header() + [
        f"`python benchmarks/baseline_runs.py --env-steps {args.env_steps}`: pick_cube, CPU preset, model-free state "
        "SAC, the reward learnt from 5 expert + 3 near-miss videos (48x48 front camera). A check that each baseline "
        "runs online in all five roles, far too short to compare learning.",
        "",
        "| reward | status | env steps | learner updates | reward-model steps | agent frames sent / taken in "
        "| stored frames with a Φ label | transitions dropped / lost | role restarts | minutes |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for reward, s, actor, rl in rows:
        lines.append(
            f"| {reward} | {s['status']} | {s['env_steps']:,} | {s['updates']:,.0f} | {s['reward_step']:,.0f} | "
            f"{actor.get('agent_frames_sent', 0):,} / {rl.get('agent_frames_in', 0):,} | {s['phi_labelled_frac']:.2f} | "
            f"{s['actor_dropped'] or 0:.0f} / {s['rx_lost_by_sender'] or 0:.0f} | {s['restarts'] or 'none'} | "
            f"{s['elapsed_s'] / 60:.1f} |"
        )
    lines += ["", f"Run folders (config, metrics, episodes, report/summary.md, curves.png) under `{args.work}`.", ""]
    RESULTS.mkdir(exist_ok=True)
    (RESULTS / "baseline_runs.md").write_text("\n".join(lines))
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())
