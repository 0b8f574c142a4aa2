"""Sample efficiency on pick_cube: GCR + RLPD vs sparse + RLPD (state-based, 5 demos, several seeds).

Each run is a real ``gcr train`` run (five processes for GCR, three for sparse) with the CPU
preset. The same 5 scripted expert demos are RLPD's demonstrations and GCR's passive videos
(the paper's n = m setting); near-miss failures collected with them seed GCR's negatives. GCR
is pre-trained once on them (``--pretrain-steps``) and every GCR run starts from that
checkpoint, then fine-tunes online on the agent's failures.

So that the comparison does not depend on how busy the shared CPU is, runs use simulation
lock-step (``actor.max_steps_per_update``, default 1 env step per UTD-4 update, close to the
paper's actor/learner ratio of 0.75). Runs are interleaved (seed 0 gcr, seed 0 sparse, seed 1
gcr, ...) so load drifts hit both rewards alike.

Success rate = the fraction of training episodes (stochastic policy) that reached the goal,
in bins of env steps, mean and standard deviation over seeds. Outputs:
``benchmarks/results/sample_efficiency.{png,md,csv}``.

    python benchmarks/sample_efficiency.py                       # 3 seeds x {gcr, sparse}
    python benchmarks/sample_efficiency.py --env-steps 5000 --seeds 0 1 2 3
"""

from __future__ import annotations

import argparse
import csv
import json
import shutil
import sys
import time
from pathlib import Path

import numpy as np

from machine import LoadGuard

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results"


def collect_data(path: Path, size: int, experts: int, near_misses: int) -> Path:
    from gcr.data.collect import CollectConfig, collect
    from gcr.envs import EnvConfig

    collect(
        CollectConfig(
            task="pick_cube",
            expert=experts,
            near_miss=near_misses,
            seed=100,
            env=EnvConfig(image_size=size, cameras=("front",), seed=100),
        ),
        str(path),
        overwrite=True,
        progress=False,
    )
    return path


def pretrain(data: Path, out: Path, size: int, steps: int) -> Path:
    from gcr.reward.losses import GCRLossConfig
    from gcr.reward.model import RewardModelConfig
    from gcr.reward.negatives import NegativeBuffer
    from gcr.reward.sampling import load_videos
    from gcr.reward.train import RewardTrainConfig, RewardTrainer

    videos = load_videos([str(data)], camera="front")
    negatives = NegativeBuffer(20_000, (size, size, 3))
    for v in videos:
        negatives.add_episode(v.frames, v.success)
    cfg = RewardTrainConfig(
        model=RewardModelConfig(image_size=size),
        loss=GCRLossConfig(contrastive="sc"),
        steps=steps,
        checkpoint_every=steps,
        seed=0,
    )
    shutil.rmtree(out, ignore_errors=True)
    RewardTrainer(cfg, videos, negatives, out).train(progress=False)
    return out / "reward_latest.safetensors"


def run_one(work: Path, reward: str, seed: int, data: Path, init: Path, args) -> Path:
    from gcr.config import TrainConfig
    from gcr.runtime.run import TrainingRun, create_run

    run_dir = work / f"{reward}-s{seed}"
    shutil.rmtree(run_dir, ignore_errors=True)
    cfg = TrainConfig.preset(
        "pick_cube",
        cpu=True,
        reward=reward,
        agent="rlpd",
        seed=seed,
        demos=str(data),
        videos=(str(data),),
        budget={"env_steps": args.env_steps, "minutes": args.minutes_per_run},
        env={"image_size": args.image_size, "episode_length": args.episode_length},
        reward_model={"init": str(init)},
        learner={"num_demos": args.demos},
        actor={"max_steps_per_update": args.lockstep, "eval_every": args.eval_every},
        runtime={"log_every_s": 10.0},
    )
    create_run(run_dir, cfg)
    t0 = time.time()
    why = TrainingRun(run_dir, progress=False).run()
    print(f"  {run_dir.name}: {why} in {(time.time() - t0) / 60:.1f} min", flush=True)
    return run_dir


def extend_one(run_dir: Path, env_steps: int, minutes: float) -> Path:
    """Continue a finished run to a larger budget (``gcr train --resume`` with a new budget)."""
    from gcr.config import TrainConfig
    from gcr.runtime.run import TrainingRun

    cfg = TrainConfig.load(run_dir)
    cfg.update(budget={"env_steps": env_steps, "minutes": (cfg.budget.minutes or 0) + minutes})
    cfg.save(run_dir / "config.json")
    t0 = time.time()
    why = TrainingRun(run_dir, progress=False).run()
    print(f"  {run_dir.name}: {why} in {(time.time() - t0) / 60:.1f} min (resumed)", flush=True)
    return run_dir


def episodes(run_dir: Path, evaluation: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(env steps, success, return) of the training episodes, or of the deterministic eval episodes."""
    with open(run_dir / "episodes.csv") as f:
        rows = [r for r in csv.DictReader(f) if (r.get("eval") == "1") == evaluation]
    return (
        np.array([float(r["env_steps"]) for r in rows]),
        np.array([float(r["success"]) for r in rows]),
        np.array([float(r["return"]) for r in rows]),
    )


def binned(steps, values, edges):
    out = []
    for lo, hi in zip(edges[:-1], edges[1:]):
        m = (steps > lo) & (steps <= hi)
        out.append(values[m].mean() if m.any() else np.nan)
    return np.array(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--rewards", nargs="+", default=["gcr", "sparse"])
    ap.add_argument("--env-steps", type=int, default=3000, help="budget per run (default 3000)")
    ap.add_argument("--minutes-per-run", type=float, default=9.0, help="wall cap per run (default 9)")
    ap.add_argument("--lockstep", type=float, default=1.0, help="max env steps per learner update (default 1)")
    ap.add_argument("--episode-length", type=int, default=None, help="default: the task's 100 steps")
    ap.add_argument("--demos", type=int, default=5)
    ap.add_argument("--near-misses", type=int, default=3)
    ap.add_argument("--image-size", type=int, default=48)
    ap.add_argument("--pretrain-steps", type=int, default=300)
    ap.add_argument("--bin", type=int, default=500, help="env steps per curve bin")
    ap.add_argument(
        "--eval-every",
        type=int,
        default=2,
        help="every Nth episode uses the deterministic policy (an eval point; default 2)",
    )
    ap.add_argument(
        "--extend",
        action="store_true",
        help="resume the runs already in --work to the new --env-steps instead of starting over",
    )
    ap.add_argument("--work", type=Path, default=Path("/tmp/gcr_bench_sample_efficiency"))
    ap.add_argument("--out", type=Path, default=RESULTS)
    args = ap.parse_args(argv)
    guard = LoadGuard("sample_efficiency", threads=2, enforce=False)  # lock-step: results do not depend on load
    args.work.mkdir(parents=True, exist_ok=True)
    t0 = time.time()
    data = args.work / "pick_cube_5demos.hdf5"
    runs: dict[str, list[Path]] = {r: [] for r in args.rewards}
    if args.extend:
        for seed in args.seeds:
            for reward in args.rewards:
                print(f"extend {reward} seed {seed} to {args.env_steps} env steps ...", flush=True)
                runs[reward].append(extend_one(args.work / f"{reward}-s{seed}", args.env_steps, args.minutes_per_run))
    else:
        print(f"collecting {args.demos} expert demos + {args.near_misses} near-misses ...", flush=True)
        collect_data(data, args.image_size, args.demos, args.near_misses)
        print(f"pre-training GCR ({args.pretrain_steps} steps) ...", flush=True)
        init = pretrain(data, args.work / "reward_pretrained", args.image_size, args.pretrain_steps)
        for seed in args.seeds:
            for reward in args.rewards:
                print(f"run {reward} seed {seed} ...", flush=True)
                runs[reward].append(run_one(args.work, reward, seed, data, init, args))
    total_min = (time.time() - t0) / 60

    edges = np.arange(0, args.env_steps + args.bin, args.bin)
    centers = edges[1:]
    table: dict[str, dict] = {}
    for reward, dirs in runs.items():
        curves = np.array([binned(*episodes(d)[:2], edges) for d in dirs])
        evals = np.array([binned(*episodes(d, True)[:2], edges) for d in dirs])
        rets = np.array([binned(episodes(d)[0], episodes(d)[2], edges) for d in dirs])
        summaries = [json.loads((d / "report" / "summary.json").read_text()) for d in dirs]
        table[reward] = {
            "success_mean": np.nanmean(curves, 0),
            "success_std": np.nanstd(curves, 0),
            "eval_mean": np.nanmean(evals, 0),
            "eval_std": np.nanstd(evals, 0),
            "final_eval": [
                float(np.mean(episodes(d, True)[1][-3:])) if len(episodes(d, True)[1]) else float("nan") for d in dirs
            ],
            "return_mean": np.nanmean(rets, 0),
            "final_success": [float(np.nanmean(episodes(d)[1][-5:])) for d in dirs],
            "env_steps": [s["env_steps"] for s in summaries],
            "first_success": [s["first_success_env_step"] for s in summaries],
            "minutes": [round((s["elapsed_s"] or 0) / 60, 1) for s in summaries],
            "updates": [s["updates"] for s in summaries],
        }

    from matplotlib.figure import Figure

    fig = Figure(figsize=(15, 4), dpi=110)
    ax0, ax1, ax2 = fig.subplots(1, 3)
    for reward, t in table.items():
        for ax, key in ((ax0, "eval"), (ax1, "success")):
            ax.plot(centers, t[f"{key}_mean"], marker="o", label=f"{reward} + RLPD")
            ax.fill_between(centers, t[f"{key}_mean"] - t[f"{key}_std"], t[f"{key}_mean"] + t[f"{key}_std"], alpha=0.2)
        ax2.plot(centers, t["return_mean"], marker="o", label=f"{reward} + RLPD")
    ax0.set_title(f"pick_cube, state RLPD, {args.demos} demos: deterministic policy")
    ax1.set_title("training episodes (stochastic policy)")
    for ax in (ax0, ax1):
        ax.set_ylabel(f"success rate (episodes in each {args.bin}-step bin)")
        ax.set_ylim(-0.05, 1.05)
    ax2.set_title("sparse return of training episodes")
    for ax in (ax0, ax1, ax2):
        ax.set_xlabel("env steps")
        ax.grid(alpha=0.3)
        ax.legend()
    fig.tight_layout()
    args.out.mkdir(parents=True, exist_ok=True)
    fig.savefig(args.out / "sample_efficiency.png")

    with open(args.out / "sample_efficiency.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            [
                "reward",
                "env_steps_bin_end",
                "eval_success_mean",
                "eval_success_std",
                "success_mean",
                "success_std",
                "return_mean",
                "seeds",
            ]
        )
        for reward, t in table.items():
            for i, c in enumerate(centers):
                w.writerow(
                    [
                        reward,
                        int(c),
                        f"{t['eval_mean'][i]:.3f}",
                        f"{t['eval_std'][i]:.3f}",
                        f"{t['success_mean'][i]:.3f}",
                        f"{t['success_std'][i]:.3f}",
                        f"{t['return_mean'][i]:.2f}",
                        len(args.seeds),
                    ]
                )
    cmd = "python benchmarks/sample_efficiency.py " + " ".join(argv if argv is not None else sys.argv[1:])
    md = [
        "# Sample efficiency on pick_cube: GCR + RLPD vs sparse + RLPD",
        "",
        f"`{cmd.strip()}`",
        "",
        f"Setting: state-based RLPD (the CPU preset at the time of the run: see each run's config.json), {args.demos} "
        f"scripted expert demos ({args.image_size}x{args.image_size} front camera; also GCR's passive videos), "
        f"{args.near_misses} near-misses seeding GCR's negatives, GCR pre-trained {args.pretrain_steps} steps once "
        f"and fine-tuned online; episodes of {args.episode_length or 100} steps; budget {args.env_steps:,} env steps "
        f"per run (cap {args.minutes_per_run:g} min); lock-step at most {args.lockstep:g} env step per learner "
        f"update; seeds {args.seeds}. 2 shared CPU cores; {total_min:.0f} min in total"
        + (
            " for this extension (the runs were resumed from their checkpoints to the new budget)"
            if args.extend
            else ""
        )
        + ".",
        "",
        f"Success rate, mean ± std over seeds, per bin of env steps: of the deterministic (mean-action) episodes "
        f"the actor runs every {args.eval_every}nd episode (eval), and of the other, stochastic training episodes:",
        "",
        "| env steps | " + " | ".join(f"{r} + RLPD eval | {r} + RLPD training" for r in table) + " |",
        "|---|" + "---|---|" * len(table),
    ]
    for i, c in enumerate(centers):
        md.append(
            f"| {int(c - args.bin)}–{int(c)} | "
            + " | ".join(
                f"{t['eval_mean'][i]:.2f} ± {t['eval_std'][i]:.2f} | {t['success_mean'][i]:.2f} ± {t['success_std'][i]:.2f}"
                for t in table.values()
            )
            + " |"
        )
    md += [
        "",
        "| run | env steps (last training episode) | updates | minutes | first training success (env step) | training success, last 5 | "
        "eval success, last 3 |",
        "|---|---|---|---|---|---|---|",
    ]
    for reward, t in table.items():
        for j, seed in enumerate(args.seeds):
            md.append(
                f"| {reward} s{seed} | {t['env_steps'][j]} | {t['updates'][j]} | {t['minutes'][j]} | "
                f"{t['first_success'][j] if t['first_success'][j] is not None else 'none'} | "
                f"{t['final_success'][j]:.2f} | {t['final_eval'][j]:.2f} |"
            )
    md += [
        "",
        "Curves: `sample_efficiency.png`; per-bin numbers: `sample_efficiency.csv`; run folders (config, "
        f"metrics, episodes, reports) under `{args.work}`.",
        "",
    ]
    (args.out / "sample_efficiency.md").write_text("\n".join(md[:1] + [""] + guard.header() + md[1:]))
    print("\n".join(md))
    return 0


if __name__ == "__main__":
    sys.exit(main())
