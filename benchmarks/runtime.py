"""Runtime benchmark: does the actor keep the environment's rate while four other roles work?

Measured in one session, on this machine:

1. the raw environment rate: pick_cube with the run's cameras (front, 48x48), random actions,
   no other role running (before the full run and again after it; the mean of both);
2. a full five-process ``gcr train`` run (GCR + state RLPD, the CPU preset): the actor's env
   steps/s, the learner's updates/s, the reward learner's steps/s, the reward predictor's
   milliseconds per frame, the request round trip of a Φ batch, and the age of the reward
   checkpoint the predictor labels with.

Target: actor steps/s in the full run >= 0.7 x the raw rate on two cores. Results go to
``benchmarks/results/runtime.{md,csv}``.

    python benchmarks/runtime.py                       # collects 5 demos + 2 near-misses first
    python benchmarks/runtime.py --demos data/pick_cube_48.hdf5 --minutes 4
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import shutil
import statistics
import sys
import time
from pathlib import Path

import numpy as np

from machine import LoadGuard, add_force_arg

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results"


def raw_env_rate(task: str, size: int, seconds: float, seed: int) -> tuple[float, int]:
    import gcr.envs as E

    env = E.make(task, image_size=size, cameras=("front",), seed=seed)
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    for _ in range(5):  # warm up the renderer
        env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        _, _, te, tr, _ = env.step(rng.uniform(-1, 1, env.action_space.shape).astype(np.float32))
        n += 1
        if te or tr:
            env.reset()
    rate = n / (time.perf_counter() - t0)
    env.close()
    return rate, n


def collect_demos(path: Path, size: int) -> Path:
    from gcr.data.collect import CollectConfig, collect
    from gcr.envs import EnvConfig

    collect(
        CollectConfig(
            task="pick_cube", expert=5, near_miss=2, seed=0, env=EnvConfig(image_size=size, cameras=("front",), seed=0)
        ),
        str(path),
        overwrite=True,
        progress=False,
    )
    return path


def _col(rows, key):
    out = []
    for r in rows:
        try:
            v = float(r.get(key, ""))
        except ValueError:
            continue
        if math.isfinite(v):
            out.append(v)
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--demos", type=Path, help="pick_cube demos with a 48x48 front camera (default: collect)")
    ap.add_argument("--minutes", type=float, default=4.0, help="length of the full run (default 4)")
    ap.add_argument("--raw-seconds", type=float, default=45.0, help="raw env measurement, before and after")
    ap.add_argument("--warmup-s", type=float, default=60.0, help="full-run rows before this are not counted")
    ap.add_argument("--work", type=Path, default=Path("/tmp/gcr_bench_runtime"))
    ap.add_argument("--out", type=Path, default=RESULTS)
    ap.add_argument("--out-name", default="runtime", help="results file stem (default runtime)")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="SECTION.FIELD=JSON",
        help="config overrides, e.g. sac.num_critics=10 sac.batch_size=256 (the paper's agent)",
    )
    ap.add_argument(
        "--paper", action="store_true", help="the paper's preset (GPU: DrQ-size settings) instead of the CPU one"
    )
    add_force_arg(ap)
    args = ap.parse_args(argv)
    # The whole run uses every core: it needs a quiet machine. Its own load is up to the five roles
    # plus this process (the raw env measurement), all runnable at once at times.
    guard = LoadGuard(args.out_name, threads=6, force=args.force)

    from gcr.config import TrainConfig
    from gcr.runtime.run import TrainingRun, create_run

    size = 84 if args.paper else 48  # the paper's cameras; the CPU preset's
    args.work.mkdir(parents=True, exist_ok=True)
    demos = args.demos or collect_demos(args.work / "demos.hdf5", size)
    print(f"raw env rate ({args.raw_seconds:g} s) ...", flush=True)
    raw_before, n_before = raw_env_rate("pick_cube", size, args.raw_seconds, 0)
    print(f"  {raw_before:.2f} steps/s", flush=True)

    run_dir = args.work / "run"
    shutil.rmtree(run_dir, ignore_errors=True)
    cfg = TrainConfig.preset(
        "pick_cube",
        cpu=not args.paper,
        reward="gcr",
        agent="rlpd",
        demos=str(demos),
        videos=(str(demos),),
        budget={"env_steps": None, "minutes": args.minutes},
        reward_model={"pretrain_steps": 50},
        learner={"num_demos": 5},
        runtime={"log_every_s": 5.0},
    )
    cfg.env.image_size = size
    cfg.apply_overrides(args.set)
    create_run(run_dir, cfg)
    print(f"full run ({args.minutes:g} min, five processes) in {run_dir} ...", flush=True)
    TrainingRun(run_dir, progress=False).run()
    with open(run_dir / "metrics.csv") as f:
        rows = [r for r in csv.DictReader(f) if float(r["time_s"] or 0) >= args.warmup_s]
    print(f"raw env rate again ({args.raw_seconds:g} s) ...", flush=True)
    raw_after, n_after = raw_env_rate("pick_cube", size, args.raw_seconds, 1)
    print(f"  {raw_after:.2f} steps/s", flush=True)

    actor_rates = _col(rows, "actor_steps_per_s")
    actor_stats = [json.loads(line) for line in (run_dir / "actor" / "stats.jsonl").read_text().splitlines()]
    learner_state = json.loads(
        (run_dir / "learner" / (run_dir / "learner" / "LATEST").read_text() / "state.json").read_text()
    )
    raw = (raw_before + raw_after) / 2
    actor = statistics.median(actor_rates) if actor_rates else float("nan")
    phi_batch = cfg.learner.phi_batch

    def med(key):
        c = _col(rows, key)
        return statistics.median(c) if c else float("nan")

    result = {
        "raw_env_steps_per_s_before": raw_before,
        "raw_env_steps_per_s_after": raw_after,
        "raw_env_steps_per_s": raw,
        "actor_env_steps_per_s_full_run": actor,
        "ratio": actor / raw,
        "actor_steps_total": actor_stats[-1]["steps"],
        "transitions_stored": learner_state["env_steps"],
        "actor_dropped": actor_stats[-1]["tx"]["dropped"],
        "learner_updates_per_s": med("updates_per_s"),
        "reward_learner_steps_per_s": med("reward_steps_per_s"),
        "predictor_ms_per_frame": med("predictor_ms_per_frame"),
        "phi_request_round_trip_ms": med("phi_latency_ms"),
        "phi_request_frames_max": phi_batch,
        "reward_ckpt_age_at_label_s": med("reward_ckpt_age_s"),
        "phi_lag_mean": med("phi_lag_mean"),
        "phi_lag_max": max(_col(rows, "phi_lag_max") or [float("nan")]),
        "phi_labelled_frac": med("phi_labelled_frac"),
        "rows": len(rows),
        "minutes": args.minutes,
    }
    args.out.mkdir(parents=True, exist_ok=True)
    header = guard.header()  # exits here, before any file is written, if other jobs loaded the machine
    with open(args.out / f"{args.out_name}.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["metric", "value"])
        for k, v in result.items():
            w.writerow([k, f"{v:.4g}" if isinstance(v, float) else v])
    ok = "meets" if result["ratio"] >= 0.7 else "misses"
    sac = cfg.sac_config()
    md = [
        "# Runtime: actor rate in the full five-process run vs the raw environment",
        "",
        f"`python benchmarks/runtime.py {' '.join(argv if argv is not None else sys.argv[1:])}`".replace(" `", "`"),
        "",
        *header,
        f"Torch threads 1 per role; background roles niced ({', '.join(f'{k} +{v}' for k, v in cfg.runtime.nice.items() if v)}).",
        f"Run: pick_cube, GCR + state RLPD, {'paper' if args.paper else 'CPU'} preset (front camera {size}x{size}, "
        f"{sac.num_critics} critics, batch {sac.batch_size}, UTD {sac.utd}, bf16 {sac.bf16}, compile {sac.compile}"
        f"{', overrides ' + ' '.join(args.set) if args.set else ''}), "
        f"{args.minutes:g} min; rows after the first {args.warmup_s:g} s (start-up, pre-training) counted.",
        f"The learner keeps up when env steps per update stays near 1 at UTD 4: here "
        f"{actor / result['learner_updates_per_s'] if result['learner_updates_per_s'] else float('nan'):.2f} "
        "(actor steps/s ÷ learner updates/s).",
        "",
        "| measurement | value |",
        "|---|---|",
        f"| raw env steps/s (before / after the run) | {raw_before:.2f} / {raw_after:.2f} (mean {raw:.2f}) |",
        f"| actor env steps/s in the full run (median of {len(rows)} rows) | {actor:.2f} |",
        f"| **ratio full run / raw** (target >= 0.7) | **{result['ratio']:.2f}** ({ok} the target) |",
        f"| transitions stored / actor steps / dropped | {result['transitions_stored']} / {result['actor_steps_total']} "
        f"/ {result['actor_dropped']} |",
        f"| learner updates/s (UTD-4 updates) | {result['learner_updates_per_s']:.2f} |",
        f"| reward learner steps/s | {result['reward_learner_steps_per_s']:.2f} |",
        f"| reward predictor latency per frame (compute) | {result['predictor_ms_per_frame']:.2f} ms |",
        f"| Φ request round trip (learner → predictor → learner, ≤ {phi_batch} frames) | "
        f"{result['phi_request_round_trip_ms']:.0f} ms |",
        f"| reward checkpoint age seen by the predictor at labelling (median) | "
        f"{result['reward_ckpt_age_at_label_s']:.1f} s |",
        f"| Φ label lag of stored frames, mean / max (checkpoints) | {result['phi_lag_mean']:.2f} / "
        f"{result['phi_lag_max']:.0f} |",
        f"| stored frames with a Φ label (median) | {result['phi_labelled_frac']:.2f} |",
        "",
        "The raw rate is the same env, cameras and image size stepping alone in this process; the full-run rate is "
        "the actor's own sliding-window rate reported in its heartbeat. Everything shares two cores with other "
        "engineers' jobs, so absolute numbers move with the machine's load; the ratio is what the benchmark checks.",
        "",
    ]
    (args.out / f"{args.out_name}.md").write_text("\n".join(md))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
