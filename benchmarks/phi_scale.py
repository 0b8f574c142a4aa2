"""Does Φ rise along held-out successes at the CPU preset's reward scale? 48 vs 84 px, 300 vs 1,500 steps.

    python benchmarks/phi_scale.py            # ~13 min on two cores; trained models are reused

Table I's data at CPU scale: 5 pick_cube expert videos + 3 near-misses (seed 0) to train GCR (SC)
from scratch (small conv, alpha 0.95 as online), held-out 10 experts + 6 near-misses (seed 7000).
Reports, on the held-out episodes, mean Φ at the first and last frame of successes, its rise
(what delta shaping pays over a successful episode, ÷ 10), and ROC AUC of the final Φ, success vs
near-miss. The online experiment cells pre-train like this and then keep training on the agent's
failures; this isolates the pre-training. Writes benchmarks/results/phi_scale.{md,csv}.
"""

from __future__ import annotations

import argparse
import csv
import subprocess
import time
from pathlib import Path

import numpy as np

from gcr.reward.diagnostics import episodes_from, roc_auc
from gcr.reward.methods import load_reward_model

HERE = Path(__file__).resolve().parent
SETTINGS = [(48, 300, 0), (48, 1500, 0), (84, 300, 0), (84, 1500, 0), (48, 300, 1), (48, 1500, 1)]


def _sh(*args) -> None:
    subprocess.run([str(a) for a in args], check=True, stdout=subprocess.DEVNULL)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--work", type=Path, default=Path("outputs/phi_scale"), help="data and models (reused)")
    ap.add_argument("--threads", type=int, default=2)
    args = ap.parse_args()
    root = args.work
    root.mkdir(parents=True, exist_ok=True)
    for px in (48, 84):
        for name, seed, expert, near in (("train", 0, 5, 3), ("held", 7000, 10, 6)):
            f = root / f"{name}_{px}.hdf5"
            if not f.exists():
                _sh(
                    "gcr",
                    "collect",
                    "--task",
                    "pick_cube",
                    "--out",
                    f,
                    "--expert",
                    expert,
                    "--near-miss",
                    near,
                    "--seed",
                    seed,
                    "--image-size",
                    px,
                    "--cameras",
                    "front",
                    "--quiet",
                )
    rows = []
    for px, steps, seed in SETTINGS:
        out = root / f"m{px}_{steps}_s{seed}"
        if not (out / "reward_latest.safetensors").exists():
            t = time.time()
            train = root / f"train_{px}.hdf5"
            _sh(
                "gcr",
                "reward",
                "train",
                "--data",
                train,
                "--negatives",
                train,
                "--out",
                out,
                "--steps",
                steps,
                "--image-size",
                px,
                "--alpha",
                0.95,
                "--threads",
                args.threads,
                "--seed",
                seed,
                "--quiet",
            )
            (out / "train_s.txt").write_text(f"{time.time() - t:.0f}\n")  # kept for a rerun that reuses it
        model = load_reward_model(out / "reward_latest.safetensors")
        eps = episodes_from([root / f"held_{px}.hdf5"], "front")
        curves = [np.asarray(model.score_curve(ep["frames"]), float) for ep in eps]
        ok = np.array([bool(ep["success"]) for ep in eps])
        start, end = np.array([c[0] for c in curves]), np.array([c[-1] for c in curves])
        rows.append(
            {
                "image_px": px,
                "steps": steps,
                "seed": seed,
                "train_s": int((out / "train_s.txt").read_text()),
                "phi_start_success": start[ok].mean(),
                "phi_end_success": end[ok].mean(),
                "rise_success": (end - start)[ok].mean(),
                "phi_end_near_miss": end[~ok].mean(),
                "rise_near_miss": (end - start)[~ok].mean(),
                "auc_success_vs_near_miss": roc_auc(end[ok], end[~ok]),
            }
        )
        print(rows[-1], flush=True)
    res = HERE / "results"
    with open(res / "phi_scale.csv", "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(
            {k: round(float(v), 3) if isinstance(v, float | np.floating) else v for k, v in r.items()} for r in rows
        )
    md = [
        "`python benchmarks/phi_scale.py`: GCR (SC) from scratch on 5 pick_cube expert videos + 3 near-misses, "
        "held-out 10 experts + 6 near-misses; mean Φ on the held-out episodes.",
        "",
        "| image | pre-training steps | seed | Φ start → end, successes | rise, successes | rise, near-misses "
        "| final Φ near-misses | ROC AUC success vs near-miss | training s |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        md.append(
            f"| {r['image_px']} px | {r['steps']:,} | {r['seed']} | {r['phi_start_success']:.2f} → "
            f"{r['phi_end_success']:.2f} | {r['rise_success']:+.2f} | {r['rise_near_miss']:+.2f} | "
            f"{r['phi_end_near_miss']:.2f} | {r['auc_success_vs_near_miss']:.2f} | {r['train_s']} |"
        )
    (res / "phi_scale.md").write_text("\n".join(md) + "\n")


if __name__ == "__main__":
    main()
