"""Does the reward tell success from a near-miss? VIP-only, GCR (SC), GCR (IC) and the baselines.

    python benchmarks/reward_quality.py --tasks lift,pick_cube --seeds 3 --steps 600 --lr 1e-4

    # the same on both cores: two processes on disjoint variants, then one that gathers them
    python benchmarks/reward_quality.py --tasks pick_cube ... --variants ic,none --tag _a &
    python benchmarks/reward_quality.py --tasks pick_cube ... --variants sc --tag _b; wait
    python benchmarks/reward_quality.py --tasks pick_cube ... --tag _pick_cube

For each task: scripted demos (successes) and near-miss failures for training, a held-out set
with other seeds for evaluation. Same encoder, steps and seeds for every variant; GCR variants
get the training failures' final frames as negatives, and the baselines (R2R, GAIL, VICE, AIRL)
get every frame of those same failed episodes as their "agent frames" (offline there is no
agent; online they see all of its episodes). Goals and negatives are the frames after
``--alpha`` 0.8 of an episode: the scripted episodes stop ~10 steps after success (~35 frames),
so this gives about as many goal frames per video as the paper's 5% of a 100–400-step one. Reports ROC AUC of the final-frame Φ
(success vs near-miss) and Spearman(Φ, time) on held-out successes (for a baseline, its reward
r(s_t), or AIRL's f per transition, in place of Φ). Writes
benchmarks/results/reward_quality.{md,csv,png}.
"""

from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import numpy as np

from gcr.data.collect import CollectConfig, collect
from gcr.envs import EnvConfig
from gcr.reward.agent_frames import AgentFrameBuffer
from gcr.reward.diagnostics import episodes_from, evaluate
from gcr.reward.losses import GCRLossConfig
from gcr.reward.methods import load_reward_model, make_trainer
from gcr.reward.model import RewardModelConfig
from gcr.reward.negatives import NegativeBuffer
from gcr.reward.sampling import load_videos
from gcr.reward.train import LR_SCRATCH, RewardTrainConfig
from machine import LoadGuard

OUT = Path(__file__).parent / "results"
VARIANTS = {
    "VIP only": "none",
    "GCR (SC)": "sc",
    "GCR (IC)": "ic",
    "R2R": "r2r",
    "GAIL": "gail",
    "VICE": "vice",
    "AIRL": "airl",
}
BASELINES = ("r2r", "gail", "vice", "airl")


#: (experts, near-misses) per split. Pick cube's cube is a few pixels wide, so its encoder needs
#: more episodes than Lift's to stop keying on the arm's pose.
SPLITS = {"lift": {"train": (16, 8), "test": (20, 20)}, "pick_cube": {"train": (40, 40), "test": (20, 20)}}
SEEDS = {"train": 200, "test": 5000}
#: Bumped when a loss changes, so that finished runs of the old loss are not reused (2: the VIP
#: negative rounds share one log-mean-exp).
LOSS_VERSION = 2


def intrinsic_returns(
    curves: list[np.ndarray], episodes: list[dict], scale: float = 10.0, absolute: bool = False
) -> tuple[float, float]:
    """Mean intrinsic return of held-out successes and of near-misses: what each earns from the reward.

    GCR / VIP (delta shaping, which telescopes): 10·(Φ_T − Φ_0). A baseline (absolute form, scale
    1): the sum of its per-step rewards, Σ_t r(s_{t+1}) (AIRL: Σ_t f(s_t, s_{t+1}), one per
    transition already). A reward fooled by the near-miss pays it about as much as a success.
    """
    if absolute:
        gain = scale * np.array(
            [c.sum() if len(c) < len(e["frames"]) else c[1:].sum() for c, e in zip(curves, episodes)]
        )
    else:
        gain = scale * np.array([c[-1] - c[0] for c in curves])
    ok = np.array([bool(e["success"]) for e in episodes])
    near = np.array([e.get("kind") == "near_miss" for e in episodes])
    return float(gain[ok].mean()), float(gain[near].mean())


def _num_episodes(path: Path) -> int:
    from gcr.data.hdf5 import Dataset

    with Dataset(path) as ds:
        return len(ds)


def ensure_data(task: str, data_dir: Path) -> tuple[Path, Path]:
    paths = []
    for split in ("train", "test"):
        n_exp, n_miss = SPLITS.get(task, SPLITS["pick_cube"])[split]
        seed = SEEDS[split]
        path = data_dir / f"{task}_{split}_{n_exp}_{n_miss}.hdf5"
        have = _num_episodes(path) if path.exists() else None
        if have is not None and have != n_exp + n_miss:  # an interrupted earlier run
            print(f"{path}: has {have} of {n_exp + n_miss} episodes; collecting it again", flush=True)
            path.unlink()
        if not path.exists():
            cfg = CollectConfig(task=task, expert=n_exp, near_miss=n_miss, seed=seed, env=EnvConfig(cameras=("front",)))
            collect(cfg, str(path))
        paths.append(path)
    return paths[0], paths[1]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--tasks", default="lift,pick_cube")
    ap.add_argument("--seeds", type=int, default=3)
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--alpha", type=float, default=0.8)
    ap.add_argument("--lr", type=float, default=LR_SCRATCH, help="learning rate of the from-scratch encoder")
    ap.add_argument(
        "--variants",
        default=",".join(VARIANTS.values()),
        help="which of none,sc,ic to train; two processes on disjoint variants share the two cores, "
        "and a last run with all of them reuses their results and writes the table",
    )
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--data-dir", type=Path, default=Path("outputs/reward_quality"))
    ap.add_argument("--tag", default="", help="suffix for the result files (reward_quality<tag>.md)")
    args = ap.parse_args()
    # Quality, not speed: the load is recorded (train steps/s moves with it), never refused.
    guard = LoadGuard("reward_quality", threads=args.threads, enforce=False)
    chosen = args.variants.split(",")
    OUT.mkdir(exist_ok=True)
    args.data_dir.mkdir(parents=True, exist_ok=True)
    rows = []
    for task in args.tasks.split(","):
        train_path, test_path = ensure_data(task, args.data_dir)
        videos = load_videos([train_path])
        held_out = episodes_from([test_path])
        for label, contrastive in VARIANTS.items():
            if contrastive not in chosen:
                continue
            baseline = contrastive in BASELINES
            for seed in range(args.seeds):
                negatives = NegativeBuffer(20_000, videos[0].frames.shape[1:], alpha=args.alpha)
                agent = AgentFrameBuffer(20_000, videos[0].frames.shape[1:], alpha=args.alpha)
                for v in videos:
                    negatives.add_episode(v.frames, v.success)
                    if not v.success:
                        agent.add_episode(v.frames)
                cfg = RewardTrainConfig(
                    model=RewardModelConfig(),
                    loss=GCRLossConfig(contrastive="none" if baseline else contrastive),
                    method=contrastive if baseline else "gcr",
                    steps=args.steps,
                    seed=seed,
                    threads=args.threads,
                    alpha=args.alpha,
                    lr=args.lr,
                    checkpoint_every=args.steps,
                    log_every=10,
                )
                run_dir = args.data_dir / "runs" / f"{task}_{contrastive}_{seed}"
                ckpt, timing = run_dir / "reward_latest.safetensors", run_dir / "timing.json"
                setting = {"steps": args.steps, "lr": args.lr, "alpha": args.alpha, "loss_version": LOSS_VERSION}
                done = json.loads(timing.read_text()) if timing.exists() else {}
                if ckpt.exists() and all(done.get(k) == v for k, v in setting.items()):
                    seconds = done["seconds"]  # reuse a finished run with the same setting
                else:
                    trainer = make_trainer(cfg, videos, run_dir, negatives=negatives, agent_frames=agent)
                    t0 = time.time()
                    trainer.train(progress=False)
                    seconds = time.time() - t0
                    timing.write_text(json.dumps({**setting, "seconds": seconds}))
                model = load_reward_model(ckpt)
                m = evaluate(model, held_out)
                row = {
                    "task": task,
                    "variant": label,
                    "seed": seed,
                    "steps": args.steps,
                    "auc_near_miss": m["auc_success_vs_near_miss"],
                    "spearman": m["spearman_success"],
                    "phi_success": m["final_phi_success"],
                    "phi_near_miss": m["final_phi"].get("near_miss", np.nan),
                    **dict(
                        zip(
                            ("return_success", "return_near_miss"),
                            intrinsic_returns(m["curves"], held_out, 1.0 if baseline else 10.0, baseline),
                        )
                    ),
                    "train_steps_per_s": args.steps / seconds,
                }
                print(row, flush=True)
                rows.append(row)
    with open(OUT / f"reward_quality{args.tag}.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    sizes = ", ".join(
        f"{t}: train {SPLITS[t]['train'][0]} experts + {SPLITS[t]['train'][1]} near-misses, held-out "
        f"{SPLITS[t]['test'][0]} + {SPLITS[t]['test'][1]}"
        for t in args.tasks.split(",")
        if t in SPLITS
    )
    tag = f" --tag {args.tag}" if args.tag else ""
    lr = f" --lr {args.lr:g}" if args.lr != LR_SCRATCH else ""
    lines = [
        f"`python benchmarks/reward_quality.py --tasks {args.tasks} --seeds {args.seeds} --steps {args.steps}{lr}{tag}` "
        f"(small_conv encoder from scratch, 84x84 front camera, batch 32, lr {args.lr:g}, alpha {args.alpha}, "
        f"{args.seeds} seeds; mean ± std; {sizes}). GCR's negatives are the final frames of the training "
        'near-misses; the baselines\' offline "agent frames" are every frame of those same near-miss '
        "episodes. For a baseline, Φ below reads as its reward per frame (r(s), or AIRL's f per "
        "transition) and its intrinsic return is Σ_t r(s_{t+1}) (the absolute form, scale 1), so returns "
        "compare within a row, not across rows.",
        "",
        "| task | variant | ROC AUC success vs near-miss | Spearman Φ~time | final Φ success | final Φ near-miss "
        "| intrinsic return success / near-miss (GCR, VIP: 10·(Φ_T − Φ_0)) | train steps/s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    summary = {}
    labels = [label for label, c in VARIANTS.items() if c in chosen]
    for task in args.tasks.split(","):
        for label in labels:
            sel = [r for r in rows if r["task"] == task and r["variant"] == label]
            get = lambda k: np.array([r[k] for r in sel], float)  # noqa: E731, B023  (used in this iteration only)
            summary[(task, label)] = get("auc_near_miss")
            lines.append(
                f"| {task} | {label} | {get('auc_near_miss').mean():.3f} ± {get('auc_near_miss').std():.3f} | "
                f"{get('spearman').mean():.3f} ± {get('spearman').std():.3f} | {get('phi_success').mean():.3f} | "
                f"{get('phi_near_miss').mean():.3f} | {get('return_success').mean():.2f} / "
                f"{get('return_near_miss').mean():.2f} | {get('train_steps_per_s').mean():.2f} |"
            )
    (OUT / f"reward_quality{args.tag}.md").write_text("\n".join(guard.header() + lines) + "\n")
    print("\n".join(lines))
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 3.5), dpi=100)
    ax = fig.add_subplot(1, 1, 1)
    tasks = args.tasks.split(",")
    width = 0.8 / max(1, len(labels))
    for i, label in enumerate(labels):
        vals = [summary[(t, label)] for t in tasks]
        ax.bar(
            np.arange(len(tasks)) + i * width,
            [v.mean() for v in vals],
            width,
            yerr=[v.std() for v in vals],
            label=label,
            capsize=3,
        )
    ax.set_xticks(np.arange(len(tasks)) + width * (len(labels) - 1) / 2, tasks)
    ax.set_ylim(0, 1.05)
    ax.axhline(0.5, color="gray", lw=0.8, ls="--")
    ax.set_ylabel("ROC AUC, success vs near-miss")
    ax.set_title("final-frame Φ on held-out episodes")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(OUT / f"reward_quality{args.tag}.png")


if __name__ == "__main__":
    main()
